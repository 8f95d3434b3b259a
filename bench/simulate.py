"""The direct loop: plant and wheel controller stepped together, no bus in between.

Timing and measurement match the CAN bench: the wheel speed a controller sees
is the mean over the last period (what a drive derives from its encoder, here
without quantisation). At SYNC k the controller samples the wheel speeds
and the estimate and computes u_k; the drive applies u_k from SYNC k+1 (the
synchronous RPDO's one-period delay). Until then u_{k-1} acts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from skidbench.bench.estimator_scoring import estimator_metrics
from skidbench.bench.metrics import quality_indexes
from skidbench.bench.plant.observe import (
    N_OBSERVATION,
    N_RECORDED,
    O_OMEGA,
    O_PSI,
    O_THETA,
    O_VX,
    O_VY,
    O_X,
    O_Y,
)
from skidbench.bench.plant.plant import Plant, PlantSnapshot
from skidbench.bench.scenario import Scenario, ScenarioError
from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder
from skidbench.controllers.estimator import Estimator, IdealEstimator, SensorSample
from skidbench.controllers.trajectory import DesiredTrajectory, desired_trajectory
from skidbench.controllers.uncertainty import nees, velocity_sd
from skidbench.controllers.wheel_law import WheelController

Progress = Callable[[float, float], None]
"""Called as progress(t, t_end) once in a while during long runs."""

SensorHook = Callable[[PlantSnapshot, SensorSample], SensorSample]
"""Called as sensors(snapshot, sample) each cycle; returns the sample the estimator gets."""

_COLUMNS = PLANT_COLUMNS + CONTROL_COLUMNS
_CONTROL0 = N_RECORDED  # first control column
_SD0 = _COLUMNS.index("vx_hat_sd")  # the uncertainty columns, filled after the run
_NEES = _COLUMNS.index("nees3")
assert _COLUMNS[:N_RECORDED] == PLANT_COLUMNS and len(_COLUMNS) - 1 == _NEES


@dataclass
class RunResult:
    """What one controller run produced."""

    controller: str
    metrics: dict[str, Any]
    recorder: Recorder
    energy_ledger: dict[str, float]
    wall_time: float = math.nan


MAX_RUN_CYCLES = 60_000
"""Longest run in control periods (5 min at 200 Hz). A bus run keeps about 200 floats per
period in memory (plant truth, what the controller saw, the two merged), about 100 MB at
this bound; a longer study is several runs."""
MAX_RUN_SECONDS = 600.0
"""Longest run in (simulated or real) seconds, whatever the period."""


def check_run_length(cycles: int, seconds: float, what: str = "the run") -> None:
    """ScenarioError (one line) for a run beyond MAX_RUN_CYCLES or MAX_RUN_SECONDS."""
    if not math.isfinite(seconds) or seconds > MAX_RUN_SECONDS or cycles > MAX_RUN_CYCLES:
        raise ScenarioError(
            f"{what} would last {seconds:.6g} s, {cycles} control periods: the bench runs at "
            f"most {MAX_RUN_SECONDS:g} s and {MAX_RUN_CYCLES} periods (memory for the time "
            "series); shorten motion.settle_time or the manoeuvre, or lengthen control.Ts")


def run_steps(trajectory: DesiredTrajectory, Ts: float) -> int:
    """Number of control periods of a run: the manoeuvre plus its settle time.

    ScenarioError for a run longer than the bench's bound (:func:`check_run_length`).
    """
    seconds = trajectory.duration + trajectory.spec.settle_time
    cycles = int(math.ceil(seconds / Ts - 1e-9)) if math.isfinite(seconds) else 0
    check_run_length(cycles, seconds)
    return cycles


def run_direct(scenario: Scenario, controller: str, *, plant: Plant | None = None,
               estimator: Estimator | None = None, progress: Progress | None = None,
               sensors: SensorHook | None = None) -> RunResult:
    """Run one controller (A-D) on the scenario's manoeuvre in the direct loop.

    ``sensors`` (optional) fills each cycle's SensorSample with simulated sensor
    readings from the plant snapshot (e.g. bench.sensors.SimulatedSensors).
    The loop does only physics, estimation and control per cycle: the plant
    writes its observation into a preallocated row, the estimate's uncertainty
    columns and every index are computed from the arrays at the end.
    """
    wall0 = time.perf_counter()
    plant = plant if plant is not None else Plant(scenario)
    trajectory = desired_trajectory(scenario.motion.spec)  # shared by repeated runs
    belief = scenario.controller_model  # the controllers' model; the plant has the truth
    law = WheelController(controller, belief.geometry, belief.drive, scenario.control.config)
    estimator = estimator if estimator is not None else IdealEstimator()
    Ts = scenario.control.Ts
    n = run_steps(trajectory, Ts)
    rec = Recorder(_COLUMNS, capacity=n + 1)
    data = rec.reserve(n + 1)
    cov3 = np.full((n + 1, 3, 3), np.nan)  # cov of (v_x, v_y, Omega) where the estimator has one
    obs = np.empty(N_OBSERVATION)
    u_active: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    theta_prev = plant.observe(obs)[O_THETA:O_THETA + 4].tolist()
    for k in range(n + 1):
        t = k * Ts
        o = plant.observe(obs).tolist()
        d = trajectory.sample(t)
        # what a drive's encoder reports: the mean speed over the last period
        theta = o[O_THETA:O_THETA + 4]
        omega_meas = ((theta[0] - theta_prev[0]) / Ts, (theta[1] - theta_prev[1]) / Ts,
                      (theta[2] - theta_prev[2]) / Ts, (theta[3] - theta_prev[3]) / Ts)
        theta_prev = theta
        sample = SensorSample(t=t, omega=omega_meas,
                              reference_velocity=(o[O_VX], o[O_VY], o[O_OMEGA]),
                              reference_pose=(o[O_X], o[O_Y], o[O_PSI]))
        if sensors is not None:
            sample = sensors(PlantSnapshot.from_observation(o), sample)
        est = estimator.update(sample)
        out = law.step(d.v_x, d.Omega, omega_meas, est)
        row = data[k]
        row[:_CONTROL0] = obs[:_CONTROL0]
        row[_CONTROL0:_SD0] = (d.X, d.Y, d.psi, d.v_x, d.Omega, *out.omega_d, *out.error,
                               *out.u, *out.slip_hat, est.v_x, est.v_y, est.Omega)
        if est.cov is not None:
            cov3[k] = est.cov[:3, :3]
        if k == n:
            break
        plant.step(u_active, Ts)
        u_active = out.u
        if progress is not None and k % 200 == 0:
            progress(t, n * Ts)
    _uncertainty_columns(data, cov3, scenario.robot.geometry.wheel_y)
    arrays = rec.arrays()
    metrics = quality_indexes(arrays)
    metrics["estimator"] = {"kind": type(estimator).__name__,
                            **estimator_metrics(arrays, scenario.robot.geometry.wheel_y)}
    return RunResult(controller=law.variant.name, metrics=metrics, recorder=rec,
                     energy_ledger=plant.energy_ledger(),
                     wall_time=time.perf_counter() - wall0)


def _uncertainty_columns(data: np.ndarray, cov3: np.ndarray, wheel_y: tuple[float, ...]) -> None:
    """The 1-sigma columns and the NEES of (v_x, v_y, Omega), NaN in cycles without covariance."""
    have = np.isfinite(cov3).all(axis=(1, 2))
    if not have.any():
        return
    rows = data[have]
    estimate = rows[:, [_COLUMNS.index(k) for k in ("vx_hat", "vy_hat", "Omega_hat")]]
    truth = rows[:, [_COLUMNS.index(k) for k in ("vx", "vy", "Omega")]]
    data[have, _SD0:_NEES] = velocity_sd(cov3[have], wheel_y)
    data[have, _NEES] = nees(estimate - truth, cov3[have])
