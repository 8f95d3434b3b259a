"""Fuzz the CLI's inputs (scenario TOML, --set, --fault, --vary): exit 0 or 2, never 1,
never a traceback; an earlier --out left byte-identical unless the command completed.

The strategies and properties live in benchmarks/fuzz_cli.py, which runs them with a
long budget; here each runs a few derandomized examples (a few seconds in all) plus
the inputs the fuzzer once found to crash (``@example``).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings

pytestmark = pytest.mark.slow

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz_cli.py"
_spec = importlib.util.spec_from_file_location("skidbench_script_fuzz_cli", _PATH)
assert _spec is not None and _spec.loader is not None
fuzz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fuzz
_spec.loader.exec_module(fuzz)

FEW = settings(max_examples=12, deadline=None, derandomize=True, database=None,
               suppress_health_check=list(HealthCheck))


@FEW
@given(*fuzz.PROPERTIES["scenario"][1])
@example(b"[robot]\nmass = " + b"[" * 100_000 + b"\n", [])
@example(b"\xff\xfe[robot]\n", [])
def test_fuzz_scenario_files(doc: bytes, sets: list[str]) -> None:
    fuzz.prop_scenario(doc, sets)


@FEW
@given(*fuzz.PROPERTIES["set"][1])
@example(["robot.mass=" + "[" * 5000])
@example(["seed=-1"])  # numpy's ValueError: an internal error (exit 1)
@example(["robot.mass=" + "9" * 400])  # float() overflow: an internal error (exit 1)
def test_fuzz_set_options(sets: list[str]) -> None:
    fuzz.prop_set(sets)


@settings(FEW, max_examples=5)
@given(*fuzz.PROPERTIES["fault"][1])
def test_fuzz_fault_options(faults: list[str]) -> None:
    fuzz.prop_fault(faults)


@settings(FEW, max_examples=5)
@given(*fuzz.PROPERTIES["vary"][1])
@example(["ground.mu_s=choice(" + "[" * 5000 + ")"])  # RecursionError: exit 1
def test_fuzz_vary_options(vary: list[str]) -> None:
    fuzz.prop_vary(vary)


def test_fuzz_benchmark_runs_every_property(capsys) -> None:
    assert fuzz.main(["--examples", "2", "--seed", "0"]) == 0
    out = capsys.readouterr().out
    assert all(f"{name} " in out for name in fuzz.PROPERTIES) and "FAILED" not in out
