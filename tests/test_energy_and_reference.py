"""Energy bookkeeping and the fast integrator against a tight-tolerance Radau reference."""

from __future__ import annotations

import math

import pytest
from skidbench.bench.metrics import INDEX_KEYS, relative_difference
from skidbench.bench.plant.plant import Plant
from skidbench.bench.plant.reference import ReferencePlant
from skidbench.bench.simulate import run_direct

LEDGER_TERMS = ("kinetic_platform", "kinetic_wheels", "magnetic", "copper_loss", "gear_loss",
                "tyre_slip", "rolling_resistance", "spin_friction")


def check_ledger(ledger: dict[str, float]) -> None:
    assert set(LEDGER_TERMS) <= set(ledger)
    assert ledger["electric_in"] > 0
    assert ledger["residual"] == pytest.approx(
        ledger["electric_in"] - sum(ledger[k] for k in LEDGER_TERMS), abs=1e-9)
    assert abs(ledger["residual"]) < 0.01 * ledger["electric_in"]
    for loss in ("copper_loss", "tyre_slip", "rolling_resistance"):
        assert ledger[loss] > 0


@pytest.mark.slow
def test_ledger_closes_on_the_paper_manoeuvre(scenario) -> None:
    res = run_direct(scenario, "D")
    check_ledger(res.energy_ledger)
    assert res.energy_ledger["spin_friction"] > 0  # the robot turned


def test_ledger_closes_for_an_in_place_turn(scenario) -> None:
    plant = Plant(scenario)
    for _ in range(400):
        plant.step([-10.0, 10.0, -10.0, 10.0], 0.005)
    ledger = plant.energy_ledger()
    check_ledger(ledger)
    assert ledger["tyre_slip"] > 0.3 * ledger["electric_in"]  # turning in place is sliding


@pytest.mark.slow
def test_fast_integrator_matches_radau_on_the_paper_manoeuvre(scenario) -> None:
    """Controller A: final pose within 5 mm and 0.1 deg, every index within 1 %."""
    fast = run_direct(scenario, "A")
    ref = run_direct(scenario, "A", plant=ReferencePlant(scenario, rtol=1e-8, atol=1e-9))
    a, b = fast.recorder.arrays(), ref.recorder.arrays()
    assert math.hypot(a["X"][-1] - b["X"][-1], a["Y"][-1] - b["Y"][-1]) < 0.005
    assert abs(math.degrees(a["psi"][-1] - b["psi"][-1])) < 0.1
    diff = relative_difference(fast.metrics, ref.metrics)
    assert set(diff) == set(INDEX_KEYS)
    worst = max(diff, key=diff.get)
    assert diff[worst] < 0.01, f"{worst} differs by {diff[worst] * 100:.2f} %"


def _turn_in_place(plant: Plant, ramp: float, periods: int = 400) -> None:
    """+-12 V (wheels 1, 3 back, 2, 4 forward), reached in ``ramp`` s (0: a step)."""
    Ts = plant.Ts
    for k in range(1, periods + 1):
        U = 12.0 * min(1.0, k * Ts / ramp) if ramp else 12.0
        plant.step([-U, U, -U, U], Ts)


@pytest.mark.slow
@pytest.mark.parametrize(("ramp", "max_heading_deg"), [(0.1, 0.1), (0.0, 1.0)])
def test_fast_integrator_matches_radau_on_an_in_place_turn(scenario, ramp: float,
                                                            max_heading_deg: float) -> None:
    """Default robot (x_C = -0.03 m), 2 s: same steady turn to 1e-6, pose within 5 mm.

    Heading within 0.1 deg when the voltage rises over 0.1 s (as a controller
    commands it); a voltage step from rest leaves a heading offset of 0.49 deg,
    acquired in the first 50 ms while the wheels break loose (docs/MODEL_NOTES.md).
    """
    fast, ref = Plant(scenario), ReferencePlant(scenario, rtol=1e-8, atol=1e-9)
    for plant in (fast, ref):
        _turn_in_place(plant, ramp)
    a, b = fast.snapshot(), ref.snapshot()
    assert b.Omega > 1.0
    for q in ("Omega", "vx", "vy"):
        assert getattr(a, q) == pytest.approx(getattr(b, q), rel=1e-6, abs=1e-9)
    assert a.omega == pytest.approx(b.omega, rel=1e-6)
    assert math.hypot(a.X - b.X, a.Y - b.Y) < 0.005
    assert abs(math.degrees(a.psi - b.psi)) < max_heading_deg
    check_ledger(fast.energy_ledger())
    check_ledger(ref.energy_ledger())
    assert abs(ref.energy_ledger()["residual"]) < 1e-5 * ref.energy_ledger()["electric_in"]


