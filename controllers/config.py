"""Robot-side configuration: what a controller needs to know about the robot.

These dataclasses are the contract between the bench (which builds them from a
scenario file) and the controllers (which run on the robot and import nothing
from the bench). Units are SI throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

WHEELS = (0, 1, 2, 3)
"""Wheel indices in code: 0 FL (wheel 1), 1 FR (wheel 2), 2 RL (wheel 3), 3 RR (wheel 4)."""


@dataclass(frozen=True)
class Geometry:
    """Wheel layout: axle distance L, track W, wheel radius r (m)."""

    L: float
    W: float
    r: float

    @property
    def wheel_x(self) -> tuple[float, float, float, float]:
        """x of each wheel centre in {A} (m): front +L/2, rear -L/2."""
        h = self.L / 2
        return (h, h, -h, -h)

    @property
    def wheel_y(self) -> tuple[float, float, float, float]:
        """y of each wheel centre in {A} (m): left +W/2, right -W/2."""
        h = self.W / 2
        return (h, -h, h, -h)


@dataclass(frozen=True)
class DriveModel:
    """DC drive unit as the controller models it (docs/MODEL.md, drive unit)."""

    R_a: float  # armature resistance (ohm)
    L_a: float  # armature inductance (H)
    k_m: float  # torque constant (N m/A)
    k_e: float  # back-EMF constant (V s/rad)
    n: float  # gear ratio (-)
    eta: float  # gear efficiency (-)
    U_max: float  # supply voltage (V)
    I_max: float  # current limit (A)

    @property
    def torque_per_amp(self) -> float:
        """Wheel torque per motor ampere while motoring, eta*n*k_m (N m/A; back-driven:
        n*k_m/eta)."""
        return self.eta * self.n * self.k_m

    @property
    def emf_per_wheel_speed(self) -> float:
        """Back-EMF per wheel angular velocity, k_e*n (V s/rad)."""
        return self.k_e * self.n


@dataclass(frozen=True)
class Gains:
    """PID gains of a wheel law. For A/B in V s/rad, V/rad, V s^2/rad."""

    K_P: float
    K_I: float
    K_D: float = 0.0


@dataclass(frozen=True)
class MotionSpec:
    """Desired manoeuvre of paper section 5.2 (m, m/s, m/s^2, rad, rad/s^2)."""

    L1: float  # first straight, including acceleration
    L2: float  # last straight, including braking
    R_t: float  # turn radius, > 0 left, < 0 right
    phi: float  # heading change of the turn (rad, > 0)
    v_d: float  # cruise speed
    a_max: float  # linear acceleration / braking
    eps_max: float  # angular acceleration of the turn ramps
    settle_time: float = 1.0  # run time after the desired motion ends (s)


@dataclass(frozen=True)
class ControlConfig:
    """Wheel-law settings shared by controllers A-D."""

    Ts: float  # control period (s)
    gains: Gains  # A/B gains; C/D use gains mapped by the drive's static gain
    slip_filter_tau: float = 0.02  # low-pass time constant of the slip estimate (s)
    slip_bound: float = 0.5  # |s_hat| bound (m/s)
