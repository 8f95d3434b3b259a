"""How fast Monte Carlo campaigns run: manoeuvres per minute, per-task overhead, EKF.

``python benchmarks/campaign.py`` prints, from one run:

- manoeuvres (one controller on one sampled scenario) per minute with the ideal
  estimator, on the paper manoeuvre with a few varied keys: in this process
  (one core: the baseline) and on a Dask LocalCluster of ``--workers`` worker
  processes (default one per core), through the campaign engine exactly as
  ``skidbench montecarlo`` runs it; their ratio over the worker count is the
  parallel efficiency;
- the same with the EKF;
- the engine's per-task overhead: no-op tasks of the same shape (a sample of
  A-D, its overrides, the scattered base scenario) through the same engine;
- the cluster's start-up and warm-up (imports, first runs), paid once per campaign.

Wall-clock figures on a shared machine are noisy, so benchmarks/speed.py's
baseline unit is timed in the same run, before and after; compare ratios.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from skidbench.bench.campaign.engine import DaskEngine, SerialEngine
from skidbench.bench.campaign.execute import pending_tasks
from skidbench.bench.campaign.plan import Campaign, parse_vary
from skidbench.bench.campaign.runner import STATUS_OK, SampleTask, noop_task
from skidbench.bench.outputs import write_json
from skidbench.bench.scenario import load_raw

VARY = {"robot.mass": "uniform(45, 65)", "ground.mu_s": "uniform(0.75, 1.0)",
        "motion.v_d": "uniform(0.5, 0.7)"}
TARGET_PER_MIN = 600
"""Issue 8's target for the ideal estimator on the 2-core machine (with compiled physics)."""
SERIAL_SAMPLES, DASK_SAMPLES, EKF_SAMPLES, NOOP_TASKS = 2, 8, 4, 300
WIDE_WINDOW = 50
"""Tasks in flight per worker thread for the engine's throughput limit."""


