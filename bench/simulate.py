"""The direct loop: plant and wheel controller stepped together, no bus in between.

Timing and measurement match the CAN bench: the wheel speed a controller sees
is the mean over the last period (what a drive derives from its encoder, here
without quantisation). At SYNC k the controller samples the wheel speeds
and the estimate and computes u_k; the drive applies u_k from SYNC k+1 (the
synchronous RPDO's one-period delay). Until then u_{k-1} acts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bench.metrics import quality_indexes
from bench.plant.plant import Plant, PlantSnapshot
from bench.scenario import Scenario
from bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder, plant_row
from controllers.estimates import estimate_sd, nees3
from controllers.estimator import Estimator, IdealEstimator, SensorSample
from controllers.trajectory import DesiredTrajectory
from controllers.wheel_law import WheelController

Progress = Callable[[float, float], None]
"""Called as progress(t, t_end) once in a while during long runs."""

SensorHook = Callable[[PlantSnapshot, SensorSample], SensorSample]
"""Called as sensors(snapshot, sample) each cycle; returns the sample the estimator gets."""


@dataclass
class RunResult:
    """What one controller run produced."""

    controller: str
    metrics: dict[str, Any]
    recorder: Recorder
    energy_ledger: dict[str, float]
    wall_time: float = math.nan


def run_steps(trajectory: DesiredTrajectory, Ts: float) -> int:
    """Number of control periods of a run: the manoeuvre plus its settle time."""
    return int(math.ceil((trajectory.duration + trajectory.spec.settle_time) / Ts - 1e-9))


def run_direct(scenario: Scenario, controller: str, *, plant: Plant | None = None,
               estimator: Estimator | None = None, progress: Progress | None = None,
               sensors: SensorHook | None = None) -> RunResult:
    """Run one controller (A-D) on the scenario's manoeuvre in the direct loop.

    ``sensors`` (optional) fills each cycle's SensorSample with simulated sensor
    readings from the plant snapshot (e.g. bench.sensor_sim.SimulatedSensors).
    """
    import time

    from bench.estimation import estimator_metrics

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
    theta_prev = plant.snapshot().theta
    for k in range(n + 1):
        t = k * Ts
        snap = plant.snapshot()
        d = trajectory.sample(t)
        # what a drive's encoder reports: the mean speed over the last period
        omega_meas = tuple((a - b) / Ts for a, b in zip(snap.theta, theta_prev, strict=True))
        theta_prev = snap.theta
        sample = SensorSample(t=t, omega=omega_meas,
                              reference_velocity=(snap.vx, snap.vy, snap.Omega),
                              reference_pose=(snap.X, snap.Y, snap.psi))
        if sensors is not None:
            sample = sensors(snap, sample)
        est = estimator.update(sample)
        out = law.step(d.v_x, d.Omega, omega_meas, est)
        rec.add(plant_row(snap) + [d.X, d.Y, d.psi, d.v_x, d.Omega, *out.omega_d, *out.error,
                                   *out.u, *out.slip_hat, est.v_x, est.v_y, est.Omega,
                                   *estimate_sd(est, scenario.robot.geometry),
                                   nees3(est, (snap.vx, snap.vy, snap.Omega))])
        if k == n:
            break
        plant.step(u_active, Ts)
        u_active = list(out.u)
        if progress is not None and k % 200 == 0:
            progress(t, n * Ts)
    arrays = rec.arrays()
    metrics = quality_indexes(arrays)
    metrics["estimator"] = {"kind": type(estimator).__name__,
                            **estimator_metrics(arrays, scenario.robot.geometry.wheel_y)}
    return RunResult(controller=law.variant.name, metrics=metrics, recorder=rec,
                     energy_ledger=plant.energy_ledger(),
                     wall_time=time.perf_counter() - wall0)
