"""The shared wheel law of controllers A-D (controllers.wheel_law)."""

from __future__ import annotations

import ast
import itertools
import math
from pathlib import Path

import pytest
from skidbench.controllers.config import ControlConfig, DriveModel, Gains, Geometry
from skidbench.controllers.drive_model import (
    GEAR_BAND,
    InverseDriveModel,
    gear_efficiency,
    static_gain,
)
from skidbench.controllers.estimator import PlatformEstimate
from skidbench.controllers.kinematics import inverse_kinematics
from skidbench.controllers.wheel_law import (
    VARIANTS,
    ControlOutput,
    Variant,
    WheelController,
    variant,
)

GEO = Geometry(L=0.45, W=0.50, r=0.125)
DRIVE = DriveModel(
    R_a=0.316, L_a=0.08e-3, k_m=0.0302, k_e=0.0302, n=81.4, eta=0.75, U_max=24.0, I_max=12.0
)
TS = 0.005
CTRL = ControlConfig(Ts=TS, gains=Gains(K_P=5.0, K_I=50.0, K_D=0.0))
KEN = 0.0302 * 81.4  # back-EMF per wheel rad/s


def make(letter: str) -> WheelController:
    return WheelController(variant(letter), GEO, DRIVE, CTRL)


def history(n: int = 60) -> list[tuple[float, float, tuple[float, ...]]]:
    """Desired (v, Omega) and measured wheel speeds lagging a slow turn; no saturation."""
    out = []
    for k in range(n):
        t = k * TS
        v, om = 0.3 + 0.5 * t, 0.4 * math.sin(3 * t)
        ideal = inverse_kinematics(v, om, GEO)
        meas = tuple(w * (0.98 + 0.01 * math.cos(7 * t + i)) for i, w in enumerate(ideal))
        out.append((v, om, meas))
    return out


def test_variants() -> None:
    assert {k: (v.slip_compensation, v.drive_model) for k, v in VARIANTS.items()} == {
        "A": (False, False),
        "B": (True, False),
        "C": (False, True),
        "D": (True, True),
    }
    assert variant("d") == Variant("D", True, True)
    with pytest.raises(ValueError, match=r"unknown controller 'X' \(choose A, B, C or D\)"):
        variant("X")


def test_a_is_a_pi_on_wheel_speed() -> None:
    ctrl = make("A")
    integral = [0.0] * 4
    for v, om, meas in history():
        out = ctrl.step(v, om, meas, None)
        assert isinstance(out, ControlOutput)
        wd = inverse_kinematics(v, om, GEO)
        for i in range(4):
            e = wd[i] - meas[i]
            assert out.omega_d[i] == pytest.approx(wd[i])
            assert out.error[i] == pytest.approx(e)
            assert out.u[i] == pytest.approx(5.0 * e + 50.0 * integral[i], rel=1e-12)
            integral[i] += e * TS
        assert out.slip_hat == (0.0, 0.0, 0.0, 0.0)
        assert not any(out.saturated)
    ctrl.reset()
    v, om, meas = history()[0]
    e0 = inverse_kinematics(v, om, GEO)[0] - meas[0]
    assert ctrl.step(v, om, meas, None).u[0] == pytest.approx(5.0 * e0)