# --- the gear: directional efficiency, never a source of energy -----------------------------

def _gear_power(scenario, a: dict, j: int):
    """The gear's loss per sample of wheel j: motor shaft power k_e n i omega - M omega (W)."""
    import numpy as np

    kn = scenario.drives.k_e * scenario.drives.n
    w, i, M = (np.asarray(a[f"{q}{j}"]) for q in ("omega", "i", "M"))
    return kn * i * w - M * w, i * w < 0


def test_gear_torque_is_directional_and_never_creates_energy() -> None:
    """eta n k_m i motoring, n k_m i/eta back-driven; loss >= 0 on a grid through zero;
    the Jacobian's slopes are the derivatives."""
    import numpy as np
    from skidbench.bench.plant.dynamics import GEAR_BAND, gear_torque

    eta, nk = 0.75, 81.4 * 0.0302
    assert gear_torque(eta, nk, 5.0, 3.0)[0] == pytest.approx(eta * nk * 5.0, rel=1e-12)
    assert gear_torque(eta, nk, -5.0, 3.0)[0] == pytest.approx(-nk * 5.0 / eta, rel=1e-12)
    assert gear_torque(eta, nk, 5.0, -3.0)[0] == pytest.approx(nk * 5.0 / eta, rel=1e-12)
    for cur in np.linspace(-12, 12, 97):
        for w in np.linspace(-0.5, 0.5, 101):
            M, dM_di, dM_dw = gear_torque(eta, nk, cur, w)
            assert nk * cur * w - M * w >= 0.0
            h = 1e-6
            assert dM_di == pytest.approx((gear_torque(eta, nk, cur + h, w)[0]
                                           - gear_torque(eta, nk, cur - h, w)[0]) / (2 * h),
                                          rel=1e-5, abs=1e-6)
            assert dM_dw == pytest.approx((gear_torque(eta, nk, cur, w + h)[0]
                                           - gear_torque(eta, nk, cur, w - h)[0]) / (2 * h),
                                          rel=1e-5, abs=1e-4)
            assert dM_dw <= 0.0  # the switch damps the wheel (the Jacobian needs it)
    assert GEAR_BAND <= 1.0  # "tiny": below 2 % of the motors' peak power (about 60 W)


BRAKE_PERIODS = 360


def _brake_voltage(k: int) -> float:
    """12 V for 0.8 s, then down to -2 V over 1 s: the voltage falls below the back-EMF, so
    the robot's inertia back-drives the gears while it slows to a stop (then reverses)."""
    return 12.0 if k < 160 else 12.0 - 14.0 * min(1.0, (k - 160) / 200)


def _brake(plant: Plant) -> list[float]:
    """The braking manoeuvre; the gear-loss quadrature's increment of every period."""
    from skidbench.bench.plant.dynamics import Q_GEAR

    steps, q = [], float(plant.y[Q_GEAR])
    for k in range(BRAKE_PERIODS):
        plant.step([_brake_voltage(k)] * 4, plant.Ts)
        steps.append(float(plant.y[Q_GEAR]) - q)
        q = float(plant.y[Q_GEAR])
    return steps


