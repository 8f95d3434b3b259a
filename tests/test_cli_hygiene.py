"""The command line itself: --version, no abbreviations, help everywhere, exit codes."""

from __future__ import annotations

import argparse
import subprocess
import sys
from importlib import metadata

import pytest
import skidbench.bench.cli as cli
from skidbench.bench.cli import build_parser, main

CLI = [sys.executable, "-m", "skidbench.bench.cli"]


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    action = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"skidbench {metadata.version('skidbench')}"


def test_no_parser_takes_prefix_abbreviations() -> None:
    ap = build_parser()
    assert ap.allow_abbrev is False
    subs = _subparsers()
    assert {"compare", "run", "sweep", "openloop", "plant", "controller", "replay", "busload",
            "params"} <= set(subs)
    for name, p in subs.items():
        assert p.allow_abbrev is False, name


@pytest.mark.parametrize("argv", [
    ["run", "--controller", "A", "--contr", "B", "--out", "x"],  # --controller
    ["run", "--controller", "A", "--trace-c", "vcan0", "--out", "x"],  # --trace-channel
    ["plant", "--inter", "virtual"],                 # --interface
    ["params", "--o", "x"],                          # --out
])
def test_abbreviations_are_refused(argv, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_every_option_of_every_command_has_help() -> None:
    for name, p in _subparsers().items():
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help and action.help.strip(), f"{name} {action.option_strings}"


def test_no_option_that_does_nothing_on_plant(capsys) -> None:
    plant = _subparsers()["plant"]
    options = {s for a in plant._actions for s in a.option_strings}
    assert "--estimator" not in options  # the emulated robot has no estimator
    assert {"--trace", "--trace-channel", "--interface", "--bus", "--bitrate"} <= options
    with pytest.raises(SystemExit) as exit_:
        main(["plant", "--estimator", "ekf"])
    assert exit_.value.code == 2


def test_direct_with_bus_options_is_bad_input(tmp_path, capsys) -> None:
    assert main(["run", "--controller", "A", "--direct", "--interface", "skidbench",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "skidbench: error: --direct runs without a bus: --interface would do nothing"
    assert not (tmp_path / "o").exists()


def test_internal_error_is_exit_1_and_says_how_to_see_the_traceback(monkeypatch,
                                                                     capsys) -> None:
    def broken(args):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(cli, "cmd_params", broken)
    assert main(["params"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["skidbench: internal error: RuntimeError: boom (run with --debug or "
                   "SKIDBENCH_DEBUG=1 for the traceback)"]
    with pytest.raises(RuntimeError, match="boom"):
        main(["--debug", "params"])
    with pytest.raises(RuntimeError, match="boom"):
        main(["params", "--debug"])
    monkeypatch.setenv("SKIDBENCH_DEBUG", "1")
    with pytest.raises(RuntimeError, match="boom"):
        main(["params"])


def test_a_value_error_deep_inside_is_internal_not_bad_input(monkeypatch, capsys) -> None:
    def broken(args):
        raise ValueError("a bug, not the user's input")

    monkeypatch.setattr(cli, "cmd_params", broken)
    assert main(["params"]) == 1
    assert "internal error: ValueError" in capsys.readouterr().err


@pytest.mark.subprocess
def test_debug_traceback_in_a_subprocess() -> None:
    out = subprocess.run(CLI + ["replay", "/nonexistent/t.log", "--out", "/tmp/x"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip() == ("skidbench: error: trace file not found: "
                                  "/nonexistent/t.log")


@pytest.mark.parametrize("argv", [["plant"], ["plant", "--interface", "skidbench"],
                                  ["controller", "--controller", "A", "--bus", "virtual"]])
def test_a_node_alone_on_an_in_process_bus_is_bad_input(argv, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "out of reach of any other process" in err
