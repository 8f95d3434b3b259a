"""Simulated IMU and GNSS for the direct loop, and the EKF accuracy evaluation.

``SimulatedSensors`` turns each plant snapshot into the IMU sample and (every
10 Hz) the GNSS fix the controller would receive, seeded from one seed;
``run_direct(..., sensors=SimulatedSensors(...), estimator=EkfEstimator(...))``
closes the loop through the EKF. ``EstimatorProbe`` wraps an estimator, hides
the reference (truth) fields from it and scores it against them.

    python -m bench.sensor_sim            # accuracy figures on the default manoeuvre
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bench.plant.plant import PlantSnapshot
from bench.scenario import Scenario, load_scenario
from bench.simulate import RunResult, run_direct
from controllers.config import Geometry
from controllers.ekf import EkfConfig, EkfEstimator
from controllers.estimator import PlatformEstimate, SensorSample
from firmware_model.gnss import Gnss, GnssConfig, GnssFix
from firmware_model.imu import Imu, ImuConfig, interval_mean_motion


class SimulatedSensors:
    """IMU (one sample per control cycle) and GNSS (when due) from plant snapshots.

    The IMU and GNSS noise streams are independent children of ``seed``
    (numpy SeedSequence.spawn), so a run is reproducible for a seed.
    ``imu_sampling``: "mean" (default) reports the mean motion over the cycle
    that ends at the sample (an IMU's averaging decimation filter; computed from
    the velocity change, so it agrees with the integrated plant exactly),
    "instant" the snapshot's instantaneous values (the plant's force balance,
    which the stiff tyre model makes noisy at low speed).
    """

    def __init__(self, imu: ImuConfig | None = None, gnss: GnssConfig | None = None,
                 seed: int = 0, com_x: float = 0.0, com_y: float = 0.0, *,
                 ideal: bool = False, imu_sampling: str = "mean") -> None:
        """Build the two sensors; ``ideal``: no noise, bias, scale error or quantisation."""
        if imu_sampling not in ("mean", "instant"):
            raise ValueError(f"imu_sampling must be 'mean' or 'instant', got {imu_sampling!r}")
        self.imu_cfg = imu if imu is not None else ImuConfig()
        self.gnss_cfg = gnss if gnss is not None else GnssConfig()
        self.imu_sampling = imu_sampling
        self._prev: PlantSnapshot | None = None
        self.com_x, self.com_y = com_x, com_y
        self.seed = seed
        imu_ss, gnss_ss = np.random.SeedSequence(seed).spawn(2)
        self.imu = Imu(self.imu_cfg, np.random.default_rng(imu_ss), com_x, com_y, ideal=ideal)
        self.gnss = Gnss(self.gnss_cfg, np.random.default_rng(gnss_ss), ideal=ideal)

    @classmethod
    def from_scenario(cls, sc: Scenario, imu: ImuConfig | None = None,
                      gnss: GnssConfig | None = None, *, seed: int | None = None,
                      ideal: bool = False, imu_sampling: str = "mean") -> SimulatedSensors:
        """Sensors for a scenario: its seed, its CoM, the IMU sampled at the control rate."""
        imu = replace(imu if imu is not None else ImuConfig(), rate_hz=1.0 / sc.control.Ts)
        return cls(imu, gnss, sc.seed if seed is None else seed, sc.robot.com_x,
                   sc.robot.com_y, ideal=ideal, imu_sampling=imu_sampling)

    def ekf_config(self, Ts: float, **changes: Any) -> EkfConfig:
        """An EkfConfig whose placement and noise model match these sensors."""
        return ekf_config_for(self.imu_cfg, self.gnss_cfg, Ts, self.imu_sampling, **changes)

    def measure(self, snap: PlantSnapshot) -> tuple[Any, Any, GnssFix | None]:
        """This cycle's IMU sample (accel, gyro) and the GNSS fix if one is due, else None."""
        prev, self._prev = self._prev, snap
        dt = snap.t - prev.t if prev is not None else 0.0
        if self.imu_sampling == "mean" and prev is not None and dt > 0:
            motion = interval_mean_motion(dt, prev.vx, prev.vy, prev.Omega, snap.vx, snap.vy,
                                          snap.Omega, self.com_x, self.com_y)
        else:
            motion = (snap.ax, snap.ay, snap.Omega, snap.Omega_dot)
        accel, gyro = self.imu.measure(*motion)
        truth = (snap.X, snap.Y, snap.psi, snap.vx, snap.vy, snap.Omega)
        if self.gnss.due(snap.t):
            return accel, gyro, self.gnss.measure(snap.t, *truth)
        self.gnss.observe(snap.t, *truth)
        return accel, gyro, None

    def __call__(self, snap: PlantSnapshot, sample: SensorSample) -> SensorSample:
        """The sample with this cycle's IMU reading and, when one is due, a GNSS fix."""
        accel, gyro, fix = self.measure(snap)
        out = replace(sample, imu_accel=accel, imu_gyro=gyro)
        if fix is not None:
            out = replace(out, gnss_velocity=(fix.vel_x, fix.vel_y),
                          gnss_position=(fix.pos_x, fix.pos_y), gnss_fix=fix.fix)
        return out


