"""Tyre and contact pieces against their definitions and analytic limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate
from skidbench.bench.plant.tyre import (
    contact_length,
    dugoff,
    friction,
    longitudinal_characteristic,
    mean_patch_radius,
    rolling_resistance,
    slip_angle_tan,
    slip_ratio,
    slip_speed,
    smooth_sign,
    spin_torque,
)

V_EPS = 0.01


def test_slip_ratio_limits() -> None:
    assert slip_ratio(1.0, 1.0, V_EPS) == 0.0  # free rolling
    assert slip_ratio(1.0, 0.0, V_EPS) == -1.0  # locked wheel
    assert slip_ratio(0.0, 1.0, V_EPS) == 1.0  # spinning in place
    assert slip_ratio(0.0, 0.0, V_EPS) == 0.0  # standstill stays finite
    # driving: divided by the circumferential speed; braking: by the centre speed
    assert slip_ratio(0.9, 1.0, V_EPS) == pytest.approx(0.1)
    assert slip_ratio(1.0, 0.9, V_EPS) == pytest.approx(-0.1)
    for v, rw in [(0.3, -2.0), (-1.0, 0.5), (1e-4, 3e-3)]:
        assert -1.0 <= slip_ratio(v, rw, V_EPS) <= 1.0


def test_slip_angle_in_place_turn_near_45_degrees() -> None:
    L, W, Omega = 0.45, 0.50, 1.0
    x, y = L / 2, W / 2
    v_ix, v_iy = -Omega * y, Omega * x  # front-left wheel, pure rotation about A
    alpha = math.atan(slip_angle_tan(v_ix, v_iy, v_ix, V_EPS))  # rolling: r w = v_ix
    assert abs(alpha) == pytest.approx(math.atan(L / W))
    assert 40.0 < abs(math.degrees(alpha)) < 45.0
    assert alpha < 0  # ISO: lateral velocity to the left gives a negative slip angle


def wheel_force(v_ix: float, v_iy: float, r_omega: float, C_s: float = 3000.0,
                C_alpha: float = 2000.0, Fz: float = 135.0) -> tuple[float, float]:
    """The plant's force on one wheel from its kinematics (the chain rhs_into calls)."""
    lam = slip_ratio(v_ix, r_omega, V_EPS)
    tan_a = slip_angle_tan(v_ix, v_iy, r_omega, V_EPS)
    mu = friction(0.9, 0.7, 0.2, math.hypot(v_ix - r_omega, v_iy))
    return tuple(dugoff(lam, tan_a, mu, Fz, C_s, C_alpha))


SLIDING = {
    "spinning, inner wheel of an in-place turn": (0.05, 0.3, 2.0),
    "spinning backwards, outer wheel": (-0.04, -0.25, -1.5),
    "locked, braking in a curve": (1.0, 0.4, 0.0),
    "locked, backwards": (-0.6, -0.2, 0.0),
    "turning against its travel": (0.3, 0.2, -1.0),
}
"""(v_ix, v_iy, r omega) of wheels that slide: m/s."""


@pytest.mark.parametrize("case", SLIDING)
def test_force_of_a_sliding_wheel_points_against_its_sliding_velocity(case: str) -> None:
    """Both slip components over one speed: with equal stiffnesses the force is exactly
    opposite to the sliding velocity (v_ix - r w, v_iy); with C_s != C_alpha it is
    opposite to (C_s s_x, C_alpha s_y), Dugoff's stiffness-weighted direction."""
    v_ix, v_iy, r_omega = SLIDING[case]
    s_x, s_y = v_ix - r_omega, v_iy
    Fx, Fy = wheel_force(v_ix, v_iy, r_omega, C_s=3000.0, C_alpha=3000.0)
    assert Fx * s_y - Fy * s_x == pytest.approx(0.0, abs=1e-9 * math.hypot(Fx, Fy))
    assert Fx * s_x + Fy * s_y < 0
    Fx, Fy = wheel_force(v_ix, v_iy, r_omega)
    wx, wy = 3000.0 * s_x, 2000.0 * s_y
    scale = math.hypot(Fx, Fy) * math.hypot(wx, wy)
    assert Fx * wy - Fy * wx == pytest.approx(0.0, abs=1e-9 * scale)
    assert Fx * wx + Fy * wy < 0
    # the anisotropy k = C_s/C_alpha turns the force from -s by at most
    # atan(sqrt(k)) - atan(1/sqrt(k)) = 11.5 deg
    cos_angle = -(Fx * s_x + Fy * s_y) / (math.hypot(Fx, Fy) * math.hypot(s_x, s_y))
    bound = math.atan(math.sqrt(1.5)) - math.atan(1.0 / math.sqrt(1.5))
    assert math.acos(min(cos_angle, 1.0)) <= bound + 1e-12


