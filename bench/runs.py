"""One controller on one scenario, with the command line's defaults: the one place they live.

The CLI, the Python API (``import skidbench``), sweeps, campaigns and the
benchmarks all build their runs here, so "the EKF with the scenario's
simulated IMU and GNSS" means the same thing everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from skidbench.bench.estimator_choice import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from skidbench.bench.scenario import Scenario
from skidbench.bench.sensors import make_sensors
from skidbench.bench.simulate import Progress, RunResult, run_direct

DEFAULT_INTERFACE = "virtual"
DEFAULT_MODE = "lockstep"

__all__ = ["DEFAULT_ESTIMATOR", "DEFAULT_INTERFACE", "DEFAULT_MODE", "ESTIMATORS", "bus_run",
           "direct_run"]


def direct_run(scenario: Scenario, controller: str, estimator: str = DEFAULT_ESTIMATOR, *,
               progress: Progress | None = None) -> RunResult:
    """The direct loop (no bus); with the EKF the scenario's simulated sensors feed it."""
    sensors = make_sensors(scenario) if estimator == "ekf" else None
    return run_direct(scenario, controller, estimator=make_estimator(scenario, estimator),
                      sensors=sensors, progress=progress)


def bus_run(scenario: Scenario, controller: str, estimator: str = DEFAULT_ESTIMATOR, *,
            interface: Any = DEFAULT_INTERFACE, mode: str = DEFAULT_MODE,
            trace_path: str | Path | None = None, trace_channel: str = "can0",
            codec: Any = None, progress: Callable[[int, int], None] | None = None,
            **options: Any) -> Any:
    """The controller node against the emulated robot over one bus, in this process.

    ``interface``: a python-can interface name or ``skidbench.bench.can_run.BusSettings``;
    further keywords go to :func:`skidbench.bench.can_run.run_on_bus`. Returns its BusRun.
    """
    from skidbench.bench.can_run import run_on_bus

    return run_on_bus(scenario, controller, interface=interface, mode=mode,
                      trace_path=trace_path, trace_channel=trace_channel, codec=codec,
                      progress=progress, estimator=make_estimator(scenario, estimator),
                      **options)
