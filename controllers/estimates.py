"""Uncertainty of an estimate in the quantities the bench logs and plots."""

from __future__ import annotations

import math

import numpy as np

from controllers.config import Geometry
from controllers.estimator import PlatformEstimate


def estimate_sd(est: PlatformEstimate, geometry: Geometry) -> list[float]:
    """1-sigma of v_x, v_y, Omega and of each wheel's slip estimate (NaN without covariance).

    Uses the estimator's ``cov`` (ordered v_x, v_y, Omega first) when present;
    s_ix = v_x - Omega y_i - r omega_i, the encoder term taken as known.
    """
    cov = est.cov
    if cov is None:
        return [math.nan] * 7
    var_vx, var_vy, var_om = float(cov[0, 0]), float(cov[1, 1]), float(cov[2, 2])
    c_vo = float(cov[0, 2])
    sd = [math.sqrt(max(v, 0.0)) for v in (var_vx, var_vy, var_om)]
    for y in geometry.wheel_y:
        sd.append(math.sqrt(max(var_vx - 2 * y * c_vo + y * y * var_om, 0.0)))
    return sd


def nees3(est: PlatformEstimate, truth: tuple[float, float, float] | None) -> float:
    """NEES of (v_x, v_y, Omega) against a true velocity; NaN without covariance or truth."""
    if est.cov is None or truth is None:
        return math.nan
    e = np.array([est.v_x - truth[0], est.v_y - truth[1], est.Omega - truth[2]])
    try:
        return float(e @ np.linalg.solve(np.asarray(est.cov)[:3, :3], e))
    except np.linalg.LinAlgError:
        return math.nan