def _speed():
    """benchmarks/speed.py (its baseline unit and TINY_MOTION), loaded by path."""
    path = Path(__file__).resolve().parent / "speed.py"
    spec = importlib.util.spec_from_file_location("skidbench_speed", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def make_campaign(samples: int, estimator: str, overrides: Sequence[str] = (),
                  seed: int = 0, vary: dict[str, str] = VARY) -> Campaign:
    """A-D on ``samples`` draws of VARY (the paper manoeuvre unless ``overrides`` say)."""
    c = Campaign(base=load_raw(), overrides=tuple(overrides), vary=parse_vary(vary),
                 samples=samples, seed=seed, controllers="ABCD", estimator=estimator)
    c.validate()
    return c


def throughput(engine: Any, campaign: Campaign) -> dict[str, float]:
    """Every run of the campaign through ``engine``: runs per minute (wall clock)."""
    tasks = pending_tasks(campaign, set())
    t0 = time.perf_counter()
    runs = bad = 0
    for rows in engine.results(campaign.base, iter(tasks)):
        runs += len(rows)
        bad += sum(r["status"] != STATUS_OK for r in rows)
    wall = time.perf_counter() - t0
    if bad:
        raise RuntimeError(f"{bad} of {runs} benchmark runs did not succeed")
    return {"runs": runs, "wall_s": wall, "runs_per_min": runs / wall * 60,
            "s_per_run": wall / runs}


def task_overhead(engine: Any, base: dict[str, Any], n: int,
                  window_per_thread: int | None = None) -> dict[str, float]:
    """``n`` no-op tasks (a sample of A-D each) through ``engine``: wall time per task.

    With the campaign's window (a few tasks in flight per worker) this is the latency a
    task pays end to end; with a wide window, the engine's throughput limit (its CPU
    cost per task: scheduler, client and worker bookkeeping).
    """
    tasks = [SampleTask(i, i, (50.0, 0.9, 0.6), ("robot.mass=50.0",), "ABCD", "ideal")
             for i in range(n)]
    saved = engine.function, getattr(engine, "window_per_thread", None)
    engine.function = noop_task
    if window_per_thread is not None:
        engine.window_per_thread = window_per_thread
    try:
        t0 = time.perf_counter()
        count = sum(1 for _ in engine.results(base, iter(tasks)))
        wall = time.perf_counter() - t0
    finally:
        engine.function = saved[0]
        if window_per_thread is not None:
            engine.window_per_thread = saved[1]
    assert count == n
    return {"tasks": n, "wall_s": wall, "us_per_task": wall / n * 1e6,
            "window_per_thread": getattr(engine, "window_per_thread", 1)
            if window_per_thread is None else window_per_thread}


def warm_up(engine: Any, tiny: Sequence[str], threads: int) -> float:
    """A short campaign, one sample per worker thread (imports, first calls); seconds."""
    t0 = time.perf_counter()
    throughput(engine, make_campaign(max(threads, 1), "ideal", tiny, seed=99,
                                     vary={"robot.mass": VARY["robot.mass"]}))
    return time.perf_counter() - t0


def run_all(workers: int, samples: int, ekf_samples: int, serial_samples: int,
            noop_tasks: int, overrides: Sequence[str] = (), log=None) -> dict[str, Any]:
    """Every figure, measured in this one run."""
    def say(text: str) -> None:
        if log is not None:
            log(text)

    speed = _speed()
    say("baseline ...")
    base0 = speed.bench_baseline()
    serial = SerialEngine()
    out: dict[str, Any] = {"workers": workers, "cpu_count": os.cpu_count(),
                           "vary": VARY, "overrides": list(overrides)}
    say("in this process ...")
    warm_up(serial, speed.TINY_MOTION, 1)
    out["serial"] = throughput(serial, make_campaign(serial_samples, "ideal", overrides, 1))
    out["serial_overhead"] = task_overhead(serial, load_raw(), noop_tasks)
    say(f"Dask LocalCluster of {workers} worker process(es) ...")
    t0 = time.perf_counter()
    engine = DaskEngine(workers=workers)
    try:
        out["startup_s"] = time.perf_counter() - t0
        out["warmup_s"] = warm_up(engine, speed.TINY_MOTION, engine.threads)
        out["threads"] = engine.threads
        say("no-op tasks ...")
        out["dask_overhead"] = task_overhead(engine, load_raw(), noop_tasks)
        out["dask_overhead_wide"] = task_overhead(engine, load_raw(), noop_tasks,
                                                  WIDE_WINDOW)
        say("ideal estimator ...")
        out["dask_ideal"] = throughput(engine, make_campaign(samples, "ideal", overrides, 2))
        say("EKF ...")
        out["dask_ekf"] = throughput(engine, make_campaign(ekf_samples, "ekf", overrides, 3))
    finally:
        engine.close()
    base1 = speed.bench_baseline()
    out["baseline"] = {"us_per_unit": base0["us_per_unit"],
                       "drift": base1["us_per_unit"] / base0["us_per_unit"]}
    ideal, serial_rate = out["dask_ideal"]["runs_per_min"], out["serial"]["runs_per_min"]
    out["efficiency"] = ideal / (serial_rate * out["threads"])
    sample_s = out["dask_ideal"]["s_per_run"] * 4  # wall time per finished sample (A-D)
    out["overhead_share"] = out["dask_overhead_wide"]["us_per_task"] * 1e-6 / sample_s
    return out


def format_report(r: dict[str, Any]) -> str:
    """The figures as plain text."""
    unit = r["baseline"]["us_per_unit"]
    s, d, e = r["serial"], r["dask_ideal"], r["dask_ekf"]
    do, dw, so = r["dask_overhead"], r["dask_overhead_wide"], r["serial_overhead"]
    lines = [
        f"skidbench campaign speed ({r['threads']} Dask worker process(es), "
        f"{r['cpu_count']} cores; varied: {', '.join(r['vary'])})",
        f"baseline unit: {unit:.2f} us; after/before = {r['baseline']['drift']:.2f} "
        "(noise indicator)", "",
        f"{'Manoeuvres per minute':<44}{'runs/min':>10}{'s/run':>9}{'runs':>6}"
        f"{'s/run in 1000 baseline units':>30}",
    ]

    def row(label: str, m: dict[str, float]) -> None:
        lines.append(f"  {label:<42}{m['runs_per_min']:10.0f}{m['s_per_run']:9.3f}"
                     f"{m['runs']:6d}{m['s_per_run'] * 1e3 / unit:30.1f}")

    row("ideal estimator, in this process (1 core)", s)
    row(f"ideal estimator, Dask ({r['threads']} workers)", d)
    row(f"EKF, Dask ({r['threads']} workers)", e)
    lines += [
        f"  parallel efficiency (Dask / ({r['threads']} x in-process)): {r['efficiency']:.2f}",
        f"  target >= {TARGET_PER_MIN}/min with the ideal estimator: "
        f"{d['runs_per_min'] / TARGET_PER_MIN:.2f} of it; EKF / ideal = "
        f"{e['runs_per_min'] / d['runs_per_min']:.2f}", "",
        "Per-task overhead (no-op tasks of the same shape: one sample of A-D each)",
        f"  Dask, campaign window ({do['window_per_thread']} in flight per worker): "
        f"{do['us_per_task']:.0f} us per task end to end (latency; hidden behind the "
        "work of the tasks in flight)",
        f"  Dask, wide window ({dw['window_per_thread']} per worker): {dw['us_per_task']:.0f} "
        f"us per task = {dw['us_per_task'] / unit:.0f} baseline units = "
        f"{r['overhead_share'] * 100:.2f} % of the wall time per sample above",
        f"  in-process engine: {so['us_per_task']:.0f} us per task",
        f"  cluster start-up {r['startup_s']:.1f} s, warm-up (imports, first runs) "
        f"{r['warmup_s']:.1f} s, once per campaign",
    ]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="benchmarks/campaign.py",
                                 description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                    help="worker processes of the LocalCluster (default: one per core)")
    ap.add_argument("--samples", type=int, default=DASK_SAMPLES, metavar="N",
                    help=f"samples (x A-D) of the ideal-estimator figure (default "
                         f"{DASK_SAMPLES})")
    ap.add_argument("--ekf-samples", type=int, default=EKF_SAMPLES, metavar="N",
                    help=f"samples of the EKF figure (default {EKF_SAMPLES})")
    ap.add_argument("--serial-samples", type=int, default=SERIAL_SAMPLES, metavar="N",
                    help=f"samples of the in-process baseline (default {SERIAL_SAMPLES})")
    ap.add_argument("--noop-tasks", type=int, default=NOOP_TASKS, metavar="N",
                    help=f"no-op tasks of the overhead figure (default {NOOP_TASKS})")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override for every run, as for skidbench (repeatable)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the figures; exit 2 on bad options."""
    args = build_parser().parse_args(argv)
    if min(args.workers, args.samples, args.ekf_samples, args.serial_samples,
           args.noop_tasks) < 1:
        print("campaign.py: error: every count must be >= 1", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        r = run_all(args.workers, args.samples, args.ekf_samples, args.serial_samples,
                    args.noop_tasks, args.set,
                    log=lambda s: print(s, file=sys.stderr, flush=True))
    except ValueError as exc:
        print(f"campaign.py: error: {exc}", file=sys.stderr)
        return 2
    r["total_wall_s"] = time.perf_counter() - t0
    print(format_report(r))
    print(f"(benchmark wall time {r['total_wall_s']:.0f} s)")
    if args.json:
        write_json(args.json, r)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
