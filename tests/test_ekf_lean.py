"""The EKF's lean predict/update against filterpy's plain predict/update on recorded inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from skidbench.bench.sensors import make_sensors
from skidbench.bench.simulate import run_direct
from skidbench.controllers.ekf import EkfConfig, EkfEstimator, _PlanarEKF
from skidbench.controllers.estimator import IdealEstimator


class PlainFilterpy(_PlanarEKF):
    """The same model through filterpy's own ``predict`` and ``update``, as written before."""

    def predict_lean(self, u) -> None:
        ExtendedKalmanFilter.predict(self, u=u)

    def update_lean(self, z, H, hx, R, PHT=None, S=None) -> None:
        ExtendedKalmanFilter.update(self, z, lambda _x: H, lambda _x: hx, R=R)


class PlainEstimator(EkfEstimator):
    filter_class = PlainFilterpy


class Recording(IdealEstimator):
    """Drives the loop with the truth and keeps every sensor sample it was given."""

    def __init__(self) -> None:
        super().__init__()
        self.samples: list = []

    def update(self, sample):
        self.samples.append(sample)
        return super().update(sample)


@pytest.fixture(scope="module")
def recorded(scenario):
    """About 5 s of the default robot's sensor samples: a start from rest (ZUPT), the turn."""
    sc = replace(scenario, motion=replace(scenario.motion, L1=1.0, L2=0.5, settle_time=0.5))
    rec = Recording()
    run_direct(sc, "B", estimator=rec, sensors=make_sensors(sc))
    samples = rec.samples
    assert len(samples) > 800
    # a receiver that goes wrong for a while: a 3 m offset on 14 fixes in a row (gated,
    # then forced through), then a fix without position
    fixes = [i for i, s in enumerate(samples) if s.gnss_fix]
    for i in fixes[20:34]:
        x, y = samples[i].gnss_position
        samples[i] = replace(samples[i], gnss_position=(x + 3.0, y))
    samples[fixes[36]] = replace(samples[fixes[36]], gnss_position=None)
    return sc, samples


def _states(est: EkfEstimator, samples) -> tuple[np.ndarray, np.ndarray]:
    xs, Ps = [], []
    for s in samples:
        est.update(s)
        xs.append(est.x)
        Ps.append(est.P)
    return np.array(xs), np.array(Ps)


@pytest.mark.parametrize("changes", [
    {},
    {"gnss_latency": 0.1},
    {"imu_sampling": "instant"},
], ids=["default", "latency", "instant"])
def test_lean_steps_equal_filterpy_plain_steps(recorded, changes) -> None:
    sc, samples = recorded
    cfg = replace(EkfConfig(Ts=sc.control.Ts, imu_x=sc.imu.mount_x, imu_y=sc.imu.mount_y),
                  **changes)
    lean, plain = EkfEstimator(cfg), PlainEstimator(cfg)
    x_lean, P_lean = _states(lean, samples)
    x_plain, P_plain = _states(plain, samples)
    # each state on its own scale; a covariance entry on sqrt(P_ii P_jj)
    scale_x = np.max(np.abs(x_plain), axis=0) + 1e-9
    sd = np.sqrt(np.max(np.diagonal(P_plain, axis1=1, axis2=2), axis=0))
    assert np.max(np.abs(x_lean - x_plain) / scale_x) < 1e-12
    assert np.max(np.abs(P_lean - P_plain) / np.outer(sd, sd)) < 1e-12
    assert lean.counters() == plain.counters()
    c = lean.counters()
    # every path of the filter ran: ZUPT, GNSS gate rejections, a forced acceptance
    assert c["zupt_updates"] > 0 and c["gnss_rejected"] >= 9 and c["gnss_forced"] >= 1
    if changes.get("gnss_latency"):
        assert c["replays"] > 0


def test_the_comparison_can_fail(recorded) -> None:
    """A filter that differs in one noise figure by 1 % is told apart."""
    sc, samples = recorded
    cfg = EkfConfig(Ts=sc.control.Ts)
    x_a, _ = _states(EkfEstimator(cfg), samples[:400])
    x_b, _ = _states(PlainEstimator(replace(cfg, gyro_noise_density=cfg.gyro_noise_density
                                            * 1.01)), samples[:400])
    assert np.max(np.abs(x_a - x_b) / (np.max(np.abs(x_b), axis=0) + 1e-9)) > 1e-9
