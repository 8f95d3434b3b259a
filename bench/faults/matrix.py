"""The standard fault matrix: every fault against every controller (``skidbench faults``).

Each cell is one lockstep run on the in-process bus of a short manoeuvre
(:data:`MATRIX_MOTION`) with the EKF, the fault from :data:`STANDARD_FAULTS`
and a trace of what the controller saw. Its outcome:

- ``completed``: the manoeuvre ran to its end;
- ``safe_stop``: the run ended early with a reason, and the robot stood without
  voltage at the end (measured at the drives, every SYNC);
- ``crashed``: an exception ended the run (in the controller, the emulated robot
  or the bench), its safe stop failed, or the drives still applied voltage at
  the end. A crash is a defect of the bench or the controller.

``detect_periods`` / ``stop_periods`` (runs that did not complete): SYNC periods
from the fault's onset until the controller only commanded 0 V or disabled the
drives (from the frames it put on the wire), and until every drive applied 0 V
(from the drives); :meth:`skidbench.bench.faults.inject.FaultRun.reaction`.
``trace_complete``: the trace file was finished (not left partial) and holds
every frame the controller's port sent and received.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import io
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from skidbench.bench.faults.spec import parse_option

MATRIX_MOTION = ["motion.L1=0.02", "motion.L2=0.02", "motion.R_t=1.0", "motion.phi=0.05",
                 "motion.v_d=0.2", "motion.a_max=4.0", "motion.eps_max=8.0",
                 "motion.settle_time=0.3"]
"""A 0.8 s manoeuvre (benchmarks/speed.py's TINY_MOTION with 0.3 s to settle)."""

TPDOS = "0x181-0x184+0x281-0x284"
STANDARD_FAULTS: tuple[tuple[str, str], ...] = (
    ("loss_10pct", f"loss:rate=0.1,start=0.1,ids={TPDOS}+IMU_ACCEL+IMU_GYRO"),
    ("loss_burst", f"loss:rate=0.05,burst=4,start=0.1,ids={TPDOS}"),
    ("delay_jitter", f"delay:delay=0.002,jitter=0.004,start=0.1,ids={TPDOS}"),
    ("duplicate", "duplicate:rate=0.2,start=0.1"),
    ("reorder", f"reorder:start=0.1,ids={TPDOS}"),
    ("corrupt_bits", f"corrupt:rate=0.05,bits=1,start=0.1,ids={TPDOS}"),
    ("wrong_dlc", "corrupt:dlc=2,start=0.1,ids=IMU_ACCEL"),
    ("babble", "babble:id=0x001,frame_rate=4000,start=0.1"),
    ("random_frames", "random_frames:count=2000,start=0.1,end=0.3"),
    ("node_silent", "silent:node=robot,start=0.2"),
    ("drive_silent", "silent:node=drive1,start=0.2"),
    ("bus_off", "bus_off:node=robot,start=0.2"),
    ("heartbeat_loss", "heartbeat_loss:start=0.1"),
    ("emcy_overcurrent", "emcy_overcurrent:drive=2,start=0.2"),
    ("overtemp", "overtemp:drive=4,start=0.05"),  # the outer rear drive of the left arc
    ("encoder_glitch", "encoder_glitch:drive=3,counts=2000,start=0.2,end=0.205"),
    ("encoder_loss", "encoder_loss:drive=4,start=0.2"),
    ("supply_sag", "supply_sag:U_oc=8,R_i=0.5"),
    ("imu_stuck", "imu_stuck:start=0.1"),
    ("imu_saturated", "imu_saturated:accel=1.0,gyro=0.2,start=0.1"),
    ("imu_dropped", "imu_dropped:start=0.1"),
    ("gnss_dropout", "gnss_dropout:start=0.1,end=0.5"),
    ("gnss_jump", "gnss_jump:dx=1.0,start=0.2,end=0.4"),
    ("mu_step", "mu_step:mu_s=0.3,mu_k=0.25,start=0.2"),
    ("ice_patch", "terrain_patch:surface=ice,start=0.2"),
)
"""(name, --fault) of every fault of the standard matrix."""
FATAL = ("node_silent", "drive_silent", "bus_off", "heartbeat_loss", "emcy_overcurrent",
         "overtemp")
"""Faults that must end in a safe stop within 3 SYNC periods of their onset."""
CLEAN = "none"
COLUMNS = ("fault", "controller", "outcome", "detect_periods", "stop_periods", "e_p_max", "E",
           "trace_complete", "onset_s", "frames_affected", "reason")


def fault_names() -> tuple[str, ...]:
    return tuple(name for name, _ in STANDARD_FAULTS)


def _trace_lines(path: Path) -> int:
    with path.open("rb") as fh:
        return sum(1 for _ in fh)


def run_cell(fault: str, letter: str, out: str | None) -> dict[str, Any]:
    """One fault against one controller; a row of faults.csv (never raises, but
    KeyboardInterrupt when a signal stopped the run)."""
    from skidbench.bench.estimator_choice import make_estimator
    from skidbench.bench.faults.run import run_with_faults
    from skidbench.bench.scenario import load_scenario
    from skidbench.canbus.trace import partial_path

    # short frames: counted per run
    logging.getLogger("skidbench.canbus.port").setLevel(logging.ERROR)
    text = dict(STANDARD_FAULTS).get(fault)
    row: dict[str, Any] = {"fault": fault, "controller": letter, "outcome": "crashed",
                           "detect_periods": None, "stop_periods": None, "e_p_max": math.nan,
                           "E": math.nan, "trace_complete": False, "onset_s": None,
                           "frames_affected": None, "reason": ""}
    trace = None
    if out is not None:
        run_dir = Path(out) / "runs" / f"{fault}_{letter}"
        run_dir.mkdir(parents=True, exist_ok=True)
        trace = run_dir / "trace.log"
    try:
        sc = load_scenario(overrides=MATRIX_MOTION)
        specs = [parse_option(text)] if text else []
        res, fr = run_with_faults(sc, letter, specs, interface="skidbench", trace_path=trace,
                                  estimator=make_estimator(sc))
    except Exception as exc:  # a crash of the bench itself: the row says so
        row["reason"] = f"{type(exc).__name__}: {exc}"
        return row
    o = res.outcome
    if o.exit_code == 130:  # stopped by a signal: no row, the matrix stops
        raise KeyboardInterrupt
    row["reason"] = o.reason
    row["e_p_max"] = res.metrics.get("e_p_max", math.nan)
    row["E"] = res.metrics.get("E", math.nan)
    if trace is not None and trace.exists() and not partial_path(trace).exists():
        st = res.bus_stats
        row["trace_complete"] = _trace_lines(trace) == st["frames_sent"] + st["frames_received"]
    stopped = fr is not None and fr.robot_faults.log and fr.robot_faults.log[-1][1]
    if fr is not None:
        rec = res.metrics["faults"][0]
        row["onset_s"] = rec.get("onset")
        row["frames_affected"] = rec.get("frames_affected", rec.get("samples_affected"))
    crashed = (o.error is not None or o.reason.startswith(("emulated robot stopped",
                                                            "safe stop incomplete")))
    if o.exit_code == 0 and not crashed:
        row["outcome"] = "completed"
    elif not crashed and (fr is None or stopped):
        row["outcome"] = "safe_stop"
        if fr is not None:
            row["detect_periods"], row["stop_periods"] = fr.reaction(fr.onset(fr.specs[0]))
    elif not crashed:
        row["reason"] = f"{o.reason}; the drives still applied voltage at the end"
    return row


def run_matrix(controllers: str = "ABCD", faults: Sequence[str] | None = None,
               out: str | Path | None = None, workers: int = 1,
               progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Every fault (and the clean run ``none``) against every controller; the rows in order.

    ``workers`` > 1 runs the cells in a process pool (one run per process at a time).
    """
    names = [CLEAN, *(faults if faults is not None else fault_names())]
    cells = [(f, c) for f in names for c in controllers]
    target = None if out is None else str(out)
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    if workers <= 1:
        try:
            for i, (f, c) in enumerate(cells):
                rows[(f, c)] = run_cell(f, c, target)
                if progress is not None:
                    progress(i + 1, len(cells))
        except KeyboardInterrupt:
            raise MatrixInterrupted([rows[cell] for cell in cells if cell in rows],
                                    len(cells)) from None
    else:
        pool = concurrent.futures.ProcessPoolExecutor(workers, initializer=_worker_signals)
        try:
            futures = {pool.submit(run_cell, f, c, target): (f, c) for f, c in cells}
            for i, fut in enumerate(concurrent.futures.as_completed(futures)):
                f, c = futures[fut]
                try:
                    rows[(f, c)] = fut.result()
                except Exception as exc:  # the worker process died
                    rows[(f, c)] = {"fault": f, "controller": c, "outcome": "crashed",
                                    "reason": f"{type(exc).__name__}: {exc}"}
                if progress is not None:
                    progress(i + 1, len(cells))
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM (bench.faults.cli): no worker outlives us
            stop_pool(pool)
            raise MatrixInterrupted([rows[cell] for cell in cells if cell in rows],
                                    len(cells)) from None
        pool.shutdown()
    return [rows[cell] for cell in cells]


class MatrixInterrupted(KeyboardInterrupt):
    """The matrix was stopped (Ctrl-C, SIGTERM): the rows that finished, of ``planned``."""

    def __init__(self, rows: list[dict[str, Any]], planned: int) -> None:
        super().__init__(f"{len(rows)} of {planned} runs finished")
        self.rows = rows
        self.planned = planned


PR_SET_PDEATHSIG = 1
"""Linux prctl option: the signal a process gets when its parent dies."""


def _worker_signals() -> None:
    """A pool worker ignores Ctrl-C (the terminal's goes to the whole process group): the
    parent decides, and stops the workers itself (:func:`stop_pool`). SIGTERM is the
    default again: a worker forks with the parent's handler, which turns SIGTERM into
    KeyboardInterrupt (:func:`bench.campaign.cli.sigterm_as_interrupt`), and an idle
    worker would die printing its traceback; a lockstep run in a worker installs its own
    handler for its control cycles. On Linux a worker is killed when the parent dies
    (SIGKILL included), so none is orphaned."""
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(OSError, AttributeError):  # not Linux: stop_pool only
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def stop_pool(pool: concurrent.futures.ProcessPoolExecutor, grace: float = 5.0) -> None:
    """Stop every worker process of ``pool`` now: SIGTERM (a lockstep run ends at its next
    control cycle, its trace completed), SIGKILL after ``grace`` s; none is left behind."""
    procs = list(getattr(pool, "_processes", {}).values())  # the executor's own processes
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    deadline = time.monotonic() + grace
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if v != v else f"{v:.6g}"
    return str(v)


def format_csv(rows: Sequence[dict[str, Any]]) -> str:
    """faults.csv: one row a cell, the columns of :data:`COLUMNS`."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in COLUMNS])
    return buf.getvalue()


def check_rows(rows: Sequence[dict[str, Any]]) -> list[str]:
    """What the matrix requires and the rows do not show (one line each; empty: all met)."""
    problems = []
    clean = {r["controller"]: r for r in rows if r["fault"] == CLEAN}
    for r in rows:
        where = f"{r['fault']} x {r['controller']}"
        if r["outcome"] == "crashed":
            problems.append(f"{where}: crashed ({r.get('reason', '')})")
        if r["fault"] in FATAL:
            if r["outcome"] != "safe_stop":
                problems.append(f"{where}: a fatal fault must end in a safe stop, got "
                                f"{r['outcome']}")
            elif r["stop_periods"] is None or r["stop_periods"] > 3:
                problems.append(f"{where}: stopped {r['stop_periods']} periods after the "
                                "onset (at most 3)")
        if r["fault"] == "loss_10pct" and r["controller"] in "BD" and r["controller"] in clean:
            base = clean[r["controller"]]["e_p_max"]
            if not r["e_p_max"] <= 2 * base:
                problems.append(f"{where}: e_p,max {r['e_p_max']:.4g} m exceeds twice the clean "
                                f"run's {base:.4g} m")
    return problems


def default_workers() -> int:
    return max(1, min(4, (os.cpu_count() or 1)))