def ekf_config_for(i: ImuConfig, g: GnssConfig, Ts: float, imu_sampling: str = "mean",
                   **changes: Any) -> EkfConfig:
    """An EkfConfig whose placement and noise model match these sensor configurations."""
    cfg = EkfConfig(
        Ts=Ts, imu_x=i.mount_x, imu_y=i.mount_y, gnss_lever_x=g.lever_x,
        gnss_lever_y=g.lever_y, gnss_latency=g.latency,
        gyro_noise_density=i.gyro_noise_density, gyro_bias_max=i.gyro_bias_max,
        gyro_bias_rw=i.gyro_bias_rw, gyro_lsb=i.gyro_lsb,
        accel_noise_density=i.accel_noise_density, accel_bias_max=i.accel_bias_max,
        accel_bias_rw=i.accel_bias_rw, accel_lsb=i.accel_lsb,
        scale_factor_max=i.scale_factor_max, gnss_vel_sigma=g.vel_sigma,
        gnss_pos_sigma=g.pos_sigma, gnss_vel_lsb=g.vel_lsb, gnss_pos_lsb=g.pos_lsb,
        imu_sampling=imu_sampling)
    return replace(cfg, **changes)


@dataclass
class EstimatorProbe:
    """Wraps an EkfEstimator: feeds it without the truth and records its errors."""

    ekf: EkfEstimator
    geometry: Geometry
    t: list[float] = field(default_factory=list)
    err: list[list[float]] = field(default_factory=list)  # vx, vy, Omega, X, Y, psi
    slip_err: list[list[float]] = field(default_factory=list)
    slip_sd: list[list[float]] = field(default_factory=list)
    nees3: list[float] = field(default_factory=list)  # v_x, v_y, Omega
    nees6: list[float] = field(default_factory=list)  # + X, Y, psi
    finite: bool = True

    def reset(self) -> None:
        """Reset the filter and forget the record."""
        self.ekf.reset()
        for lst in (self.t, self.err, self.slip_err, self.slip_sd, self.nees3, self.nees6):
            lst.clear()

    def update(self, sample: SensorSample) -> PlatformEstimate:
        """Update the filter with the sensor fields only; score against the truth."""
        blind = replace(sample, reference_velocity=None, reference_pose=None)
        est = self.ekf.update(blind)
        self.finite &= bool(np.all(np.isfinite(self.ekf.x)) and np.all(np.isfinite(self.ekf.P)))
        if sample.reference_velocity is None or sample.reference_pose is None:
            return est
        vx, vy, om = sample.reference_velocity
        X, Y, psi = sample.reference_pose
        truth = (vx, vy, om, X, Y, psi)
        x = self.ekf.x
        e = [float(x[i] - truth[i]) for i in range(6)]
        e[5] = (e[5] + math.pi) % (2 * math.pi) - math.pi
        s_hat, s_sd = self.ekf.slip(sample.omega, self.geometry)
        r = self.geometry.r
        s_true = [vx - om * yi - r * wi
                  for yi, wi in zip(self.geometry.wheel_y, sample.omega, strict=True)]
        self.t.append(sample.t)
        self.err.append(e)
        self.slip_err.append([a - b for a, b in zip(s_hat, s_true, strict=True)])
        self.slip_sd.append(list(s_sd))
        self.nees3.append(self.ekf.nees(truth[:3]))
        self.nees6.append(self.ekf.nees(truth))
        return est

    def summary(self) -> dict[str, Any]:
        """RMS errors, NEES statistics and the filter's counters."""
        e = np.asarray(self.err)
        se = np.asarray(self.slip_err)
        n3, n6 = np.asarray(self.nees3), np.asarray(self.nees6)
        b3, b6 = EkfEstimator.nees_bound(3), EkfEstimator.nees_bound(6)

        def rms(a: np.ndarray) -> float:
            return float(np.sqrt(np.mean(a ** 2)))

        return {
            "rmse_vx": rms(e[:, 0]), "rmse_vy": rms(e[:, 1]), "rmse_Omega": rms(e[:, 2]),
            "rmse_X": rms(e[:, 3]), "rmse_Y": rms(e[:, 4]), "rmse_psi": rms(e[:, 5]),
            "rmse_slip": [rms(se[:, i]) for i in range(4)],
            "nees3_in_bounds": float(np.mean(n3 <= b3)), "nees3_mean": float(np.mean(n3)),
            "nees6_in_bounds": float(np.mean(n6 <= b6)), "nees6_mean": float(np.mean(n6)),
            "finite": self.finite, "counters": self.ekf.counters(),
        }


