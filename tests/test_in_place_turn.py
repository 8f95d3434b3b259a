"""Turning in place: +-U on the default robot turns it about a point of its own footprint.

With both slip components over one reference speed (docs/MODEL_NOTES.md) a
symmetric command turns the robot about a turn centre that stays put on the
ground and lies on the robot's longitudinal axis, on the heavier axle's side of A:
the lateral friction forces of the front and rear wheels balance there. With
x_C = 0 that point is A. The tests hold the plant to an independent steady solve
written here from the force and moment balances (:func:`steady_turn_solve`), not
from the plant's code, and to tight bounds: a turn centre at A for an off-centre CoM
(x_ICR = 0), or one that drifts by centimetres, fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import fsolve
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import Scenario, load_scenario

CASES = [(U, x_C) for U in (6.0, 12.0, 24.0) for x_C in (-0.03, 0.0, 0.03)]
DURATION = 5.0
SPIN_UP = 0.5
"""s: after this the turn is steady (the wheels break loose within 50 ms, the yaw rate
settles within about 0.3 s)."""
G = 9.81


def in_place_turn(U: float, x_C: float) -> tuple[np.ndarray, Plant]:
    """``skidbench openloop --voltage=-U,U,-U,U``: rows of (t, X, Y, psi, v_x, v_y, Omega)."""
    plant = Plant(load_scenario(overrides=[f"robot.com_x={x_C}"]))
    Ts = plant.Ts
    rows = []
    for k in range(round(DURATION / Ts)):
        plant.step([-U, U, -U, U], Ts)
        s = plant.snapshot()
        rows.append(((k + 1) * Ts, s.X, s.Y, s.psi, s.vx, s.vy, s.Omega))
    return np.array(rows), plant


def turn_centre(rows: np.ndarray) -> np.ndarray:
    """Ground position of the instantaneous centre of rotation, (x, y) = (-v_y, v_x)/Omega
    in {A}, for every row."""
    _, X, Y, psi, vx, vy, Om = rows.T
    xi, yi = -vy / Om, vx / Om
    c, s = np.cos(psi), np.sin(psi)
    return np.column_stack([X + c * xi - s * yi, Y + s * xi + c * yi])


# ------------------------------------------------------------ the independent steady solve
def _tyre(sc: Scenario, Fz: float, s_x: float, s_y: float, r_omega: float, v_x: float
          ) -> tuple[float, float]:
    """Dugoff's combined-slip force as docs/MODEL.md states it (one reference speed)."""
    g = sc.ground
    V = max(abs(r_omega), abs(v_x), abs(s_x), g.v_eps)
    lam, tan_a = -s_x / V, -s_y / V
    mu = max(g.mu_s[0] * (1.0 - g.eps_r * math.hypot(s_x, s_y)), g.mu_k[0])
    K = math.hypot(g.C_s * lam, g.C_alpha * tan_a)
    if K == 0.0:
        return 0.0, 0.0
    zeta = mu * Fz * (1.0 - abs(lam)) / (2.0 * K)
    if zeta < 1.0:
        f = mu * Fz * (1.0 - zeta / 2.0) / K
        return g.C_s * lam * f, g.C_alpha * tan_a * f
    return g.C_s * lam / (1.0 - abs(lam)), g.C_alpha * tan_a / (1.0 - abs(lam))


def _patch_radius(sc: Scenario, Fz: float) -> float:
    """Mean distance of an l x b rectangle's points from its centre (docs/MODEL.md)."""
    r, b = sc.robot.wheel_radius, sc.robot.tread_width
    delta = min(max(Fz, 1e-9) / sc.robot.tyre_radial_stiffness, r)
    A, B = math.sqrt(r * r - (r - delta) ** 2), b / 2.0
    d = math.hypot(A, B)
    return (2 * A * B * d + A ** 3 * math.log((B + d) / A) + B ** 3 * math.log((A + d) / B)
            ) / (6 * A * B)


def _residuals(z: np.ndarray, sc: Scenario, U: tuple[float, ...]) -> list[float]:
    """Steady rotation Omega about (x0, y0) in {A}, wheel speeds omega_i: seven balances."""
    Om, x0, y0, *omega = z
    rb, dr = sc.robot, sc.drives
    m, L, W, r, h, x_C, y_C = (rb.mass, rb.axle_distance, rb.track, rb.wheel_radius,
                               rb.com_height, rb.com_x, rb.com_y)
    a_x, a_y = Om * Om * (x0 - x_C), Om * Om * (y0 - y_C)  # centripetal, towards the ICR
    sFx = sFy = moment = 0.0
    out = []
    for j, (xi, yi) in enumerate(((L / 2, W / 2), (L / 2, -W / 2), (-L / 2, W / 2),
                                  (-L / 2, -W / 2))):
        Fz = (m * G / 4 + xi * (m * G * x_C - m * a_x * h) / L ** 2
              + yi * (m * G * y_C - m * a_y * h) / W ** 2)
        v_x, v_y = Om * (y0 - yi), Om * (xi - x0)  # rotation about the ICR
        Fx, Fy = _tyre(sc, Fz, v_x - r * omega[j], v_y, r * omega[j], v_x)
        sFx += Fx
        sFy += Fy
        moment += (xi - x_C) * Fy - (yi - y_C) * Fx - sc.ground.mu_k[0] * Fz * _patch_radius(
            sc, Fz) * math.copysign(1.0, Om)
        i = (U[j] - dr.k_e * dr.n * omega[j]) / dr.R_a
        gain = dr.eta if i * omega[j] > 0 else 1.0 / dr.eta  # the directional gear
        M_roll = sc.ground.rolling_resistance * r * Fz * math.copysign(1.0, omega[j])
        out.append(gain * dr.n * dr.k_m * i - r * Fx - M_roll)
    return [sFx - m * a_x, sFy - m * a_y, moment, *out]


