"""The platform EKF (controllers.ekf): consistency, biases, GNSS dropouts, outliers and
latency, robustness, determinism, and the accuracy figures in the closed loop."""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2
from skidbench.controllers.config import Geometry
from skidbench.controllers.ekf import BG, N_STATE, EkfConfig, EkfEstimator
from skidbench.controllers.estimator import Estimator, SensorSample
from skidbench.firmware_model.gnss import Gnss, GnssConfig
from skidbench.firmware_model.imu import Imu, ImuConfig, interval_mean_motion

ROOT = Path(__file__).resolve().parents[1]
GEO = Geometry(L=0.45, W=0.50, r=0.125)
TS = 0.005
COM = (-0.03, 0.0)
IMU_AT = (0.10, 0.05)
LEVER = (-0.15, 0.10)


# ----------------------------------------------------------------------------- synthetic data
@dataclass
class Run:
    """One synthetic run: per-cycle truth, estimates, covariances, NEES."""

    t: list[float] = field(default_factory=list)
    err: list[np.ndarray] = field(default_factory=list)  # v_x, v_y, Omega, X, Y, psi
    sd: list[np.ndarray] = field(default_factory=list)  # their 1-sigma
    nees: list[float] = field(default_factory=list)
    ekf: EkfEstimator | None = None
    imu: Imu | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return np.asarray(self.t), np.asarray(self.err), np.asarray(self.sd), np.asarray(
            self.nees)


def _motion(rng: np.random.Generator, still: float):
    """Smooth body velocities of A (and yaw acceleration); at rest before ``still``."""
    p = rng.uniform(0, 2 * math.pi, 4)

    def ramp(t: float) -> tuple[float, float]:
        if t <= still:
            return 0.0, 0.0
        s = min((t - still) / 1.0, 1.0)
        if s >= 1.0:
            return 1.0, 0.0
        return s * s * (3 - 2 * s), 6 * s * (1 - s) / 1.0

    def f(t: float) -> tuple[float, float, float, float]:
        g, dg = ramp(t)
        vx0 = 0.5 + 0.3 * math.sin(0.5 * t + p[0])
        vy0 = 0.03 * math.sin(1.1 * t + p[1])
        om0 = 0.4 * math.sin(0.35 * t + p[2]) + 0.15 * math.sin(1.7 * t + p[3])
        dom0 = 0.4 * 0.35 * math.cos(0.35 * t + p[2]) + 0.15 * 1.7 * math.cos(1.7 * t + p[3])
        return g * vx0, g * vy0, g * om0, dg * om0 + g * dom0

    return f


