"""Hostile and careless input: bounds, duplicate keys, signals, earlier results (issue 19).

The bounds and what each command does on a signal are listed in docs/RELIABILITY.md.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from conftest import SHORT_MOTION, as_cli_sets, earlier_run
from skidbench.bench.cli import main
from skidbench.bench.faults.matrix import MATRIX_MOTION

SHORT = [a for kv in MATRIX_MOTION for a in ("--set", kv)]
"""A 0.8 s manoeuvre."""
CLI = [sys.executable, "-m", "skidbench.bench.cli"]


def _refused(capsys, argv: list[str], *needles: str) -> str:
    """The command exits 2 with one line on stderr holding every needle."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    for needle in needles:
        assert needle in err, err
    return err


# ------------------------------------------------------------------ duplicate keys
def test_a_fault_key_given_twice_is_refused(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    _refused(capsys, ["run", "--controller", "A", "--out", str(out),
                      "--fault", "loss:rate=0.1,rate=0.2"], "rate is given twice")
    assert not out.exists()  # before --out is touched


def test_a_vary_key_given_twice_is_refused(tmp_path, capsys) -> None:
    out = tmp_path / "mc"
    _refused(capsys, ["montecarlo", "--samples", "2", "--vary", "robot.mass=uniform(45,70)",
                      "--vary", "robot.mass=uniform(50,60)", "--out", str(out)],
             "robot.mass is given twice")
    assert not out.exists()


# ------------------------------------------------------------------ campaign size
def test_a_campaign_above_the_bound_is_refused_and_a_large_one_needs_yes(tmp_path,
                                                                          capsys) -> None:
    from skidbench.bench.campaign.plan import CONFIRM_RUNS, MAX_RUNS

    out = tmp_path / "mc"
    _refused(capsys, ["montecarlo", "--samples", "1000000", "--out", str(out)],
             "4000000 runs", str(MAX_RUNS))
    _refused(capsys, ["montecarlo", "--samples", "1000000", "--yes", "--out", str(out)],
             str(MAX_RUNS))
    n = CONFIRM_RUNS // 4 + 1
    _refused(capsys, ["montecarlo", "--samples", str(n), "--out", str(out)], "--yes")
    assert not out.exists()


def test_a_sweep_of_an_unknown_key_names_param_not_set(tmp_path, capsys) -> None:
    err = _refused(capsys, ["sweep", "--param", "robot.nope", "--values", "1", "--direct",
                            "--out", str(tmp_path / "s")], "--param robot.nope", "unknown key")
    assert "--set" not in err
    err = _refused(capsys, ["sweep", "--param", "robot.mass", "--values", "60", "--direct",
                            "--set", "robot.nope=1", "--out", str(tmp_path / "s")],
                   "--set 'robot.nope=1'")
    assert not (tmp_path / "s").exists()


def _wait_for_lines(path: Path, lines: int, proc: subprocess.Popen, timeout: float = 60.0
                    ) -> None:
    """Block until the trace being written at ``path`` has ``lines`` lines (the signal
    lands in the control phase however slow the start-up is)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before it was signalled"
        if path.exists() and path.read_bytes().count(b"\n") >= lines:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path.name} did not reach {lines} lines in {timeout:g} s")


# ------------------------------------------------------------------ frame floods
@pytest.mark.parametrize("fault, capacity", [
    ("babble:frame_rate=1e12", "at most 7407 frames/s of 8-byte frames at 1000000 bit/s"),
    ("babble:frame_rate=7500", "at most 7407 frames/s"),
    ("babble:frame_rate=20000,data=", "at most 18182 frames/s of 0-byte frames"),
    ("random_frames:count=100000000", "at most 8421 frames"),
    ("random_frames:count=1000000,start=0.1,end=0.3", "at most 2105 frames"),
])
def test_a_flood_beyond_what_the_wire_carries_is_refused(fault, capacity, tmp_path,
                                                          capsys) -> None:
    """Frame capacity: bit rate / (55 + 10 DLC) bits a frame (worst-case stuffing)."""
    out = tmp_path / "run"
    _refused(capsys, ["run", "--controller", "A", "--interface", "skidbench", *SHORT,
                      "--fault", fault, "--out", str(out)], "more than the wire carries",
             capacity)
    assert not out.exists()


def test_the_capacity_is_the_bus_bit_rate(tmp_path, capsys) -> None:
    _refused(capsys, ["run", "--controller", "A", "--interface", "skidbench", "--bitrate",
                      "125000", *SHORT, "--fault", "babble", "--out", str(tmp_path / "r")],
             "at most 926 frames/s of 8-byte frames at 125000 bit/s")
    assert main(["run", "--controller", "A", "--interface", "skidbench", "--estimator",
                 "ideal", "--quiet", *SHORT, "--fault", "babble:frame_rate=7400",
                 "--out", str(tmp_path / "ok")]) == 0  # just within 7407 frames/s


def _flooded_port(n: int):
    """A controller's port after ``n`` random frames (11/29-bit IDs, remote, error)."""
    import gc
    import tracemalloc

    import numpy as np
    from skidbench.canbus.faults import random_messages
    from skidbench.canbus.port import CanPort

    from skidbench import dbc

    bus = can.Bus(interface="virtual", channel=f"i19-flood-{n}")
    port = CanPort(bus, dbc.default_codec(), simulated=True, cycle_period=0.005)
    rng = np.random.default_rng(7)
    tracemalloc.start()
    try:
        for _ in range(n // 500):
            for msg in random_messages(rng, 500):
                port._decode(msg)
        gc.collect()
        held = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
        bus.shutdown()
    return port, held


@pytest.mark.slow
def test_a_port_keeps_flat_statistics_under_a_flood() -> None:
    """10x the random frames: the per-ID statistics, their metrics.json entry and the
    memory the port holds stay bounded (top IDs plus others), every frame still counted."""
    from skidbench.bench.can_run import MALFORMED_IDS_SHOWN, port_summary
    from skidbench.canbus.port import MALFORMED_KEYS

    _flooded_port(500)  # caches of the first flood (decoders, log records) out of the way
    small, held_small = _flooded_port(5_000)
    big, held_big = _flooded_port(50_000)
    for port in (small, big):
        assert MALFORMED_KEYS <= len(port.accounting.malformed) <= MALFORMED_KEYS + 8  # + 'others'
    sizes = []
    for port, n in ((small, 5_000), (big, 50_000)):
        summary = port_summary(port, 1.0)
        shown = summary["malformed_frames"]
        assert len(shown) <= MALFORMED_IDS_SHOWN + 2 and "others" in shown
        counted = (sum(sum(v.values()) for v in shown.values())
                   + sum(summary["foreign_frames"].values())
                   + sum(summary["frames"].values()))
        assert counted == summary["frames_received"] == n  # each frame once
        sizes.append(len(json.dumps(shown)))
        assert len(json.dumps(summary)) < 10_000  # the other entries: per DBC message
    assert sizes[1] < 1.2 * sizes[0], sizes
    # a structure per frame or per ID would hold about 10x (some MB) here
    assert held_big < 2 * held_small, (held_small, held_big)


# ------------------------------------------------------------------ lockstep signals
@pytest.mark.subprocess
@pytest.mark.wallclock
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_lockstep_run_between_cycles(sig, tmp_path) -> None:
    """A 131 s lockstep manoeuvre (about 4 s of wall time) signalled early: it stops at
    the next control cycle, not after the manoeuvre: exit 130 well within 3 s, drives at
    0 V and NMT pre-operational in the trace, trace complete, ``complete: false`` with
    the time reached."""
    run = subprocess.Popen(CLI + ["run", "--controller", "B", "--interface", "skidbench",
                                  "--estimator", "ideal", "--quiet", "--set",
                                  "motion.settle_time=120", "--out", str(tmp_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_lines(tmp_path / "trace.partial.log", 1500, run)
    signalled = time.monotonic()
    run.send_signal(sig)
    out, err = run.communicate(timeout=120)
    latency = time.monotonic() - signalled
    assert run.returncode == 130, err
    assert latency < 3.0, f"{latency:.2f} s from the signal to the exit"
    assert "stopped safely" in err and "Traceback" not in err
    assert "partial run: controller B stopped after" in out and "of 131.19 s" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is False and m["outcome"]["exit_code"] == 130
    assert m["reason"].startswith("interrupted")
    assert 0 < m["T"] < 100  # the time reached, far from the manoeuvre's end
    msgs = list(can.LogReader(str(tmp_path / "trace.log")))
    assert len(msgs) == (tmp_path / "trace.log").read_bytes().count(b"\n") > 1500
    assert any(x.arbitration_id == 0 and bytes(x.data) == b"\x80\x00" for x in msgs[-80:])
    assert not (tmp_path / "trace.partial.log").exists()


# ------------------------------------------------------------------ workers
def _process_tree(pid: int) -> list[int]:
    """Every descendant process of ``pid`` (from /proc)."""
    found: list[int] = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except FileNotFoundError:
        return found
    for task in tasks:
        try:
            children = (task / "children").read_text().split()
        except OSError:
            continue
        for child in map(int, children):
            found += [child, *_process_tree(child)]
    return found


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def _signal_with_workers(argv: list[str], out: Path, sig: int, ready, code: int = 130
                         ) -> tuple[str, list[int]]:
    """Start a command with workers, signal it once ``ready()``, return its stderr and
    the worker processes it had; it must exit ``code`` within 30 s and leave none running."""
    run = subprocess.Popen(CLI + [*argv, "--out", str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not ready():
        assert run.poll() is None, run.communicate()
        assert time.monotonic() < deadline, "no run finished in 120 s"
        time.sleep(0.1)
    workers = _process_tree(run.pid)
    run.send_signal(sig)
    _, err = run.communicate(timeout=30)  # the workers hold its pipes while they run
    assert run.returncode == code, err
    time.sleep(0.3)
    assert workers and not [p for p in workers if _running(p)], workers
    assert "Traceback" not in err
    return err, workers


@pytest.mark.subprocess
@pytest.mark.wallclock
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_fault_matrix_stops_its_workers_and_keeps_what_finished(
        sig, tmp_path) -> None:
    out = tmp_path / "m"
    err, _ = _signal_with_workers(
        ["faults", "--controllers", "ABCD", "--faults", "node_silent,babble", "--workers",
         "2", "--quiet"], out, sig, lambda: len(list(out.glob("runs/*/trace.log"))) >= 2)
    # ready at the second finished trace: a cell's trace takes its name just before its
    # row goes back to the parent, so at the first one no row may have arrived yet
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "interrupted" in lines[0] and "of 12 runs" in lines[0], err
    rows = (out / "faults.csv").read_text().splitlines()
    assert rows[0].startswith("fault,controller,outcome") and 1 < len(rows) < 13
    done = int(lines[0].split("interrupted: ")[1].split()[0])
    assert len(rows) - 1 == done
    assert not (out / "report.md").exists()


@pytest.mark.subprocess
def test_the_fault_matrix_workers_die_with_a_killed_parent(tmp_path) -> None:
    out = tmp_path / "m"
    _signal_with_workers(["faults", "--controllers", "ABCD", "--faults", "node_silent",
                          "--workers", "2", "--quiet"], out, signal.SIGKILL,
                         lambda: any(out.glob("runs/*/trace.log")), code=-signal.SIGKILL)


@pytest.mark.subprocess
def test_sigterm_to_a_campaign_stops_its_dask_workers(tmp_path) -> None:
    out = tmp_path / "mc"
    short = [a for kv in MATRIX_MOTION for a in ("--set", kv)]

    def ready() -> bool:
        samples = out / "samples.csv"
        return samples.exists() and samples.read_text().count("\n") >= 2

    err, _ = _signal_with_workers(["montecarlo", "--samples", "40", "--workers", "2",
                                   "--quiet", *short], out, signal.SIGTERM, ready)
    assert "interrupted" in err and "resume with" in err


# ------------------------------------------------------------------ sweeps
SWEEP_SHORT = as_cli_sets(SHORT_MOTION)


def test_a_sweep_above_its_bound_is_refused(tmp_path, capsys) -> None:
    from skidbench.bench.sweep import MAX_RUNS

    values = [f"{0.2 + 0.001 * k:.3f}" for k in range(MAX_RUNS // 4 + 1)]
    _refused(capsys, ["sweep", "--param", "motion.v_d", "--values", *values, "--direct",
                      "--out", str(tmp_path / "s")], f"at most {MAX_RUNS}", "runs")
    assert not (tmp_path / "s").exists()


@pytest.mark.subprocess
@pytest.mark.wallclock
def test_an_interrupted_sweep_keeps_its_runs_and_resumes(tmp_path, monkeypatch,
                                                         capsys) -> None:
    """SIGINT mid-sweep: exit 130, one line, the finished runs in sweep.json (complete:
    false) and sweep.csv; --resume runs only the others, and shows its progress."""
    out = tmp_path / "s"
    argv = ["sweep", "--param", "motion.v_d", "--values", "0.2", "0.25", "0.3", "0.35", "0.4",
            "0.45", "0.5", "0.55", "--controllers", "AB", "--direct", "--estimator", "ideal",
            *SWEEP_SHORT, "--out", str(out)]

    def finished() -> int:
        try:
            return json.loads((out / "sweep.json").read_text())["runs"]["finished"]
        except (OSError, ValueError, KeyError):
            return 0

    run = subprocess.Popen(CLI + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    deadline = time.monotonic() + 120
    while finished() < 2:
        assert run.poll() is None and time.monotonic() < deadline, run.communicate()
        time.sleep(0.05)
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=60)
    assert run.returncode == 130, err
    lines = [x for x in err.splitlines() if x.startswith("skidbench:")]
    assert len(lines) == 1 and "interrupted" in lines[0] and "--resume" in lines[0], err
    data = json.loads((out / "sweep.json").read_text())
    kept = data["runs"]["finished"]
    assert data["complete"] is False and 2 <= kept < 16 and len(data["results"]) == kept
    assert (out / "sweep.csv").read_text().count("\n") == kept + 1
    import skidbench.bench.simulate as simulate

    real, calls = simulate.run_direct, []

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(simulate, "run_direct", counted)
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 0
    assert len(calls) == 16 - kept  # only what was missing
    assert "sweep motion.v_d: 16/16" in capsys.readouterr().err  # the progress, as campaigns
    data = json.loads((out / "sweep.json").read_text())
    assert data["complete"] is True and len(data["results"]) == 16
    assert main([*argv[:-2], "--controllers", "A", "--out", str(out), "--resume"]) == 2


# ------------------------------------------------------------------ earlier traces
def test_a_negative_seed_is_bad_input_and_leaves_the_earlier_run_whole(tmp_path,
                                                                        capsys) -> None:
    out = tmp_path / "run"
    before = earlier_run(out)
    _refused(capsys, ["run", "--controller", "A", "--interface", "skidbench", "--set",
                      "seed=-1", "--out", str(out)], "seed must be an integer >= 0")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_failure_after_the_trace_is_opened_never_replaces_the_earlier_trace(
        tmp_path, monkeypatch, capsys) -> None:
    """An internal error once the run's trace is open: exit 1, the earlier trace.log and
    metrics.json as they were, the failed run's trace beside them under its partial name."""
    import skidbench.bench.can_run as can_run

    def broken(*args, **kwargs):
        raise RuntimeError("boom after the run")

    monkeypatch.setattr(can_run, "merge_truth", broken)
    out = tmp_path / "run"
    before = earlier_run(out)
    assert main(["run", "--controller", "A", "--interface", "skidbench", "--estimator",
                 "ideal", "--quiet", *SHORT, "--out", str(out)]) == 1
    assert "boom after the run" in capsys.readouterr().err
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {k: after[k] for k in before} == before
    assert set(after) == set(before) | {"trace.partial.log"}
    assert after["trace.partial.log"].count(b"\n") > 100  # the failed run's own, complete


# ------------------------------------------------------------------ one run per directory
def _names(out: Path) -> set[str]:
    return {p.name for p in out.iterdir()}


def test_a_result_directory_holds_one_runs_files(tmp_path) -> None:
    """A bus run, then a --direct run, another --trace name, a replay, in one --out: each
    leaves only its own files (the earlier run's trace removed once the new run is done)."""
    out = tmp_path / "run"
    bus = ["run", "--controller", "A", "--interface", "skidbench", "--estimator", "ideal",
           "--quiet", *SHORT, "--out", str(out)]
    assert main(bus) == 0
    assert _names(out) == {"metrics.json", "timeseries.csv", "trace.log"}
    assert main(["run", "--controller", "A", "--direct", "--estimator", "ideal", "--quiet",
                 *SHORT, "--out", str(out)]) == 0
    assert _names(out) == {"metrics.json", "timeseries.csv", "summary.json"}
    assert main([*bus, "--trace", str(out / "first.asc")]) == 0
    assert _names(out) == {"metrics.json", "timeseries.csv", "first.asc"}
    assert main(bus) == 0  # the default trace name again: first.asc goes
    assert _names(out) == {"metrics.json", "timeseries.csv", "trace.log"}
    source = tmp_path / "source.log"
    source.write_bytes((out / "trace.log").read_bytes())
    assert main(["replay", str(source), "--quiet", *SHORT, "--out", str(out)]) == 0
    assert _names(out) == {"metrics.json", "timeseries.csv"}
    assert main(bus) == 0
    assert main(["replay", str(out / "trace.log"), "--quiet", *SHORT, "--out", str(out)]) == 0
    assert _names(out) == {"metrics.json", "timeseries.csv", "trace.log"}  # its input stays


def test_a_direct_comparison_leaves_no_bus_trace_behind(tmp_path, monkeypatch) -> None:
    import skidbench.bench.report

    monkeypatch.setattr(skidbench.bench.report, "write_report", lambda *a, **k: None)  # no figures
    out = tmp_path / "cmp"
    for letter in "AB":
        (out / letter).mkdir(parents=True)
        (out / letter / "trace.log").write_text("(1700000000.000000) can0 080#01\n")
        (out / letter / "metrics.json").write_text('{"trace": "trace.log"}\n')
    assert main(["compare", "--direct", "--estimator", "ideal", "--quiet", *SHORT,
                 "--out", str(out)]) == 0
    for letter in "ABCD":
        assert _names(out / letter) == {"metrics.json", "timeseries.csv", "summary.json"}



@pytest.mark.subprocess
def test_a_pool_worker_dies_quietly_on_sigterm_whatever_handler_it_forked_with() -> None:
    """Workers fork with the parent's SIGTERM handler (KeyboardInterrupt, while the matrix
    runs): the worker set-up puts SIGTERM back to its default, so an idle worker that
    stop_pool terminates prints no traceback (it did, under load, in the SIGINT case)."""
    script = (
        "import signal, sys\n"
        "from skidbench.bench.campaign.cli import sigterm_as_interrupt\n"
        "from skidbench.bench.faults.matrix import _worker_signals\n"
        "with sigterm_as_interrupt():\n"
        "    _worker_signals()\n"
        "    print(signal.getsignal(signal.SIGTERM) is signal.SIG_DFL,\n"
        "          signal.getsignal(signal.SIGINT) is signal.SIG_IGN)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert (done.returncode, done.stdout.split()) == (0, ["True", "True"]), done.stderr

if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])
