"""Running one sample: every requested controller on the same sampled scenario.

``run_sample`` is the only place the campaign touches the direct loop (scenario
building, estimator and sensors, ``run_direct``; imported here and nowhere else
in the campaign package); it does exactly what
``skidbench run --direct`` does, so a row can be reproduced from the command
line. ``run_task`` is what a Dask worker executes: one sample, all its
controllers, each failure caught and recorded with its reason.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.runs import DEFAULT_ESTIMATOR, ESTIMATORS, direct_run
from skidbench.bench.scenario import ScenarioError, apply_overrides, from_dict
from skidbench.controllers.trajectory import DesiredTrajectory, TrajectoryError

__all__ = ["DEFAULT_ESTIMATOR", "ESTIMATORS", "STATUSES", "TURN_SHARE", "Row", "SampleTask",
           "base_row", "classify", "noop_task", "run_sample", "run_task", "task_rows"]

STATUS_OK = "ok"
STATUS_INVALID = "invalid"  # the scenario's validation rejects the sampled combination
STATUS_INFEASIBLE = "infeasible"  # the trajectory generator rejects the sampled manoeuvre
STATUS_FAILED = "failed"  # anything else (an exception, a non-finite index, a lost worker)
STATUSES = (STATUS_OK, STATUS_INVALID, STATUS_INFEASIBLE, STATUS_FAILED)

TURN_SHARE = "eps_Omega_turn_share"
"""Share of ε_Ω accrued in the turn phase (the paper check 'A and C deviate while turning')."""

Row = dict[str, Any]


@dataclass(frozen=True)
class SampleTask:
    """One sample to run: its number, seed, varied values and complete overrides."""

    sample: int
    seed: int
    values: tuple[Any, ...]
    overrides: tuple[str, ...]
    controllers: str
    estimator: str


@functools.lru_cache(maxsize=16)
def _phases(spec: Any) -> list[tuple[str, float, float]]:
    return DesiredTrajectory(spec).phases()


def run_sample(raw: Mapping[str, Any], overrides: Sequence[str], controller: str,
               estimator: str) -> dict[str, float]:
    """Quality indexes (and the turn share of ε_Ω) of one controller on one sample.

    Builds the scenario from ``raw`` + ``overrides`` and runs the direct loop as
    ``skidbench run --direct --estimator ESTIMATOR --set ...`` does. Raises what the
    bench raises (ScenarioError, TrajectoryError, ...).
    """
    from skidbench.bench.report import phase_share  # matplotlib: only where samples run

    sc = from_dict(apply_overrides(dict(raw), list(overrides)))
    res = direct_run(sc, controller, estimator)
    out = {k: float(res.metrics[k]) for k in INDEX_KEYS}
    a = res.recorder.arrays()
    share = phase_share({controller: {k: a[k] for k in ("t", "Omega", "Omega_d")}},
                        _phases(sc.motion.spec), "turn")
    out[TURN_SHARE] = share.get(controller, math.nan)
    return out


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def classify(exc: BaseException) -> str:
    """The status of a run that raised ``exc``."""
    if isinstance(exc, TrajectoryError):
        return STATUS_INFEASIBLE
    if isinstance(exc, ScenarioError):
        return STATUS_INVALID
    return STATUS_FAILED


def task_rows(task: SampleTask, status: str, reason: str) -> list[Row]:
    """Rows for every controller of a sample that produced no indexes."""
    return [base_row(task, c, status, reason) for c in task.controllers]


def base_row(task: SampleTask, controller: str, status: str, reason: str = "") -> Row:
    return {"sample": task.sample, "controller": controller, "status": status,
            "seed": task.seed, "values": task.values, "indexes": {}, "reason": reason}


def run_task(raw: Mapping[str, Any], task: SampleTask) -> list[Row]:
    """Every controller of one sample; a failed run becomes a row with its reason."""
    rows = []
    for c in task.controllers:
        try:
            indexes = run_sample(raw, task.overrides, c, task.estimator)
        except Exception as exc:  # recorded, never fatal: the campaign goes on
            rows.append(base_row(task, c, classify(exc), _reason(exc)))
            continue
        bad = [k for k in INDEX_KEYS if not math.isfinite(indexes[k])]
        row = base_row(task, c, STATUS_FAILED if bad else STATUS_OK,
                       f"non-finite index: {', '.join(bad)}" if bad else "")
        row["indexes"] = indexes
        rows.append(row)
    return rows


def noop_task(raw: Mapping[str, Any], task: SampleTask) -> list[Row]:
    """The same task shape with no work (to measure an engine's per-task overhead)."""
    return task_rows(task, STATUS_OK, "")
