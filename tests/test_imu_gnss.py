"""IMU and GNSS firmware models (firmware_model.imu, firmware_model.gnss) and SimulatedSensors."""

from __future__ import annotations

import ast
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from skidbench.firmware_model.gnss import Gnss, GnssConfig, antenna_truth
from skidbench.firmware_model.imu import (
    DEG,
    MICRO_G,
    Imu,
    ImuConfig,
    interval_mean_motion,
    specific_force_at,
)

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- IMU
def test_defaults_match_the_issue() -> None:
    c = ImuConfig()
    assert c.gyro_noise_density == pytest.approx(0.004 * math.pi / 180)
    assert c.gyro_bias_max == pytest.approx(0.5 * math.pi / 180)
    assert c.accel_noise_density == pytest.approx(100e-6 * 9.80665)
    assert c.accel_bias_max == 0.02
    assert (c.gyro_lsb, c.accel_lsb) == (0.0002, 0.0005)
    assert c.gyro_sigma == pytest.approx(c.gyro_noise_density * math.sqrt(200))
    # quantisation sits below the white noise (docs/DESIGN.md: LSB below the sensor noise)
    assert c.gyro_lsb / math.sqrt(12) < c.gyro_sigma
    assert c.accel_lsb / math.sqrt(12) < c.accel_sigma
    g = GnssConfig()
    assert (g.rate_hz, g.vel_sigma, g.pos_sigma, g.latency) == (10.0, 0.02, 0.02, 0.0)


def test_specific_force_rigid_body() -> None:
    # IMU at the CoM: the CoM acceleration plus +g on z
    assert specific_force_at(0.1, 0.2, 0.1, 0.2, 0.3, -0.4, 1.0, 2.0) == pytest.approx(
        (0.3, -0.4, 9.81))
    # pure rotation about C, sensor 0.5 m ahead of C: centripetal -Omega^2 r, tangential
    fx, fy, fz = specific_force_at(0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 3.0, g=9.8)
    assert (fx, fy, fz) == pytest.approx((-4.0 * 0.5, 3.0 * 0.5, 9.8))
    # sensor to the left of C: Omega_dot z x r = (-Omega_dot r_y, 0)
    fx, fy, _ = specific_force_at(0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 1.5)
    assert (fx, fy) == pytest.approx((-0.3, 0.0))


def test_interval_mean_motion() -> None:
    # straight line, constant acceleration: the mean acceleration is dv/dt exactly
    ax, ay, om, omd = interval_mean_motion(0.01, 1.0, 0.0, 0.0, 1.02, 0.0, 0.0, 0.0, 0.0)
    assert (ax, ay, om, omd) == pytest.approx((2.0, 0.0, 0.0, 0.0))
    # steady circle at A with C behind A: a_C = Omega z x v_C
    v, w, xc = 0.6, 0.4, -0.03
    ax, ay, om, omd = interval_mean_motion(0.005, v, 0.0, w, v, 0.0, w, xc, 0.0)
    vcy = w * xc
    assert (ax, ay, om, omd) == pytest.approx((-w * vcy, w * v, w, 0.0))


def test_ideal_imu_is_exact() -> None:
    imu = Imu(ImuConfig(mount_x=0.1), None, com_x=-0.03, ideal=True)
    acc, gyro = imu.measure(0.5, -0.2, 0.3, 1.0)
    assert acc == pytest.approx(specific_force_at(0.1, 0.0, -0.03, 0.0, 0.5, -0.2, 0.3, 1.0))
    assert gyro == (0.0, 0.0, 0.3)


