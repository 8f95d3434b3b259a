"""The control log: one row a cycle of what the controller saw and did.

Its columns (``CONTROL_LOG_COLUMNS``) are what ``bench`` merges with the plant's
truth; a row is handed to the ``record`` callback (none: nothing is logged).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from operator import attrgetter
from typing import Protocol

from skidbench.controllers.config import Geometry
from skidbench.controllers.estimator import PlatformEstimate
from skidbench.controllers.trajectory import DesiredSample
from skidbench.controllers.uncertainty import estimate_sd, nees3
from skidbench.controllers.wheel_law import ControlOutput

CONTROL_LOG_COLUMNS = (
    ["sync", "t", "X_d", "Y_d", "psi_d", "vx_d", "Omega_d"]
    + [f"omega_d{j}" for j in range(1, 5)] + [f"e{j}" for j in range(1, 5)]
    + [f"u_cmd{j}" for j in range(1, 5)] + [f"shat{j}" for j in range(1, 5)]
    + ["vx_hat", "vy_hat", "Omega_hat", "vx_hat_sd", "vy_hat_sd", "Omega_hat_sd"]
    + [f"shat_sd{j}" for j in range(1, 5)] + ["nees3"]
    + [f"omega_m{j}" for j in range(1, 5)] + [f"i_m{j}" for j in range(1, 5)]
    + [f"u_m{j}" for j in range(1, 5)]
    + ["X_ref", "Y_ref", "psi_ref", "vx_ref", "vy_ref", "Omega_ref"]
)
"""What the controller saw and did each cycle (measured values: *_m, reference: *_ref)."""

_NAN3 = (math.nan, math.nan, math.nan)
_OMEGA, _CURRENT, _VOLTAGE = (attrgetter(a) for a in ("omega", "current", "voltage"))
"""A drive view's measured wheel speed, current and voltage."""


class DriveMeasurement(Protocol):
    """What the log reads of a drive: measured wheel speed, current, applied voltage."""

    omega: float
    current: float
    voltage: float


class ControlLog:
    """Builds each cycle's row and hands it to ``record``."""

    def __init__(self, record: Callable[[list[float]], None] | None, geometry: Geometry,
                 drives: Sequence[DriveMeasurement]) -> None:
        self.record = record
        self.geometry = geometry
        self.drives = drives  # in the order of the log's columns
        self._no_cov_uncertainty: list[float] | None = None  # ``uncertainty`` without cov

    def write(self, sync: int, t: float, d: DesiredSample, out: ControlOutput,
              est: PlatformEstimate, ref_pose: tuple[float, float, float] | None,
              ref_vel: tuple[float, float, float] | None) -> None:
        """One row: SYNC index, desired, command, estimate, measured, reference."""
        if self.record is None:
            return
        dv = self.drives
        _, vx_d, Omega_d, _, _, X_d, Y_d, psi_d = d  # DesiredSample's fields, in order
        u, omega_d, error, slip_hat = out[:4]
        self.record([sync, t, X_d, Y_d, psi_d, vx_d, Omega_d, *omega_d,
                     *error, *u, *slip_hat, est.v_x, est.v_y, est.Omega,
                     *self.uncertainty(est, ref_vel),
                     *map(_OMEGA, dv), *map(_CURRENT, dv), *map(_VOLTAGE, dv),
                     *(ref_pose or _NAN3), *(ref_vel or _NAN3)])

    def uncertainty(self, est: PlatformEstimate,
                    ref_vel: tuple[float, float, float] | None) -> list[float]:
        """The log's 1-sigma and NEES columns of an estimate (``estimate_sd``, ``nees3``).

        An estimate without covariance (the ideal estimator's, every cycle) has them
        all NaN: that row is computed once, by the same two functions.
        """
        if est.cov is None:
            row = self._no_cov_uncertainty
            if row is None:
                row = self._no_cov_uncertainty = [*estimate_sd(est, self.geometry),
                                                  nees3(est, None)]
            return row
        return [*estimate_sd(est, self.geometry), nees3(est, ref_vel)]
