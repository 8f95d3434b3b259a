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