def steady_turn_solve(sc: Scenario, U: float) -> tuple[float, float, float, list[float]]:
    """(Omega, x_ICR, y_ICR, wheel speeds) of the steady turn under -U, U, -U, U."""
    w0 = 0.6 * U / (sc.drives.k_e * sc.drives.n)
    guess = [U / 6.0, 2.0 * sc.robot.com_x, 0.0, -w0, w0, -w0, w0]
    z, _, ok, msg = fsolve(_residuals, guess, args=(sc, (-U, U, -U, U)), full_output=True,
                           xtol=1e-12)
    assert ok == 1, msg
    assert max(abs(v) for v in _residuals(z, sc, (-U, U, -U, U))) < 1e-6
    return float(z[0]), float(z[1]), float(z[2]), [float(w) for w in z[3:]]


# ----------------------------------------------------------------------------------- tests
@pytest.mark.parametrize(("U", "x_C"), CASES)
def test_symmetric_voltages_turn_the_robot_in_place(U: float, x_C: float) -> None:
    rows, plant = in_place_turn(U, x_C)
    _, _, _, _, vx, vy, Om = rows[-1]
    assert Om > 0.3 * U / 12.0  # it turns left, faster with more voltage
    x_icr, y_icr = -vy / Om, vx / Om
    L = plant.p.L
    # the turn centre stays put on the ground once the robot has spun up
    steady = rows[rows[:, 0] >= SPIN_UP]
    centres = turn_centre(steady)
    assert np.hypot(*(centres - centres[-1]).T).max() < 0.005
    if x_C == 0.0:
        # a centred CoM turns about A itself: A moves less than 1 mm over the whole run
        assert np.hypot(rows[:, 1], rows[:, 2]).max() < 0.001
        assert abs(x_icr) < 0.001 and abs(y_icr) < 0.001
        return
    # on the heavier axle's side, at least as far from A as C, inside the wheelbase
    assert x_icr * x_C > 0.0
    assert abs(x_C) <= abs(x_icr) < L / 2


@pytest.mark.parametrize(("U", "x_C"), [(6.0, -0.03), (12.0, -0.03), (24.0, -0.03),
                                        (12.0, 0.03)])
def test_the_turn_centre_is_where_the_force_and_moment_balances_put_it(U: float,
                                                                       x_C: float) -> None:
    """x_ICR, Omega, the wheel speeds and y_ICR within 10 % of the independent steady solve
    (the solve is the model's statement in docs/MODEL.md; the plant agrees to 1e-12), and
    y_ICR where the centripetal force needs it: the CoM circles the ICR, so the wheels'
    longitudinal forces must sum to m Omega^2 (x_ICR - x_C), which they do by shifting the
    centre sideways by about m Omega^2 (x_ICR - x_C)/(dSum F_x/dy) (58-94 % of y_ICR
    from 6 to 24 V; the rest balances the wheels' own longitudinal imbalance at y = 0)."""
    rows, plant = in_place_turn(U, x_C)
    _, _, _, _, vx, vy, Om = rows[-1]
    x_icr, y_icr = -vy / Om, vx / Om
    sc = load_scenario(overrides=[f"robot.com_x={x_C}"])
    Om_s, x_s, y_s, omega_s = steady_turn_solve(sc, U)
    assert x_icr == pytest.approx(x_s, rel=0.10)
    assert Om == pytest.approx(Om_s, rel=0.10)
    assert plant.snapshot().omega == pytest.approx(omega_s, rel=0.10)
    # the centripetal prediction: y = m a_x / (dSum F_x/dy0) at the solve's Omega, x0, omega
    U4 = (-U, U, -U, U)
    h = 1e-5
    dFx_dy = (_residuals(np.array([Om_s, x_s, y_s + h, *omega_s]), sc, U4)[0]
              - _residuals(np.array([Om_s, x_s, y_s - h, *omega_s]), sc, U4)[0]) / (2 * h)
    y_pred = sc.robot.mass * Om_s ** 2 * (x_s - x_C) / dFx_dy
    assert y_icr == pytest.approx(y_s, rel=0.10)
    assert 0.5 < y_pred / y_icr < 1.1
    assert abs(y_icr) < 0.025  # beside the axis by at most 22 mm (at 24 V)


def test_a_small_com_offset_no_longer_drives_a_circle() -> None:
    """x_C = -1 mm drove a 0.42 m circle at +-12 V; now A stays within a centimetre."""
    rows, _ = in_place_turn(12.0, -0.001)
    assert np.hypot(rows[:, 1], rows[:, 2]).max() < 0.01
    assert rows[-1, 6] > 1.0


def test_the_turn_centre_moves_with_the_com_offset() -> None:
    """The centre's offset from A is proportional to x_C (2-4.4 x_C from 24 to 6 V)."""
    offsets = []
    for x_C in (-0.01, -0.02):
        rows, _ = in_place_turn(12.0, x_C)
        offsets.append(-rows[-1, 5] / rows[-1, 6])
    assert offsets[1] == pytest.approx(2.0 * offsets[0], rel=0.05)
    assert 1.5 < offsets[0] / -0.01 < 5.0
