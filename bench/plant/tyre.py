"""Wheel-ground contact: slip, Dugoff combined-slip forces, spin torque, rolling resistance.

Pure scalar functions, compiled (:func:`skidbench.bench.plant.jit.kernel`): these are the
functions the plant's right-hand side calls for each wheel, and they can be
called from Python as they are (tests, calibration).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from skidbench.bench.plant.jit import kernel


class TyreForces(NamedTuple):
    """Longitudinal and lateral ground force on one wheel (N, ISO axes of {A})."""

    Fx: float
    Fy: float


@kernel
def smooth_sign(x: float, k: float) -> float:
    """Smooth signum tanh(k x): the paper's approximated signum."""
    return math.tanh(k * x)


@kernel
def slip_speed(v_ix: float, r_omega: float, v_eps: float) -> float:
    """The one reference speed both slip components are divided by (m/s).

    max(|r w|, |v_ix|, v_eps) (docs/MODEL.md): the circumferential speed while driving,
    the wheel-centre speed while braking, v_eps at standstill. Where the wheel
    turns against its travel the sliding speed |v_ix - r w| exceeds both; it is
    then the reference speed, so that lambda reaches exactly -1 or 1 (the clamp
    docs/MODEL.md's range asks for) and tan(alpha) keeps the same scale.
    """
    return max(abs(r_omega), abs(v_ix), abs(v_ix - r_omega), v_eps)


@kernel
def slip_ratio(v_ix: float, r_omega: float, v_eps: float) -> float:
    """lambda = (r w - v_ix)/slip_speed, in [-1, 1], > 0 while driving.

    Without the sliding speed in :func:`slip_speed` a wheel turning against its
    travel (in-place turns) would reach lambda = 2 and Dugoff's (1 - |lambda|)
    would change sign; the final clamp only guards rounding.
    """
    lam = (r_omega - v_ix) / slip_speed(v_ix, r_omega, v_eps)
    return min(max(lam, -1.0), 1.0)


@kernel
def slip_angle_tan(v_ix: float, v_iy: float, r_omega: float, v_eps: float) -> float:
    """tan(alpha) = -v_iy/slip_speed (ISO sign): the same reference speed as lambda.

    Both components of the sliding velocity over one speed (the theoretical-slip
    convention, docs/MODEL_NOTES.md): (lambda, tan alpha) points against the
    sliding velocity (v_ix - r w, v_iy), so the force of a spinning or locked
    wheel follows the sliding direction.
    """
    return -v_iy / slip_speed(v_ix, r_omega, v_eps)


@kernel
def friction(mu_s: float, mu_k: float, eps_r: float, sliding_speed: float) -> float:
    """Effective friction max(mu_s (1 - eps_r v_s), mu_k): falls with sliding speed."""
    return max(mu_s * (1.0 - eps_r * sliding_speed), mu_k)


@kernel
def dugoff(lam: float, tan_alpha: float, mu: float, Fz: float,
           C_s: float, C_alpha: float) -> TyreForces:
    """Dugoff combined-slip forces (docs/MODEL.md), finite for a locked or spinning wheel."""
    if Fz <= 0.0:
        return TyreForces(0.0, 0.0)
    cx = C_s * lam
    cy = C_alpha * tan_alpha
    K = math.hypot(cx, cy)
    if K < 1e-12:
        return TyreForces(0.0, 0.0)
    one_minus = 1.0 - abs(lam)
    muFz = mu * Fz
    zeta = muFz * one_minus / (2.0 * K)
    if zeta < 1.0:
        scale = muFz * (1.0 - 0.5 * zeta) / K
        return TyreForces(cx * scale, cy * scale)
    return TyreForces(cx / one_minus, cy / one_minus)


@kernel
def contact_length(Fz: float, k_z: float, r: float) -> float:
    """Contact patch length l = 2 sqrt(r^2 - (r - delta)^2), delta = Fz/k_z."""
    if Fz <= 0.0:
        return 0.0
    delta = min(Fz / k_z, r)
    return 2.0 * math.sqrt(max(2.0 * r * delta - delta * delta, 0.0))


@kernel
def mean_patch_radius(length: float, width: float) -> float:
    """Mean distance of the points of an l x b rectangle from its centre (docs/MODEL.md rho)."""
    A = 0.5 * length
    B = 0.5 * width
    if A <= 0.0 and B <= 0.0:
        return 0.0
    if A <= 0.0:
        return 0.5 * B
    if B <= 0.0:
        return 0.5 * A
    d = math.hypot(A, B)
    return (2.0 * A * B * d + A ** 3 * math.log((B + d) / A)
            + B ** 3 * math.log((A + d) / B)) / (6.0 * A * B)


@kernel
def spin_torque(mu_k: float, Fz: float, rho: float, Omega: float, k_sign: float) -> float:
    """Contact-patch spin friction torque M_z = mu_k Fz rho sgn_a(Omega) (N m)."""
    return mu_k * Fz * rho * smooth_sign(Omega, k_sign)


SPIN_SPEED_FLOOR = 1e-6
"""m/s: keeps the shared spin model's ratio defined at standstill (where tanh is 0 anyway)."""


@kernel
def spin_share(Omega: float, rho: float, v_slide: float) -> float:
    """The rotational share of a patch's sliding, |Omega| rho / sqrt((Omega rho)^2 + v_s^2).

    1 for a pure spin, about |Omega| rho / v_s once the patch slides translationally much
    faster than it spins (docs/MODEL_NOTES.md, "Spin torque: the shared model").
    """
    w = abs(Omega) * rho
    return w / math.sqrt(w * w + v_slide * v_slide + SPIN_SPEED_FLOOR * SPIN_SPEED_FLOOR)


@kernel
def spin_torque_shared(mu_k: float, Fz: float, rho: float, Omega: float, k_sign: float,
                       v_slide: float) -> float:
    """Spin torque sharing the friction budget with the patch's translational sliding
    ``v_slide`` (m/s): the paper's mu_k Fz rho sgn_a(Omega) times :func:`spin_share`."""
    return mu_k * Fz * rho * smooth_sign(Omega, k_sign) * spin_share(Omega, rho, v_slide)


@kernel
def rolling_resistance(f_r: float, r: float, Fz: float, omega: float, k_sign: float) -> float:
    """Rolling resistance torque M_r = f_r r Fz sgn_a(omega) (N m)."""
    return f_r * r * Fz * smooth_sign(omega, k_sign)


def longitudinal_characteristic(lams, Fz: float, mu_s: float, mu_k: float, C_s: float,
                                eps_r: float, speed: float, v_eps: float = 0.01):
    """F_x(lambda) in pure longitudinal slip while driving at circumferential speed ``speed``.

    Used for the tyre calibration (peak near mu_s Fz, F_x(1) near mu_k Fz).
    """
    out = []
    for lam in lams:
        r_omega = speed
        v = r_omega * (1.0 - lam)
        lam_eff = slip_ratio(v, r_omega, v_eps)
        mu = friction(mu_s, mu_k, eps_r, abs(r_omega - v))
        out.append(dugoff(lam_eff, 0.0, mu, Fz, C_s, 1.0).Fx)
    return out
