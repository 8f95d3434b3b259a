"""python-can's command-line conventions: its short bus options, and where a trace goes."""

from __future__ import annotations

import argparse
import json

import can.cli
import pytest
from conftest import TINY_MOTION
from skidbench.bench.cli import build_parser, main

TINY = [*TINY_MOTION, "motion.settle_time=0.1"]
"""A 0.5 s manoeuvre."""
BUS_COMMANDS = {"compare", "run", "sweep", "plant", "controller"}


def _tiny(argv: list[str]) -> list[str]:
    return argv + [x for item in TINY for x in ("--set", item)]


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    action = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _short_forms(parser: argparse.ArgumentParser) -> dict[str, str]:
    """{short option: its long option} of a parser's bus options."""
    found = {}
    for action in parser._actions:
        short = [o for o in action.option_strings if not o.startswith("--")]
        long = [o for o in action.option_strings if o.startswith("--")]
        if long and long[0] in ("--interface", "--channel", "--bitrate"):
            found.update({s: long[0] for s in short})
    return found


def python_can_short_forms() -> dict[str, str]:
    """The short forms python-can's own tools (can.logger, can.player) give their bus options."""
    ap = argparse.ArgumentParser()
    can.cli.add_bus_arguments(ap)
    return _short_forms(ap)


def test_every_command_that_opens_a_bus_has_python_cans_short_options() -> None:
    expected = python_can_short_forms()
    assert expected == {"-i": "--interface", "-c": "--channel", "-b": "--bitrate"}
    subs = _subparsers()
    opening = {name for name, p in subs.items()
               if any("--interface" in a.option_strings for a in p._actions)}
    assert opening >= BUS_COMMANDS
    for name in opening:
        assert _short_forms(subs[name]) == expected, name


@pytest.mark.parametrize("command", sorted(BUS_COMMANDS))
def test_short_and_long_bus_options_mean_the_same(command) -> None:
    extra = {"run": ["--controller", "A", "--out", "x"], "controller": ["--controller", "A"],
             "compare": ["--out", "x"], "sweep": ["--param", "motion.v_d", "--values", "0.5",
                                                  "--out", "x"], "plant": []}[command]
    ap = build_parser()
    short = ap.parse_args([command, "-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", *extra])
    long = ap.parse_args([command, "--interface", "pcan", "--channel", "PCAN_USBBUS1",
                          "--bitrate", "500000", *extra])
    assert (short.interface, short.channel, short.bitrate) == ("pcan", "PCAN_USBBUS1", 500000)
    assert vars(short) == vars(long)


def test_a_run_with_the_short_bus_options(tmp_path) -> None:
    out = tmp_path / "o"
    assert main(_tiny(["run", "--controller", "A", "-i", "skidbench", "-c", "short-forms",
                       "-b", "500000", "--quiet", "--out", str(out)])) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert (m["bus_interface"], m["bus_channel"], m["complete"]) == ("skidbench", "short-forms",
                                                                   True)


# ----------------------------------------------------------------- trace paths
def test_a_bare_trace_name_is_written_inside_out(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(_tiny(["run", "--controller", "A", "-i", "skidbench", "--quiet",
                       "--trace", "t.asc", "--out", "new/o"])) == 0
    assert (tmp_path / "new" / "o" / "t.asc").stat().st_size > 0
    assert not (tmp_path / "t.asc").exists()
    m = json.loads((tmp_path / "new" / "o" / "metrics.json").read_text())
    assert m["trace"] == "new/o/t.asc"


def test_a_trace_path_inside_a_new_out_is_accepted(tmp_path, monkeypatch) -> None:
    """``--trace DIR/t.log --out DIR`` with DIR new: the directory is made with --out."""
    monkeypatch.chdir(tmp_path)
    assert main(_tiny(["run", "--controller", "A", "-i", "skidbench", "--quiet",
                       "--trace", "d/sub/t.log", "--out", "d"])) == 0
    assert (tmp_path / "d" / "sub" / "t.log").stat().st_size > 0
    assert (tmp_path / "d" / "metrics.json").is_file()


def test_an_explicit_path_keeps_its_meaning(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(_tiny(["run", "--controller", "A", "-i", "skidbench", "--quiet",
                       "--trace", "./here.log", "--out", "o"])) == 0
    assert (tmp_path / "here.log").stat().st_size > 0 and not (tmp_path / "o" / "here.log").exists()
    absolute = tmp_path / "abs.blf"
    assert main(_tiny(["run", "--controller", "A", "-i", "skidbench", "--quiet",
                       "--trace", str(absolute), "--out", "o2"])) == 0
    assert absolute.stat().st_size > 0


def test_a_trace_in_a_missing_directory_outside_out_is_refused(tmp_path, capsys) -> None:
    assert main(["run", "--controller", "A", "--trace", str(tmp_path / "nowhere" / "t.log"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]
    assert not (tmp_path / "o").exists()


def test_the_trace_path_rule_shared_by_run_and_controller(tmp_path) -> None:
    """run and controller resolve --trace with the same two helpers, before any bus."""
    from skidbench.bench.cli import _check_trace_path, _trace_path

    assert _trace_path("t.blf", str(tmp_path / "o")) == tmp_path / "o" / "t.blf"
    assert _trace_path("t.blf", None).as_posix() == "t.blf"
    assert _trace_path("./t.blf", str(tmp_path / "o")).as_posix() == "t.blf"
    assert _check_trace_path(tmp_path / "new" / "t.log", str(tmp_path / "new")) == (
        tmp_path / "new" / "t.log")


def test_a_trace_format_the_bench_cannot_replay_is_refused(tmp_path, capsys) -> None:
    assert main(["run", "--controller", "A", "--trace", "t.txt", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "cannot read it back" in err and not (tmp_path / "o").exists()
    assert ".txt" not in build_parser().format_help() + _subparsers()["run"].format_help()
