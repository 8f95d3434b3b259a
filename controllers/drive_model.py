"""Inverse drive-unit model used by controllers C and D (docs/MODEL.md, "Drive unit").

Given a desired wheel torque M_d and the measured wheel speed it returns the armature
voltage that the forward model L_a di/dt = u - R_a i - k_e n omega needs, with the
gear's directional efficiency: M = eta n k_m i while the motor drives the wheel
(M_d omega > 0), M = n k_m i / eta while the wheel drives the motor (braking):
i_d = M_d/(e n k_m), u_d = R_a i_d + L_a di_d/dt + k_e n omega, where e runs smoothly
from eta to 1/eta across |M_d omega| ~ GEAR_BAND (:func:`gear_efficiency`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from skidbench.controllers.config import DriveModel
from skidbench.controllers.pid import clip

GEAR_BAND = 0.5
"""Power band (W) over which the model's gear efficiency switches between its motoring and
back-driven values (the plant's gear uses the same form, docs/MODEL_NOTES.md)."""


def gear_efficiency(eta: float, power: float) -> float:
    """Torque per ideal torque M/(n k_m i) at gear power ``power`` (W, > 0 motoring).

    eta when motoring, 1/eta when back-driven, a smooth switch between them
    (t = tanh(power/GEAR_BAND); 1 - (1 - eta) t (1 + (1/eta - 1)(1 - t)/2)).
    """
    t = math.tanh(power / GEAR_BAND)
    return 1.0 - (1.0 - eta) * t * (1.0 + 0.5 * (1.0 / eta - 1.0) * (1.0 - t))


def static_gain(drive: DriveModel) -> float:
    """Steady-state wheel torque per armature volt at standstill, eta n k_m / R_a (N m/V).

    Used to map the A/B gains (volts) to the C/D gains (N m): K' = K * static_gain.
    """
    return drive.torque_per_amp / drive.R_a


class DriveCommand(NamedTuple):
    """Result of one inverse-model evaluation."""

    u: float  # voltage to apply, saturated to +-U_max (V)
    u_unsat: float  # voltage before the supply saturation (V)
    i_d: float  # desired current after the +-I_max clip (A)
    di_dt: float  # backward-difference derivative of i_d (A/s)
    current_limited: bool  # |M_d| asked for more than I_max
    saturation: int  # +1 / -1 when u hit +U_max / -U_max, else 0


class InverseDriveModel:
    """Stateful inverse drive model of one wheel (remembers the previous i_d).

    The desired current is clipped to +-I_max before the voltage is computed, so
    the model never asks for more current than the drive will deliver and the
    L di/dt term sees the current that can really flow; the voltage is then
    saturated to +-U_max. di_d/dt is the backward difference of the clipped i_d
    over Ts; on the first call after construction/reset it is 0.
    """

    def __init__(self, drive: DriveModel, Ts: float) -> None:
        """Keep the drive parameters and the control period Ts (s)."""
        if not Ts > 0:
            raise ValueError(f"Ts must be positive, got {Ts!r}")
        self._drive = drive
        self._Ts = Ts
        self._i_prev: float | None = None
        # the constants ``solve`` reads, derived once (the same products each call made)
        self._solve_constants = (drive.n * drive.k_m, drive.eta, drive.I_max, drive.R_a, drive.L_a,
                                 drive.emf_per_wheel_speed, drive.U_max, Ts)

    @property
    def drive(self) -> DriveModel:
        """The drive parameters (fixed at construction: ``solve`` keeps constants of them)."""
        return self._drive

    @property
    def Ts(self) -> float:
        """The control period (s), fixed at construction."""
        return self._Ts

    def reset(self) -> None:
        """Forget the previous current so the next derivative is 0."""
        self._i_prev = None

    def command(self, M_d: float, omega: float) -> DriveCommand:
        """Voltage and diagnostics for desired torque M_d (N m) at wheel speed omega (rad/s)."""
        return DriveCommand(*self.solve(M_d, omega))

    def solve(self, M_d: float, omega: float) -> tuple[float, float, float, float, bool, int]:
        """``command`` as a plain tuple, in DriveCommand's order (the per-cycle path)."""
        nk, eta, I_max, R_a, L_a, k_emf, U_max, Ts = self._solve_constants
        i_raw = M_d / (nk * gear_efficiency(eta, M_d * omega))
        i_d = clip(i_raw, I_max)
        i_prev = self._i_prev
        di_dt = 0.0 if i_prev is None else (i_d - i_prev) / Ts
        self._i_prev = i_d
        u_unsat = R_a * i_d + L_a * di_dt + k_emf * omega
        sat = 1 if u_unsat > U_max else (-1 if u_unsat < -U_max else 0)
        u = U_max if sat > 0 else (-U_max if sat < 0 else u_unsat)
        return u, u_unsat, i_d, di_dt, i_d != i_raw, sat

    def voltage(self, M_d: float, omega: float) -> float:
        """Voltage (V, within +-U_max) for desired torque M_d at wheel speed omega."""
        return self.command(M_d, omega).u
