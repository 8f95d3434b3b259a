"""Fuzz the CLI's inputs: scenario TOML, --set, --fault and --vary strings.

Property (for every generated input): ``skidbench`` called in-process exits 0
or 2, never 1 (an internal error), never with a traceback; and a --out
directory that held files before is left byte-identical unless the command
completed (exit 0). Each example runs a very short manoeuvre (the motion is
pinned by --set after the fuzzed ones), so a valid input costs one short run.

``tests/test_fuzz_cli.py`` runs these properties with a few-second budget in
``make test``; this script runs them with a long one::

    python benchmarks/fuzz_cli.py [--examples N] [--seed S]

It prints examples/s per property and every failure hypothesis shrinks to.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from skidbench.bench.faults.spec import COMMON, KINDS, NODES, ROBOT_PARAMS
from skidbench.bench.scenario import SECTIONS

FAST = ["motion.L1=0.15", "motion.L2=0.15", "motion.R_t=1.0", "motion.phi=0.3",
        "motion.settle_time=0", "motion.v_d=0.3"]
"""Pinned last: every example is a run of well under a second of motion."""

KEYS = [f"{name}.{f.name}" for name, cls in SECTIONS.items() for f in fields(cls)]
DISTRIBUTIONS = ("uniform", "normal", "lognormal", "choice")
FAULT_KEYS = sorted({*COMMON, *(k for p in ROBOT_PARAMS.values() for k in p), "rate", "delay",
                     "count", "seed", "id", "frame_rate", "data", "bits", "drive", "current"})

# ------------------------------------------------------------------ strategies
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**30, max_value=10**30),
    st.sampled_from([0, 1, -1, 0.5, 1e-300, 1e300, 2**63, -(2**63), 1e-9]))
toml_scalars = st.one_of(numbers, st.booleans(), st.text(max_size=20))


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


toml_values = st.one_of(toml_scalars, st.lists(toml_scalars, max_size=5),
                        st.lists(st.lists(numbers, max_size=3), max_size=3))
section_names = st.one_of(st.sampled_from([*SECTIONS, "montecarlo", "faults"]),
                          st.from_regex(r"[a-z_]{1,8}", fullmatch=True))
key_names = st.one_of(st.sampled_from([k.split(".")[1] for k in KEYS]),
                      st.from_regex(r"[a-zA-Z_]{1,10}", fullmatch=True))


@st.composite
def toml_documents(draw: st.DrawFn) -> bytes:
    """A scenario file: mostly well-formed TOML of known keys, sometimes noise."""
    kind = draw(st.sampled_from(["tables", "tables", "tables", "text", "bytes", "deep"]))
    if kind == "text":
        return draw(st.text(max_size=200)).encode("utf-8", "surrogatepass")
    if kind == "bytes":
        return draw(st.binary(max_size=200))
    if kind == "deep":
        depth = draw(st.integers(min_value=1, max_value=3000))
        return f"[robot]\nmass = {'[' * depth}1{']' * depth}\n".encode()
    lines = []
    if draw(st.booleans()):
        lines.append(f"seed = {_toml_value(draw(toml_scalars))}")
    for section in draw(st.lists(section_names, max_size=4, unique=True)):
        lines.append(f"[{section}]")
        for key in draw(st.lists(key_names, max_size=4, unique=True)):
            lines.append(f"{key} = {_toml_value(draw(toml_values))}")
    if draw(st.booleans()):
        lines.append("[[faults]]")
        lines.append(f"kind = {json.dumps(draw(st.sampled_from(KINDS)))}")
        for key in draw(st.lists(st.sampled_from(FAULT_KEYS), max_size=3, unique=True)):
            lines.append(f"{key} = {_toml_value(draw(toml_values))}")
    return ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass")


set_values = st.one_of(numbers.map(lambda v: _toml_value(v) if not isinstance(v, str) else v),
                       toml_values.map(_toml_value), st.text(max_size=30),
                       st.integers(1, 3000).map(lambda d: "[" * d))
set_keys = st.one_of(st.sampled_from(KEYS), st.sampled_from(KEYS).map(lambda k: k + "[2]"),
                     st.sampled_from(["seed", "ground.patches[0].mu_s", "x.y.z", "", "."]),
                     st.text(max_size=20))
plausible = st.floats(min_value=0.001, max_value=100.0).map(lambda v: f"{v:.4g}")
set_noise = st.builds(lambda k, v, eq: f"{k}{eq}{v}", set_keys, set_values,
                      st.sampled_from(["=", "=", "", "=="]))
set_plausible = st.builds(lambda k, v: f"{k}={v}",
                          st.sampled_from([k for k in KEYS if not k.startswith("motion.")]),
                          plausible)
set_options = st.one_of(set_plausible, set_noise)
"""Half near a valid override (a known key, a plausible number: a run follows), half noise."""

deep = st.integers(1, 3000).map(lambda d: "[" * d + "1" + "]" * (d // 2))
fault_values = st.one_of(numbers.map(str), st.sampled_from([*NODES, "tx", "rx", "0x181",
                                                            "0x180-0x1FF", "0x181+0x281"]),
                         st.text(max_size=12), deep)
fault_options = st.one_of(
    st.builds(lambda kind, start: f"{kind}:start={start:.3g}", st.sampled_from(KINDS),
              st.floats(0.0, 1.0)),
    st.builds(
        lambda kind, items: kind + (":" + ",".join(f"{k}={v}" for k, v in items) if items
                                    else ""),
        st.one_of(st.sampled_from(KINDS), st.text(max_size=10)),
        st.lists(st.tuples(st.one_of(st.sampled_from(FAULT_KEYS), st.text(max_size=6)),
                           fault_values), max_size=4)))

vary_args = st.lists(st.one_of(numbers.map(_toml_value), st.text(max_size=8), deep),
                     max_size=4)
vary_noise = st.builds(
    lambda key, dist, args, close: f"{key}={dist}({','.join(args)}{close}",
    set_keys, st.one_of(st.sampled_from(DISTRIBUTIONS), st.text(max_size=8)), vary_args,
    st.sampled_from([")", ")", "", "))"]))
vary_plausible = st.builds(
    lambda key, dist, a, b: f"{key}={dist}({a:.4g},{b:.4g})",
    st.sampled_from([k for k in KEYS if not k.startswith("motion.")]),
    st.sampled_from(["uniform", "normal", "lognormal", "choice"]),
    st.floats(0.001, 50.0), st.floats(0.001, 50.0))
vary_options = st.one_of(vary_plausible, vary_noise)


# -------------------------------------------------------------------- property
def call_cli(argv: Sequence[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``skidbench argv`` run in this process."""
    from skidbench.bench.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
    return code, out.getvalue(), err.getvalue()


