"""What a wrong belief does: each believed parameter off by +-5/10/15/20 %, controllers A-D.

    python benchmarks/model_mismatch.py [--estimator ekf] [--levels 5,10,15,20]
                                        [--params R_a,k_e,...] [--set KEY=VALUE ...]
                                        [--figure FILE] [--json FILE]

The plant runs on the scenario's truth ([drives]/[robot]); the controllers on
[controller_model] (docs/MODEL.md, "What the controllers believe"). One believed
parameter at a time is set to (1 + level) times its nominal value, the others stay
nominal, and A-D fly the paper manoeuvre in the direct loop (with the EKF and simulated
sensors by default, as `make demo`; ``--estimator ideal`` for the estimator's truth).
For every run it prints the wheel-speed tracking eps_omega, the path's worst deviation
e_p,max and the energy E, and the eps_omega ranking; ``paper`` marks a ranking where B
and D are the two worst wheel-speed trackers, as the paper found. ``--set`` applies
further overrides to every run (e.g. ``controller_model.I_max=24``: the controllers'
current clip, which sets the cliff beyond 15 % on k_e).

A and B use the drive belief only through their voltage clamp (U_max) and the belief
geometry through the inverse kinematics (wheel_radius, track); C and D use all of it.
In the direct loop the controllers get the wheel speeds from the encoder angles, so n
enters only C/D's model (on the bus it also converts the drives' motor rpm). J_rotor and
axle_distance are in [controller_model] but no law uses them: not swept.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from skidbench.bench.estimator_choice import make_estimator
from skidbench.bench.scenario import ScenarioError, load_scenario
from skidbench.bench.sensors import make_sensors
from skidbench.bench.simulate import run_direct

CONTROLLERS = "ABCD"
PARAMS = ("R_a", "L_a", "k_m", "k_e", "n", "eta", "U_max", "I_max", "wheel_radius", "track")
"""The believed parameters some law uses."""
INDEXES = ("eps_omega", "e_p_max", "E")


def run_one(overrides: Sequence[str], letter: str, estimator: str) -> dict[str, float]:
    """The three indexes of one controller with the belief overrides applied."""
    sc = load_scenario(overrides=list(overrides))
    sensors = make_sensors(sc) if estimator == "ekf" else None
    res = run_direct(sc, letter, estimator=make_estimator(sc, estimator), sensors=sensors)
    return {k: float(res.metrics[k]) for k in INDEXES}


def ranking(row: dict[str, dict[str, float]], index: str = "eps_omega") -> str:
    """Controllers from best to worst on ``index`` (e.g. 'CADB')."""
    return "".join(sorted(row, key=lambda c: row[c][index]))


def paper_order(order: str) -> bool:
    """The paper's wheel-speed finding: B and D are the two worst."""
    return set(order[2:]) == {"B", "D"}


def sweep(params: Sequence[str], levels: Sequence[float], estimator: str,
          extra: Sequence[str] = ()) -> dict[str, Any]:
    """Nominal row, then one row per (parameter, signed level); ``extra``: overrides of
    every run."""
    nominal_sc = load_scenario()
    out: dict[str, Any] = {"estimator": estimator, "levels": list(levels), "rows": [],
                           "set": list(extra)}
    base = {c: run_one(list(extra), c, estimator) for c in CONTROLLERS}
    out["nominal"] = base
    print(f"nominal: eps_omega order {ranking(base)}  "
          + "  ".join(f"{c}: {base[c]['eps_omega']:.3f} rad, {base[c]['e_p_max']:.3f} m, "
                      f"{base[c]['E']:.1f} J" for c in CONTROLLERS))
    print(f"{'param':>12} {'level':>6}  order  " + "  ".join(
        f"{c + ' eps_w':>8} {c + ' e_p':>7} {c + ' E':>6}" for c in CONTROLLERS))
    for p in params:
        nominal = float(getattr(nominal_sc.controller_model, p))
        for lev in levels:
            value = nominal * (1.0 + lev)
            try:
                row = {c: run_one([*extra, f"controller_model.{p}={value!r}"], c, estimator)
                       for c in CONTROLLERS}
            except ScenarioError as exc:  # e.g. eta above 1
                print(f"{p:>12} {lev * 100:+5.0f}%  skipped: {exc}")
                continue
            order = ranking(row)
            out["rows"].append({"param": p, "level": lev, "value": value, "order": order,
                                "paper": paper_order(order), "indexes": row})
            mark = " paper" if paper_order(order) else "      "
            print(f"{p:>12} {lev * 100:+5.0f}%  {order}{mark} "
                  + "  ".join(f"{row[c]['eps_omega']:8.3f} {row[c]['e_p_max']:7.3f} "
                              f"{row[c]['E']:6.1f}" for c in CONTROLLERS), flush=True)
    return out


def figure(result: dict[str, Any], path: str) -> None:
    """Rows: eps_omega, e_p,max (log scale), E; columns: parameters; a line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = list(dict.fromkeys(r["param"] for r in result["rows"]))
    fig, axes = plt.subplots(len(INDEXES), len(params), figsize=(2.2 * len(params), 6.6),
                             sharey="row", squeeze=False)
    labels = {"eps_omega": "ε_ω (rad)", "e_p_max": "e_p,max (m)", "E": "E (J)"}
    for j, p in enumerate(params):
        rows = sorted((r for r in result["rows"] if r["param"] == p), key=lambda r: r["level"])
        x = [0.0] + [100 * r["level"] for r in rows]
        for i, idx in enumerate(INDEXES):
            ax = axes[i][j]
            for c in CONTROLLERS:
                y = [result["nominal"][c][idx]] + [r["indexes"][c][idx] for r in rows]
                pts = sorted(zip(x, y, strict=True))
                ax.plot([a for a, _ in pts], [b for _, b in pts], marker=".", label=c)
            ax.axvline(0.0, color="0.8", lw=0.8)
            if idx != "E":
                ax.set_yscale("log")  # a wrong k_e takes C/D from 0.1 to 60 rad
            if i == 0:
                ax.set_title(f"{p} believed")
            if i == len(INDEXES) - 1:
                ax.set_xlabel("error of the belief (%)")
            if j == 0:
                ax.set_ylabel(labels[idx])
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Controllers' model off by one parameter (plant nominal, "
                 f"{result['estimator']} estimator)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estimator", default="ekf", choices=("ekf", "ideal"))
    ap.add_argument("--levels", default="5,10,15,20", help="percent, each taken + and -")
    ap.add_argument("--params", default=",".join(PARAMS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override of every run, e.g. controller_model.I_max=24")
    ap.add_argument("--figure", help="write the figure (PNG)")
    ap.add_argument("--json", help="write every figure as JSON")
    args = ap.parse_args(argv)
    params = [p.strip() for p in args.params.split(",") if p.strip()]
    bad = [p for p in params if p not in PARAMS]
    try:
        levels = sorted({s * float(v) / 100 for v in args.levels.split(",") for s in (-1, 1)})
    except ValueError:
        bad.append(args.levels)
    if bad or not params:
        print(f"model_mismatch.py: error: unknown --params/--levels {bad} (params: "
              f"{', '.join(PARAMS)})", file=sys.stderr)
        return 2
    try:
        load_scenario(overrides=args.set)
    except ScenarioError as exc:
        print(f"model_mismatch.py: error: {exc}", file=sys.stderr)
        return 2
    result = sweep(params, levels, args.estimator, args.set)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    if args.figure:
        figure(result, args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
