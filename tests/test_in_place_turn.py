"""Turning in place: +-U on the default robot turns it about a point of its own footprint.

With both slip components over one reference speed (docs/MODEL_NOTES.md) a
symmetric command turns the robot about a turn centre that stays put on the
ground and lies on the robot's longitudinal axis, between A and the heavier
axle: the lateral friction forces of the front and rear wheels balance there.
With x_C = 0 that point is A; an off-centre CoM moves it 2 to 4.4 times x_C
from A, and A circles it. (Before, lambda and tan alpha had different
denominators and the same command drove a 0.4 m circle.)
"""

from __future__ import annotations

import numpy as np
import pytest
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import load_scenario

CASES = [(U, x_C) for U in (6.0, 12.0, 24.0) for x_C in (-0.03, 0.0, 0.03)]
DURATION = 5.0
BOUND = 0.05
"""m: how far the turn centre may move on the ground, and how far it may lie beside the
robot's axis (the old normalisation put it 0.40-0.46 m to the side)."""


def in_place_turn(U: float, x_C: float) -> tuple[np.ndarray, Plant]:
    """``skidbench openloop --voltage=-U,U,-U,U``: rows of (X, Y, psi, v_x, v_y, Omega)."""
    plant = Plant(load_scenario(overrides=[f"robot.com_x={x_C}"]))
    Ts = plant.Ts
    rows = []
    for _ in range(round(DURATION / Ts)):
        plant.step([-U, U, -U, U], Ts)
        s = plant.snapshot()
        rows.append((s.X, s.Y, s.psi, s.vx, s.vy, s.Omega))
    return np.array(rows), plant


def turn_centre(rows: np.ndarray) -> np.ndarray:
    """Ground position of the instantaneous centre of rotation, (x, y) = (-v_y, v_x)/Omega
    in {A}, for every row."""
    X, Y, psi, vx, vy, Om = rows.T
    xi, yi = -vy / Om, vx / Om
    c, s = np.cos(psi), np.sin(psi)
    return np.column_stack([X + c * xi - s * yi, Y + s * xi + c * yi])


@pytest.mark.parametrize(("U", "x_C"), CASES)
def test_symmetric_voltages_turn_the_robot_in_place(U: float, x_C: float) -> None:
    rows, plant = in_place_turn(U, x_C)
    vx, vy, Om = rows[-1, 3:]
    assert Om > 0.3 * U / 12.0  # it turns left, faster with more voltage
    x_icr, y_icr = -vy / Om, vx / Om
    # the turn centre lies on the robot's axis, between A and the heavier axle
    assert abs(y_icr) < BOUND
    assert abs(x_icr) < plant.p.L / 2
    assert x_icr * x_C >= 0.0
    # ... and stays put on the ground once the robot turns
    turning = rows[:, 5] > 0.05
    centres = turn_centre(rows[turning])
    assert np.hypot(*(centres - centres[-1]).T).max() < BOUND
    # so the path of A stays inside a circle about it: radius |x_ICR| + BOUND
    # (for x_C = 0: A stays inside BOUND of where it started)
    radius = np.hypot(rows[:, 0] - centres[-1, 0], rows[:, 1] - centres[-1, 1])
    assert radius.max() < abs(x_icr) + BOUND
    if x_C == 0.0:
        assert np.hypot(rows[:, 0], rows[:, 1]).max() < BOUND


def test_a_small_com_offset_no_longer_drives_a_circle() -> None:
    """x_C = -1 mm drove a 0.42 m circle at +-12 V; now A stays within a centimetre."""
    rows, _ = in_place_turn(12.0, -0.001)
    assert np.hypot(rows[:, 0], rows[:, 1]).max() < 0.01
    assert rows[-1, 5] > 1.0


def test_the_turn_centre_moves_with_the_com_offset() -> None:
    """The centre's offset from A is proportional to x_C (2-4.4 x_C from 24 to 6 V)."""
    offsets = []
    for x_C in (-0.01, -0.02):
        rows, _ = in_place_turn(12.0, x_C)
        offsets.append(-rows[-1, 4] / rows[-1, 5])
    assert offsets[1] == pytest.approx(2.0 * offsets[0], rel=0.05)
    assert 1.5 < offsets[0] / -0.01 < 5.0
