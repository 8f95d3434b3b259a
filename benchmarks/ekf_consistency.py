"""EKF consistency over a set of runs, with and without GNSS, against the targets.

    python benchmarks/ekf_consistency.py [--controller B] [--seed N] [--only paper]
    python benchmarks/ekf_consistency.py --seeds 8     # the Monte-Carlo figures per run

Each run is the direct loop (plant -> simulated sensors -> EKF -> controller; the
EKF never sees the truth, bench.estimator_scoring.EstimatorProbe scores it). The
set: the paper manoeuvre (the default scenario), the shipped scenarios split_mu
and wet_patch, and variants of the manoeuvre by override (a right turn, a tight
and a wide radius, a higher speed). Each runs with GNSS and GNSS-denied (no fix
for the whole run). Printed per run: mean NEES3 of (v_x, v_y, Omega) (3 expected),
the mean z^2 = e^2 / sigma^2 per component (1 expected), the share of cycles
within the 95 % bounds (NEES3 and per component), the RMS error per component.

Targets (issue 22): with GNSS, mean NEES3 in [2.5, 3.5], each z^2 mean in
[0.6, 1.4], rmse v_x <= 0.003 m/s; GNSS-denied, NEES3 within its 95 % bound
>= 90 % of the cycles.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from skidbench.bench.ekf_accuracy import probed_run
from skidbench.bench.estimator_scoring import COMPONENTS, consistency
from skidbench.bench.scenario import Scenario, load_scenario, resolve_scenario
from skidbench.firmware_model.gnss import GnssConfig

RUNS: dict[str, tuple[str | None, list[str]]] = {
    "paper": (None, []),
    "split_mu": ("split_mu", []),
    "wet_patch": ("wet_patch", []),
    "right turn": (None, ["motion.R_t=-1.5"]),
    "tight R 0.75": (None, ["motion.R_t=0.75"]),
    "wide R 4": (None, ["motion.R_t=4.0"]),
    "fast 1.0 m/s": (None, ["motion.v_d=1.0"]),
}
"""The checked set: name -> (shipped scenario or None for the default, overrides)."""

NEES3_BAND = (2.5, 3.5)
Z2_BAND = (0.6, 1.4)
RMSE_VX_MAX = 0.003
DENIED_IN_BOUNDS_MIN = 0.90


def scenario_of(name: str, extra: list[str] | None = None) -> Scenario:
    """The scenario of one run of the set, with ``extra`` overrides after its own."""
    path, overrides = RUNS[name]
    return load_scenario(resolve_scenario(path) if path else None, overrides + (extra or []))


def denied(sc: Scenario) -> GnssConfig:
    """The scenario's receiver with no fix for the whole run."""
    from dataclasses import replace

    return replace(sc.gnss.config(), dropouts=((0.0, 1e9),))


def check(s: dict, with_gnss: bool) -> list[str]:
    """The targets a run's scores miss (empty: all met)."""
    miss = []
    if with_gnss:
        if not NEES3_BAND[0] <= s["nees3_mean"] <= NEES3_BAND[1]:
            miss.append("NEES3")
        miss += [f"z2 {k}" for k in COMPONENTS
                 if not Z2_BAND[0] <= s[f"nees_{k}"] <= Z2_BAND[1]]
        if s["rmse_vx"] > RMSE_VX_MAX:
            miss.append("rmse_vx")
    elif s["nees3_in_bounds"] < DENIED_IN_BOUNDS_MIN:
        miss.append("in bounds")
    return miss


def monte_carlo(names: list[str], controller: str, seeds: int,
                ekf_changes: dict[str, float], extra: list[str]) -> int:
    """Per run and GNSS condition over seeds 1..N: the NEES means over all seeds and cycles
    (the ensemble: 3 and 1 expected) and the range of the per-seed means."""
    print(f"controller {controller}, seeds 1..{seeds}: ensemble mean (per-seed min..max)")
    print(f"{'run':14} {'GNSS':6} {'NEES3':>17} " + " ".join(f"{'z2 ' + k:>17}"
                                                            for k in COMPONENTS)
          + f" {'rmse vx max':>11}")
    for name in names:
        sc = scenario_of(name, extra)
        for with_gnss in (True, False):
            runs = [probed_run(sc, controller, seed=seed,
                               gnss=None if with_gnss else denied(sc),
                               ekf_changes=ekf_changes)[1].summary()
                    for seed in range(1, seeds + 1)]
            cells = []
            for key in ("nees3_mean", *(f"nees_{k}" for k in COMPONENTS)):
                v = np.array([r[key] for r in runs])
                cells.append(f"{v.mean():5.2f} ({v.min():4.2f}..{v.max():4.2f})")
            rmse = max(r["rmse_vx"] for r in runs)
            print(f"{name:14} {'yes' if with_gnss else 'denied':6} " + " ".join(
                f"{c:>17}" for c in cells) + f" {rmse:11.5f}")
    return 0


