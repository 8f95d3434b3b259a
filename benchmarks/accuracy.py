"""Integrator accuracy against Radau and the energy ledger's closure, as printed figures.

    python benchmarks/accuracy.py [--controller A] [--substeps 1,2,3,5] [--rtol 1e-8]
                                  [--scenario split_mu]

Runs the paper manoeuvre in the direct loop once with the reference plant
(scipy Radau, tight tolerances, the compiled right-hand side; about 20 s) and
with the fast plant at several sub-step counts, and prints the final pose error and every quality
index's relative difference. Then the ledger residual for the manoeuvre and
for an in-place turn, the gear's loss power at every wheel-sample of the manoeuvre
(>= 0: the directional efficiency), and the in-place turn (+-12 V, 2 s, default robot)
against Radau: the voltage as a step from rest and as a 0.1 s ramp.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from skidbench.bench.metrics import INDEX_KEYS, relative_difference
from skidbench.bench.plant.plant import Plant
from skidbench.bench.plant.reference import ReferencePlant
from skidbench.bench.scenario import load_scenario
from skidbench.bench.simulate import run_direct


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", default="A")
    ap.add_argument("--substeps", default="1,2,3,5")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--scenario", help="scenario file or shipped name (default: the shipped "
                    "default), e.g. split_mu: the manoeuvre over ground patches")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    t0 = time.perf_counter()
    ref = run_direct(sc, args.controller, plant=ReferencePlant(sc, rtol=args.rtol, atol=1e-9))
    print(f"reference: Radau rtol {args.rtol:g}, controller {args.controller}, "
          f"{time.perf_counter() - t0:.0f} s wall")
    b = ref.recorder.arrays()
    print(f"{'substeps':>8}  {'wall s':>7}  {'final pos mm':>12}  {'heading deg':>11}  worst index")
    for n in (int(x) for x in args.substeps.split(",")):
        run = run_direct(load_scenario(args.scenario, [f"sim.substeps={n}"]), args.controller)
        a = run.recorder.arrays()
        dpos = math.hypot(a["X"][-1] - b["X"][-1], a["Y"][-1] - b["Y"][-1]) * 1e3
        dpsi = abs(math.degrees(a["psi"][-1] - b["psi"][-1]))
        diff = relative_difference(run.metrics, ref.metrics)
        worst = max(INDEX_KEYS, key=diff.get)
        print(f"{n:>8}  {run.wall_time:7.2f}  {dpos:12.4f}  {dpsi:11.5f}  "
              f"{worst} {diff[worst] * 100:.3f} %")
    paper = run_direct(sc, "D")
    for label, ledger in (("paper manoeuvre, D", paper.energy_ledger),
                          ("in-place turn, 2 s", _turn(sc))):
        rel = ledger["residual"] / ledger["electric_in"]
        print(f"ledger {label}: in {ledger['electric_in']:.2f} J, residual "
              f"{ledger['residual']:.4f} J = {rel * 100:.4f} %, gear loss "
              f"{ledger['gear_loss']:.2f} J")
    gear, back = _gear_power(sc, paper.recorder.arrays())
    print(f"gear loss power, paper manoeuvre D: min {gear.min():.3g} W over "
          f"{gear.size} wheel-samples ({back * 100:.1f} % back-driven), max {gear.max():.2f} W")
    for ramp in (0.0, 0.1):
        fast, slow = Plant(sc), ReferencePlant(sc, rtol=args.rtol, atol=1e-9)
        for plant in (fast, slow):
            _ramped_turn(plant, ramp, 400)
        a, b = fast.snapshot(), slow.snapshot()
        start = "a voltage step" if ramp == 0.0 else f"a {ramp:g} s voltage ramp"
        print(f"in-place turn +-12 V, 2 s, from {start}: final position "
              f"{math.hypot(a.X - b.X, a.Y - b.Y) * 1e3:.3f} mm, heading "
              f"{abs(math.degrees(a.psi - b.psi)):.4f} deg, Omega "
              f"{abs(a.Omega - b.Omega) / b.Omega:.1e} relative")
    return 0


def _gear_power(sc, a: dict) -> tuple[np.ndarray, float]:
    """The gear's loss k_e n i omega - M omega at every wheel-sample (W), and the share of
    back-driven samples (i omega < 0): the directional efficiency keeps it >= 0."""
    kn = sc.drives.k_e * sc.drives.n
    w = np.concatenate([a[f"omega{j}"] for j in range(1, 5)])
    i = np.concatenate([a[f"i{j}"] for j in range(1, 5)])
    M = np.concatenate([a[f"M{j}"] for j in range(1, 5)])
    return kn * i * w - M * w, float(np.mean(i * w < 0))


def _ramped_turn(plant: Plant, ramp: float, periods: int) -> None:
    """+-12 V in place, reached in ``ramp`` seconds (0: a step)."""
    Ts = plant.Ts
    for k in range(1, periods + 1):
        U = 12.0 * min(1.0, k * Ts / ramp) if ramp else 12.0
        plant.step([-U, U, -U, U], Ts)


def _turn(sc) -> dict[str, float]:
    plant = Plant(sc)
    for _ in range(400):
        plant.step([-10.0, 10.0, -10.0, 10.0], sc.control.Ts)
    return plant.energy_ledger()


if __name__ == "__main__":
    raise SystemExit(main())
