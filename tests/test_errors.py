"""One exception hierarchy: every project exception is a SkidbenchError, bad input a
BadInputError (and a ValueError) that the CLI turns into exit code 2."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest
from skidbench.bench import cli
from skidbench.bench.cli import main
from skidbench.dbc.errors import BadInputError, ExitCode, SkidbenchError, exit_code_for

import skidbench

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dbc", "canbus", "controllers", "firmware_model", "bench", "skidbench")

BAD_INPUT = {"UsageError", "ScenarioError", "TrajectoryError", "FaultError",
             "DistributionError", "CampaignError", "StoreError", "ReplayError", "TraceError",
             "TraceReadError", "BusError", "DbcError"}
"""The classes that mean bad user input (exit 2); the rest are failures (exit 1)."""
FAILURES = {"ConfigurationError", "EngineError", "StopRun", "_Unreadable"}
INTERRUPTS = {"MatrixInterrupted"}
"""Interrupts are KeyboardInterrupts (exit 130), never an Exception a handler could swallow."""


def _modules() -> list[str]:
    names = []
    for package in PACKAGES:
        # the folders are subpackages of the one import name (skidbench.dbc, ...)
        dotted = package if package == "skidbench" else f"skidbench.{package}"
        pkg = importlib.import_module(dotted)
        names.append(dotted)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=f"{dotted}."):
            if not info.name.endswith("__main__"):
                names.append(info.name)
    return names


def project_exceptions() -> dict[str, type[BaseException]]:
    """Every exception class defined at module level in the project's packages, by name."""
    found: dict[str, type[BaseException]] = {}
    for name in _modules():
        module = importlib.import_module(name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, BaseException) and obj.__module__ == name:
                assert obj.__name__ not in found, f"two exception classes {obj.__name__}"
                found[obj.__name__] = obj
    return found


def test_every_project_exception_is_a_skidbench_error() -> None:
    found = project_exceptions()
    # the walk sees the modules (a broken walk would find nothing and pass)
    assert set(found) == BAD_INPUT | FAILURES | INTERRUPTS | {"SkidbenchError", "BadInputError"}
    for name, cls in found.items():
        if name in INTERRUPTS:
            assert issubclass(cls, KeyboardInterrupt) and not issubclass(cls, Exception)
        else:
            assert issubclass(cls, SkidbenchError), f"{cls.__module__}.{name}"


def test_no_exception_class_hides_inside_a_function() -> None:
    """The import walk sees module-level classes only: none is defined deeper."""
    nested = []
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text())
            top = {id(n) for n in tree.body}
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef) and id(node) not in top:
                    bases = [ast.unparse(b) for b in node.bases]
                    if any(b.endswith(("Error", "Exception", "Interrupt")) for b in bases):
                        nested.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert nested == []


@pytest.mark.parametrize("name", sorted(BAD_INPUT))
def test_bad_input_is_a_value_error_and_exit_2(name) -> None:
    cls = project_exceptions()[name]
    assert issubclass(cls, BadInputError) and issubclass(cls, ValueError)
    assert exit_code_for(cls("bad")) == ExitCode.BAD_INPUT == 2


@pytest.mark.parametrize("name", sorted(FAILURES))
def test_a_known_failure_is_not_bad_input_and_exit_1(name) -> None:
    cls = project_exceptions()[name]
    assert not issubclass(cls, BadInputError) and not issubclass(cls, ValueError)
    assert exit_code_for(cls("failed")) == ExitCode.FAILED == 1


def test_exit_codes() -> None:
    assert [int(c) for c in ExitCode] == [0, 1, 2, 130]
    assert exit_code_for(KeyboardInterrupt()) == ExitCode.INTERRUPTED
    assert exit_code_for(ValueError("a bug")) == ExitCode.FAILED  # not bad input


def test_the_api_exports_the_bases() -> None:
    assert skidbench.SkidbenchError is SkidbenchError
    assert skidbench.BadInputError is BadInputError
    assert skidbench.ExitCode is ExitCode
    assert issubclass(skidbench.ScenarioError, skidbench.BadInputError)
    assert issubclass(skidbench.TrajectoryError, skidbench.BadInputError)


@pytest.mark.parametrize(("name", "code"), [("DbcError", 2), ("StoreError", 2),
                                            ("DistributionError", 2),
                                            ("ConfigurationError", 1), ("EngineError", 1)])
def test_the_cli_catches_the_base(name, code, monkeypatch, capsys) -> None:
    """Any SkidbenchError ends the command with one line and its exit code: no list of
    types in the CLI to forget a new class in."""
    cls = project_exceptions()[name]

    def fails(args):
        raise cls("drive 2: it went wrong\nsecond line")

    monkeypatch.setattr(cli, "cmd_params", fails)
    assert main(["params"]) == code
    assert capsys.readouterr().err.splitlines() == ["skidbench: error: drive 2: it went wrong"]


def test_debug_shows_the_traceback_of_a_failure_not_of_bad_input(monkeypatch,
                                                                  capsys) -> None:
    from skidbench.controllers.canopen_master import ConfigurationError

    def fails(args):
        raise ConfigurationError("drive 2: no answer")

    monkeypatch.setattr(cli, "cmd_params", fails)
    with pytest.raises(ConfigurationError):
        main(["--debug", "params"])

    def bad(args):
        raise cli.UsageError("--x: bad")

    monkeypatch.setattr(cli, "cmd_params", bad)
    assert main(["--debug", "params"]) == 2
