"""Digests of what the bench computes, to hold an optimisation to identical results.

``python benchmarks/digests.py --save before.json`` on the code before a change,
``python benchmarks/digests.py --check before.json`` after it: exit 0 when every
result is bit for bit the same, 1 listing what differs. For controllers A-D
(``--controllers``) on the scenario (``--set`` overrides, ``--quick``: a 0.5 s
manoeuvre) it digests (SHA-256):

- the lockstep run on python-can's ``virtual`` bus and on ``skidbench``: the
  controller's candump trace, the emulated robot's trace, the merged time
  series and the control log (float64 bytes);
- the direct loop with the ideal estimator and with the EKF and simulated
  sensors: the time series.

Wall-clock figures are not digested (``benchmarks/speed.py`` measures them).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.estimator_choice import make_estimator
from skidbench.bench.scenario import Scenario, ScenarioError, load_scenario
from skidbench.bench.sensors import make_sensors
from skidbench.bench.simulate import run_direct

CONTROLLERS = ("A", "B", "C", "D")
INTERFACES = ("virtual", "skidbench")
QUICK_MOTION = ["motion.L1=0.02", "motion.L2=0.02", "motion.R_t=1.0", "motion.phi=0.05",
                "motion.v_d=0.2", "motion.a_max=4.0", "motion.eps_max=8.0",
                "motion.settle_time=0.0"]
"""A 0.5 s manoeuvre (the speed benchmark's smoke motion)."""


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _rows_sha(rows: list[list[float]]) -> str:
    return _sha(np.ascontiguousarray(np.array(rows, dtype=float)).tobytes())


def digests(sc: Scenario, letters: Sequence[str] = CONTROLLERS) -> dict[str, str]:
    """Item name -> SHA-256 of every result, for the controllers ``letters``."""
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="skidbench-digests-") as d:
        for interface in INTERFACES:
            for letter in letters:
                key = f"lockstep {interface} {letter}"
                trace, robot = Path(d) / f"{key}.log", Path(d) / f"{key} robot.log"
                res = run_on_bus(sc, letter, interface=interface, trace_path=trace,
                                 robot_trace_path=robot, channel=f"digests-{interface}-{letter}")
                if res.outcome.exit_code != 0:
                    raise RuntimeError(f"{key}: {res.outcome.reason}")
                out[f"{key}: controller trace"] = _sha(trace.read_bytes())
                out[f"{key}: robot trace"] = _sha(robot.read_bytes())
                out[f"{key}: time series"] = _rows_sha(res.timeseries.rows)
                out[f"{key}: control log"] = _rows_sha(res.control_log.rows)
    for letter in letters:
        for est in ("ideal", "ekf"):
            sensors = make_sensors(sc) if est == "ekf" else None
            res = run_direct(sc, letter, estimator=make_estimator(sc, est), sensors=sensors)
            out[f"direct {est} {letter}: time series"] = _rows_sha(res.recorder.rows)
    return out


def compare(want: dict[str, str], got: dict[str, str]) -> list[str]:
    """The items whose digests differ or that only one side has."""
    return sorted(k for k in want.keys() | got.keys() if want.get(k) != got.get(k))


def build_parser() -> argparse.ArgumentParser:
    """The tool's options."""
    ap = argparse.ArgumentParser(prog="benchmarks/digests.py",
                                 description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--save", metavar="FILE", help="write the digests to FILE (JSON)")
    mode.add_argument("--check", metavar="FILE",
                      help="compare with the digests in FILE: exit 1 if any differs")
    ap.add_argument("--controllers", default="".join(CONTROLLERS), metavar="LETTERS",
                    help="controllers to run (default ABCD)")
    ap.add_argument("--quick", action="store_true", help="a 0.5 s manoeuvre instead of the "
                                                         "scenario's")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override, as for skidbench (repeatable)")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Save or check the digests; exit 2 on bad input, 1 when results differ."""
    args = build_parser().parse_args(argv)
    letters = [c for c in args.controllers.upper() if c.strip()]
    if not letters or any(c not in CONTROLLERS for c in letters):
        print(f"digests.py: error: --controllers takes letters of ABCD, got "
              f"{args.controllers!r}", file=sys.stderr)
        return 2
    want = None
    if args.check:
        try:
            want = json.loads(Path(args.check).read_text())["digests"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"digests.py: error: cannot read digests from {args.check}: {exc}",
                  file=sys.stderr)
            return 2
    try:
        sc = load_scenario(overrides=(QUICK_MOTION if args.quick else []) + list(args.set))
    except ScenarioError as exc:
        print(f"digests.py: error: {exc}", file=sys.stderr)
        return 2
    got = digests(sc, letters)
    if want is None:
        Path(args.save).write_text(json.dumps({"digests": got}, indent=1) + "\n")
        print(f"{len(got)} digests written to {args.save}")
        return 0
    differ = compare(want, got)
    for item in differ:
        print(f"differs: {item}")
    total = len(want.keys() | got.keys())
    print(f"{len(differ)} of {total} results differ" if differ
          else f"all {total} results identical")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
