"""The Python API behind ``import skidbench`` (the package exports it lazily)."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skidbench.bench.runs import (
    DEFAULT_ESTIMATOR,
    DEFAULT_INTERFACE,
    DEFAULT_MODE,
    bus_run,
    direct_run,
)
from skidbench.bench.scenario import Scenario, ScenarioError
from skidbench.bench.scenario import load_scenario as _load_scenario
from skidbench.controllers.trajectory import DesiredTrajectory, TrajectoryError

__all__ = ["CONTROLLERS", "Result", "Scenario", "ScenarioError", "TrajectoryError", "compare",
           "load_scenario", "run", "sweep", "write_report"]

CONTROLLERS = "ABCD"
SWEEP_INTERFACE = "skidbench"
"""The bus ``skidbench sweep`` runs on by default (the in-process python-can plugin)."""


@dataclass
class Result:
    """One controller's run: its indexes (metrics.json) and its time series."""

    controller: str
    metrics: dict[str, Any]
    timeseries: dict[str, np.ndarray]
    loop: str  # "direct loop" or e.g. "virtual bus, lockstep"
    exit_code: int = 0  # as the CLI's: 0 finished, 1 stopped by a fault, 130 interrupted
    reason: str = "finished"
    wall_time: float = float("nan")
    energy_ledger: dict[str, float] = field(default_factory=dict)  # direct loop only

    @property
    def complete(self) -> bool:
        """True if the manoeuvre ran to its end."""
        return self.exit_code == 0


def _toml(value: Any) -> str:
    """A Python value as the TOML text ``--set`` takes."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, Iterable):
        return "[" + ",".join(_toml(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, float) else str(value)


def _override_list(overrides: Mapping[str, Any] | Sequence[str] | None) -> list[str]:
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [f"{k}={_toml(v)}" for k, v in overrides.items()]
    return list(overrides)


def load_scenario(path: str | Path | None = None,
                  overrides: Mapping[str, Any] | Sequence[str] | None = None) -> Scenario:
    """A scenario: the shipped default or a TOML file (or a shipped name), with overrides.

    ``overrides``: ``{"ground.mu_s": 0.6}`` or ``["ground.mu_s=0.6"]`` (``--set``'s form).
    """
    return _load_scenario(path, _override_list(overrides))


def _letter(controller: str) -> str:
    key = controller.strip().upper()
    if key not in CONTROLLERS or len(key) != 1:
        raise ScenarioError(f"unknown controller {controller!r} (choose A, B, C or D)")
    return key


def run(scenario: Scenario | None = None, controller: str = "A", *, direct: bool = False,
        estimator: str = DEFAULT_ESTIMATOR, interface: str = DEFAULT_INTERFACE,
        channel: str | None = None, mode: str = DEFAULT_MODE,
        trace: str | Path | None = None) -> Result:
    """One controller on the scenario's manoeuvre (``skidbench run``).

    Over the bus (default: ``virtual``, lockstep) the emulated robot and the
    controller node run in this process; ``trace`` writes the bus trace (its
    extension picks the format). ``direct=True``: the direct loop.
    """
    sc = scenario if scenario is not None else load_scenario()
    letter = _letter(controller)
    DesiredTrajectory(sc.motion.spec)  # TrajectoryError before anything runs
    if direct:
        res = direct_run(sc, letter, estimator)
        return Result(letter, res.metrics, res.recorder.arrays(), "direct loop",
                      wall_time=res.wall_time, energy_ledger=res.energy_ledger)
    from skidbench.bench.can_run import bus_settings

    if trace is not None:
        Path(trace).parent.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    res = bus_run(sc, letter, estimator, interface=bus_settings(interface, channel), mode=mode,
                  trace_path=trace)
    return Result(letter, res.metrics, res.timeseries.arrays(), f"{interface} bus, {mode}",
                  exit_code=res.outcome.exit_code, reason=res.outcome.reason,
                  wall_time=time.perf_counter() - wall0)


def compare(scenario: Scenario | None = None, *, controllers: str = CONTROLLERS,
            **options: Any) -> dict[str, Result]:
    """Every controller on the same scenario (``skidbench compare``); ``options`` as run's.

    A controller stopped by a fault is in the result with its exit code and
    reason; an interrupted one (Ctrl-C) ends the comparison.
    """
    sc = scenario if scenario is not None else load_scenario()
    out: dict[str, Result] = {}
    for letter in controllers:
        res = run(sc, letter, **options)
        out[res.controller] = res
        if res.exit_code == 130:
            raise KeyboardInterrupt
    return out


def sweep(param: str, values: Sequence[Any], scenario: str | Path | None = None, *,
          overrides: Mapping[str, Any] | Sequence[str] | None = None,
          controllers: str = CONTROLLERS, direct: bool = False,
          estimator: str = DEFAULT_ESTIMATOR, interface: str = SWEEP_INTERFACE,
          mode: str = DEFAULT_MODE) -> Any:
    """Every controller at every value of one scenario key (``skidbench sweep``).

    ``scenario``: a TOML file or shipped name (None: the default), with
    ``overrides``; every value is validated before anything runs. Returns
    ``skidbench.bench.sweep.Sweep``: ``results[(i, letter)]`` are the indexes at
    ``values[i]`` (``{"error": reason}`` for a run that failed);
    ``skidbench.bench.sweep.write(s, out_dir)`` writes sweep.csv/json/png.
    """
    from skidbench.bench import sweep as sw

    plan = sw.plan(param, [_toml(v) for v in values], controllers.upper(),
                   None if scenario is None else str(scenario), _override_list(overrides))

    def runner(sc: Scenario, letter: str) -> dict[str, Any]:
        res = run(sc, letter, direct=direct, estimator=estimator, interface=interface,
                  mode=mode)
        if res.exit_code == 130:
            raise KeyboardInterrupt
        return res.metrics if res.complete else {"error": res.reason}

    return sw.run(plan, runner)


def write_report(results: Mapping[str, Result], out_dir: str | Path,
                 scenario: Scenario | None = None) -> dict[str, Path]:
    """The comparison report of ``compare``'s results: report.md, report.html, figures."""
    from skidbench.bench.report import write_report as _write

    sc = scenario if scenario is not None else load_scenario()
    done = {k: r for k, r in results.items() if r.complete and "e_p_max" in r.metrics}
    meta = {"params": sc.to_dict(),
            "loop": next(iter(done.values())).loop if done else "none"}
    return _write(out_dir, {k: r.metrics for k, r in done.items()},
                  {k: r.timeseries for k, r in done.items()},
                  DesiredTrajectory(sc.motion.spec).phases(), meta)