def test_both_slip_components_share_one_reference_speed() -> None:
    """(lambda, tan alpha) = -(s_x, s_y)/slip_speed, |lambda| <= 1 by construction."""
    rng = np.random.default_rng(3)
    for v_ix, v_iy, r_omega in rng.normal(0.0, 1.0, (500, 3)):
        den = slip_speed(v_ix, r_omega, V_EPS)
        assert den >= max(abs(r_omega), abs(v_ix), V_EPS)
        assert slip_ratio(v_ix, r_omega, V_EPS) == pytest.approx((r_omega - v_ix) / den)
        assert slip_angle_tan(v_ix, v_iy, r_omega, V_EPS) == pytest.approx(-v_iy / den)
        assert abs(r_omega - v_ix) <= den
    # driving: the circumferential speed; braking: the centre's speed (docs/MODEL.md)
    assert slip_speed(0.9, 1.0, V_EPS) == 1.0
    assert slip_speed(1.0, 0.9, V_EPS) == 1.0
    assert slip_speed(0.0, 0.0, V_EPS) == V_EPS
    assert slip_speed(0.3, -1.0, V_EPS) == pytest.approx(1.3)  # against its travel


def test_dugoff_linear_range_and_saturation() -> None:
    Fz, mu, Cs, Ca = 135.0, 0.9, 3000.0, 2000.0
    small = dugoff(0.005, 0.0, mu, Fz, Cs, Ca)
    assert small.Fx == pytest.approx(Cs * 0.005 / (1 - 0.005))
    assert small.Fy == 0.0
    locked = dugoff(-1.0, 0.0, mu, Fz, Cs, Ca)
    assert locked.Fx == pytest.approx(-mu * Fz)  # full sliding: friction force
    lateral = dugoff(0.0, 0.01, mu, Fz, Cs, Ca)
    assert lateral.Fy == pytest.approx(Ca * 0.01)
    # friction circle: never more than mu Fz, for any combination
    for lam in np.linspace(-1, 1, 41):
        for ta in np.linspace(-3, 3, 41):
            f = dugoff(float(lam), float(ta), mu, Fz, Cs, Ca)
            assert math.hypot(f.Fx, f.Fy) <= mu * Fz * (1 + 1e-12)
            assert np.sign(f.Fx) == np.sign(lam) or lam == 0
            assert np.sign(f.Fy) == np.sign(ta) or ta == 0


def test_dugoff_continuous_at_zeta_one() -> None:
    Fz, mu, Cs, Ca = 135.0, 0.9, 3000.0, 2000.0
    lam_star = mu * Fz / (2 * Cs + mu * Fz)  # zeta = 1 in pure longitudinal slip
    below = dugoff(lam_star * (1 - 1e-9), 0.0, mu, Fz, Cs, Ca).Fx
    above = dugoff(lam_star * (1 + 1e-9), 0.0, mu, Fz, Cs, Ca).Fx
    assert below == pytest.approx(above, rel=1e-6)


def test_dugoff_lifted_wheel_and_zero_slip() -> None:
    assert dugoff(0.3, 0.2, 0.9, 0.0, 3000, 2000) == (0.0, 0.0)
    assert dugoff(0.0, 0.0, 0.9, 100.0, 3000, 2000) == (0.0, 0.0)


def test_friction_reduction_and_clamp() -> None:
    assert friction(0.9, 0.7, 0.2, 0.0) == 0.9
    assert friction(0.9, 0.7, 0.2, 0.5) == pytest.approx(0.9 * 0.9)
    assert friction(0.9, 0.7, 0.2, 10.0) == 0.7


def test_tyre_calibration_peak_and_full_slip() -> None:
    """docs/MODEL.md: peak near mu_s Fz at lambda_m, F_x(1) near mu_k Fz (at 1.11 m/s sliding)."""
    Fz, mu_s, mu_k, Cs, eps_r = 135.0, 0.9, 0.7, 3000.0, 0.2
    lams = np.linspace(0.001, 1.0, 4000)
    F = np.array(longitudinal_characteristic(lams, Fz, mu_s, mu_k, Cs, eps_r, speed=1.11))
    i = int(F.argmax())
    assert 0.9 * mu_s * Fz <= F[i] <= mu_s * Fz
    assert 0.1 < lams[i] < 0.35  # lambda_m
    assert F[-1] == pytest.approx(mu_k * Fz, rel=0.01)
    assert F[-1] < F[i]  # falls after the peak


def test_contact_length_matches_geometry() -> None:
    r, kz, Fz = 0.125, 50_000.0, 135.0
    delta = Fz / kz
    assert contact_length(Fz, kz, r) == pytest.approx(2 * math.sqrt(r**2 - (r - delta) ** 2))
    assert contact_length(0.0, kz, r) == 0.0


def test_mean_patch_radius_against_numerical_integral() -> None:
    for length, width in [(0.05, 0.08), (0.08, 0.02), (0.03, 0.03)]:
        A, B = length / 2, width / 2
        num, _ = integrate.dblquad(lambda y, x: math.hypot(x, y), -A, A, -B, B)
        assert mean_patch_radius(length, width) == pytest.approx(num / (4 * A * B), rel=1e-6)
    assert mean_patch_radius(0.0, 0.08) == pytest.approx(0.02)  # a line: mean |y| = B/2


def test_spin_torque_and_rolling_resistance_signs() -> None:
    assert spin_torque(0.7, 100.0, 0.02, 1.0, 100.0) == pytest.approx(0.7 * 100 * 0.02)
    assert spin_torque(0.7, 100.0, 0.02, -1.0, 100.0) < 0
    assert spin_torque(0.7, 100.0, 0.02, 0.0, 100.0) == 0.0
    assert rolling_resistance(0.02, 0.125, 100.0, 5.0, 100.0) == pytest.approx(0.25)
    assert smooth_sign(0.0, 50) == 0.0
    assert smooth_sign(1.0, 50) == pytest.approx(1.0)
