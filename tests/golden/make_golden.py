"""Golden results of the paper manoeuvre: final plant state and every index of A-D.

Direct loop, ideal estimator, default scenario. The file pins the physics and
the control loop so that a refactoring of either (a compiled kernel, a faster
recorder) can be shown to change nothing beyond round-off:

    python tests/golden/make_golden.py --write   # regenerate paper_direct_ideal.json
    python tests/golden/make_golden.py           # compare a fresh run, print the differences

``tests/test_golden.py`` runs the comparison at ``REL_TOL``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).with_name("paper_direct_ideal.json")
CONTROLLERS = ("A", "B", "C", "D")
REL_TOL = 1e-6
"""Allowed relative difference |a - b| / max(|b|, floor) of every quantity."""


def _numbers(prefix: str, value: Any, out: dict[str, float]) -> None:
    """Flatten nested dicts and lists of numbers into ``out`` as 'a.b[2]' keys."""
    if isinstance(value, dict):
        for k, v in value.items():
            _numbers(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _numbers(f"{prefix}[{i}]", v, out)
    elif isinstance(value, bool) or value is None or isinstance(value, str):
        return
    else:
        out[prefix] = float(value)


def compute() -> dict[str, dict[str, dict[str, float]]]:
    """A fresh run of every controller: {controller: {"state": ..., "metrics": ...}}."""
    from skidbench.bench.plant.plant import Plant
    from skidbench.bench.scenario import load_scenario
    from skidbench.bench.simulate import run_direct
    from skidbench.controllers.estimator import IdealEstimator

    sc = load_scenario()
    out: dict[str, dict[str, dict[str, float]]] = {}
    for letter in CONTROLLERS:
        plant = Plant(sc)
        res = run_direct(sc, letter, plant=plant, estimator=IdealEstimator())
        metrics: dict[str, float] = {}
        _numbers("", res.metrics, metrics)
        ledger: dict[str, float] = {}
        _numbers("", res.energy_ledger, ledger)
        out[letter] = {"state": {f"y[{i}]": float(v) for i, v in enumerate(plant.y)},
                       "metrics": metrics, "ledger": ledger}
    return out


def floor_of(values: dict[str, float]) -> float:
    """The magnitude below which a quantity of this group counts as zero (1e-9 of its largest)."""
    finite = [abs(v) for v in values.values() if math.isfinite(v)]
    return 1e-9 * max(finite, default=1.0)


def differences(fresh: dict, golden: dict) -> dict[str, dict[str, tuple[str, float]]]:
    """Per controller and group, the key with the largest relative difference and its value."""
    out: dict[str, dict[str, tuple[str, float]]] = {}
    for letter, groups in golden.items():
        out[letter] = {}
        for group, want in groups.items():
            got = fresh[letter][group]
            if set(got) != set(want):
                raise KeyError(f"{letter} {group}: keys differ: {sorted(set(got) ^ set(want))}")
            floor = floor_of(want)
            worst, worst_key = 0.0, ""
            for key, b in want.items():
                a = got[key]
                if math.isnan(a) and math.isnan(b):
                    continue
                d = abs(a - b) / max(abs(b), floor) if math.isfinite(a) else math.inf
                if d >= worst:
                    worst, worst_key = d, key
            out[letter][group] = (worst_key, worst)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help=f"write {GOLDEN.name}")
    args = ap.parse_args(argv)
    fresh = compute()
    if args.write:
        GOLDEN.write_text(json.dumps(fresh, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN}")
        return 0
    golden = json.loads(GOLDEN.read_text())
    worst = 0.0
    for letter, groups in differences(fresh, golden).items():
        for group, (key, d) in groups.items():
            worst = max(worst, d)
            print(f"{letter} {group:8} max relative difference {d:.3e} ({key})")
    print(f"worst {worst:.3e} (tolerance {REL_TOL:g})")
    return 0 if worst <= REL_TOL else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
