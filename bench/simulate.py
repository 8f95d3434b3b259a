"""The direct loop: plant and wheel controller stepped together, no bus in between.

Timing matches the CAN bench: at SYNC k the controller samples the wheel speeds
and the estimate and computes u_k; the drive applies u_k from SYNC k+1 (the
synchronous RPDO's one-period delay). Until then u_{k-1} acts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bench.metrics import quality_indexes
from bench.plant.plant import Plant
from bench.scenario import Scenario
from bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder, plant_row
from controllers.config import Geometry
from controllers.estimator import Estimator, IdealEstimator, PlatformEstimate, SensorSample
from controllers.trajectory import DesiredTrajectory
from controllers.wheel_law import WheelController

Progress = Callable[[float, float], None]
"""Called as progress(t, t_end) once in a while during long runs."""


@dataclass
class RunResult:
    """What one controller run produced."""

    controller: str
    metrics: dict[str, Any]
    recorder: Recorder
    energy_ledger: dict[str, float]
    wall_time: float = math.nan


def estimate_sd(est: PlatformEstimate, geometry: Geometry) -> list[float]:
    """1-sigma of v_x, v_y, Omega and of each wheel's slip estimate (NaN without covariance).

    Uses the estimator's ``cov`` (ordered v_x, v_y, Omega first) when present.
    """
    cov = est.cov
    if cov is None:
        return [math.nan] * 7
    var_vx, var_vy, var_om = float(cov[0, 0]), float(cov[1, 1]), float(cov[2, 2])
    c_vo = float(cov[0, 2])
    sd = [math.sqrt(max(v, 0.0)) for v in (var_vx, var_vy, var_om)]
    # s_ix = v_x - Omega y_i - r omega_i: the encoder term is known
    for y in geometry.wheel_y:
        sd.append(math.sqrt(max(var_vx - 2 * y * c_vo + y * y * var_om, 0.0)))
    return sd


def run_steps(trajectory: DesiredTrajectory, Ts: float) -> int:
    """Number of control periods of a run: the manoeuvre plus its settle time."""
    return int(math.ceil((trajectory.duration + trajectory.spec.settle_time) / Ts - 1e-9))


def run_direct(scenario: Scenario, controller: str, *, plant: Plant | None = None,
               estimator: Estimator | None = None, progress: Progress | None = None
               ) -> RunResult:
    """Run one controller (A-D) on the scenario's manoeuvre in the direct loop."""
    import time

    wall0 = time.perf_counter()
    plant = plant if plant is not None else Plant(scenario)
    trajectory = DesiredTrajectory(scenario.motion.spec)
    law = WheelController(controller, scenario.robot.geometry, scenario.drives.model,
                          scenario.control.config)
    estimator = estimator if estimator is not None else IdealEstimator()
    Ts = scenario.control.Ts
    n = run_steps(trajectory, Ts)
    rec = Recorder(PLANT_COLUMNS + CONTROL_COLUMNS)
    u_active = [0.0] * 4
    for k in range(n + 1):
        t = k * Ts
        snap = plant.snapshot()
        d = trajectory.sample(t)
        est = estimator.update(SensorSample(t=t, omega=snap.omega,
                                            reference_velocity=(snap.vx, snap.vy, snap.Omega),
                                            reference_pose=(snap.X, snap.Y, snap.psi)))
        out = law.step(d.v_x, d.Omega, snap.omega, est)
        rec.add(plant_row(snap) + [d.X, d.Y, d.psi, d.v_x, d.Omega, *out.omega_d, *out.error,
                                   *out.u, *out.slip_hat, est.v_x, est.v_y, est.Omega,
                                   *estimate_sd(est, scenario.robot.geometry)])
        if k == n:
            break
        plant.step(u_active, Ts)
        u_active = list(out.u)
        if progress is not None and k % 200 == 0:
            progress(t, n * Ts)
    metrics = quality_indexes(rec.arrays(), energy=snap.energy)
    return RunResult(controller=law.variant.name, metrics=metrics, recorder=rec,
                     energy_ledger=plant.energy_ledger(),
                     wall_time=time.perf_counter() - wall0)