def synthetic(T: float = 10.0, seed: int = 0, *, gnss: GnssConfig | None = None,
              imu: ImuConfig | None = None, ekf_changes: dict | None = None,
              still: float = -1.0, start_from_prior: bool = True, ekf_latency: float | None = None
              ) -> Run:
    """Drive the EKF with IMU/GNSS readings of a smooth synthetic motion (lever arms on).

    The truth starts at the origin; with ``start_from_prior`` the filter's initial
    state is the truth plus a draw from its own prior (so NEES statistics apply),
    without it the true motion (the biases start at zero either way).
    """
    rng = np.random.default_rng([seed, 99])
    imu_cfg = imu if imu is not None else ImuConfig(mount_x=IMU_AT[0], mount_y=IMU_AT[1])
    gnss_cfg = gnss if gnss is not None else GnssConfig(lever_x=LEVER[0], lever_y=LEVER[1])
    imu_ss, gnss_ss = np.random.SeedSequence(seed).spawn(2)
    sensor = Imu(imu_cfg, np.random.default_rng(imu_ss), *COM)
    receiver = Gnss(gnss_cfg, np.random.default_rng(gnss_ss))
    cfg = EkfConfig(Ts=TS, imu_x=imu_cfg.mount_x, imu_y=imu_cfg.mount_y,
                    gnss_lever_x=gnss_cfg.lever_x, gnss_lever_y=gnss_cfg.lever_y,
                    gnss_latency=gnss_cfg.latency if ekf_latency is None else ekf_latency,
                    **(ekf_changes or {}))
    ekf = EkfEstimator(cfg)
    motion = _motion(rng, still)
    vx, vy, om, _ = motion(0.0)
    truth = np.array([vx, vy, om, 0.0, 0.0, 0.0])
    x0 = np.zeros(N_STATE)
    x0[:3] = truth[:3]
    x0[6] = motion(0.0)[3]
    if start_from_prior:
        x0 += rng.multivariate_normal(np.zeros(N_STATE), ekf.P)
        x0[BG:] = 0.0  # the bias estimates start at zero, the IMU draws the true biases
    ekf.reset(x0=x0)
    run = Run(ekf=ekf, imu=sensor)
    n = int(round(T / TS))
    prev = truth.copy()
    sub = 10
    for k in range(n + 1):
        t = k * TS
        if k > 0:  # pose by RK4 on sub-steps of the analytic velocities
            X, Y, psi = truth[3:]
            h = TS / sub
            for j in range(sub):
                ts = t - TS + j * h

                def d(tt: float, XYp: np.ndarray) -> np.ndarray:
                    a, b, w, _ = motion(tt)
                    c, s = math.cos(XYp[2]), math.sin(XYp[2])
                    return np.array([a * c - b * s, a * s + b * c, w])

                y = np.array([X, Y, psi])
                k1 = d(ts, y)
                k2 = d(ts + h / 2, y + h / 2 * k1)
                k3 = d(ts + h / 2, y + h / 2 * k2)
                k4 = d(ts + h, y + h * k3)
                X, Y, psi = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            vx, vy, om, _ = motion(t)
            truth = np.array([vx, vy, om, X, Y, psi])
            m = interval_mean_motion(TS, *prev[:3], *truth[:3], *COM)
        else:
            vx, vy, om, omd = motion(0.0)
            m = (-om * (vy + om * COM[0]), om * vx, om, omd)
        prev = truth.copy()
        acc, gyro = sensor.measure(*m)
        omega = tuple((truth[0] - truth[2] * y) / GEO.r for y in GEO.wheel_y)
        sample = SensorSample(t=t, omega=omega, imu_accel=acc, imu_gyro=gyro)
        if receiver.due(t):
            fix = receiver.measure(t, *truth[3:], *truth[:3])
            sample = replace(sample, gnss_velocity=(fix.vel_x, fix.vel_y),
                             gnss_position=(fix.pos_x, fix.pos_y), gnss_fix=fix.fix)
        else:
            receiver.observe(t, *truth[3:], *truth[:3])
        ekf.update(sample)
        x = ekf.x
        e = x[:6] - truth
        e[5] = (e[5] + math.pi) % (2 * math.pi) - math.pi
        run.t.append(t)
        run.err.append(e)
        run.sd.append(np.sqrt(np.diag(ekf.P)[:6]))
        run.nees.append(ekf.nees(truth))
    return run


# ----------------------------------------------------------------------------- interface
def test_plugs_into_the_estimator_interface() -> None:
    ekf = EkfEstimator()
    assert isinstance(ekf, Estimator)
    est = ekf.update(SensorSample(t=0.0, omega=(0.0,) * 4, imu_accel=(0.0, 0.0, 9.81),
                                  imu_gyro=(0.0, 0.0, 0.0)))
    assert est.cov is not None and est.cov.shape == (N_STATE, N_STATE)
    assert (est.v_x, est.v_y, est.Omega, est.X, est.Y, est.psi) == pytest.approx((0,) * 6,
                                                                               abs=0.01)
    s, sd = ekf.slip((1.0, 2.0, 3.0, 4.0), GEO)
    x, P = ekf.x, ekf.P
    for i, (yi, wi) in enumerate(zip(GEO.wheel_y, (1.0, 2.0, 3.0, 4.0), strict=True)):
        assert s[i] == pytest.approx(x[0] - x[2] * yi - GEO.r * wi)
        assert sd[i] == pytest.approx(math.sqrt(P[0, 0] - 2 * yi * P[0, 2] + yi * yi * P[2, 2]))
    # the bench's +-2 sigma bands read the same numbers from cov[0:3, 0:3]
    from skidbench.controllers.uncertainty import estimate_sd

    assert estimate_sd(est, GEO)[3:] == pytest.approx(list(sd))
    assert set(ekf.counters()) >= {"gnss_updates", "gnss_rejected", "predictions"}
    with pytest.raises(ValueError):
        EkfConfig(gate_probability=0.0)
    with pytest.raises(ValueError):
        EkfConfig(imu_sampling="sometimes")


def test_controllers_import_no_bench_or_firmware() -> None:
    tree = ast.parse((ROOT / "controllers" / "ekf.py").read_text())
    mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not any(m.split(".")[:2] in (["skidbench", "bench"], ["skidbench", "firmware_model"])
               or m.split(".")[0] in ("bench", "firmware_model") for m in mods)
    assert any(m.startswith("skidbench.") for m in mods)  # the check sees its imports


