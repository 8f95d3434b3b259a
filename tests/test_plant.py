"""Whole-plant physics: rest, steady states, limits, symmetry, the implicit solve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from skidbench.bench.plant.constants import G, PlantConstants
from skidbench.bench.plant.dynamics import I0, N_DYN, OMEGA, VCX, VCY, W0, rhs
from skidbench.bench.plant.integrator import GAMMA, w_solve
from skidbench.bench.plant.loads import normal_forces, patch_radii
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import load_scenario


def run(plant: Plant, u, seconds: float, Ts: float = 0.005) -> None:
    for _ in range(int(round(seconds / Ts))):
        plant.step(u, Ts)


def test_standstill_without_voltage_stays_at_rest(scenario) -> None:
    plant = Plant(scenario)
    run(plant, [0.0] * 4, 1.0)
    s = plant.snapshot()
    assert max(abs(v) for v in (s.X, s.Y, s.psi, s.vx, s.vy, s.Omega, *s.omega)) < 1e-12


def test_straight_drive_steady_state_matches_analytic(scenario) -> None:
    """Steady straight motion: sum of driving torques = rolling resistance, EMF = U - R i."""
    U = 10.0
    plant = Plant(scenario)
    run(plant, [U] * 4, 2.0)
    s = plant.snapshot()
    p = plant.p
    # no net longitudinal force: sum eta n k_m i = f_r r m g
    assert sum(s.current) * p.torque_per_amp == pytest.approx(p.f_r * p.r * p.m * G, rel=1e-3)
    for w, i in zip(s.omega, s.current, strict=True):
        assert w == pytest.approx((U - p.R_a * i) / p.emf_per_wheel_speed, rel=1e-6)
    assert s.vx == pytest.approx(p.r * np.mean(s.omega), rel=2e-3)  # little slip
    assert abs(s.Omega) < 1e-9 and abs(s.Y) < 1e-9


def test_current_never_exceeds_limit_from_rest(scenario) -> None:
    plant = Plant(scenario)
    peak = 0.0
    for _ in range(200):
        plant.step([24.0, 24.0, -24.0, 24.0], 0.005)
        peak = max(peak, *(abs(i) for i in plant.snapshot().current))
    assert peak <= scenario.drives.I_max * 1.001
    assert peak > 0.9 * scenario.drives.I_max  # the limit was actually reached


def test_locked_wheels_brake_with_sliding_friction(scenario) -> None:
    """All wheels locked at 1 m/s: deceleration = mu(v_s) g with mu from the sliding speed."""
    p = PlantConstants.from_scenario(scenario)
    y = [0.0] * len(Plant(scenario).y)
    y[VCX] = 1.0
    Fz = normal_forces(p, 0.0, 0.0)
    dy, c = rhs(p, y, [0.0] * 4, Fz, patch_radii(p, Fz))
    mu = max(p.mu_s[0] * (1 - p.eps_r * 1.0), p.mu_k[0])
    assert all(lam == -1.0 for lam in c.lam)
    assert dy[VCX] == pytest.approx(-mu * G)
    assert all(dy[W0 + j] > 0 for j in range(4))  # friction spins the wheels up


def test_wheel_on_ice_spins_while_others_grip() -> None:
    # a gentle current limit keeps the acceleration (and the front load transfer) moderate
    sc = load_scenario(overrides=["ground.mu_s=[0.1,0.9,0.9,0.9]",
                                  "ground.mu_k=[0.05,0.7,0.7,0.7]", "drives.I_max=4"])
    plant = Plant(sc)
    run(plant, [24.0] * 4, 0.1)  # still accelerating
    s = plant.snapshot()
    assert s.lam[0] > 5 * max(abs(x) for x in s.lam[1:])
    assert abs(s.Fx[0]) <= 0.1 * s.Fz[0] * 1.001  # ice cannot carry more than mu_s Fz


def test_lifted_wheels_reach_no_load_speed(scenario) -> None:
    """Robot on a stand (no ground contact): omega -> U/(k_e n), first order with tau_m."""

    class OnStand(Plant):
        def _loads(self):
            return [0.0] * 4, [0.0] * 4

    U = 3.0  # below R_a I_max: the current limiter stays out of the way
    plant = OnStand(scenario)
    p = plant.p
    tau_m = p.R_a * p.I_w / (p.emf_per_wheel_speed * p.torque_per_amp)
    w_ss = U / p.emf_per_wheel_speed
    run(plant, [U] * 4, tau_m, Ts=tau_m / 200)
    w_tau = plant.snapshot().omega[0]
    assert w_tau == pytest.approx(w_ss * (1 - math.exp(-1)), rel=0.02)
    run(plant, [U] * 4, 12 * tau_m, Ts=tau_m / 20)
    s = plant.snapshot()
    assert all(w == pytest.approx(w_ss, rel=1e-4) for w in s.omega)
    assert all(abs(i) < 1e-3 for i in s.current)
    assert s.vx == 0.0


def test_in_place_turn_slip_follows_the_sliding_velocity() -> None:
    """Symmetric robot, +-U: it turns about A; each wheel's (lambda, tan alpha) points
    against its sliding velocity (both over the same speed |r w|, docs/MODEL_NOTES.md)."""
    sc = load_scenario(overrides=["robot.com_x=0.0"])
    plant = Plant(sc)
    run(plant, [-8.0, 8.0, -8.0, 8.0], 1.5)
    s = plant.snapshot()
    p = plant.p
    assert s.Omega > 0.3
    assert abs(s.vx) < 1e-9 and abs(s.vy) < 1e-9  # symmetric robot turns about A
    for j in range(4):
        v_ix, v_iy = -s.Omega * p.wheel_y[j], s.Omega * p.wheel_x[j]
        r_w = p.r * s.omega[j]
        assert abs(r_w) > abs(v_ix)  # the wheels spin faster than their centres travel
        tan_a = math.tan(s.alpha[j])
        assert tan_a == pytest.approx(-v_iy / abs(r_w), rel=1e-9)
        assert s.lam[j] == pytest.approx((r_w - v_ix) / abs(r_w), rel=1e-9)
        # (lambda, tan alpha) is -(s_x, s_y)/|r w|: parallel to the sliding velocity
        s_x, s_y = v_ix - r_w, v_iy
        assert s.lam[j] * s_y - tan_a * s_x == pytest.approx(0.0, abs=1e-12)
        assert s.lam[j] * s_x + tan_a * s_y < 0
        assert abs(s.alpha[j]) < math.atan(p.L / p.W)  # the kinematic angle of v_i


def test_left_and_right_turns_mirror(scenario) -> None:
    from skidbench.bench.simulate import run_direct

    left = run_direct(load_scenario(overrides=["motion.R_t=1.5"]), "A").recorder.arrays()
    right = run_direct(load_scenario(overrides=["motion.R_t=-1.5"]), "A").recorder.arrays()
    np.testing.assert_allclose(left["X"], right["X"], atol=1e-9)
    np.testing.assert_allclose(left["Y"], -right["Y"], atol=1e-9)
    np.testing.assert_allclose(left["psi"], -right["psi"], atol=1e-9)
    for a, b in (("omega1", "omega2"), ("omega3", "omega4"), ("Fz1", "Fz2"), ("i3", "i4")):
        np.testing.assert_allclose(left[a], right[b], atol=1e-7)
    assert np.max(np.abs(left["Y"])) > 1.0  # the manoeuvre really turned


def test_structured_solve_equals_dense_solve(scenario) -> None:
    """w_solve eliminates per wheel; compare with numpy on the explicit matrix."""
    p = PlantConstants.from_scenario(scenario)
    plant = Plant(scenario)
    run(plant, [6.0, 14.0, 5.0, 15.0], 0.4)
    y = plant.y
    Fz = normal_forces(p, 0.3, 0.2)
    rho = patch_radii(p, Fz)
    _, c = rhs(p, y, [6.0, 14.0, 5.0, 15.0], Fz, rho)
    g = GAMMA * 0.001
    A = np.zeros((N_DYN, N_DYN))
    from skidbench.bench.plant.dynamics import rolling_slope, spin_torque_slope

    for j in range(4):
        cx, cy, dx, dy = c.cx[j], c.cy[j], p.dx[j], p.dy[j]
        wj, ij = W0 + j, I0 + j
        A[VCX, VCX] -= cx / p.m
        A[VCX, OMEGA] += cx * dy / p.m
        A[VCX, wj] += cx * p.r / p.m
        A[VCY, VCY] -= cy / p.m
        A[VCY, OMEGA] -= cy * dx / p.m
        A[OMEGA, VCX] += dy * cx / p.I_z
        A[OMEGA, VCY] -= dx * cy / p.I_z
        A[OMEGA, OMEGA] -= (dx * dx * cy + dy * dy * cx) / p.I_z
        A[OMEGA, wj] -= dy * cx * p.r / p.I_z
        A[wj, wj] = -(p.r**2 * cx + rolling_slope(p, Fz[j], y[wj]) + c.gear_damping[j]) / p.I_w
        A[wj, ij] = c.dM_di[j] / p.I_w  # the directional gear's slope
        A[wj, VCX] = p.r * cx / p.I_w
        A[wj, OMEGA] = -p.r * cx * dy / p.I_w
        A[ij, ij] = -p.R_a / p.L_a
        A[ij, wj] = 0.0 if c.current_limited[j] else -p.emf_per_wheel_speed / p.L_a
    spin = spin_torque_slope(p, Fz, rho, y[OMEGA])
    A[OMEGA, OMEGA] -= spin / p.I_z
    rng = np.random.default_rng(3)
    b = rng.normal(size=len(y)).tolist()
    k = w_solve(p, c, Fz, y[W0:W0 + 4], spin, g, b)
    dense = np.linalg.solve(np.eye(N_DYN) - g * A, np.array(b[:N_DYN]))
    np.testing.assert_allclose(k[:N_DYN], dense, rtol=1e-10, atol=1e-12)
    assert k[N_DYN:] == b[N_DYN:]  # identity rows for pose and quadratures


def test_second_order_convergence(scenario) -> None:
    """Halving the step cuts the error about four times (ROS2 is second order)."""
    u = [6.0, 14.0, 5.0, 15.0]

    def final(substeps: int) -> np.ndarray:
        sc = load_scenario(overrides=[f"sim.substeps={substeps}"])
        plant = Plant(sc)
        plant.set_wheel_speeds([4.0] * 4, vx=0.5)
        run(plant, u, 0.5)
        return np.array(plant.y[:W0 + 4])

    ref = final(64)
    e1 = np.linalg.norm(final(2) - ref)
    e2 = np.linalg.norm(final(4) - ref)
    assert 2.8 < e1 / e2 < 6.0
    assert VCY < W0  # indices sanity


def test_platform_equations_in_a_rotating_frame(scenario) -> None:
    """No tyre forces: dv_Cx/dt = +Omega v_Cy, dv_Cy/dt = -Omega v_Cx.

    (docs/MODEL.md, Newton-Euler.)
    """
    p = PlantConstants.from_scenario(scenario)
    y = [0.0] * len(Plant(scenario).y)
    y[VCX], y[VCY], y[OMEGA] = 1.0, 0.5, 2.0
    dy, _ = rhs(p, y, [0.0] * 4, [0.0] * 4, [0.0] * 4)  # lifted: no ground forces
    assert dy[VCX] == pytest.approx(2.0 * 0.5)
    assert dy[VCY] == pytest.approx(-2.0 * 1.0)
    assert dy[OMEGA] == 0.0


def test_steady_turn_force_balance() -> None:
    """In a steady turn the tyres supply the centripetal force m Omega v_C."""
    sc = load_scenario(overrides=["robot.com_x=0.0"])
    plant = Plant(sc)
    run(plant, [8.0, 14.0, 8.0, 14.0], 3.0)
    s = plant.snapshot()
    p = plant.p
    assert s.Omega > 0.1
    v_cx = s.vx  # com at A: v_C = v_A
    assert sum(s.Fy) == pytest.approx(p.m * s.Omega * v_cx, rel=0.02)
    assert abs(sum(s.Fx) + p.m * s.Omega * s.vy) < 0.02 * p.m * abs(s.Omega * v_cx)


def test_inlined_tyre_code_matches_the_tyre_functions(scenario) -> None:
    """rhs calls the tyre functions and the current limiter; its contact record must agree."""
    from skidbench.bench.plant.dynamics import applied_voltage
    from skidbench.bench.plant.tyre import dugoff, friction, slip_angle_tan, slip_ratio

    p = PlantConstants.from_scenario(scenario)
    rng = np.random.default_rng(7)
    Fz = normal_forces(p, 0.0, 0.0)
    rho = patch_radii(p, Fz)
    for _ in range(300):
        y = [0.0] * len(Plant(scenario).y)
        y[VCX], y[VCY], y[OMEGA] = rng.normal(0, 1, 3)
        for j in range(4):
            y[W0 + j] = rng.normal(0, 8)
            y[I0 + j] = rng.normal(0, 5)
        u = list(rng.uniform(-30, 30, 4))
        _, c = rhs(p, y, u, Fz, rho)
        for j in range(4):
            vjx = y[VCX] - y[OMEGA] * p.dy[j]
            vjy = y[VCY] + y[OMEGA] * p.dx[j]
            rw = p.r * y[W0 + j]
            lam = slip_ratio(vjx, rw, p.v_eps)
            ta = slip_angle_tan(vjx, vjy, rw, p.v_eps)
            mu = friction(p.mu_s[j], p.mu_k[j], p.eps_r, math.hypot(vjx - rw, vjy))
            assert c.lam[j] == pytest.approx(lam, abs=1e-12)
            assert c.tan_alpha[j] == pytest.approx(ta, abs=1e-12)
            assert (c.Fx[j], c.Fy[j]) == pytest.approx(
                tuple(dugoff(lam, ta, mu, Fz[j], p.C_s, p.C_alpha)), abs=1e-9)
            assert c.u[j] == pytest.approx(applied_voltage(p, u[j], y[W0 + j]), abs=1e-12)


def test_snapshot_fields_read_their_observation_slots() -> None:
    """PlantSnapshot.from_observation (positional, for speed) puts every value in its field."""
    from skidbench.bench.plant.observe import N_OBSERVATION, OBSERVATION
    from skidbench.bench.plant.plant import PlantSnapshot

    s = PlantSnapshot.from_observation([float(i) for i in range(N_OBSERVATION)])
    wheels = {"omega": "omega", "current": "i", "u": "u", "Fz": "Fz", "Fx": "Fx", "Fy": "Fy",
              "sx": "sx", "lam": "lam", "alpha": "alpha", "torque": "M", "power": "P",
              "energy": "E", "theta": "theta"}
    for field in ("t", "X", "Y", "psi", "vx", "vy", "Omega", "ax", "ay", "Omega_dot"):
        assert getattr(s, field) == OBSERVATION.index(field), field
    for field, column in wheels.items():
        assert getattr(s, field) == tuple(float(OBSERVATION.index(f"{column}{j}"))
                                          for j in range(1, 5)), field
