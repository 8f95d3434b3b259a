"""Tyre and contact pieces against their definitions and analytic limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from bench.plant.tyre import (
    contact_length,
    dugoff,
    friction,
    longitudinal_characteristic,
    mean_patch_radius,
    rolling_resistance,
    slip_angle_tan,
    slip_ratio,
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
    alpha = math.atan(slip_angle_tan(v_ix, v_iy, V_EPS))
    assert abs(alpha) == pytest.approx(math.atan(L / W))
    assert 40.0 < abs(math.degrees(alpha)) < 45.0
    assert alpha < 0  # ISO: lateral velocity to the left gives a negative slip angle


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
    """MODEL.md: peak near mu_s Fz at lambda_m, F_x(1) near mu_k Fz (at 1.11 m/s sliding)."""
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