def test_gear_loss_is_never_negative_while_braking(scenario) -> None:
    from skidbench.bench.plant.observe import O_I, O_M, O_W

    plant = Plant(scenario)
    back_driven = 0
    kn = scenario.drives.k_e * scenario.drives.n
    obs = None
    for k in range(BRAKE_PERIODS):
        plant.step([_brake_voltage(k)] * 4, plant.Ts)
        obs = plant.observe()
        for j in range(4):
            w, i, M = obs[O_W + j], obs[O_I + j], obs[O_M + j]
            assert kn * i * w - M * w >= -1e-12
            back_driven += i * w < -0.1
    assert back_driven > 500  # the braking really back-drives the gear (4 x 170 periods)
    ledger = plant.energy_ledger()
    # the fast plant's ledger error of this run (1.1 J of 50 J drawn, 1.0 J with eta = 1:
    # not the gear's) is bounded here; the Radau run below closes it to 1e-5
    assert abs(ledger["residual"]) < 0.03 * ledger["electric_abs"]
    assert ledger["gear_loss"] > 0.15 * ledger["electric_abs"]
    assert all(d >= -1e-12 for d in _brake(Plant(scenario)))


def test_gear_loss_is_never_negative_on_the_paper_manoeuvre(scenario) -> None:
    """Every wheel-sample of the paper run (controllers A and D), a quarter back-driven."""
    import numpy as np

    for letter in ("A", "D"):
        res = run_direct(scenario, letter)
        a = res.recorder.arrays()
        powers, back = zip(*(_gear_power(scenario, a, j) for j in range(1, 5)), strict=True)
        assert np.min(np.concatenate(powers)) >= -1e-12
        assert 0.2 < np.mean(np.concatenate(back)) < 0.35
        check_ledger(res.energy_ledger)


@pytest.mark.slow
@pytest.mark.parametrize(("substeps", "gear_rel"), [(3, 0.1), (30, 0.01)])
def test_fast_integrator_matches_radau_while_braking(scenario, substeps: int,
                                                      gear_rel: float) -> None:
    """The directional gear through the braking ramp: fast plant against Radau.

    Both start from the same state at the end of the 12 V phase (the voltage step from
    rest is the in-place tests' subject); the wheel speeds agree to 2e-3 rad/s through
    the ramp (0.04 % of 4.9 rad/s; 1e-3 with eta = 1: the fast plant's lag while
    decelerating, not the gear's), and Radau's ledger closes to 1e-5. The gear loss
    while braking is n k_m (1/eta - 1)|i omega| with |i| ~ 0.4 A, a small difference
    of voltages: with the default 3 steps a period the quadrature, which sees the
    current at the Rosenbrock stages, is 7 % low; with 30 it agrees to 1 %, so the
    equations are the same and the difference is the step size (docs/MODEL_NOTES.md).
    """
    import dataclasses

    from skidbench.bench.plant.dynamics import Q_GEAR

    scenario = dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim,
                                                                     substeps=substeps))
    fast, ref = Plant(scenario), ReferencePlant(scenario, rtol=1e-9, atol=1e-10)
    for k in range(160):
        fast.step([_brake_voltage(k)] * 4, fast.Ts)
    ref.y = fast.y
    ref.a_C[:] = fast.a_C
    q0 = float(fast.y[Q_GEAR])
    start = fast.energy_ledger()  # ref's ledger from here on is the braking phase's
    for k in range(160, BRAKE_PERIODS):
        for plant in (fast, ref):
            plant.step([_brake_voltage(k)] * 4, plant.Ts)
        a, b = fast.snapshot(), ref.snapshot()
        assert a.omega == pytest.approx(b.omega, rel=5e-4, abs=2e-3), k
    assert math.hypot(a.X - b.X, a.Y - b.Y) < 1e-3
    g_fast, g_ref = float(fast.y[Q_GEAR]) - q0, float(ref.y[Q_GEAR]) - q0
    assert g_ref > 2.0
    assert g_fast == pytest.approx(g_ref, rel=gear_rel)
    lr = ref.energy_ledger()
    assert abs(lr["residual"] - start["residual"]) < 1e-5 * (lr["electric_abs"]
                                                             - start["electric_abs"])