def _ekf_change(text: str) -> tuple[str, float]:
    key, _, value = text.partition("=")
    return key.strip(), float(value)


def main(argv: list[str] | None = None) -> int:
    """Run the set and print one line per run and GNSS condition; exit 1 if a target is missed."""
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", default="B")
    ap.add_argument("--seed", type=int, default=None, help="noise seed (default: scenario's)")
    ap.add_argument("--only", action="append", choices=sorted(RUNS), default=None)
    ap.add_argument("--after", type=float, default=0.0,
                    help="also score only the cycles after this time (s)")
    ap.add_argument("--ekf", action="append", type=_ekf_change, metavar="KEY=VALUE",
                    help="an EkfConfig field for every run (experiments), e.g. "
                    "angular_jerk_psd=1")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario override for every run, after the run's own")
    ap.add_argument("--seeds", type=int, default=0, metavar="N",
                    help="also the Monte-Carlo figures over noise seeds 1..N per run: the "
                    "mean over seeds and cycles and the range of the per-run means")
    args = ap.parse_args(argv)
    if args.seeds:
        return monte_carlo(args.only or list(RUNS), args.controller, args.seeds,
                           dict(args.ekf or []), args.set)
    print(f"controller {args.controller}; targets: with GNSS NEES3 mean in {NEES3_BAND}, "
          f"z2 means in {Z2_BAND}, rmse_vx <= {RMSE_VX_MAX}; denied: NEES3 in bounds >= "
          f"{DENIED_IN_BOUNDS_MIN}")
    print(f"{'run':14} {'GNSS':6} {'NEES3':>6} {'z2 vx':>6} {'z2 vy':>6} {'z2 Om':>6}  "
          f"{'in3':>5} {'in vx':>5} {'in vy':>5} {'in Om':>5}  {'rmse vx':>8} {'rmse vy':>8} "
          f"{'rmse Om':>8}  {'wall':>5}  missed")
    failed = 0
    for name in args.only or RUNS:
        sc = scenario_of(name, args.set)
        for with_gnss in (True, False):
            t0 = time.perf_counter()
            _, probe = probed_run(sc, args.controller, seed=args.seed,
                                  gnss=None if with_gnss else denied(sc),
                                  ekf_changes=dict(args.ekf or []))
            s = probe.summary()
            wall = time.perf_counter() - t0
            miss = check(s, with_gnss)
            failed += bool(miss)
            m = " ".join(f"{s[f'nees_{k}']:6.2f}" for k in COMPONENTS)
            b = " ".join(f"{s[f'nees_{k}_in_bounds']:5.3f}" for k in COMPONENTS)
            print(f"{name:14} {'yes' if with_gnss else 'denied':6} {s['nees3_mean']:6.2f} "
                  f"{m}  {s['nees3_in_bounds']:5.3f} {b}  "
                  f"{s['rmse_vx']:8.5f} {s['rmse_vy']:8.5f} {s['rmse_Omega']:8.5f}  "
                  f"{wall:5.1f}  {', '.join(miss) or '-'}")
            if args.after > 0:
                keep = np.asarray(probe.t) > args.after
                e = np.asarray(probe.err)[keep, :3]
                c = consistency(e, np.asarray(probe.sd3)[keep], np.asarray(probe.nees3)[keep])
                m = " ".join(f"{c[f'nees_{k}']:6.2f}" for k in COMPONENTS)
                label = f"  t > {args.after:g} s"
                print(f"{label:21} {c['nees3_mean']:6.2f} {m}  {c['nees3_in_bounds']:5.3f}")
    print(f"{failed} run(s) missed a target")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
