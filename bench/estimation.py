"""Choosing the estimator (ideal or EKF) and scoring it against the truth.

The EKF is built from the scenario's sensor sections, so its noise model is the
one the emulated sensors have; the ideal estimator reads the true platform
velocity (the direct loop's truth, or the reference velocity frame on the bus).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.stats import chi2

from bench.scenario import Scenario
from bench.sensor_sim import SimulatedSensors, ekf_config_for
from controllers.ekf import EkfEstimator
from controllers.estimator import Estimator, IdealEstimator

ESTIMATORS = ("ekf", "ideal")
DEFAULT_ESTIMATOR = "ekf"
NEES_PROBABILITY = 0.95


def make_estimator(scenario: Scenario, kind: str = DEFAULT_ESTIMATOR) -> Estimator:
    """A fresh estimator of ``kind`` ('ekf' or 'ideal') for the scenario."""
    if kind == "ideal":
        return IdealEstimator()
    if kind == "ekf":
        Ts = scenario.control.Ts
        return EkfEstimator(ekf_config_for(scenario.imu.config(Ts), scenario.gnss.config(), Ts))
    raise ValueError(f"unknown estimator {kind!r} (choose {' or '.join(ESTIMATORS)})")


def make_sensors(scenario: Scenario, *, ideal: bool = False) -> SimulatedSensors:
    """The IMU and GNSS of the scenario, seeded from its seed (same streams on any loop)."""
    Ts = scenario.control.Ts
    return SimulatedSensors(scenario.imu.config(Ts), scenario.gnss.config(), scenario.seed,
                            scenario.robot.com_x, scenario.robot.com_y, ideal=ideal)


def estimator_metrics(cols: Mapping[str, np.ndarray], wheel_y: tuple[float, ...]
                      ) -> dict[str, Any]:
    """RMS errors of v_x, Omega and each wheel's slip estimate, and NEES consistency.

    The slip error of wheel i is (v̂_x - v_x) - y_i (Ω̂ - Ω): the encoder term of
    ŝ_ix = v̂_ix - r ω_i is common to the estimate and the truth. ``nees3`` is the
    NEES of (v_x, v_y, Ω); ``nees_in_bounds`` the share of cycles under its 95 %
    chi-square bound (NaN for an estimator without covariance).
    """
    ex = np.asarray(cols["vx_hat"]) - np.asarray(cols["vx"])
    eo = np.asarray(cols["Omega_hat"]) - np.asarray(cols["Omega"])

    def rms(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a ** 2))) if len(a) else float("nan")

    out: dict[str, Any] = {
        "rmse_vx": rms(ex), "rmse_Omega": rms(eo),
        "rmse_slip": [rms(ex - y * eo) for y in wheel_y],
    }
    nees = np.asarray(cols.get("nees3", np.full(len(ex), np.nan)), dtype=float)
    finite = np.isfinite(nees)
    bound = float(chi2.ppf(NEES_PROBABILITY, 3))
    out["nees_in_bounds"] = float(np.mean(nees[finite] <= bound)) if finite.any() else None
    out["nees_bound"] = bound
    return out
