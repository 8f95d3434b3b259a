"""Uncertainty of an estimate in the quantities the bench logs and plots.

The array functions take any number of cycles at once (leading axes), so a
recorded run is scored in one vectorised pass; the PlatformEstimate forms are
the same for one cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from skidbench.controllers.config import Geometry
from skidbench.controllers.estimator import PlatformEstimate


@lru_cache(maxsize=32)
def chi2_quantile(probability: float, dof: int) -> float:
    """The chi-square quantile ``probability`` for ``dof`` degrees of freedom.

    chi2 with k dof is Gamma(k/2, scale 2), so its quantile is 2 P^-1(k/2, p), P^-1 the
    inverse regularised lower incomplete gamma function: the formula scipy.stats.chi2.ppf
    evaluates, here from scipy.special (scipy.stats is slow to import).
    """
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(0.5 * dof, probability))


def velocity_sd(cov3: np.ndarray, wheel_y: Sequence[float]) -> np.ndarray:
    """1-sigma of v_x, v_y, Omega and of each wheel's slip, from cov of (v_x, v_y, Omega).

    ``cov3``: (..., 3, 3); returns (..., 3 + len(wheel_y)). The slip of wheel i is
    s_ix = v_x - Omega y_i - r omega_i, the encoder term taken as known.
    """
    cov3 = np.asarray(cov3, dtype=float)
    var_vx, var_om, c_vo = cov3[..., 0, 0], cov3[..., 2, 2], cov3[..., 0, 2]
    var = [var_vx, cov3[..., 1, 1], var_om]
    var += [var_vx - 2 * y * c_vo + y * y * var_om for y in wheel_y]
    return np.sqrt(np.maximum(np.stack(var, axis=-1), 0.0))


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared e^T P^-1 e per cycle; NaN where P is singular.

    ``err``: (..., k); ``cov``: (..., k, k).
    """
    err = np.asarray(err, dtype=float)
    cov = np.asarray(cov, dtype=float)
    try:
        x = np.linalg.solve(cov, err[..., None])[..., 0]
    except np.linalg.LinAlgError:
        if cov.ndim == 2:
            return np.asarray(math.nan)
        return np.array([float(nees(e, c)) for e, c in zip(err, cov, strict=True)])
    return np.sum(err * x, axis=-1)


def estimate_sd(est: PlatformEstimate, geometry: Geometry) -> list[float]:
    """1-sigma of v_x, v_y, Omega and of each wheel's slip estimate (NaN without covariance).

    Uses the estimator's ``cov`` (ordered v_x, v_y, Omega first) when present.
    """
    if est.cov is None:
        return [math.nan] * (3 + len(geometry.wheel_y))
    return velocity_sd(np.asarray(est.cov)[:3, :3], geometry.wheel_y).tolist()


def nees3(est: PlatformEstimate, truth: tuple[float, float, float] | None) -> float:
    """NEES of (v_x, v_y, Omega) against a true velocity; NaN without covariance or truth."""
    if est.cov is None or truth is None:
        return math.nan
    e = np.array([est.v_x - truth[0], est.v_y - truth[1], est.Omega - truth[2]])
    return float(nees(e, np.asarray(est.cov)[:3, :3]))