def test_c_equals_a_plus_drive_feed_forward() -> None:
    """While the motors drive the wheels (M_d omega > 0 here), C's voltage is A's plus the
    model's feed-forward, to the model's gear efficiency (eta outside its switching band)."""
    a, c = make("A"), make("C")
    k = static_gain(DRIVE)
    assert math.isclose(c.gains.K_P, 5.0 * k, rel_tol=1e-12)
    assert math.isclose(c.gains.K_I, 50.0 * k, rel_tol=1e-12)
    assert c.gains.K_D == 0.0
    assert a.gains == CTRL.gains
    u_a_prev = None
    for v, om, meas in history():
        oa, oc = a.step(v, om, meas, None), c.step(v, om, meas, None)
        assert oc.error == pytest.approx(oa.error)
        assert not any(oc.saturated)
        for i in range(4):
            # i_d = M_d/(e n k_m) = (eta/e) u_A/R_a, so L di/dt = L (u_A - u_A_prev)/(R_a Ts)
            assert oc.torque_d[i] * meas[i] > 0  # motoring
            scale = DRIVE.eta / gear_efficiency(DRIVE.eta, oc.torque_d[i] * meas[i])
            assert scale == pytest.approx(1.0, abs=1e-3)
            u_r = oa.u[i] * scale
            di = 0.0 if u_a_prev is None else (u_r - u_a_prev[i]) / (DRIVE.R_a * TS)
            ff = KEN * meas[i] + DRIVE.L_a * di
            assert oc.u[i] - u_r == pytest.approx(ff, rel=1e-9, abs=1e-9)
            assert oc.torque_d[i] == pytest.approx(k * oa.u[i], rel=1e-12)
        assert all(math.isnan(x) for x in oa.torque_d)
        u_a_prev = [oa.u[i] * DRIVE.eta / gear_efficiency(DRIVE.eta, oc.torque_d[i] * meas[i])
                    for i in range(4)]


def test_gear_efficiency_is_directional() -> None:
    """eta motoring, 1/eta back-driven, 1 at zero power, monotone and smooth between."""
    eta = DRIVE.eta
    assert gear_efficiency(eta, 20 * GEAR_BAND) == pytest.approx(eta, rel=1e-12)
    assert gear_efficiency(eta, -20 * GEAR_BAND) == pytest.approx(1 / eta, rel=1e-12)
    assert gear_efficiency(eta, 0.0) == 1.0
    powers = [GEAR_BAND * (k / 50 - 4) for k in range(401)]
    values = [gear_efficiency(eta, p) for p in powers]
    assert all(b < a for a, b in itertools.pairwise(values))
    assert max(abs(b - a) for a, b in itertools.pairwise(values)) < 0.02
    assert gear_efficiency(1.0, -5.0) == gear_efficiency(1.0, 5.0) == 1.0


@pytest.mark.parametrize("omega", [4.0, -4.0])
def test_inverse_model_of_a_braking_wheel_asks_for_less_current(omega: float) -> None:
    """Back-driven (M_d omega < 0) the gear multiplies the motor torque by 1/eta, so the
    model asks for i = eta M_d/(n k_m); motoring for M_d/(eta n k_m)."""
    nk = DRIVE.n * DRIVE.k_m
    for M_d, i_want in ((-10.0 * math.copysign(1, omega), -10.0 * math.copysign(1, omega)
                         * DRIVE.eta / nk),
                        (10.0 * math.copysign(1, omega), 10.0 * math.copysign(1, omega)
                         / (DRIVE.eta * nk))):
        cmd = InverseDriveModel(DRIVE, TS).command(M_d, omega)
        assert cmd.i_d == pytest.approx(i_want, rel=1e-9)
        assert cmd.u == pytest.approx(DRIVE.R_a * i_want + KEN * omega, rel=1e-9)


