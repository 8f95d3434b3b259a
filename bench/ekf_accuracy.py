"""The EKF's accuracy in the closed loop: figures per controller on a scenario's manoeuvre.

Direct loop: plant -> simulated sensors -> EKF -> controller; the EKF never
sees the truth (EstimatorProbe scores it).

    python -m skidbench.bench.ekf_accuracy          # accuracy figures on the default manoeuvre
"""

from __future__ import annotations

import argparse
from typing import Any

from skidbench.bench.estimator_choice import ekf_config_for
from skidbench.bench.estimator_scoring import EstimatorProbe
from skidbench.bench.scenario import Scenario, load_scenario
from skidbench.bench.sensors import SimulatedSensors
from skidbench.bench.simulate import RunResult, run_direct
from skidbench.controllers.ekf import EkfEstimator
from skidbench.firmware_model.gnss import GnssConfig
from skidbench.firmware_model.imu import ImuConfig


def probed_run(sc: Scenario, controller: str, *, imu: ImuConfig | None = None,
               gnss: GnssConfig | None = None, seed: int | None = None,
               imu_sampling: str = "mean", ekf_changes: dict[str, Any] | None = None
               ) -> tuple[RunResult, EstimatorProbe]:
    """One closed-loop run through the EKF: the run and the probe that scored the EKF."""
    sensors = SimulatedSensors.from_scenario(sc, imu, gnss, seed=seed, imu_sampling=imu_sampling)
    ekf = EkfEstimator(ekf_config_for(sensors.imu_cfg, sensors.gnss_cfg, sc.control.Ts,
                                      sensors.imu_sampling, **(ekf_changes or {})))
    probe = EstimatorProbe(ekf, sc.robot.geometry)
    result = run_direct(sc, controller, estimator=probe, sensors=sensors)
    return result, probe


def evaluate(sc: Scenario, controller: str, *, imu: ImuConfig | None = None,
             gnss: GnssConfig | None = None, seed: int | None = None,
             imu_sampling: str = "mean", ekf_changes: dict[str, Any] | None = None
             ) -> tuple[RunResult, dict[str, Any]]:
    """One closed-loop run through the EKF: the run and the estimator's scores."""
    result, probe = probed_run(sc, controller, imu=imu, gnss=gnss, seed=seed,
                               imu_sampling=imu_sampling, ekf_changes=ekf_changes)
    return result, probe.summary()


def main(argv: list[str] | None = None) -> int:
    """Print the EKF accuracy figures and e_p,max per controller."""
    ap = argparse.ArgumentParser(prog="python -m skidbench.bench.ekf_accuracy", description=__doc__,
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
