"""Results are never lost or ambiguous: validation first, atomic files, partial runs, bounds."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TINY_MOTION, earlier_run
from skidbench.bench.cli import main
from skidbench.bench.outputs import write_json
from skidbench.bench.timeseries import Recorder

TINY = [*TINY_MOTION, "motion.settle_time=0.3"]
SET_TINY = [a for kv in TINY for a in ("--set", kv)]
CLI = [sys.executable, "-m", "skidbench.bench.cli"]


def _unchanged(out: Path, before: dict[str, bytes]) -> None:
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# ------------------------------------------------------------- validation before touching
@pytest.mark.parametrize("argv, text", [
    (["--controller", "B", "--set", "motion.L1=0.01"], "shorter than the acceleration"),
    (["--controller", "B", "--bus", "foo"], "unknown interface 'foo'"),
    (["--controller", "B", "--bus", "socketcan", "--channel", "nocan0"],
     "cannot open socketcan"),
    (["--controller", "Q"], "unknown controller"),
    (["--controller", "A", "--dbc", "/nonexistent.dbc"], "DBC file not found"),
    (["--controller", "A", "--trace", "x.nosuchformat"], "no trace writer"),
    (["--controller", "A", "--set", "control.Ts=1e-9"], "control.Ts must be >= 0.0005"),
    (["--controller", "A", "--set", "motion.settle_time=1e7"],
     "motion.settle_time must be <= 600"),
    (["--controller", "A", "--set", "motion.L1=1e6"], "at most 600 s"),
    (["--controller", "A", "--set", "motion.L1=300"], "the bench runs at most 600 s"),
    (["--controller", "A", "--set", "motion.settle_time=500", "--set", "control.Ts=0.005"],
     "60000 periods"),
])
def test_bad_input_never_touches_earlier_results(argv, text, tmp_path, capsys) -> None:
    """One line, exit 2, and every file of the earlier run byte for byte as it was."""
    out = tmp_path / "run"
    before = earlier_run(out)
    assert main(["run", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skidbench: error:") and text in err and "\n" not in err
    _unchanged(out, before)


def test_an_unwritable_out_is_one_line_exit_2(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in ("/proc/self", str(blocker / "sub")):  # exists but unwritable; under a file
        assert main(["run", "--controller", "A", "--quiet", "--out", out, *SET_TINY]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("skidbench: error: cannot ") and "\n" not in err, err
        assert "Traceback" not in err


def test_openloop_bounds_and_supply(tmp_path, capsys) -> None:
    out = str(tmp_path / "o")
    assert main(["openloop", "--voltage=1e6,1e6,1e6,1e6", "--duration", "0.5",
                 "--out", out]) == 2
    assert "beyond the supply drives.U_max = 24 V" in capsys.readouterr().err
    assert main(["openloop", "--voltage=6,6,6,6", "--duration", "1e9", "--out", out]) == 2
    assert "at most 600 s" in capsys.readouterr().err
    assert not Path(out).exists()
    assert main(["openloop", "--voltage=24,24,24,24", "--duration", "0.2", "--out", out]) == 0
    summary = json.loads((Path(out) / "summary.json").read_text())
    assert summary["voltage_command"] == [24.0] * 4
    from skidbench.bench.timeseries import read_csv

    series = read_csv(Path(out) / "timeseries.csv")  # u1..u4: what the plant applied
    assert summary["voltage_applied_final"] == pytest.approx(
        [series[f"u{j}"][-1] for j in range(1, 5)], abs=1e-6)
    assert "applied voltages (V)" in capsys.readouterr().out


def test_library_runs_are_bounded_too(scenario) -> None:
    from skidbench.bench.scenario import ScenarioError, load_scenario
    from skidbench.bench.simulate import run_direct

    long = load_scenario(overrides=["motion.settle_time=599", "control.Ts=0.001"])
    with pytest.raises(ScenarioError, match="60000 periods"):
        run_direct(long, "A")


# ----------------------------------------------------------------------- atomic files
def test_a_write_that_fails_leaves_the_earlier_file(tmp_path) -> None:
    path = tmp_path / "metrics.json"
    write_json(path, {"earlier": 1})
    with pytest.raises(TypeError):
        write_json(path, {"new": object()})  # not JSON: fails half way
    assert json.loads(path.read_text()) == {"earlier": 1}
    rec = Recorder(["a", "b"])
    rec.add([1.0, 2.0])
    csv_path = tmp_path / "timeseries.csv"
    rec.write_csv(csv_path)
    rec.columns.append("c")  # a row shorter than the header: the writer trips on it

    class BoomError(Exception):
        pass

    import skidbench.bench.timeseries as ts

    real = ts.csv.writer

    def failing(fh):
        w = real(fh)

        class W:
            def writerow(self, row):
                if len(row) != 3:
                    raise BoomError
                w.writerow(row)

        return W()

    ts.csv.writer = failing
    try:
        with pytest.raises(BoomError):
            rec.write_csv(csv_path)
    finally:
        ts.csv.writer = real
    assert csv_path.read_text() == "a,b\n1,2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "timeseries.csv"]


@pytest.mark.subprocess
@pytest.mark.wallclock
def test_a_killed_run_leaves_the_earlier_run_whole_and_its_own_trace_partial(tmp_path) -> None:
    """SIGKILL mid-run: the earlier metrics.json and trace.log as they were, the new trace
    under its partial name."""
    out = tmp_path / "run"
    before = earlier_run(out)
    run = subprocess.Popen(CLI + ["run", "--controller", "B", "--mode", "realtime", "--quiet",
                                  "--out", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = out / "trace.partial.log"
    deadline = time.monotonic() + 30
    while not (partial.exists() and partial.stat().st_size > 20_000):
        assert time.monotonic() < deadline and run.poll() is None, run.communicate()
        time.sleep(0.05)
    run.send_signal(signal.SIGKILL)
    run.communicate(timeout=30)
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {k: after[k] for k in before} == before
    assert set(after) == set(before) | {"trace.partial.log"}


def test_an_interrupted_comparison_says_so_and_keeps_no_stale_report(tmp_path, monkeypatch,
                                                                     capsys) -> None:
    import skidbench.bench.cli as cli

    out = tmp_path / "cmp"
    out.mkdir()
    (out / "report.html").write_text("<html>an earlier comparison</html>")
    real = cli._one

    def interrupt_b(args, sc, letter, sub, bus):
        if letter == "B":
            return {"complete": False, "reason": "interrupted"}, 130, {}
        return real(args, sc, letter, sub, bus)

    monkeypatch.setattr(cli, "_one", interrupt_b)
    assert main(["compare", "--direct", "--quiet", "--out", str(out), *SET_TINY]) == 130
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) == {"A", "complete", "reason"} and m["complete"] is False
    assert m["reason"] == "B interrupted; C not run; D not run"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controllers"] == {"A": "complete", "B": "interrupted"}
    assert not (out / "report.html").exists()
    printed = capsys.readouterr().out
    assert "partial comparison" in printed and "Table 5" not in printed
