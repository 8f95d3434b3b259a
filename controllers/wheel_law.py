"""The wheel law shared by controllers A-D (docs/MODEL.md, "The four controllers").

One implementation with two switches: slip compensation (B, D) shifts each
desired wheel speed by the estimated slip velocity; the drive model (C, D) turns
the PID output into a torque demand and the inverse drive model into a voltage.
C/D gains are the A/B gains times the drive's static gain, so C's feedback loop
equals A's and C differs from A only by the model's feed-forward (back-EMF,
L di/dt).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from skidbench.controllers.config import WHEELS, ControlConfig, DriveModel, Gains, Geometry
from skidbench.controllers.drive_model import InverseDriveModel, static_gain
from skidbench.controllers.estimator import PlatformEstimate
from skidbench.controllers.kinematics import centre_velocity_x
from skidbench.controllers.pid import PID, clip

Quad = tuple[float, float, float, float]
Saturated = tuple[bool, bool, bool, bool]

_ZERO: Quad = (0.0, 0.0, 0.0, 0.0)
_NAN: Quad = (math.nan,) * 4  # type: ignore[assignment]


@dataclass(frozen=True)
class Variant:
    """Which of the two switches a controller has on."""

    name: str
    slip_compensation: bool
    drive_model: bool


VARIANTS: dict[str, Variant] = {
    name: Variant(name, slip, model)
    for name, (slip, model) in {
        "A": (False, False),
        "B": (True, False),
        "C": (False, True),
        "D": (True, True),
    }.items()
}


def variant(letter: str) -> Variant:
    """The Variant for 'A'..'D' (case-insensitive); ValueError for anything else."""
    key = str(letter).strip().upper()
    if key not in VARIANTS:
        raise ValueError(f"unknown controller {letter!r} (choose A, B, C or D)")
    return VARIANTS[key]


class ControlOutput(NamedTuple):
    """One control cycle's commands and internals, per wheel FL, FR, RL, RR.

    A NamedTuple (immutable, built every cycle: a third of a frozen dataclass's cost).
    """

    u: Quad  # voltage commands (V), within +-U_max
    omega_d: Quad  # desired wheel speeds (rad/s)
    error: Quad  # omega_d - omega_meas (rad/s)
    slip_hat: Quad  # filtered, bounded slip estimate used (m/s); zeros for A/C
    saturated: tuple[bool, bool, bool, bool]  # output (voltage or torque/current) limited
    torque_d: Quad = (math.nan,) * 4  # C/D desired wheel torque (N m); NaN for A/B


_new_output = tuple.__new__  # ControlOutput(...) without the NamedTuple's Python-level __new__


class WheelController:
    """Controller A, B, C or D for the four wheels."""

    def __init__(
        self,
        variant: Variant | str,
        geometry: Geometry,
        drive: DriveModel,
        control: ControlConfig,
    ) -> None:
        """Build the four PID channels (and inverse models for C/D) for a variant."""
        self.variant = _as_variant(variant)
        self.geometry = geometry
        self.drive = drive
        self.control = control
        Ts = control.Ts
        if not control.slip_filter_tau > 0:
            raise ValueError(f"slip_filter_tau must be positive, got {control.slip_filter_tau!r}")
        self._alpha = 1.0 - math.exp(-Ts / control.slip_filter_tau)
        g = control.gains
        if self.variant.drive_model:
            k = static_gain(drive)
            self.gains = Gains(g.K_P * k, g.K_I * k, g.K_D * k)
            limit = drive.torque_per_amp * drive.I_max
        else:
            self.gains = g
            limit = drive.U_max
        self._pids = [PID(self.gains, Ts, limit) for _ in range(4)]
        self._r = geometry.r
        self._wheel_y = geometry.wheel_y
        self._models = [InverseDriveModel(drive, Ts) for _ in range(4)]
        self.reset()

    def reset(self) -> None:
        """Zero the integrators, the slip filters and the inverse-model memory."""
        for pid in self._pids:
            pid.reset()
        for model in self._models:
            model.reset()
        self._slip_f = [0.0, 0.0, 0.0, 0.0]

    def _slip(self, estimate: PlatformEstimate, omega_meas: Sequence[float]) -> Quad:
        """Low-pass then bound s_hat = v_hat_ix - r omega_i; a non-finite input holds."""
        v_hat = centre_velocity_x(estimate.v_x, estimate.Omega, self._wheel_y)
        r, bound, alpha, filtered = self._r, self.control.slip_bound, self._alpha, self._slip_f
        isfinite = math.isfinite
        for i in WHEELS:
            raw = v_hat[i] - r * omega_meas[i]
            if isfinite(raw):
                filtered[i] += alpha * (raw - filtered[i])
        return (clip(filtered[0], bound), clip(filtered[1], bound), clip(filtered[2], bound),
                clip(filtered[3], bound))

    def step(
        self,
        desired_v_x: float,
        desired_Omega: float,
        omega_meas: Sequence[float],
        estimate: PlatformEstimate | None,
    ) -> ControlOutput:
        """One control cycle: desired body motion + measured wheel speeds -> voltages."""
        if len(omega_meas) != 4:
            raise ValueError(f"expected 4 measured wheel speeds, got {len(omega_meas)}")
        v_d = centre_velocity_x(desired_v_x, desired_Omega, self._wheel_y)
        if self.variant.slip_compensation:
            if estimate is None:
                raise ValueError(
                    f"controller {self.variant.name} needs a platform estimate (slip compensation)"
                )
            slip = self._slip(estimate, omega_meas)
        else:
            slip = _ZERO
        r = self._r
        w_d = ((v_d[0] - slip[0]) / r, (v_d[1] - slip[1]) / r, (v_d[2] - slip[2]) / r,
               (v_d[3] - slip[3]) / r)
        err = (w_d[0] - omega_meas[0], w_d[1] - omega_meas[1], w_d[2] - omega_meas[2],
               w_d[3] - omega_meas[3])
        if self.variant.drive_model:
            u, sat, torque = self._torque_law(err, omega_meas)
        else:
            u, sat = self._voltage_law(err)
            torque = _NAN
        return _new_output(ControlOutput, (u, w_d, err, slip, sat, torque))

    def _voltage_law(self, err: Quad) -> tuple[Quad, Saturated]:
        """A/B: each wheel's PID gives the voltage directly (``PID.step``)."""
        p1, p2, p3, p4 = self._pids
        u1, s1 = p1.step_signed(err[0])
        u2, s2 = p2.step_signed(err[1])
        u3, s3 = p3.step_signed(err[2])
        u4, s4 = p4.step_signed(err[3])
        return (u1, u2, u3, u4), (s1 != 0, s2 != 0, s3 != 0, s4 != 0)

    def _torque_law(self, err: Quad, omega_meas: Sequence[float]
                    ) -> tuple[Quad, Saturated, Quad]:
        """C/D: each PID gives a torque demand, the inverse drive model the voltage.

        The integral is held when it would push into the PID's own clamp or the
        supply voltage limit (the voltage rises with the torque demand). The four
        wheels in turn, unrolled (``_torque_wheel`` each).
        """
        p1, p2, p3, p4 = self._pids
        m1, m2, m3, m4 = self._models
        u1, s1, M1 = _torque_wheel(p1, m1, err[0], omega_meas[0])
        u2, s2, M2 = _torque_wheel(p2, m2, err[1], omega_meas[1])
        u3, s3, M3 = _torque_wheel(p3, m3, err[2], omega_meas[2])
        u4, s4, M4 = _torque_wheel(p4, m4, err[3], omega_meas[3])
        return (u1, u2, u3, u4), (s1, s2, s3, s4), (M1, M2, M3, M4)


def _torque_wheel(pid: PID, model: InverseDriveModel, e: float, omega: float
                  ) -> tuple[float, bool, float]:
    """One C/D wheel: (voltage, limited, torque demand) for error e at wheel speed omega."""
    raw, M_d, s_torque = pid.propose(e)
    volts, _, _, _, _, s_volts = model.solve(M_d, omega)
    pid.last_unclamped = raw
    pid.commit(e, s_torque, s_volts)
    return volts, s_torque != 0 or s_volts != 0, M_d


def _as_variant(v: Variant | str) -> Variant:
    return v if isinstance(v, Variant) else variant(v)