def test_imu_noise_bias_and_quantisation() -> None:
    cfg = ImuConfig(gyro_bias_rw=0.0, accel_bias_rw=0.0)
    imu = Imu(cfg, np.random.default_rng(3))
    assert np.all(np.abs(imu.gyro_bias) <= cfg.gyro_bias_max)
    assert np.all(np.abs(imu.accel_bias) <= cfg.accel_bias_max)
    assert np.all(np.abs(imu.gyro_scale) <= cfg.scale_factor_max)
    n = 20000
    data = np.array([np.r_[imu.measure(0.0, 0.0, 0.0, 0.0)] for _ in range(n)]).reshape(n, 6)
    acc, gyro = data[:, :3], data[:, 3:]
    # at rest: mean = bias (+ g (1 + k) on z), spread = density * sqrt(rate)
    assert gyro.mean(axis=0) == pytest.approx(imu.gyro_bias, abs=4 * cfg.gyro_sigma / math.sqrt(n)
                                              + cfg.gyro_lsb / 2)
    assert acc[:, :2].mean(axis=0) == pytest.approx(imu.accel_bias[:2], abs=0.001)
    assert acc[:, 2].mean() == pytest.approx(9.81 * (1 + imu.accel_scale[2])
                                             + imu.accel_bias[2], abs=0.001)
    sd_g = math.sqrt(cfg.gyro_sigma ** 2 + cfg.gyro_lsb ** 2 / 12)
    assert gyro.std(axis=0) == pytest.approx([sd_g] * 3, rel=0.05)
    sd_a = math.sqrt(cfg.accel_sigma ** 2 + cfg.accel_lsb ** 2 / 12)
    assert acc.std(axis=0) == pytest.approx([sd_a] * 3, rel=0.05)
    # quantised to the LSBs
    assert np.allclose(gyro / cfg.gyro_lsb, np.round(gyro / cfg.gyro_lsb), atol=1e-6)
    assert np.allclose(acc / cfg.accel_lsb, np.round(acc / cfg.accel_lsb), atol=1e-6)


def test_imu_scale_factor_alone() -> None:
    cfg = ImuConfig(gyro_noise_density=0, gyro_bias_max=0, gyro_bias_rw=0, accel_noise_density=0,
                    accel_bias_max=0, accel_bias_rw=0, scale_factor_max=0.01, gyro_lsb=0,
                    accel_lsb=0)
    imu = Imu(cfg, np.random.default_rng(5))
    acc, gyro = imu.measure(1.0, -2.0, 0.5, 0.0)
    assert gyro[2] == pytest.approx(0.5 * (1 + imu.gyro_scale[2]))
    assert acc[0] == pytest.approx(1.0 * (1 + imu.accel_scale[0]))
    assert acc[1] == pytest.approx(-2.0 * (1 + imu.accel_scale[1]))


def test_imu_bias_random_walk() -> None:
    rw = 0.01
    cfg = ImuConfig(gyro_bias_rw=rw, rate_hz=100.0)
    runs = 400
    steps = 100  # 1 s
    drift = []
    for s in range(runs):
        imu = Imu(cfg, np.random.default_rng(s))
        b0 = imu.gyro_bias.copy()
        for _ in range(steps):
            imu.measure(0, 0, 0, 0)
        drift.append(imu.gyro_bias - b0)
    # after T seconds the walk has sigma rw * sqrt(T)
    assert np.std(np.asarray(drift)) == pytest.approx(rw * 1.0, rel=0.1)


