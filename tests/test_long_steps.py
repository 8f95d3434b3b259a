"""A long step (a pause in SYNC) is integrated with sub-steps no longer than the nominal ones."""

from __future__ import annotations

import math

import pytest
from skidbench.bench.plant.plant import Plant, substep_count


def test_substep_count_bounds_the_substep() -> None:
    Ts = 0.005
    assert substep_count(Ts, Ts, 3) == 3
    assert substep_count(Ts * (1 + 1e-12), Ts, 3) == 3  # round-off keeps the nominal count
    assert substep_count(Ts / 7, Ts, 3) == 3
    assert substep_count(1.5 * Ts, Ts, 3) == 5
    assert substep_count(3.8, Ts, 3) == 2280
    for dt in (0.0051, 0.01, 0.2, 3.8, 17.3):
        n = substep_count(dt, Ts, 3)
        assert dt / n <= Ts / 3 * (1 + 1e-9)
        assert dt / (n - 1) > Ts / 3


def _coasting(scenario) -> Plant:
    plant = Plant(scenario)
    w = 6.0
    plant.set_wheel_speeds([w] * 4, vx=scenario.robot.wheel_radius * w)  # 0.75 m/s, 0 V
    return plant


def test_one_long_step_moves_as_far_as_many_short_ones(scenario) -> None:
    gap, Ts = 3.8, scenario.control.Ts
    long = _coasting(scenario)
    long.step([0.0] * 4, gap)
    short = _coasting(scenario)
    for _ in range(round(gap / Ts)):
        short.step([0.0] * 4, Ts)
    a, b = long.snapshot(), short.snapshot()
    assert b.X > 0.01  # it did coast
    assert a.t == pytest.approx(b.t, abs=1e-9)
    assert abs(a.X - b.X) <= 1e-6 * b.X
    assert math.hypot(a.vx - b.vx, a.vy - b.vy) < 1e-9
    assert max(abs(x - y) for x, y in zip(a.omega, b.omega, strict=True)) < 1e-6
    ledger, ref = long.energy_ledger(), short.energy_ledger()
    kinetic = -(ledger["kinetic_platform"] + ledger["kinetic_wheels"])
    assert kinetic > 1.0  # the robot gave up its kinetic energy
    # 0 V commanded: the current limiter applies a voltage while the motors brake (regeneration)
    assert ledger["electric_in"] < 0
    throughput = kinetic + abs(ledger["electric_in"])
    for key, value in ledger.items():  # the same bookkeeping as in 5 ms periods
        assert value == pytest.approx(ref[key], abs=1e-6 * throughput), key
    # the closure of the fast integrator on this limiter-dominated braking from a rolling
    # start without current: the current jumps to -I_max within the first sub-step and the
    # back-driven gear brakes with n k_m I_max/eta (0.78 J at 3 sub-steps, 0.78 J with
    # eta = 1 too; 0.19 J at 12, 0.04 J at 48: the step size's, not the bookkeeping's)
    assert abs(ledger["residual"]) < 0.03 * throughput
    import dataclasses

    fine_sc = dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, substeps=12))
    fine = _coasting(fine_sc)
    for _ in range(round(gap / Ts)):
        fine.step([0.0] * 4, Ts)
    assert abs(fine.energy_ledger()["residual"]) < 0.01 * throughput
    assert ledger["copper_loss"] > 0 and ledger["rolling_resistance"] > 0


def test_long_step_while_driving_equals_short_steps(scenario) -> None:
    u = [12.0, 14.0, 12.0, 14.0]
    plant = Plant(scenario)
    plant.step(u, 2.0)
    short = Plant(scenario)
    for _ in range(400):
        short.step(u, scenario.control.Ts)
    ledger, ref = plant.energy_ledger(), short.energy_ledger()
    assert ledger["electric_in"] > 50.0
    assert abs(ledger["residual"]) < 0.01 * ledger["electric_in"]
    for key, value in ledger.items():
        assert value == pytest.approx(ref[key], abs=1e-6 * ledger["electric_in"]), key
    s = plant.snapshot()
    assert 0.5 < s.vx < 2.0 and 0.0 < s.Omega < 2.0  # a drive, not a blow-up


def test_the_plant_takes_substep_count_for_every_step(scenario) -> None:
    """Plant.step's short cut for steps of about one period agrees with substep_count."""
    import random

    plant = Plant(scenario)
    Ts, n = plant.Ts, plant.substeps
    rng = random.Random(3)
    steps = [Ts, Ts * (1 + 1e-12), Ts * (1 - 1e-12), Ts * (1 + 1e-9), Ts * (1 + 2e-9), 1e-7,
             plant._nominal_up_to, math.nextafter(plant._nominal_up_to, 1.0)]
    steps += [Ts * rng.uniform(0.0, 3.0) for _ in range(2000)]
    steps += [Ts * (1 + rng.uniform(-1e-8, 1e-8)) for _ in range(2000)]
    steps += [k * Ts - (k - 1) * Ts for k in range(1, 3000)]  # SYNC k - the plant's sum
    for dt in steps:
        if dt > 0:
            assert plant.substeps_for(dt) == substep_count(dt, Ts, n), dt
    assert plant._nominal_up_to > Ts  # the round-off of a sum of periods is covered