# ----------------------------------------------------------------------------- consistency
@pytest.mark.slow
def test_consistency_on_synthetic_data() -> None:
    """Monte-Carlo NEES of (v_x, v_y, Omega, X, Y, psi) inside its chi-square band."""
    runs = [synthetic(T=8.0, seed=s) for s in range(8)]
    N, dof = len(runs), 6
    nees = np.mean([r.arrays()[3] for r in runs], axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], N * dof) / N
    inside = np.mean((nees >= lo) & (nees <= hi))
    assert inside >= 0.9, (inside, nees.mean())
    assert 0.7 * dof <= nees.mean() <= 1.3 * dof
    # a single run: below its 95 % bound at least 90 % of the time (the median run; an
    # unlucky initial error of a slowly observable state can persist through one run)
    b = EkfEstimator.nees_bound(dof)
    assert np.median([np.mean(r.arrays()[3] <= b) for r in runs]) >= 0.9


@pytest.mark.slow
def test_gyro_bias_estimation_converges() -> None:
    for seed in (1, 2, 3):
        run = synthetic(T=20.0, seed=seed, ekf_changes={"zupt_wheel_speed": 0.0})
        ekf, imu = run.ekf, run.imu
        b_true = imu.gyro_bias[2]
        sd0 = EkfConfig().gyro_bias_max / math.sqrt(3)
        sd = math.sqrt(ekf.P[BG, BG])
        assert sd < 0.15 * sd0
        assert abs(ekf.x[BG] - b_true) < max(3 * sd, 0.0002), (ekf.x[BG], b_true, sd)
        # accelerometer biases as well
        for i, j in ((8, 0), (9, 1)):
            assert abs(ekf.x[i] - imu.accel_bias[j]) < max(3 * math.sqrt(ekf.P[i, i]), 1e-3)


def test_standstill_update_finds_the_gyro_bias_at_rest() -> None:
    run = synthetic(T=2.0, seed=4, still=10.0, start_from_prior=False)
    ekf, imu = run.ekf, run.imu
    assert ekf.zupt_updates > 300
    assert abs(ekf.x[BG] - imu.gyro_bias[2]) < 2e-4
    err = run.arrays()[1]
    assert np.all(np.abs(err[:, 2]) < 0.003)


# ----------------------------------------------------------------------------- GNSS events
@pytest.mark.slow
def test_gnss_dropout_grows_covariance_and_recovers() -> None:
    gnss = GnssConfig(lever_x=LEVER[0], lever_y=LEVER[1], dropouts=((6.0, 12.0),))
    run = synthetic(T=16.0, seed=5, gnss=gnss)
    t, err, sd, _ = run.arrays()

    def at(tt: float) -> int:
        return int(np.argmin(np.abs(t - tt)))

    before, end, after = at(5.95), at(11.95), at(14.0)
    assert run.ekf.gnss_nofix == 60
    # position and velocity uncertainty grow during the outage ...
    assert sd[end, 3] > 3 * sd[before, 3] and sd[end, 4] > 3 * sd[before, 4]
    assert sd[end, 0] > 2 * sd[before, 0]
    # ... the estimate degrades gracefully and stays consistent ...
    gap = (t > 6.0) & (t < 12.0)
    assert np.max(np.hypot(err[gap, 3], err[gap, 4])) < 0.5
    assert np.max(np.abs(err[gap, 0])) < 0.05
    assert np.mean(np.abs(err[gap, 3]) <= 3 * sd[gap, 3]) > 0.95
    # ... and recovers once fixes return
    assert sd[after, 3] < 1.5 * sd[before, 3]
    assert np.hypot(err[after, 3], err[after, 4]) < 0.05
    assert np.all(np.isfinite(err))


@pytest.mark.slow
def test_outlier_is_gated() -> None:
    gnss = GnssConfig(lever_x=LEVER[0], lever_y=LEVER[1], outliers=((5.0, 5.0, 0.0),))
    run = synthetic(T=7.0, seed=6, gnss=gnss)
    err = run.arrays()[1]
    assert run.ekf.rejected_by["pos"] == 1
    assert run.ekf.gnss_rejected <= 2  # at most one false alarm on the velocity
    assert run.ekf.gnss_forced == 0
    assert run.ekf.last_nis["pos"] < 20.0
    assert np.max(np.hypot(err[:, 3], err[:, 4])) < 0.05
    # without the gate the same jump pulls the estimate off by decimetres
    open_gate = synthetic(T=7.0, seed=6, gnss=gnss,
                          ekf_changes={"gate_probability": 1.0})
    _, err2, _, _ = open_gate.arrays()
    assert open_gate.ekf.gnss_rejected == 0
    assert np.max(np.hypot(err2[:, 3], err2[:, 4])) > 0.2


