"""Normal forces with load transfer: statics and the acceleration terms."""

from __future__ import annotations

import pytest
from skidbench.bench.plant.constants import G, PlantConstants
from skidbench.bench.plant.loads import normal_forces


def test_static_split_follows_centre_of_mass(scenario) -> None:
    p = PlantConstants.from_scenario(scenario)
    Fz = normal_forces(p, 0.0, 0.0)
    mg = p.m * G
    assert sum(Fz) == pytest.approx(mg)
    # moment balance about A: sum x_i Fz_i = m g x_C
    assert sum(x * f for x, f in zip(p.wheel_x, Fz, strict=True)) == pytest.approx(mg * p.x_C)
    assert Fz[2] > Fz[0]  # C behind A: rear wheels carry more
    assert Fz[0] == pytest.approx(mg * (0.25 + p.x_C / (2 * p.L)))


def test_acceleration_moves_load_rearwards_and_outwards(scenario) -> None:
    p = PlantConstants.from_scenario(scenario)
    static = normal_forces(p, 0.0, 0.0)
    accel = normal_forces(p, 1.0, 0.0)
    shift = p.m * 1.0 * p.h / (2 * p.L)
    assert accel[0] == pytest.approx(static[0] - shift)
    assert accel[2] == pytest.approx(static[2] + shift)
    left = normal_forces(p, 0.0, 1.0)  # acceleration to the left loads the right wheels
    assert left[1] > left[0] and left[3] > left[2]
    assert sum(left) == pytest.approx(sum(static))


def test_lifted_wheel_carries_nothing(scenario) -> None:
    p = PlantConstants.from_scenario(scenario)
    Fz = normal_forces(p, 0.0, 20.0)  # an impossible lateral acceleration
    assert Fz[0] == 0.0 and Fz[2] == 0.0
    assert all(f >= 0.0 for f in Fz)
