"""The wheel law shared by controllers A-D (MODEL.md, "The four controllers").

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

from controllers.config import ControlConfig, DriveModel, Gains, Geometry
from controllers.drive_model import InverseDriveModel, static_gain
from controllers.estimator import PlatformEstimate
from controllers.kinematics import wheel_centre_velocity_x
from controllers.pid import PID

Quad = tuple[float, float, float, float]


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


@dataclass(frozen=True)
class ControlOutput:
    """One control cycle's commands and internals, per wheel FL, FR, RL, RR."""

    u: Quad  # voltage commands (V), within +-U_max
    omega_d: Quad  # desired wheel speeds (rad/s)
    error: Quad  # omega_d - omega_meas (rad/s)
    slip_hat: Quad  # filtered, bounded slip estimate used (m/s); zeros for A/C
    saturated: tuple[bool, bool, bool, bool]  # output (voltage or torque/current) limited
    torque_d: Quad = (math.nan,) * 4  # C/D desired wheel torque (N m); NaN for A/B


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
        v_hat = wheel_centre_velocity_x(estimate.v_x, estimate.Omega, self.geometry)
        r, bound = self.geometry.r, self.control.slip_bound
        out = []
        for i in range(4):
            raw = v_hat[i] - r * omega_meas[i]
            if math.isfinite(raw):
                self._slip_f[i] += self._alpha * (raw - self._slip_f[i])
            out.append(min(max(self._slip_f[i], -bound), bound))
        return (out[0], out[1], out[2], out[3])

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
        v_d = wheel_centre_velocity_x(desired_v_x, desired_Omega, self.geometry)
        if self.variant.slip_compensation:
            if estimate is None:
                raise ValueError(
                    f"controller {self.variant.name} needs a platform estimate (slip compensation)"
                )
            slip = self._slip(estimate, omega_meas)
        else:
            slip = (0.0, 0.0, 0.0, 0.0)
        r = self.geometry.r
        u, w_d, err, sat, torque = [], [], [], [], []
        for i in range(4):
            wd = (v_d[i] - slip[i]) / r
            e = wd - omega_meas[i]
            pid = self._pids[i]
            if self.variant.drive_model:
                raw, M_d = pid.propose(e)
                s_torque = pid.clamp_sign(raw)
                cmd = self._models[i].command(M_d, omega_meas[i])
                pid.last_unclamped = raw
                pid.commit(e, s_torque, cmd.saturation)
                u.append(cmd.u)
                sat.append(s_torque != 0 or cmd.saturation != 0)
                torque.append(M_d)
            else:
                res = pid.step(e)
                u.append(res.output)
                sat.append(res.saturated)
                torque.append(math.nan)
            w_d.append(wd)
            err.append(e)
        return ControlOutput(
            u=_quad(u),
            omega_d=_quad(w_d),
            error=_quad(err),
            slip_hat=slip,
            saturated=(sat[0], sat[1], sat[2], sat[3]),
            torque_d=_quad(torque),
        )


def _as_variant(v: Variant | str) -> Variant:
    return v if isinstance(v, Variant) else variant(v)


def _quad(xs: list[float]) -> Quad:
    return (xs[0], xs[1], xs[2], xs[3])