@pytest.mark.slow
def test_gate_reopens_after_a_persistent_jump() -> None:
    jumps = tuple((4.0 + 0.1 * k, 1.0, 0.0) for k in range(40))  # antenna "moves" 1 m
    gnss = GnssConfig(lever_x=LEVER[0], lever_y=LEVER[1], outliers=jumps)
    run = synthetic(T=8.0, seed=7, gnss=gnss)
    t, err, _, _ = run.arrays()
    ekf = run.ekf
    assert ekf.gnss_forced >= 1
    assert ekf.gnss_rejected >= EkfConfig().gate_reset_after - 1
    # while the offset lasts the filter has followed it
    i = int(np.argmin(np.abs(t - 7.5)))
    assert err[i, 3] == pytest.approx(1.0, abs=0.1)


@pytest.mark.slow
def test_latency_is_compensated() -> None:
    gnss = GnssConfig(lever_x=LEVER[0], lever_y=LEVER[1], latency=0.1)
    aware = synthetic(T=8.0, seed=8, gnss=gnss, start_from_prior=False)
    naive = synthetic(T=8.0, seed=8, gnss=gnss, ekf_latency=0.0, start_from_prior=False)
    _, ea, _, na = aware.arrays()
    en = naive.arrays()[1]
    assert aware.ekf.replays > 0 and naive.ekf.replays == 0
    rms_a = np.sqrt(np.mean(ea[:, 3:5] ** 2))
    rms_n = np.sqrt(np.mean(en[:, 3:5] ** 2))
    assert rms_a < 0.02 and rms_n > 2 * rms_a
    assert np.mean(na <= EkfEstimator.nees_bound(6)) >= 0.9


# ----------------------------------------------------------------------------- robustness
def test_never_nan_on_garbage() -> None:
    ekf = EkfEstimator()
    rng = np.random.default_rng(0)
    nan, inf = math.nan, math.inf
    for k in range(600):
        t = k * TS
        acc = [(0.1, 0.0, 9.81), (nan, 0.0, 9.81), None, (inf, -inf, 0.0), (1e6, 1e6, 0)][k % 5]
        gyro = [(0, 0, 0.01), (0, 0, nan), None, (0, 0, 1e3)][k % 4]
        s = SensorSample(t=t if k % 37 else t - 1.0, omega=(rng.normal(),) * 4,
                         imu_accel=acc, imu_gyro=gyro)
        if k % 20 == 0:
            s = replace(s, gnss_fix=bool(k % 40), gnss_velocity=(nan, 1.0),
                        gnss_position=(1e9 if k % 60 else 1.0, -1e9))
        est = ekf.update(s)
        assert all(math.isfinite(v) for v in (est.v_x, est.v_y, est.Omega, est.X, est.Y,
                                              est.psi))
        assert np.all(np.isfinite(est.cov))
        np.linalg.cholesky(est.cov)  # still positive definite
    assert ekf.imu_missing > 0


def test_rollbacks_in_a_row_do_not_compound() -> None:
    """A non-finite step rolls back to the last good state; many in a row stay bounded."""
    ekf = EkfEstimator()
    ekf.update(SensorSample(t=0.0, omega=(0.0,) * 4, imu_accel=(0.0, 0.0, 9.81),
                            imu_gyro=(0.0, 0.0, 0.0)))
    good_x, good_P = ekf.x, ekf.P
    for _ in range(1000):
        ekf.kf.P = ekf.kf.P * np.nan
        ekf._condition()
    assert ekf.resets == 1000
    assert np.array_equal(ekf.x, good_x)
    assert np.allclose(ekf.P, good_P * 4.0 + np.eye(N_STATE) * 1e-6)
    np.linalg.cholesky(ekf.P)


def test_samples_beyond_the_dbc_ranges_are_not_readings() -> None:
    """An accelerometer or gyro value the IMU frames cannot carry is skipped, not used."""
    ekf = EkfEstimator()
    still = SensorSample(t=0.0, omega=(0.0,) * 4, imu_accel=(0.0, 0.0, 9.81),
                         imu_gyro=(0.0, 0.0, 0.0))
    ekf.update(still)
    gyro_updates = ekf.gyro_updates
    ekf.update(replace(still, t=TS, imu_accel=(20.0, 0.0, 9.81), imu_gyro=(0.0, 0.0, 7.0)))
    assert ekf.imu_missing == 1 and ekf.gyro_updates == gyro_updates
    ekf.update(replace(still, t=2 * TS, imu_accel=(16.0, 0.0, 9.81), imu_gyro=(0.0, 0.0, 6.5)))
    assert ekf.imu_missing == 1 and ekf.gyro_updates == gyro_updates + 1