@pytest.mark.parametrize(("plain", "comp"), [("A", "B"), ("C", "D")])
def test_zero_slip_estimate_changes_nothing(plain: str, comp: str) -> None:
    p, s = make(plain), make(comp)
    for v, om, _ in history():
        # measured speeds consistent with a rigid, slip-free motion of the estimate
        v_hat, om_hat = 0.9 * v, 1.1 * om
        meas = inverse_kinematics(v_hat, om_hat, GEO)
        est = PlatformEstimate(v_x=v_hat, v_y=0.0, Omega=om_hat)
        op, os_ = p.step(v, om, meas, None), s.step(v, om, meas, est)
        assert os_.slip_hat == pytest.approx((0, 0, 0, 0), abs=1e-12)
        assert os_.u == pytest.approx(op.u, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("letter", ["B", "D"])
def test_slip_compensation_needs_an_estimate(letter: str) -> None:
    with pytest.raises(ValueError, match="estimate"):
        make(letter).step(0.5, 0.0, (4.0, 4.0, 4.0, 4.0), None)


def test_slipping_driven_wheel_gets_higher_desired_speed() -> None:
    a, b = make("A"), make("B")
    est = PlatformEstimate(v_x=0.5, v_y=0.0, Omega=0.0)
    meas = (4.0 + 2.0, 4.0, 4.0, 4.0)  # 0.5/0.125 = 4 rad/s; wheel 1 spins 2 rad/s too fast
    for _ in range(5):
        oa, ob = a.step(0.5, 0.0, meas, est), b.step(0.5, 0.0, meas, est)
    assert ob.slip_hat[0] < 0  # s = v_ix - r omega = -0.25 m/s, filtered
    assert ob.omega_d[0] > oa.omega_d[0]
    assert ob.omega_d[1:] == pytest.approx(oa.omega_d[1:])
    assert ob.slip_hat[1:] == pytest.approx((0, 0, 0), abs=1e-12)


def test_slip_low_pass_and_bound() -> None:
    b = make("B")
    alpha = 1 - math.exp(-TS / CTRL.slip_filter_tau)
    est = PlatformEstimate(v_x=0.5, v_y=0.0, Omega=0.0)
    # wheel 1 slips 0.25 m/s (driving); wheel 2 shows -2 m/s (beyond the 0.5 bound);
    # wheel 4 reads +3 m/s of forward slip (skidding, clipped at +0.5)
    meas = (6.0, 4.0 + 16.0, 4.0, 4.0 - 24.0)
    for k in range(1, 200):
        out = b.step(0.5, 0.0, meas, est)
        assert out.slip_hat[0] == pytest.approx(-0.25 * (1 - (1 - alpha) ** k), rel=1e-9)
        assert all(abs(s) <= CTRL.slip_bound for s in out.slip_hat)
    assert out.slip_hat[1] == pytest.approx(-CTRL.slip_bound)
    assert out.slip_hat[3] == pytest.approx(CTRL.slip_bound)
    assert out.slip_hat[2] == pytest.approx(0.0, abs=1e-12)
    # omega_d follows the filtered, bounded estimate
    assert out.omega_d[1] == pytest.approx((0.5 + CTRL.slip_bound) / GEO.r)
    # a NaN estimate holds the filter instead of poisoning it
    held = b.step(0.5, 0.0, meas, PlatformEstimate(math.nan, 0.0, 0.0)).slip_hat
    assert held == pytest.approx(out.slip_hat)
    b.reset()
    assert b.step(0.5, 0.0, meas, est).slip_hat[0] == pytest.approx(-0.25 * alpha)


@pytest.mark.parametrize("letter", ["A", "C"])
def test_anti_windup_on_voltage_saturation(letter: str) -> None:
    ctrl = make(letter)
    w_meas = 9.5  # back-EMF 23.4 V: C saturates the supply voltage, not the current
    meas = (w_meas,) * 4
    v_pos = (w_meas + 0.5) * GEO.r  # e = +0.5 rad/s
    for _ in range(400):
        out = ctrl.step(v_pos, 0.0, meas, None)
    assert all(out.saturated)
    assert out.u == pytest.approx((24.0,) * 4)
    integral = ctrl._pids[0].integral
    for _ in range(100):
        ctrl.step(v_pos, 0.0, meas, None)
    assert ctrl._pids[0].integral == pytest.approx(integral)  # frozen while saturated
    if letter == "C":
        # for C the voltage, not the torque limit, is binding
        assert abs(out.torque_d[0]) < DRIVE.torque_per_amp * DRIVE.I_max
    # the integral stopped where the output first saturated: a reversal leaves at once
    out = ctrl.step((w_meas - 0.5) * GEO.r, 0.0, meas, None)
    assert not out.saturated[0] and out.u[0] < 24.0


def test_controllers_package_never_imports_the_bench() -> None:
    root = Path(__file__).resolve().parents[1] / "controllers"
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in {"bench", "firmware_model"}, (path, name)