EXITS: Counter[int] = Counter()
"""Exit codes seen (how often the fuzzer reached a run that completed)."""


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def check_cli(argv_of: Callable[[Path], list[str]], may_stop: bool = False) -> None:
    """Run the command in a fresh directory whose --out holds earlier files; the property.

    ``may_stop``: a fault may stop a bus run (exit 1, "controller X stopped: ..."),
    as it is meant to; that is a failed run, not an error, and it keeps its results.
    """
    with tempfile.TemporaryDirectory(prefix="skidbench-fuzz-") as tmp:
        d = Path(tmp)
        out = d / "out"
        out.mkdir()
        (out / "metrics.json").write_text('{"earlier": true}\n')
        (out / "notes.txt").write_bytes(b"an earlier run's file\n")
        before = _snapshot(out)
        argv = [*argv_of(d), "--out", str(out)]
        code, _, stderr = call_cli(argv)
        EXITS[code] += 1
        assert "Traceback" not in stderr and "internal error" not in stderr, stderr[-500:]
        if may_stop and code == 1 and " stopped: " in stderr:
            return
        assert code in (0, 2), f"exit {code}: {stderr.strip()[-500:]}"
        if code != 0:
            assert _snapshot(out) == before, f"--out changed by a run that exited {code}"


def run_args(d: Path, scenario: bytes | None, sets: Sequence[str]) -> list[str]:
    argv = ["run", "--direct", "--controller", "A"]
    if scenario is not None:
        f = d / "scenario.toml"
        f.write_bytes(scenario)
        argv += ["--scenario", str(f)]
    for s in [*sets, *FAST]:
        argv += ["--set", s]
    return argv


def prop_scenario(doc: bytes, sets: list[str]) -> None:
    check_cli(lambda d: run_args(d, doc, sets))


def prop_set(sets: list[str]) -> None:
    check_cli(lambda d: run_args(d, None, sets))


def prop_fault(faults: list[str]) -> None:
    def argv(d: Path) -> list[str]:
        args = ["run", "--controller", "A", "--interface", "skidbench"]
        for s in FAST:
            args += ["--set", s]
        for f in faults:
            args += ["--fault", f]
        return args
    check_cli(argv, may_stop=True)


def prop_vary(vary: list[str]) -> None:
    def argv(d: Path) -> list[str]:
        args = ["montecarlo", "--workers", "0", "--samples", "1", "--controllers", "A",
                "--quiet"]
        for s in FAST:
            args += ["--set", s]
        for v in vary:
            args += ["--vary", v]
        return args
    check_cli(argv)


PROPERTIES = {
    "scenario": (prop_scenario, (toml_documents(), st.lists(set_options, max_size=2))),
    "set": (prop_set, (st.lists(set_options, min_size=1, max_size=3),)),
    "fault": (prop_fault, (st.lists(fault_options, min_size=1, max_size=2),)),
    "vary": (prop_vary, (st.lists(vary_options, min_size=1, max_size=2),)),
}
"""name -> (property, its strategies)."""


def fuzz(name: str, examples: int, seed: int | None, derandomize: bool) -> None:
    """Run one property under hypothesis with ``examples`` examples."""
    prop, strategies = PROPERTIES[name]
    test = settings(max_examples=examples, deadline=None, derandomize=derandomize,
                    database=None, suppress_health_check=list(HealthCheck))(
        given(*strategies)(prop))
    if seed is not None:
        from hypothesis import seed as hseed

        test = hseed(seed)(test)
    test()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=300, help="examples per property")
    ap.add_argument("--seed", type=int, default=None, help="hypothesis seed (default random)")
    ap.add_argument("--only", choices=sorted(PROPERTIES), action="append")
    args = ap.parse_args(argv)
    failed = 0
    for name in args.only or PROPERTIES:
        EXITS.clear()
        t0 = time.perf_counter()
        try:
            fuzz(name, args.examples, args.seed, derandomize=False)
            status = "ok"
        except Exception as exc:  # a falsified property: hypothesis' shrunk example
            status = f"FAILED: {type(exc).__name__}: {str(exc)[:2000]}"
            failed += 1
        wall = time.perf_counter() - t0
        print(f"{name:9s} {args.examples} examples in {wall:7.1f} s "
              f"({args.examples / wall:6.1f} examples/s; exits "
              + ", ".join(f"{c}: {n}" for c, n in sorted(EXITS.items())) + f"): {status}",
              flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