def evaluate(sc: Scenario, controller: str, *, imu: ImuConfig | None = None,
             gnss: GnssConfig | None = None, seed: int | None = None,
             imu_sampling: str = "mean", ekf_changes: dict[str, Any] | None = None
             ) -> tuple[RunResult, dict[str, Any]]:
    """One closed-loop run through the EKF: the run and the estimator's scores."""
    sensors = SimulatedSensors.from_scenario(sc, imu, gnss, seed=seed, imu_sampling=imu_sampling)
    ekf = EkfEstimator(sensors.ekf_config(sc.control.Ts, **(ekf_changes or {})))
    probe = EstimatorProbe(ekf, sc.robot.geometry)
    result = run_direct(sc, controller, estimator=probe, sensors=sensors)
    return result, probe.summary()


def main(argv: list[str] | None = None) -> int:
    """Print the EKF accuracy figures and e_p,max per controller."""
    ap = argparse.ArgumentParser(prog="python -m bench.sensor_sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override, e.g. motion.L1=1")
    ap.add_argument("--controllers", default="ABCD")
    ap.add_argument("--seed", type=int, default=None, help="noise seed (default: scenario's)")
    ap.add_argument("--latency", type=float, default=0.0, help="GNSS latency (s)")
    ap.add_argument("--dropout", type=float, nargs=2, action="append", default=[],
                    metavar=("T0", "T1"), help="GNSS outage from T0 to T1 (s)")
    ap.add_argument("--outlier", type=float, nargs=3, action="append", default=[],
                    metavar=("T", "DX", "DY"), help="GNSS position jump at T (m)")
    ap.add_argument("--imu-sampling", choices=("mean", "instant"), default="mean")
    args = ap.parse_args(argv)
    sc = load_scenario(None, args.set)
    gnss = GnssConfig(latency=args.latency, dropouts=tuple(map(tuple, args.dropout)),
                      outliers=tuple(map(tuple, args.outlier)))
    seed = sc.seed if args.seed is None else args.seed
    print(f"seed {seed}, GNSS latency {args.latency:g} s, IMU sampling {args.imu_sampling}")
    print("ctrl  rmse_vx  rmse_vy  rmse_Om  rmse_slip 1..4 (m/s)           NEES3 in/mean  "
          "NEES6 in/mean  rejected  e_p_max  wall")
    for c in args.controllers:
        res, s = evaluate(sc, c, gnss=gnss, seed=seed, imu_sampling=args.imu_sampling)
        slip = " ".join(f"{v:.4f}" for v in s["rmse_slip"])
        print(f"{c:4}  {s['rmse_vx']:.4f}   {s['rmse_vy']:.4f}   {s['rmse_Omega']:.4f}   "
              f"{slip}   {s['nees3_in_bounds']:.3f}/{s['nees3_mean']:.2f}    "
              f"{s['nees6_in_bounds']:.3f}/{s['nees6_mean']:.2f}    "
              f"{s['counters']['gnss_rejected']:8d}  {res.metrics['e_p_max']:.4f}   "
              f"{res.wall_time:.1f}s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
