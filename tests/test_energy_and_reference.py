"""Energy bookkeeping and the fast integrator against a tight-tolerance Radau reference."""

from __future__ import annotations

import math

import pytest

from bench.metrics import INDEX_KEYS, relative_difference
from bench.plant.plant import Plant
from bench.plant.reference import ReferencePlant
from bench.simulate import run_direct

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
