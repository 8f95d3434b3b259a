"""Real-time figures: late drive PDOs and SYNC period error of the in-process real-time run.

``python benchmarks/realtime.py [--seconds 60] [--variants default,no-fifo,no-spin,uvloop]``
runs ``skidbench run --mode realtime``'s stack (controller A, the emulated robot, the
virtual bus, a candump trace) for each variant and prints, per variant:

- SYNC |period - Ts| and |t - deadline| (median, p99, max), missed cycles, overruns;
- drive PDOs due, missing at the compute point (late, lost) and their share;
- what the timing thread was granted (scheduler, timer slack);
- the machine's load during the run: the load average, and the share of the two
  cores that other processes used (``/proc/stat`` minus this process's CPU time);

against the targets on an idle 2-core machine: missing drive PDOs <= 1 % and SYNC
period error p99 <= 0.3 ms. Variants: ``default`` (the SYNC thread with its 0.3 ms
spin, SCHED_FIFO for it and the loop when permitted), ``no-fifo`` (normal
scheduling), ``no-spin`` (the thread sleeps to the deadline), ``uvloop`` (the default
on uvloop's event loop, when uvloop is installed; it is not a dependency).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib.util
import math
import os
import resource
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from skidbench.bench.can_run import run_on_bus
from speed import realtime_scenario

SECONDS = 60.0
TARGET_MISSING = 0.01
TARGET_PERIOD_P99_S = 0.0003
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "no-fifo": {"sync_fifo": False},
    "no-spin": {"sync_spin": 0.0},
    "uvloop": {},
}
"""Variant name -> NodeConfig fields (uvloop: the default on uvloop's loop)."""


def _cpu_jiffies() -> tuple[int, int] | None:
    """(busy, total) jiffies of the whole machine, from /proc/stat (None elsewhere)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    values = [int(v) for v in fields]
    idle = values[3] + (values[4] if len(values) > 4 else 0)
    return sum(values) - idle, sum(values)


@contextlib.contextmanager
def load_meter() -> Iterator[dict[str, float]]:
    """The load while the block runs: load average, and other processes' share of the CPUs."""
    out: dict[str, float] = {"loadavg_before": os.getloadavg()[0]}
    start = _cpu_jiffies()
    own0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.monotonic()
    yield out
    wall = time.monotonic() - t0
    own1 = resource.getrusage(resource.RUSAGE_SELF)
    end = _cpu_jiffies()
    out["loadavg_after"] = os.getloadavg()[0]
    ncpu = os.cpu_count() or 1
    own = (own1.ru_utime - own0.ru_utime) + (own1.ru_stime - own0.ru_stime)
    out["own_cpu_share"] = own / wall / ncpu
    if start is not None and end is not None and end[1] > start[1]:
        busy = (end[0] - start[0]) / (end[1] - start[1])
        out["machine_busy_share"] = busy
        out["others_cpu_share"] = max(busy - out["own_cpu_share"], 0.0)
    else:
        out["machine_busy_share"] = out["others_cpu_share"] = math.nan


def run_variant(name: str, seconds: float, tmp: Path) -> dict[str, Any]:
    """One real-time run of ``seconds`` with a variant's settings; its figures."""
    sc = realtime_scenario(seconds)
    policy = None
    if name == "uvloop":
        import uvloop

        policy = asyncio.get_event_loop_policy()
        asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
    try:
        with load_meter() as load:
            res = run_on_bus(sc, "A", mode="realtime", channel=f"rt-bench-{name}",
                             trace_path=tmp / f"{name}.log", node_config=VARIANTS[name])
    finally:
        if policy is not None:
            asyncio.set_event_loop_policy(policy)
    tm = res.metrics["timing"]
    return {"variant": name, "seconds": seconds, "cycles": res.outcome.cycles,
            "exit_code": res.outcome.exit_code, "reason": res.outcome.reason,
            "period_error_s": tm["sync_period_s"], "jitter_s": tm["sync_jitter_s"],
            "missed_cycles": tm["missed_cycles"], "overruns": tm["overruns"],
            "drive_pdos_due": tm["drive_pdos_due"], "missing": tm["missing_frames"],
            "late": tm["late_frames"], "lost": tm["lost_frames"],
            "missing_fraction": tm["missing_fraction"], "clock": tm["clock"], "load": load}


def format_row(r: dict[str, Any]) -> list[str]:
    pe, j = r["period_error_s"], r["jitter_s"]
    load, clock = r["load"], r["clock"]
    frac = r["missing_fraction"]
    met = (frac <= TARGET_MISSING and pe["p99"] <= TARGET_PERIOD_P99_S)
    return [
        f"{r['variant']}: {r['cycles']} cycles, {r['reason']}; thread {clock.get('scheduler')}"
        f", loop {clock.get('loop_scheduler')}, timer slack {clock.get('timer_slack_ns')} ns",
        f"  SYNC |period - Ts| us: median {pe['median'] * 1e6:.1f}  p99 {pe['p99'] * 1e6:.1f}  "
        f"max {pe['max'] * 1e6:.0f};  |t - deadline| p99 {j['p99'] * 1e6:.1f} us",
        f"  drive PDOs due {r['drive_pdos_due']}, missing at the compute point {r['missing']} "
        f"({frac * 100:.3f} %: {r['late']} late, {r['lost']} lost); missed cycles "
        f"{r['missed_cycles']}, overruns {r['overruns']}",
        f"  load: loadavg {load['loadavg_before']:.2f} -> {load['loadavg_after']:.2f}, other "
        f"processes {load['others_cpu_share'] * 100:.0f} % of the CPUs, this run "
        f"{load['own_cpu_share'] * 100:.0f} %",
        f"  targets (idle machine): missing <= {TARGET_MISSING * 100:g} %, period p99 <= "
        f"{TARGET_PERIOD_P99_S * 1e3:g} ms: {'met' if met else 'NOT met'}"]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="benchmarks/realtime.py",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=SECONDS, metavar="S",
                    help=f"length of each real-time run (default {SECONDS:g})")
    ap.add_argument("--variants", default=None, metavar="LIST",
                    help="comma-separated: " + ", ".join(VARIANTS)
                         + " (default: all; uvloop only where it is installed)")
    args = ap.parse_args(argv)
    names = (args.variants.split(",") if args.variants else
             [n for n in VARIANTS if n != "uvloop" or importlib.util.find_spec("uvloop")])
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not (math.isfinite(args.seconds) and args.seconds > 0):
        print(f"realtime.py: error: unknown variant {unknown} or bad --seconds", file=sys.stderr)
        return 2
    if "uvloop" in names and importlib.util.find_spec("uvloop") is None:
        print("realtime.py: error: uvloop is not installed", file=sys.stderr)
        return 2
    print(f"Real time, in-process (controller A + emulated robot, virtual bus, trace), "
          f"{args.seconds:g} s per variant, {os.cpu_count()} CPUs, Python "
          f"{sys.version.split()[0]}")
    with tempfile.TemporaryDirectory(prefix="skidbench-rt-") as d:
        for name in names:
            print("\n".join(format_row(run_variant(name, args.seconds, Path(d)))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
