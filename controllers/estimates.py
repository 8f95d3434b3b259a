"""Uncertainty of an estimate in the quantities the bench logs and plots."""

from __future__ import annotations

import math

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
