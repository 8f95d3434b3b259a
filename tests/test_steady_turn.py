"""benchmarks/steady_turn.py: the classical skid-steer picture of steady turns holds."""

from __future__ import annotations

from pathlib import Path

import pytest
from skidbench.bench.scenario import load_scenario

STEADY_TURN_PY = Path(__file__).resolve().parents[1] / "benchmarks" / "steady_turn.py"


@pytest.fixture(scope="module")
def steady(load_script):
    return load_script(STEADY_TURN_PY)


def test_root_find_gives_the_radius_and_the_classical_picture(steady) -> None:
    """CoM on A: outer torque grows as R falls, the inner side brakes, equal and opposite
    in place; the side ICRs lie outside the track (chi > 1)."""
    sc = load_scenario(overrides=["robot.com_x=0.0"])
    r, W = sc.robot.wheel_radius, sc.robot.track
    turns = {R: steady.turn_for_radius(sc, R, 12.0) for R in (0.0, 1.0, 8.0)}
    for R, st in turns.items():
        assert st is not None
        assert st.vx == pytest.approx(R * st.Omega, abs=1e-5)
        assert st.settled < 1e-6
        y_L, y_R = st.side_icr(steady.LEFT, r), st.side_icr(steady.RIGHT, r)
        assert y_L > W / 2 and y_R < -W / 2  # track expansion
    outer = {R: st.side(steady.RIGHT, st.torque, total=True) for R, st in turns.items()}
    inner = {R: st.side(steady.LEFT, st.torque, total=True) for R, st in turns.items()}
    assert outer[1.0] > outer[8.0] > 0
    assert inner[1.0] < inner[8.0] < 0
    assert outer[0.0] == pytest.approx(-inner[0.0], rel=1e-6)
    assert turns[0.0].u_left == pytest.approx(-12.0, abs=1e-4)  # symmetric robot: -U, +U


def test_a_radius_out_of_reach_is_none(steady, scenario) -> None:
    """R = -2 m (a right turn) is outside the left-turn search: None, not a wrong turn."""
    assert steady.turn_for_radius(scenario, -2.0, 12.0) is None
