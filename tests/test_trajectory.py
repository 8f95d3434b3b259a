"""Desired motion of paper section 5.2 (controllers.trajectory)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from skidbench.controllers.config import MotionSpec
from skidbench.controllers.trajectory import (
    DesiredSample,
    DesiredTrajectory,
    TrajectoryError,
    desired_trajectory,
)

SPEC = MotionSpec(L1=2.0, L2=2.0, R_t=1.5, phi=math.pi / 2, v_d=0.6, a_max=1.0, eps_max=2.0)


@pytest.fixture(scope="module")
def traj() -> DesiredTrajectory:
    return DesiredTrajectory(SPEC)


def _breaks(tr: DesiredTrajectory) -> list[float]:
    """Phase boundaries plus the ends of the two turn ramps (kinks of v and Omega)."""
    pts = {t for _, a, b in tr.phases() for t in (a, b)}
    t0, t3 = next((a, b) for n, a, b in tr.phases() if n == "turn")
    return sorted(pts | {t0 + tr.ramp_time, t3 - tr.ramp_time})


def test_trapezoid_times_and_levels(traj: DesiredTrajectory) -> None:
    t_acc = SPEC.v_d / SPEC.a_max
    phases = {name: (a, b) for name, a, b in traj.phases()}
    assert set(phases) == {"accelerate", "cruise", "turn", "brake"}
    assert phases["accelerate"] == pytest.approx((0.0, t_acc), abs=1e-12)
    assert phases["brake"][1] - phases["brake"][0] == pytest.approx(t_acc, abs=1e-12)
    assert phases["brake"][1] == pytest.approx(traj.duration, abs=1e-12)
    assert traj.sample(0.3).v_x == pytest.approx(0.3 * SPEC.a_max, abs=1e-12)
    assert traj.sample(0.3).a_x == pytest.approx(SPEC.a_max)
    assert traj.sample(2.0).v_x == pytest.approx(SPEC.v_d)
    assert traj.sample(2.0).a_x == 0.0
    assert traj.sample(traj.duration - 0.1).v_x == pytest.approx(0.1 * SPEC.a_max, abs=1e-12)
    assert traj.sample(traj.duration - 0.1).a_x == pytest.approx(-SPEC.a_max)
    # turn sits inside cruise
    assert phases["cruise"][0] <= phases["turn"][0] < phases["turn"][1] <= phases["cruise"][1]


def test_path_length_by_integration(traj: DesiredTrajectory) -> None:
    expected = SPEC.L1 + abs(SPEC.R_t) * SPEC.phi + SPEC.L2
    length, _ = quad(
        lambda t: traj.sample(t).v_x, 0.0, traj.duration, points=_breaks(traj), limit=200
    )
    assert length == pytest.approx(expected, abs=1e-6)
    assert float(traj.distance(np.array([traj.duration + 5.0]))[0]) == pytest.approx(
        expected, abs=1e-9
    )


def test_total_heading_and_peak_rate(traj: DesiredTrajectory) -> None:
    heading, _ = quad(
        lambda t: traj.sample(t).Omega, 0.0, traj.duration, points=_breaks(traj), limit=200
    )
    assert heading == pytest.approx(SPEC.phi, abs=1e-9)
    assert traj.sample(traj.duration).psi == pytest.approx(SPEC.phi, abs=1e-12)
    ts = np.linspace(0.0, traj.duration, 200_001)
    _, omega = traj.velocity(ts)
    assert omega.max() == pytest.approx(SPEC.v_d / SPEC.R_t, abs=1e-12)
    assert omega.min() == 0.0
    t_turn = next((a + b) / 2 for n, a, b in traj.phases() if n == "turn")
    assert traj.sample(t_turn).Omega == pytest.approx(SPEC.v_d / SPEC.R_t)


def test_v_and_omega_continuous_and_derivatives_consistent(traj: DesiredTrajectory) -> None:
    dt = 1e-5
    ts = np.arange(-0.5, traj.duration + 0.5, dt)
    v, omega = traj.velocity(ts)
    assert np.abs(np.diff(v)).max() <= SPEC.a_max * dt * (1 + 1e-6)
    assert np.abs(np.diff(omega)).max() <= SPEC.eps_max * dt * (1 + 1e-6)
    # a_x and eps equal the central differences away from the breakpoints
    breaks = np.array(_breaks(traj))
    for t in np.linspace(0.01, traj.duration - 0.01, 397):
        if np.min(np.abs(breaks - t)) < 1e-3:
            continue
        h = 1e-6
        s, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
        assert s.a_x == pytest.approx((sp.v_x - sm.v_x) / (2 * h), abs=1e-6)
        assert s.eps == pytest.approx((sp.Omega - sm.Omega) / (2 * h), abs=1e-6)


def test_turn_centred_on_nominal_arc(traj: DesiredTrajectory) -> None:
    t0, t3 = next((a, b) for n, a, b in traj.phases() if n == "turn")
    t_ramp = abs(SPEC.v_d / SPEC.R_t) / SPEC.eps_max
    assert traj.ramp_time == pytest.approx(t_ramp)
    s = traj.distance(np.array([t0 + t_ramp / 2, t3 - t_ramp / 2]))
    assert s[0] == pytest.approx(SPEC.L1, abs=1e-12)
    assert s[1] == pytest.approx(SPEC.L1 + abs(SPEC.R_t) * SPEC.phi, abs=1e-12)


def test_end_point_close_to_corner_geometry(traj: DesiredTrajectory) -> None:
    R, phi = SPEC.R_t, SPEC.phi
    x_ideal = SPEC.L1 + R * math.sin(phi) + SPEC.L2 * math.cos(phi)
    y_ideal = R * (1 - math.cos(phi)) + SPEC.L2 * math.sin(phi)
    end = traj.sample(traj.duration)
    assert end.psi == pytest.approx(phi, abs=1e-12)
    # the ramps turn the corner slightly differently from the ideal arc: millimetres
    assert math.hypot(end.X - x_ideal, end.Y - y_ideal) < 5e-3
    # ... but a clearly different geometry would be caught
    assert math.hypot(end.X - (x_ideal + 0.05), end.Y - y_ideal) > 0.04


def test_pose_against_independent_integration(traj: DesiredTrajectory) -> None:
    def rhs(t: float, z: np.ndarray) -> list[float]:
        s = traj.sample(t)
        return [s.v_x * math.cos(z[2]), s.v_x * math.sin(z[2]), s.Omega]

    # sample times deliberately off the 1 ms grid
    t_eval = np.concatenate((np.arange(0.0, traj.duration, 0.0137), [traj.duration]))
    sol = solve_ivp(
        rhs,
        (0.0, traj.duration),
        [0.0, 0.0, 0.0],
        method="DOP853",
        t_eval=t_eval,
        rtol=1e-12,
        atol=1e-12,
        max_step=0.01,
    )
    assert sol.success
    X, Y, psi = traj.path(t_eval)
    assert np.abs(X - sol.y[0]).max() < 1e-6
    assert np.abs(Y - sol.y[1]).max() < 1e-6
    assert np.abs(psi - sol.y[2]).max() < 1e-8
    # the scalar path agrees with the vectorised one
    for k in range(0, len(t_eval), 37):
        s = traj.sample(float(t_eval[k]))
        assert (s.X, s.Y, s.psi) == pytest.approx((X[k], Y[k], psi[k]), abs=1e-12)


def test_left_turn_mirrors_right_turn(traj: DesiredTrajectory) -> None:
    right = DesiredTrajectory(dataclasses.replace(SPEC, R_t=-SPEC.R_t))
    assert right.duration == pytest.approx(traj.duration)
    ts = np.linspace(0.0, traj.duration + 1.0, 1001)
    XL, YL, PL = traj.path(ts)
    XR, YR, PR = right.path(ts)
    np.testing.assert_allclose(XR, XL, atol=1e-12)
    np.testing.assert_allclose(YR, -YL, atol=1e-12)
    np.testing.assert_allclose(PR, -PL, atol=1e-12)
    assert right.sample(traj.duration).Y < -3.0
    assert right.turn_rate == pytest.approx(-SPEC.v_d / SPEC.R_t)


def test_clamped_outside_the_motion(traj: DesiredTrajectory) -> None:
    before = traj.sample(-1.0)
    assert isinstance(before, DesiredSample)
    assert (before.v_x, before.Omega, before.a_x, before.eps) == (0.0, 0.0, 0.0, 0.0)
    assert (before.X, before.Y, before.psi) == (0.0, 0.0, 0.0)
    end, later = traj.sample(traj.duration), traj.sample(traj.duration + 10.0)
    assert (later.v_x, later.Omega, later.a_x, later.eps, later.v_y) == (0, 0, 0, 0, 0)
    assert (later.X, later.Y, later.psi) == (end.X, end.Y, end.psi)
    assert later.X > 3.0


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"v_d": 0.0}, ["v_d"]),
        ({"a_max": -1.0}, ["a_max"]),
        ({"eps_max": 0.0}, ["eps_max"]),
        ({"phi": 0.0}, ["phi"]),
        ({"phi": -1.0}, ["phi"]),
        ({"R_t": 0.0}, ["R_t"]),
        ({"v_d": math.nan}, ["v_d"]),
        ({"L1": 0.1}, ["L1", "acceleration"]),
        ({"L2": 0.1}, ["L2", "braking"]),
        ({"L1": 0.2}, ["L1", "ramp", "cruise"]),  # 0.18 m accel + 0.06 m half ramp
        ({"L2": 0.2}, ["L2", "ramp", "cruise"]),
        ({"phi": 0.05}, ["phi", "ramps"]),  # needs 0.4 rad/s * 0.2 s = 0.08 rad
    ],
)
def test_infeasible_specs_raise(change: dict[str, float], words: list[str]) -> None:
    with pytest.raises(TrajectoryError) as info:
        DesiredTrajectory(dataclasses.replace(SPEC, **change))
    assert isinstance(info.value, ValueError)
    for word in words:
        assert word in str(info.value)


def test_boundary_specs_are_feasible() -> None:
    tight = dataclasses.replace(SPEC, L1=0.24, L2=0.24, phi=0.08)  # triangle turn, no hold
    tr = DesiredTrajectory(tight)
    phases = {n: (a, b) for n, a, b in tr.phases()}
    assert phases["turn"][0] == pytest.approx(phases["cruise"][0], abs=1e-9)
    assert phases["turn"][1] == pytest.approx(phases["cruise"][1], abs=1e-9)
    assert tr.sample(tr.duration).psi == pytest.approx(0.08, abs=1e-12)
    assert tr.distance(np.array([tr.duration]))[0] == pytest.approx(0.48 + 1.5 * 0.08, abs=1e-12)


def test_desired_trajectory_is_built_once_per_spec() -> None:
    """Equal specs share one trajectory object, the same as one built afresh."""
    spec = MotionSpec(L1=1.5, L2=1.2, R_t=1.0, phi=1.2, v_d=0.5, a_max=1.0, eps_max=4.0)
    shared = desired_trajectory(spec)
    assert desired_trajectory(dataclasses.replace(spec)) is shared
    fresh = DesiredTrajectory(spec)
    for t in np.linspace(-0.5, fresh.duration + 0.5, 97).tolist():
        assert shared.sample(t) == fresh.sample(t)
    other = desired_trajectory(dataclasses.replace(spec, R_t=-1.0))
    assert other is not shared and other.turn_rate == -shared.turn_rate


def test_memoised_samples_are_the_evaluated_floats(monkeypatch: pytest.MonkeyPatch) -> None:
    """``sample`` gives what ``evaluate`` computes afresh, bit for bit, first call or not;
    -0.0 and NaN keep their own sample; the memo stops growing at its bound."""
    import skidbench.controllers.trajectory as trajectory_module

    monkeypatch.setattr(trajectory_module, "SAMPLE_MEMO_SIZE", 300)
    tr = DesiredTrajectory(SPEC)
    times = [k * 0.005 for k in range(-3, 500)] + [-0.0, math.nan, tr.duration + 1.0]
    for _ in range(2):  # the first pass fills the memo, the second reads it
        for t in times:
            assert repr(tuple(tr.sample(t))) == repr(tuple(tr.evaluate(t)))
    assert repr(tr.sample(-0.0).t) == "-0.0"
    assert len(tr._samples) == 300


@pytest.mark.parametrize("R_t", [1.5, -1.5])
def test_scalar_laws_are_the_vectorised_ones(R_t: float) -> None:
    """The per-sample scalar laws give the vectorised laws' floats (as numbers: a zero may
    differ in sign) on and next to every phase boundary and inside every phase."""
    tr = DesiredTrajectory(dataclasses.replace(SPEC, R_t=R_t))
    edges = [*_breaks(tr), tr.duration]
    ts = sorted({x for b in edges for x in (math.nextafter(b, -math.inf), b,
                                             math.nextafter(b, math.inf))}
                | set(np.linspace(-0.5, tr.duration + 0.5, 401).tolist()))
    vel, acc, _ = tr._lin(np.array(ts))
    omega, deps, psi = tr._ang(np.array(ts))
    for j, t in enumerate(ts):
        assert tr._lin_s(t) == (vel[j], acc[j]), t
        assert tr._ang_s(t) == (omega[j], deps[j], psi[j]), t