def test_imu_reproducible_for_a_seed() -> None:
    def run(seed: int) -> list:
        imu = Imu(ImuConfig(), np.random.default_rng(seed))
        return [imu.measure(0.1 * k, 0.0, 0.2, 0.0) for k in range(50)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        ImuConfig(rate_hz=0)
    with pytest.raises(ValueError, match="gyro_noise_density"):
        ImuConfig(gyro_noise_density=-1)
    with pytest.raises(ValueError, match="latency"):
        GnssConfig(latency=-0.1)
    with pytest.raises(ValueError, match="dropout"):
        GnssConfig(dropouts=((2.0, 1.0),))
    with pytest.raises(ValueError, match="Generator"):
        Imu(ImuConfig(), None)


# ----------------------------------------------------------------------------- GNSS
def _truth(t: float) -> tuple[float, float, float, float, float, float]:
    """A robot on a circle of radius 2 m at 0.5 m/s, driving along x in {A}."""
    w = 0.25
    psi = w * t
    return (2 * math.sin(psi), 2 - 2 * math.cos(psi), psi, 0.5, 0.0, w)


def _drive(gnss: Gnss, T: float, Ts: float = 0.005) -> list[tuple[float, object]]:
    out = []
    for k in range(int(round(T / Ts)) + 1):
        t = k * Ts
        if gnss.due(t):
            out.append((t, gnss.measure(t, *_truth(t))))
        else:
            gnss.observe(t, *_truth(t))
    return out


def test_gnss_rate_and_ideal_values() -> None:
    cfg = GnssConfig(lever_x=-0.2, lever_y=0.1)
    fixes = _drive(Gnss(cfg, None, ideal=True), 2.0)
    times = [t for t, _ in fixes]
    assert len(fixes) == 21
    assert np.allclose(np.diff(times), 0.1)
    for t, f in fixes:
        vX, vY, pX, pY = antenna_truth(*_truth(t), cfg.lever_x, cfg.lever_y)
        assert f.fix and f.t_valid == t
        assert (f.vel_x, f.vel_y, f.pos_x, f.pos_y) == pytest.approx((vX, vY, pX, pY))


def test_antenna_lever_arm_kinematics() -> None:
    # antenna 1 m left of A, robot spinning in place at 1 rad/s, psi = 0: moves along -X
    vX, vY, pX, pY = antenna_truth(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0)
    assert (vX, vY, pX, pY) == pytest.approx((-1.0, 0.0, 0.0, 1.0))


def test_gnss_latency_describes_the_past() -> None:
    cfg = GnssConfig(latency=0.1)
    fixes = _drive(Gnss(cfg, None, ideal=True), 2.0)
    for t, f in fixes[2:]:
        assert f.t_valid == pytest.approx(t - 0.1)
        vX, vY, pX, pY = antenna_truth(*_truth(t - 0.1), 0.0, 0.0)
        assert (f.vel_x, f.vel_y, f.pos_x, f.pos_y) == pytest.approx((vX, vY, pX, pY), abs=1e-6)


def test_gnss_noise_dropout_outlier_and_quantisation() -> None:
    cfg = GnssConfig(dropouts=((5.0, 6.0),), outliers=((8.0, 5.0, -3.0),))
    gnss = Gnss(cfg, np.random.default_rng(11))
    fixes = _drive(gnss, 60.0)
    no_fix = [t for t, f in fixes if not f.fix]
    assert len(no_fix) == 10 and min(no_fix) == pytest.approx(5.0)
    err_p, err_v = [], []
    for t, f in fixes:
        if not f.fix:
            assert (f.vel_x, f.pos_x) == (0.0, 0.0)
            continue
        vX, vY, pX, pY = antenna_truth(*_truth(t), 0.0, 0.0)
        if abs(t - 8.0) < 1e-9:
            assert (f.pos_x - pX, f.pos_y - pY) == pytest.approx((5.0, -3.0), abs=0.1)
            continue
        err_p += [f.pos_x - pX, f.pos_y - pY]
        err_v += [f.vel_x - vX, f.vel_y - vY]
        assert round(f.pos_x / cfg.pos_lsb) * cfg.pos_lsb == pytest.approx(f.pos_x, abs=1e-9)
    assert np.std(err_p) == pytest.approx(0.02, rel=0.1)
    assert np.std(err_v) == pytest.approx(0.02, rel=0.1)
    assert max(np.abs(err_p)) < 0.1  # only the one outlier jumps


def test_gnss_dropout_does_not_shift_later_noise() -> None:
    a = _drive(Gnss(GnssConfig(), np.random.default_rng(2)), 3.0)
    b = _drive(Gnss(GnssConfig(dropouts=((1.0, 1.5),)), np.random.default_rng(2)), 3.0)
    assert [f for t, f in a if t > 1.6] == [f for t, f in b if t > 1.6]


def test_gnss_reproducible_for_a_seed() -> None:
    a = _drive(Gnss(GnssConfig(), np.random.default_rng(4)), 1.0)
    b = _drive(Gnss(GnssConfig(), np.random.default_rng(4)), 1.0)
    c = _drive(Gnss(GnssConfig(), np.random.default_rng(5)), 1.0)
    assert a == b and a != c


# ----------------------------------------------------------------------------- in the loop
def test_simulated_sensors_in_the_direct_loop(scenario) -> None:
    from skidbench.bench.sensors import SimulatedSensors
    from skidbench.bench.simulate import run_direct

    sc = replace(scenario, motion=replace(scenario.motion, L1=0.5, L2=0.5, settle_time=0.2))

    def run(seed: int) -> list:
        sensors = SimulatedSensors.from_scenario(sc, seed=seed)
        got = []

        def hook(snap, sample):
            out = sensors(snap, sample)
            got.append(out)
            return out

        run_direct(sc, "A", sensors=hook)
        return got

    samples = run(sc.seed)
    assert all(s.imu_accel is not None and s.imu_gyro is not None for s in samples)
    gnss = [s for s in samples if s.gnss_fix is not None]
    T = samples[-1].t
    assert len(gnss) == int(T * 10 + 1e-9) + 1
    assert samples[0].gnss_fix is True
    assert samples[0].imu_accel[2] == pytest.approx(9.81, abs=0.05)
    # same seed: identical readings; another seed: different
    assert [s.imu_gyro for s in run(sc.seed)] == [s.imu_gyro for s in samples]
    assert [s.imu_gyro for s in run(sc.seed + 1)] != [s.imu_gyro for s in samples]


def test_firmware_model_imports_neither_bench_nor_controllers() -> None:
    for name in ("imu.py", "gnss.py"):
        tree = ast.parse((ROOT / "firmware_model" / name).read_text())
        mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not any(m.split(".")[:2] in (["skidbench", "bench"], ["skidbench", "controllers"])
                       or m.split(".")[0] in ("bench", "controllers") for m in mods), name


def test_units_helpers() -> None:
    assert math.isclose(DEG, math.pi / 180)
    assert math.isclose(MICRO_G, 9.80665e-6)


# ------------------------------------------------------- the float path is the numpy model
def test_block_noise_is_the_per_sample_noise() -> None:
    # numpy's Generator fills standard_normal element by element with no carried state,
    # so one (B, 12) draw holds the numbers of B successive standard_normal(12) calls
    for seed in (0, 1, 12345):
        per_sample = np.random.default_rng(seed)
        block = np.random.default_rng(seed)
        drawn = np.concatenate([per_sample.standard_normal(12) for _ in range(300)])
        assert np.array_equal(block.standard_normal((300, 12)).ravel(), drawn)


def _numpy_imu(cfg: ImuConfig, rng: np.random.Generator, inputs: list, com=(0.0, 0.0)):
    """The IMU error model as numpy vector arithmetic, one standard_normal(12) per sample."""
    a_bias = rng.uniform(-cfg.accel_bias_max, cfg.accel_bias_max, 3)
    g_bias = rng.uniform(-cfg.gyro_bias_max, cfg.gyro_bias_max, 3)
    a_scale = rng.uniform(-cfg.scale_factor_max, cfg.scale_factor_max, 3)
    g_scale = rng.uniform(-cfg.scale_factor_max, cfg.scale_factor_max, 3)
    step = math.sqrt(1.0 / cfg.rate_hz)
    out = []
    for ax, ay, om, omd in inputs:
        f_true = specific_force_at(cfg.mount_x, cfg.mount_y, *com, ax, ay, om, omd)
        w_true = (0.0, 0.0, float(om))
        n = rng.standard_normal(12)
        f = (1.0 + a_scale) * np.asarray(f_true) + a_bias + cfg.accel_sigma * n[0:3]
        w = (1.0 + g_scale) * np.asarray(w_true) + g_bias + cfg.gyro_sigma * n[3:6]
        a_bias = a_bias + cfg.accel_bias_rw * step * n[6:9]
        g_bias = g_bias + cfg.gyro_bias_rw * step * n[9:12]
        fq = np.round(f / cfg.accel_lsb) * cfg.accel_lsb
        wq = np.round(w / cfg.gyro_lsb) * cfg.gyro_lsb
        out.append((tuple(fq.tolist()), tuple(wq.tolist())))
    return out, a_bias, g_bias


@pytest.mark.parametrize("cfg", [ImuConfig(), ImuConfig(mount_x=0.12, mount_y=-0.05,
                                                        gyro_bias_rw=0.01, accel_lsb=0.01)])
def test_imu_samples_are_the_numpy_models_bit_for_bit(cfg: ImuConfig) -> None:
    # more samples than one noise block; small rates so the sign of zero is exercised
    rng = np.random.default_rng(99)
    inputs = [(0.3 * math.sin(0.01 * k), -0.2 * math.cos(0.02 * k), 1e-4 * (k % 7 - 3),
               0.5 * math.sin(0.03 * k)) for k in range(700)]
    want, a_bias, g_bias = _numpy_imu(cfg, np.random.default_rng(99), inputs, (-0.03, 0.01))
    imu = Imu(cfg, rng, -0.03, 0.01)
    got = [imu.measure(*x) for x in inputs]
    assert [[np.float64(v).tobytes() for v in a + g] for a, g in got] == \
        [[np.float64(v).tobytes() for v in a + g] for a, g in want]
    assert np.array_equal(imu.accel_bias, a_bias) and np.array_equal(imu.gyro_bias, g_bias)
    assert all(type(v) is float for a, g in got for v in a + g)


def test_quantise_is_numpy_rint() -> None:
    from skidbench.firmware_model.imu import quantise

    values = [-0.0, 0.0, -0.3, 0.3, 2.5, -2.5, 3.5, -1e-300, 1e300, math.inf, -math.inf,
              math.nan, 0.00025, -0.00075, 123.456789]
    for lsb in (0.0005, 0.0002, 1.0, 0.0):
        for v in values:
            want = np.round(np.float64(v) / lsb) * lsb if lsb > 0 else np.float64(v)
            got = quantise(v, lsb)
            assert np.float64(got).tobytes() == np.float64(want).tobytes(), (v, lsb)
