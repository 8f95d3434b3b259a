"""Replay speed and memory: frames/s against python-can's bare reader of the same file.

``python benchmarks/replay_speed.py [--copies N]`` records one short bench run
(controller B on the in-process bus; ``--trace FILE`` takes its trace instead),
tiles its candump trace ``N`` times (default 20; each copy's timestamps shifted
past the previous one's end) and measures, on that file:

* the baseline: python-can's ``CanutilsLogReader`` iterating every frame (no
  decoding, nothing kept), frames/s;
* ``skidbench replay``'s reader and cycle builder (``skidbench.bench.replay.replay_trace``:
  read, decode with the DBC, group by SYNC, columns, indexes), frames/s and the
  ratio to the baseline;
* the peak of Python allocations (tracemalloc) of one copy and of all ``N``:
  a streaming replay's memory follows the control grid (cycles), so the peak per
  cycle stays about the same while the file grows ``N`` times.

Best of ``--repeat`` runs (default 3) for the timings.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import can
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.replay import replay_trace
from skidbench.bench.scenario import load_scenario

SHORT = ["motion.L1=0.8", "motion.L2=0.8", "motion.R_t=1.0", "motion.phi=1.0",
         "motion.settle_time=0.2"]


def tiled(trace: Path, copies: int, out: Path) -> Path:
    """``copies`` copies of a candump -L trace, each shifted in time after the last."""
    lines = trace.read_text().splitlines()
    stamps = [float(line.split()[0].strip("()")) for line in lines]
    span = stamps[-1] - stamps[0] + 0.005
    with out.open("w") as fh:
        for k in range(copies):
            for stamp, line in zip(stamps, lines, strict=True):
                fh.write(f"({stamp + k * span:.6f}) {line.split(' ', 1)[1]}\n")
    return out


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _peak(path: Path, sc) -> tuple[int, int]:
    tracemalloc.start()
    try:
        m, _ = replay_trace(path, sc)
        return tracemalloc.get_traced_memory()[1], m["replay"]["cycles"] + \
            m["replay"]["enable_cycles"]
    finally:
        tracemalloc.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--trace", metavar="FILE", help="a candump -L trace of the short run to "
                    "tile (default: record one)")
    args = ap.parse_args(argv)
    sc = load_scenario(overrides=SHORT)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        one = Path(args.trace) if args.trace else d / "trace.log"
        if not args.trace:
            res = run_on_bus(sc, "B", trace_path=one)
            if res.outcome.exit_code != 0:
                print(f"the bench run failed: {res.outcome.reason}", file=sys.stderr)
                return 1
        big = tiled(one, args.copies, d / "tiled.log")
        frames = sum(1 for _ in can.CanutilsLogReader(big))
        size = big.stat().st_size
        t_base = _best(lambda: sum(1 for _ in can.CanutilsLogReader(big)), args.repeat)
        t_replay = _best(lambda: replay_trace(big, sc), args.repeat)
        peak_one, cycles_one = _peak(one, sc)
        peak_all, cycles_all = _peak(big, sc)
    result = {
        "file_MB": size / 1e6,
        "frames": frames, "copies": args.copies,
        "baseline_frames_per_s": frames / t_base, "replay_frames_per_s": frames / t_replay,
        "replay_vs_baseline": t_replay / t_base,
        "peak_one_copy_MB": peak_one / 1e6, "peak_all_MB": peak_all / 1e6,
        "cycles_one_copy": cycles_one, "cycles_all": cycles_all,
        "peak_bytes_per_cycle_one": peak_one / cycles_one,
        "peak_bytes_per_cycle_all": peak_all / cycles_all,
    }
    print(f"{size / 1e6:.1f} MB, {frames} frames ({args.copies} copies of a {cycles_one}-cycle "
          "run)")
    print(f"python-can CanutilsLogReader alone: {frames / t_base:10.0f} frames/s")
    print(f"skidbench replay (read, decode, cycles, indexes): {frames / t_replay:10.0f} frames/s "
          f"({t_replay / t_base:.1f}x the bare reader's time)")
    print(f"peak Python allocations: {peak_one / 1e6:.1f} MB for one copy, "
          f"{peak_all / 1e6:.1f} MB for {args.copies} ({peak_one / cycles_one:.0f} and "
          f"{peak_all / cycles_all:.0f} bytes per control cycle)")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
