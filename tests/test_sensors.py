"""The simulated sensors are built one way, from the scenario's [imu] and [gnss] sections."""

from __future__ import annotations

import numpy as np
import pytest
from skidbench.bench.ekf_accuracy import evaluate
from skidbench.bench.estimator_choice import make_estimator
from skidbench.bench.plant.plant import Plant
from skidbench.bench.robot import EmulatedRobot
from skidbench.bench.scenario import load_scenario
from skidbench.bench.sensors import SimulatedSensors, make_sensors

OVERRIDES = ["imu.gyro_noise_density=0.01", "imu.mount_x=0.12", "imu.accel_bias_max=0.05",
             "gnss.latency=0.1", "gnss.pos_sigma=0.5"]


@pytest.fixture(scope="module")
def sc():
    return load_scenario(overrides=OVERRIDES)


def _check(s: SimulatedSensors) -> None:
    assert s.imu_cfg.gyro_noise_density == 0.01 and s.imu.cfg.gyro_noise_density == 0.01
    assert s.imu_cfg.mount_x == 0.12 and s.imu.cfg.mount_x == 0.12
    assert s.imu_cfg.accel_bias_max == 0.05
    assert s.imu_cfg.rate_hz == pytest.approx(200.0)
    assert s.gnss_cfg.latency == 0.1 and s.gnss.cfg.pos_sigma == 0.5


def test_overrides_reach_every_way_to_the_sensors(sc) -> None:
    _check(SimulatedSensors.from_scenario(sc))
    _check(make_sensors(sc))
    _check(make_sensors(sc, ideal=True))
    _check(EmulatedRobot(sc).sensor_models)  # the robot on the bus


def test_the_ekf_is_configured_like_the_sensors(sc) -> None:
    ekf = make_estimator(sc, "ekf")
    assert ekf.cfg.imu_x == 0.12 and ekf.cfg.gyro_noise_density == 0.01
    assert ekf.cfg.gnss_latency == 0.1 and ekf.cfg.gnss_pos_sigma == 0.5


def test_gyro_noise_override_shows_in_the_readings(sc) -> None:
    """At rest the gyro's white noise is density sqrt(rate): 0.01 sqrt(200) = 0.14 rad/s."""
    quiet = make_sensors(load_scenario())
    noisy = make_sensors(sc)
    snap = Plant(sc).snapshot()
    gyro = {}
    for name, s in (("quiet", quiet), ("noisy", noisy)):
        g = []
        for k in range(400):
            snap.t = k * sc.control.Ts
            g.append(s.measure(snap)[1][2])
        gyro[name] = float(np.std(g))
    assert gyro["noisy"] == pytest.approx(0.01 * np.sqrt(200.0), rel=0.15)
    assert gyro["quiet"] < 0.01 * gyro["noisy"]


def test_evaluate_uses_the_scenario_sections_unless_replaced(sc) -> None:
    from dataclasses import replace

    short = replace(sc, motion=replace(sc.motion, L1=0.3, L2=0.3, settle_time=0.1))
    res, summary = evaluate(short, "A")
    assert summary["finite"] and summary["counters"]["replays"] > 0  # the 0.1 s latency
    assert np.isfinite(res.metrics["e_p_max"])


def test_call_carries_every_other_field_over(sc) -> None:
    from dataclasses import fields

    from skidbench.controllers.estimator import SensorSample

    s = make_sensors(sc)
    snap = Plant(sc).snapshot()
    sample = SensorSample(t=0.0, omega=(1.0, 2.0, 3.0, 4.0), reference_velocity=(0.1, 0.2, 0.3),
                          reference_pose=(1.0, 2.0, 0.5), imu_accel=(9.0, 9.0, 9.0),
                          imu_gyro=(9.0, 9.0, 9.0), gnss_velocity=(7.0, 7.0),
                          gnss_position=(8.0, 8.0), gnss_fix=False)
    first = s(snap, sample)  # t = 0: a fix is due
    assert first.gnss_fix is True and first.gnss_position != (8.0, 8.0)
    snap.t = sc.control.Ts
    second = s(snap, sample)  # no fix due: the GNSS fields stay as they were
    sensor_fields = {"imu_accel", "imu_gyro"}
    for f in fields(SensorSample):
        if f.name not in sensor_fields:
            assert getattr(second, f.name) == getattr(sample, f.name), f.name
    assert second.imu_accel != sample.imu_accel and second.imu_gyro != sample.imu_gyro


@pytest.mark.parametrize("sampling", ["mean", "instant"])
def test_measuring_an_observation_list_equals_measuring_its_snapshot(sc, sampling) -> None:
    """The robot's per-SYNC path (an observation list) gives what a snapshot gives, draw for
    draw: same IMU samples, same GNSS fixes, same noise streams afterwards."""
    from skidbench.bench.plant.observe import N_OBSERVATION, O_T
    from skidbench.bench.plant.plant import PlantSnapshot

    a = make_sensors(sc, imu_sampling=sampling)
    b = make_sensors(sc, imu_sampling=sampling)
    rng = np.random.default_rng(7)
    fixes = 0
    for k in range(120):  # 0.6 s: GNSS fixes at 10 Hz among them
        o = rng.normal(size=N_OBSERVATION).tolist()
        o[O_T] = k * 0.005
        got = a.measure(o)
        want = b.measure(PlantSnapshot.from_observation(o))
        assert got == want
        fixes += got[2] is not None
    assert fixes >= 5
    assert a.imu.rng.random() == b.imu.rng.random()
    assert a.gnss.rng.random() == b.gnss.rng.random()
