"""Kinematics, inverse drive model, PID and the ideal estimator (robot-side pieces)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from skidbench.controllers.config import DriveModel, Gains, Geometry
from skidbench.controllers.drive_model import InverseDriveModel, static_gain
from skidbench.controllers.estimator import (
    Estimator,
    IdealEstimator,
    PlatformEstimate,
    SensorSample,
)
from skidbench.controllers.kinematics import (
    forward_kinematics,
    inverse_kinematics,
    slip_velocities,
    wheel_centre_velocity_x,
)
from skidbench.controllers.pid import PID

GEO = Geometry(L=0.45, W=0.50, r=0.125)
DRIVE = DriveModel(
    R_a=0.316, L_a=0.08e-3, k_m=0.0302, k_e=0.0302, n=81.4, eta=0.75, U_max=24.0, I_max=12.0
)
TS = 0.005


# ------------------------------------------------------------------ kinematics
def test_inverse_kinematics_numbers() -> None:
    # left wheels y = +0.25: v_ix = 1 - 0.5*0.25 = 0.875; right: 1.125
    assert wheel_centre_velocity_x(1.0, 0.5, GEO) == pytest.approx((0.875, 1.125, 0.875, 1.125))
    assert inverse_kinematics(1.0, 0.5, GEO) == pytest.approx((7.0, 9.0, 7.0, 9.0))
    # in-place left turn: left wheels backwards, right forwards
    w = inverse_kinematics(0.0, 1.0, GEO)
    assert w[0] < 0 < w[1] and w[2] < 0 < w[3]


@pytest.mark.parametrize(("v", "omega"), [(0.6, 0.4), (-0.3, 1.2), (0.0, -2.0), (1.0, 0.0)])
def test_inverse_forward_round_trip(v: float, omega: float) -> None:
    assert forward_kinematics(inverse_kinematics(v, omega, GEO), GEO) == pytest.approx(
        (v, omega), abs=1e-12
    )


def test_forward_kinematics_uses_side_means() -> None:
    # left side mean 8, right side mean 10, front/rear different
    v, omega = forward_kinematics((6.0, 11.0, 10.0, 9.0), GEO)
    assert v == pytest.approx(0.125 * (8 + 10) / 2)
    assert omega == pytest.approx(0.125 * (10 - 8) / 0.50)


def test_slip_velocities() -> None:
    ideal = inverse_kinematics(0.6, 0.4, GEO)
    assert slip_velocities(0.6, 0.4, ideal, GEO) == pytest.approx((0, 0, 0, 0), abs=1e-12)
    spun = (ideal[0] + 2.0, ideal[1], ideal[2], ideal[3] - 1.0)
    s = slip_velocities(0.6, 0.4, spun, GEO)
    # the spinning driven wheel slips backwards (s < 0), the slow one forwards
    assert s == pytest.approx((-0.25, 0.0, 0.0, 0.125), abs=1e-12)
    with pytest.raises(ValueError):
        slip_velocities(0.6, 0.4, (1.0, 2.0, 3.0), GEO)


# --------------------------------------------------------- inverse drive model
def test_static_gain() -> None:
    assert static_gain(DRIVE) == pytest.approx(0.75 * 81.4 * 0.0302 / 0.316)


def test_inverse_drive_model_static_and_inductive() -> None:
    model = InverseDriveModel(DRIVE, TS)
    k_t = 0.75 * 81.4 * 0.0302
    M1, w1 = 5.0, 3.0
    u1 = model.voltage(M1, w1)
    # first call: no derivative
    assert u1 == pytest.approx(0.316 * M1 / k_t + 0.0302 * 81.4 * w1, rel=1e-12)
    M2, w2 = 8.0, 3.5
    cmd = model.command(M2, w2)
    di = (M2 - M1) / k_t / TS
    assert cmd.di_dt == pytest.approx(di)
    assert cmd.u == pytest.approx(0.316 * M2 / k_t + 0.08e-3 * di + 0.0302 * 81.4 * w2, rel=1e-12)
    assert cmd.saturation == 0 and not cmd.current_limited
    model.reset()
    assert model.voltage(M2, w2) == pytest.approx(0.316 * M2 / k_t + 0.0302 * 81.4 * w2)


def test_inverse_drive_model_limits() -> None:
    model = InverseDriveModel(DRIVE, TS)
    cmd = model.command(100.0, 0.0)  # asks for 54 A
    assert cmd.current_limited and cmd.i_d == pytest.approx(12.0)
    assert cmd.u == pytest.approx(0.316 * 12.0)  # 3.8 V: the current clip binds, not U_max
    cmd = model.command(-100.0, -9.5)  # back-EMF -23.4 V plus -R*I_max
    assert cmd.i_d == pytest.approx(-12.0)
    assert cmd.u == -24.0 and cmd.saturation == -1 and cmd.u_unsat < -24.0


# ------------------------------------------------------------------------ PID
def test_pid_forward_euler_and_derivative() -> None:
    pid = PID(Gains(K_P=5.0, K_I=50.0, K_D=0.1), TS, out_limit=100.0)
    errors = [1.0, 0.5, -0.2, 0.3]
    integral = 0.0
    prev = None
    for e in errors:
        de = 0.0 if prev is None else (e - prev) / TS
        out, sat = pid.step(e)
        assert out == pytest.approx(5.0 * e + 50.0 * integral + 0.1 * de)
        assert not sat
        integral += e * TS
        prev = e
    pid.reset()
    assert pid.step(1.0).output == pytest.approx(5.0)


def test_pid_anti_windup_stops_and_recovers() -> None:
    gains = Gains(K_P=5.0, K_I=50.0)
    pid = PID(gains, TS, out_limit=24.0)
    free = PID(gains, TS)  # no limit: winds up
    for _ in range(400):  # 2 s of a large error: P alone gives 25 V > 24 V
        out, sat = pid.step(5.0)
        free.step(5.0)
        assert sat and out == 24.0
    assert pid.integral == pytest.approx(0.0)  # never integrated while saturated outward
    assert free.integral == pytest.approx(10.0)
    # error reverses: the clamped PID leaves saturation at once, the wound-up one does not
    out, sat = pid.step(-1.0)
    assert not sat and out == pytest.approx(-5.0)
    assert free.step(-1.0).output > 400


def test_pid_step_signed_equals_propose_then_commit() -> None:
    """The fused per-cycle step does what propose + commit do, bit for bit (clamps, NaN)."""
    rng = np.random.default_rng(7)
    gains = Gains(K_P=3.0, K_I=40.0, K_D=0.02)

    def state(pid: PID) -> list[str]:  # repr: NaN equals NaN, 0.0 differs from -0.0
        return [repr(x) for x in (pid.integral, pid._e_prev, pid.last_unclamped)]

    for limit in (2.0, math.inf):
        fused, split = PID(gains, TS, out_limit=limit), PID(gains, TS, out_limit=limit)
        errors = [*rng.normal(0.0, 0.5, 400), math.nan, 0.1, *rng.normal(0.0, 0.05, 50)]
        signs = set()
        for e in errors:
            raw, out, sign = split.propose(e)
            split.last_unclamped = raw
            split.commit(e, sign)
            got = fused.step_signed(e)
            assert repr(got) == repr((out, sign))
            assert state(fused) == state(split)
            signs.add(sign)
        assert signs == ({-1, 0, 1} if limit < math.inf else {0})


def test_pid_integrates_against_saturation() -> None:
    pid = PID(Gains(K_P=0.0, K_I=100.0), TS, out_limit=1.0)
    pid.integral = 0.05  # output 5 -> saturated high
    _, sat = pid.step(-0.1)
    assert sat
    assert pid.integral == pytest.approx(0.05 - 0.1 * TS)  # pulls back: integrated
    _, sat = pid.step(0.1)
    assert pid.integral == pytest.approx(0.05 - 0.1 * TS)  # pushes out: held


# ----------------------------------------------------------------- estimator
def test_ideal_estimator_passes_reference_and_holds() -> None:
    est = IdealEstimator()
    assert isinstance(est, Estimator)
    w = (1.0, 2.0, 3.0, 4.0)
    e = est.update(SensorSample(t=0.0, omega=w))
    assert (e.v_x, e.v_y, e.Omega) == (0.0, 0.0, 0.0) and est.missing == 1
    assert math.isnan(e.X)
    e = est.update(
        SensorSample(
            t=0.005, omega=w, reference_velocity=(0.5, 0.01, 0.2), reference_pose=(1, 2, 3)
        )
    )
    assert (e.v_x, e.v_y, e.Omega, e.X, e.Y, e.psi) == (0.5, 0.01, 0.2, 1.0, 2.0, 3.0)
    e = est.update(SensorSample(t=0.010, omega=w))
    assert (e.v_x, e.v_y, e.Omega) == (0.5, 0.01, 0.2) and est.missing == 2
    est.reset()
    assert est.missing == 0
    assert est.update(SensorSample(t=0.0, omega=w)).v_x == 0.0


def test_platform_estimate_equality_ignores_covariance() -> None:
    a = PlatformEstimate(1.0, 0.0, 0.1, cov=np.eye(3))
    b = PlatformEstimate(1.0, 0.0, 0.1, cov=2 * np.eye(3))
    assert a == b
    assert a != PlatformEstimate(1.0, 0.0, 0.2)
