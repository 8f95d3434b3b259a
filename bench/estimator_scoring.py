"""Scoring an estimator against the plant's truth.

``estimator_metrics`` scores a recorded run (its columns) in metrics.json;
``EstimatorProbe`` wraps an EKF, feeds it the cycle's sensor fields only (the
truth hidden) and records its errors, NEES and slip errors cycle by cycle.
The chi-square bounds come from scipy.special (scipy.stats is slow to import).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from skidbench.controllers.config import Geometry
from skidbench.controllers.estimator import PlatformEstimate, SensorSample
from skidbench.controllers.uncertainty import chi2_quantile

if TYPE_CHECKING:
    from skidbench.controllers.ekf import EkfEstimator

NEES_PROBABILITY = 0.95


COMPONENTS = ("vx", "vy", "Omega")
"""The velocity components scored one by one (the first three states of the EKF)."""


def chi2_bound(probability: float, dof: int) -> float:
    """The chi-square quantile ``probability`` for ``dof`` degrees of freedom (cached:
    controllers.uncertainty.chi2_quantile, from scipy.special, not the slow scipy.stats)."""
    return chi2_quantile(probability, dof)


def consistency(err: np.ndarray, sd: np.ndarray, nees3: np.ndarray) -> dict[str, Any]:
    """Consistency of (v_x, v_y, Omega) estimates: NEES per component and of the three.

    ``err``, ``sd``: (n, 3) errors and the estimator's 1-sigma of COMPONENTS;
    ``nees3``: (n,) NEES of the three. Per component the NEES is z^2 = e^2 / sigma^2
    (mean 1 for a consistent estimator, 95 % of cycles under chi2_1(0.95) = 3.84);
    NEES3 has mean 3 and 95 % under chi2_3(0.95) = 7.81. Cycles without a finite
    value are left out; None where none is. Keys: nees3_mean, nees3_in_bounds, and per
    component k nees_k (the mean z^2) and nees_k_in_bounds (no constant bounds: an ideal
    estimator's metrics gain no number).
    """
    err, sd = np.asarray(err, dtype=float), np.asarray(sd, dtype=float)
    nees3 = np.asarray(nees3, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        z2 = (err / sd) ** 2
    b1, b3 = chi2_bound(NEES_PROBABILITY, 1), chi2_bound(NEES_PROBABILITY, 3)

    def mean(a: np.ndarray) -> float | None:
        a = a[np.isfinite(a)]
        return float(np.mean(a)) if len(a) else None

    def share(a: np.ndarray, bound: float) -> float | None:
        a = a[np.isfinite(a)]
        return float(np.mean(a <= bound)) if len(a) else None

    out: dict[str, Any] = {"nees3_mean": mean(nees3), "nees3_in_bounds": share(nees3, b3)}
    for i, k in enumerate(COMPONENTS):
        out[f"nees_{k}"] = mean(z2[:, i])
        out[f"nees_{k}_in_bounds"] = share(z2[:, i], b1)
    return out


def estimator_metrics(cols: Mapping[str, np.ndarray], wheel_y: tuple[float, ...]
                      ) -> dict[str, Any]:
    """RMS errors of v_x, Omega and each wheel's slip estimate, and NEES consistency.

    The slip error of wheel i is (v̂_x - v_x) - y_i (Ω̂ - Ω): the encoder term of
    ŝ_ix = v̂_ix - r ω_i is common to the estimate and the truth. ``nees3`` is the
    NEES of (v_x, v_y, Ω); ``nees_in_bounds`` the share of cycles under its 95 %
    chi-square bound (None for an estimator without covariance). The NEES per
    component (``nees_vx``, ``nees_vy``, ``nees_Omega``: the mean z² = e²/σ²), the
    mean NEES₃ and their within-bound shares are :func:`consistency`'s, from the
    ``*_hat_sd`` columns (None where a column or the covariance is missing).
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
    bound = chi2_bound(NEES_PROBABILITY, 3)
    out["nees_in_bounds"] = float(np.mean(nees[finite] <= bound)) if finite.any() else None
    out["nees_bound"] = bound
    missing = np.full(len(ex), np.nan)

    def col(key: str) -> np.ndarray:
        return np.asarray(cols[key], dtype=float) if key in cols else missing

    err = np.stack([col(f"{k}_hat") - col(k) for k in COMPONENTS], axis=-1)
    sd = np.stack([col(f"{k}_hat_sd") for k in COMPONENTS], axis=-1)
    out.update(consistency(err, sd, nees))
    return out


@dataclass
class EstimatorProbe:
    """Wraps an EkfEstimator: feeds it without the truth and records its errors."""

    ekf: EkfEstimator
    geometry: Geometry
    t: list[float] = field(default_factory=list)
    err: list[list[float]] = field(default_factory=list)  # vx, vy, Omega, X, Y, psi
    slip_err: list[list[float]] = field(default_factory=list)
    slip_sd: list[list[float]] = field(default_factory=list)
    nees3: list[float] = field(default_factory=list)  # v_x, v_y, Omega
    nees6: list[float] = field(default_factory=list)  # + X, Y, psi
    sd3: list[list[float]] = field(default_factory=list)  # 1-sigma of v_x, v_y, Omega
    finite: bool = True

    def reset(self) -> None:
        """Reset the filter and forget the record."""
        self.ekf.reset()
        for lst in (self.t, self.err, self.slip_err, self.slip_sd, self.nees3, self.nees6,
                    self.sd3):
            lst.clear()

    def update(self, sample: SensorSample) -> PlatformEstimate:
        """Update the filter with the sensor fields only; score against the truth."""
        blind = replace(sample, reference_velocity=None, reference_pose=None)
        est = self.ekf.update(blind)
        self.finite &= bool(np.all(np.isfinite(self.ekf.x)) and np.all(np.isfinite(self.ekf.P)))
        if sample.reference_velocity is None or sample.reference_pose is None:
            return est
        vx, vy, om = sample.reference_velocity
        X, Y, psi = sample.reference_pose
        truth = (vx, vy, om, X, Y, psi)
        x = self.ekf.x
        e = [float(x[i] - truth[i]) for i in range(6)]
        e[5] = (e[5] + math.pi) % (2 * math.pi) - math.pi
        s_hat, s_sd = self.ekf.slip(sample.omega, self.geometry)
        r = self.geometry.r
        s_true = [vx - om * yi - r * wi
                  for yi, wi in zip(self.geometry.wheel_y, sample.omega, strict=True)]
        self.t.append(sample.t)
        self.err.append(e)
        self.slip_err.append([a - b for a, b in zip(s_hat, s_true, strict=True)])
        self.slip_sd.append(list(s_sd))
        self.nees3.append(self.ekf.nees(truth[:3]))
        self.nees6.append(self.ekf.nees(truth))
        P = self.ekf.kf.P
        self.sd3.append([math.sqrt(max(float(P[i, i]), 0.0)) for i in range(3)])
        return est

    def summary(self) -> dict[str, Any]:
        """RMS errors, NEES statistics and the filter's counters."""
        e = np.asarray(self.err)
        se = np.asarray(self.slip_err)
        n3, n6 = np.asarray(self.nees3), np.asarray(self.nees6)
        b6 = self.ekf.nees_bound(6)

        def rms(a: np.ndarray) -> float:
            return float(np.sqrt(np.mean(a ** 2)))

        return {
            **consistency(e[:, :3], np.asarray(self.sd3), n3),
            "rmse_vx": rms(e[:, 0]), "rmse_vy": rms(e[:, 1]), "rmse_Omega": rms(e[:, 2]),
            "rmse_X": rms(e[:, 3]), "rmse_Y": rms(e[:, 4]), "rmse_psi": rms(e[:, 5]),
            "rmse_slip": [rms(se[:, i]) for i in range(4)],
            "nees6_in_bounds": float(np.mean(n6 <= b6)), "nees6_mean": float(np.mean(n6)),
            "finite": self.finite, "counters": self.ekf.counters(),
        }