def test_reset_restores_the_initial_state() -> None:
    run = synthetic(T=1.0, seed=9)
    ekf = run.ekf
    ekf.reset()
    fresh = EkfEstimator(ekf.cfg)
    assert np.array_equal(ekf.x, fresh.x) and np.array_equal(ekf.P, fresh.P)
    assert ekf.predictions == 0 and ekf.gnss_updates == 0


# ----------------------------------------------------------------------------- closed loop
@pytest.fixture(scope="module")
def closed_loop(scenario):
    """The default manoeuvre with each controller, the EKF in the loop (about 1.5 s each)."""
    from skidbench.bench.ekf_accuracy import evaluate

    return {c: evaluate(scenario, c) for c in "ABCD"}


@pytest.mark.slow
def test_accuracy_on_the_paper_manoeuvre(closed_loop) -> None:
    for c, (_, s) in closed_loop.items():
        assert s["finite"], c
        assert s["rmse_vx"] <= 0.02, (c, s["rmse_vx"])
        assert s["rmse_Omega"] <= 0.01, (c, s["rmse_Omega"])
        assert max(s["rmse_slip"]) <= 0.03, (c, s["rmse_slip"])
        assert s["nees3_in_bounds"] >= 0.9, (c, s["nees3_in_bounds"])
        assert s["nees6_in_bounds"] >= 0.9, (c, s["nees6_in_bounds"])
        assert s["counters"]["gnss_rejected"] <= 2  # false alarms of a 1e-4 gate


@pytest.mark.slow
def test_slip_compensation_keeps_its_advantage_with_the_ekf(closed_loop) -> None:
    ep = {c: r.metrics["e_p_max"] for c, (r, _) in closed_loop.items()}
    for good in "BD":
        for bad in "AC":
            assert ep[good] < 0.5 * ep[bad], ep


@pytest.mark.slow
def test_closed_loop_is_deterministic_for_a_seed(scenario, closed_loop) -> None:
    from skidbench.bench.ekf_accuracy import evaluate

    sc = replace(scenario, motion=replace(scenario.motion, L1=1.0, L2=1.0, settle_time=0.2))
    a, sa = evaluate(sc, "B")
    b, sb = evaluate(sc, "B")
    c, _ = evaluate(sc, "B", seed=sc.seed + 1)
    cols = ("vx_hat", "vy_hat", "Omega_hat", "vx_hat_sd", "shat1", "X", "Y")
    ra, rb, rc = a.recorder.arrays(), b.recorder.arrays(), c.recorder.arrays()
    for col in cols:
        assert np.array_equal(ra[col], rb[col]), col
    assert sa == sb
    assert not np.array_equal(ra["vx_hat"], rc["vx_hat"])


@pytest.mark.slow
def test_closed_loop_with_latency_dropout_and_outlier(scenario, closed_loop) -> None:
    """The default manoeuvre with 100 ms GNSS latency, a 2 s outage and a 5 m jump."""
    from skidbench.bench.ekf_accuracy import evaluate

    gnss = GnssConfig(latency=0.1, dropouts=((4.0, 6.0),), outliers=((8.0, 5.0, 0.0),))
    res, s = evaluate(scenario, "B", gnss=gnss)
    assert s["finite"]
    c = s["counters"]
    assert c["gnss_nofix"] == 20 and c["replays"] > 0 and c["gnss_forced"] == 0
    assert c["gnss_rejected"] >= 1
    assert s["rmse_vx"] <= 0.02 and s["rmse_Omega"] <= 0.01 and max(s["rmse_slip"]) <= 0.03
    assert s["nees3_in_bounds"] >= 0.9
    ep_a = closed_loop["A"][0].metrics["e_p_max"]
    assert res.metrics["e_p_max"] < 0.5 * ep_a


def test_the_cached_chi2_bound_is_scipys_quantile() -> None:
    """The NEES bounds and gates (scipy.special's formula): scipy.stats' chi-square quantile,
    computed once per argument."""
    from skidbench.bench.estimator_scoring import chi2_bound
    from skidbench.controllers.uncertainty import chi2_quantile

    for p, dof in ((0.95, 3), (0.99, 6), (0.95, 3), (0.9999, 2), (0.95, 1)):
        assert chi2_bound(p, dof) == pytest.approx(float(chi2.ppf(p, dof)), rel=1e-12)
    assert chi2_quantile.cache_info().hits >= 1
