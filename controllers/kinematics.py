"""Skid-steer kinematics of docs/MODEL.md ("Kinematics and slip"), wheel order FL, FR, RL, RR.

Inverse kinematics assumes no slip; forward kinematics uses the side means of the
wheel speeds, left {1,3} = indices 0, 2 and right {2,4} = indices 1, 3.
"""

from __future__ import annotations

from collections.abc import Sequence

from skidbench.controllers.config import Geometry

Quad = tuple[float, float, float, float]


def _check4(omegas: Sequence[float]) -> None:
    if len(omegas) != 4:
        raise ValueError(f"expected 4 wheel speeds, got {len(omegas)}")


def wheel_centre_velocity_x(v_x: float, Omega: float, geometry: Geometry) -> Quad:
    """Longitudinal wheel-centre velocities v_ix = v_x - Omega*y_i (m/s)."""
    return centre_velocity_x(v_x, Omega, geometry.wheel_y)


def centre_velocity_x(v_x: float, Omega: float, y: Sequence[float]) -> Quad:
    """v_x - Omega*y_i for the wheel-centre lateral positions ``y`` (geometry.wheel_y)."""
    return (v_x - Omega * y[0], v_x - Omega * y[1], v_x - Omega * y[2], v_x - Omega * y[3])


def inverse_kinematics(v_x: float, Omega: float, geometry: Geometry) -> Quad:
    """Slip-free wheel speeds omega_i = (v_x - Omega*y_i)/r (rad/s) for a body motion."""
    r = geometry.r
    v0, v1, v2, v3 = wheel_centre_velocity_x(v_x, Omega, geometry)
    return (v0 / r, v1 / r, v2 / r, v3 / r)


def forward_kinematics(omegas: Sequence[float], geometry: Geometry) -> tuple[float, float]:
    """Body (v_x, Omega) from wheel speeds, by side means, as if no wheel slipped."""
    _check4(omegas)
    w_left = 0.5 * (omegas[0] + omegas[2])
    w_right = 0.5 * (omegas[1] + omegas[3])
    r = geometry.r
    return r * (w_left + w_right) / 2, r * (w_right - w_left) / geometry.W


def slip_velocities(v_x: float, Omega: float, omegas: Sequence[float], geometry: Geometry) -> Quad:
    """Longitudinal slip velocities s_ix = v_ix - r*omega_i (m/s); < 0 while driving."""
    _check4(omegas)
    r = geometry.r
    vc = wheel_centre_velocity_x(v_x, Omega, geometry)
    return (
        vc[0] - r * omegas[0],
        vc[1] - r * omegas[1],
        vc[2] - r * omegas[2],
        vc[3] - r * omegas[3],
    )
