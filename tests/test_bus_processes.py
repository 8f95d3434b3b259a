"""Plant and controller as separate processes (skidbench-unix, udp_multicast); real time;
sessions after a killed controller; CLI errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest
from conftest import SHORT_MOTION, as_cli_sets, wait_until_on_bus
from skidbench.bench.cli import main
from skidbench.bench.metrics import INDEX_KEYS

SHORT = as_cli_sets(SHORT_MOTION)
CLI = [sys.executable, "-m", "skidbench.bench.cli"]


def _group() -> str:
    """A multicast group of this test run's own."""
    return f"239.74.{163 + os.getpid() % 50}.{1 + (os.getpid() // 50) % 250}"


def _env() -> dict[str, str]:
    """A UDP port of this test run's own, through python-can's CAN_CONFIG.

    python-can binds its multicast socket to the port on every address, so on Linux a
    bus receives every group joined on that port anywhere on the host: benches running
    at the same time (other test runs) need their own port, not only their own group.
    """
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["CAN_CONFIG"] = json.dumps({"port": 20000 + os.getpid() % 30000})
    return env


def _wait_for_lines(path, lines: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Block until the trace being written at ``path`` has ``lines`` lines (it is flushed
    every 50 ms), so a signal lands in the control phase however slow the start-up is."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before it was interrupted"
        if path.exists() and path.read_bytes().count(b"\n") >= lines:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path.name} did not reach {lines} lines in {timeout:g} s")


def _local(tmp_path) -> list[str]:
    """The README's two-process bus: skidbench-unix on a channel of this test's own."""
    return ["--interface", "skidbench-unix", "--channel", str(tmp_path / "bus")]


@pytest.mark.subprocess
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_plant_and_controller_in_two_processes(mode, tmp_path) -> None:
    plant_trace = tmp_path / "plant.log"
    plant = subprocess.Popen(CLI + ["plant", *_local(tmp_path), "--mode", mode,
                                    "--trace", str(plant_trace), "--trace-channel", "vcan3",
                                    *SHORT],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until_on_bus(plant)
        ctrl = subprocess.run(CLI + ["controller", "--controller", "B", *_local(tmp_path),
                                     "--mode", mode, "--trace", str(tmp_path / "ctrl.asc"),
                                     "--out", str(tmp_path), *SHORT],
                              capture_output=True, text=True, timeout=240)
        assert ctrl.returncode == 0, ctrl.stderr
        assert "finished" in ctrl.stderr
    finally:
        plant.send_signal(signal.SIGTERM)
        _, err = plant.communicate(timeout=30)
    assert plant.returncode == 0, err
    assert "stopped" in err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(INDEX_KEYS) <= set(m)
    assert m["outcome"]["exit_code"] == 0 and m["complete"] is True
    # slip compensation still holds the path when the plant is another process
    assert m["e_p_max"] < 0.15
    # the estimator's NEES per component, from the control log
    assert all(0.0 < m["estimator"][f"nees_{k}"] < 20.0 for k in ("vx", "vy", "Omega"))
    # the same timing and bus statistics as skidbench run
    assert m["timing"]["drive_pdos_due"] == 8 * m["outcome"]["cycles"]
    assert m["bus_stats"]["frames_received"] > 10_000 and m["bus_stats"]["foreign_frames"] == {}
    if mode == "realtime":
        assert m["timing"]["clock"]["thread"] and m["timing"]["sync_period_s"]["median"] < 1e-3
    msgs = list(can.LogReader(str(tmp_path / "ctrl.asc")))  # --trace: in the format asked
    assert len(msgs) > 1000 and not (tmp_path / "trace.log").exists()
    # the emulated robot's own trace, with the channel name asked for
    lines = plant_trace.read_text().splitlines()
    assert len(lines) > 1000 and all(" vcan3 " in line for line in lines)
    assert "wrote" in err and str(plant_trace) in err


def _session(tmp_path, name: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + ["controller", "--controller", "B", *_local(tmp_path),
                                 "--mode", "lockstep", "--quiet", "--out",
                                 str(tmp_path / name), *extra, *SHORT],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.subprocess
def test_two_plants_on_one_channel_are_reported_by_the_new_plant_and_the_controller(
        tmp_path) -> None:
    """A plant started twice on one skidbench-unix channel: the controller does not fail on
    the doubled SDO answers; it refuses to start and names the node, and so does the plant."""
    logs = [tmp_path / f"plant{i}.err" for i in range(2)]
    plants = []
    try:
        for log in logs:
            with log.open("w") as err:
                plants.append(subprocess.Popen(
                    CLI + ["plant", *_local(tmp_path), "--mode", "lockstep", *SHORT],
                    stdout=subprocess.DEVNULL, stderr=err, text=True))
            _wait_for_text(log, "emulated robot on", plants[-1])
        ctrl = _session(tmp_path, "twice", "--reset-world")
        for log, plant in zip(logs, plants, strict=True):
            _wait_for_text(log, "emulated robot: another producer of node ", plant)
    finally:
        for plant in plants:
            plant.send_signal(signal.SIGTERM)
            plant.communicate(timeout=30)
    errs = [log.read_text() for log in logs]
    assert ctrl.returncode == 1, ctrl.stderr
    assert "Unknown SDO command" not in ctrl.stderr
    assert "refusing to start: node " in ctrl.stderr
    assert "sent a boot-up although it was running and not reset: a second producer of " \
        "node" in ctrl.stderr
    for err in errs:  # the new plant hears the first one's boot-ups, and the other way round
        assert err.count("emulated robot: another producer of node ") == 1, err


def _wait_for_text(path, text: str, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    """Block until the file a process writes its stderr to holds ``text``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in path.read_text():
            return
        assert proc.poll() is None, path.read_text()
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {path.name} in {timeout:g} s:\n{path.read_text()}")


@pytest.mark.subprocess
@pytest.mark.wallclock
def test_a_session_after_a_killed_one_gives_the_same_indexes_as_the_first(tmp_path) -> None:
    """SIGKILL of the controller mid-motion (two processes, lockstep): the drives fault on
    the watchdog (EMCY 0x8130, 0 V); the next session does not go on with that motion: it
    holds the robot until it stands still, and says so; --reset-world puts the emulated
    robot back where the first session found it: the same indexes to the last digit."""
    plant_trace = tmp_path / "plant.log"
    plant = subprocess.Popen(CLI + ["plant", *_local(tmp_path), "--mode", "lockstep",
                                    "--trace", str(plant_trace), *SHORT],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until_on_bus(plant)
        first = _session(tmp_path, "first", "--reset-world")
        assert first.returncode == 0, first.stderr
        killed = subprocess.Popen(CLI + ["controller", "--controller", "B", *_local(tmp_path),
                                         "--mode", "lockstep", "--quiet",
                                         "--out", str(tmp_path / "killed"), *SHORT],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        partial = tmp_path / "killed" / "trace.partial.log"
        deadline = time.monotonic() + 60
        while not (partial.exists() and partial.stat().st_size > 300_000):  # mid-manoeuvre
            assert time.monotonic() < deadline and killed.poll() is None, killed.communicate()
            time.sleep(0.02)
        killed.send_signal(signal.SIGKILL)
        killed.communicate(timeout=30)
        time.sleep(1.5)  # longer than the plant's 1 s lockstep watchdog
        held = _session(tmp_path, "held")
        again = _session(tmp_path, "again", "--reset-world")
        assert again.returncode == 0, again.stderr
    finally:
        plant.send_signal(signal.SIGTERM)
        plant.communicate(timeout=30)
    a = json.loads((tmp_path / "first" / "metrics.json").read_text())
    b = json.loads((tmp_path / "again" / "metrics.json").read_text())
    assert {k: b[k] for k in INDEX_KEYS} == {k: a[k] for k in INDEX_KEYS}
    # the watchdog faulted the drives of the dead controller
    codec_lines = plant_trace.read_text().splitlines()
    assert sum(line.split()[-1].startswith(("081#3081", "082#3081", "083#3081", "084#3081"))
               for line in codec_lines) >= 4
    # the session without a reset was told, and did not start from someone else's motion
    assert "note: controller B: the robot was moving at start" in held.stderr, held.stderr
    assert "from the start of the desired path" in held.stderr


@pytest.mark.wallclock
def test_realtime_run_records_jitter_and_missed_cycles(tmp_path) -> None:
    assert main(["run", "--controller", "A", "--mode", "realtime", "--quiet",
                 "--out", str(tmp_path), *SHORT]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    timing = m["timing"]
    assert timing["sync_jitter_s"]["median"] < 0.002  # SYNC close to its deadlines
    assert timing["missed_cycles"] >= 0
    assert {"late_frames", "missing_frames", "lost_frames", "drive_pdos_due",
            "missing_fraction", "zeroed_commands", "degraded"} <= set(timing)
    assert "held_values" not in timing  # it only repeated missing_frames
    assert timing["drive_pdos_due"] == 8 * m["outcome"]["cycles"]
    assert timing["late_frames"] + timing["lost_frames"] == timing["missing_frames"]
    assert timing["clock"]["thread"] and timing["clock"]["scheduler"]
    assert m["degraded"] == timing["degraded"] and m["complete"] is True
    assert m["outcome"]["cycles"] > 500
    assert 0.0 < m["bus_stats"]["bus_load"] < 0.6


@pytest.mark.subprocess
def test_plant_stops_cleanly_on_sigint() -> None:
    plant = subprocess.Popen(CLI + ["plant", "--bus", "udp_multicast", "--channel", _group()],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=_env())
    wait_until_on_bus(plant)
    plant.send_signal(signal.SIGINT)
    _, err = plant.communicate(timeout=30)
    assert plant.returncode == 0
    assert "Traceback" not in err


@pytest.mark.parametrize("argv, text", [
    (["run", "--controller", "A", "--bus", "nosuch"], "unknown interface 'nosuch'"),
    (["run", "--controller", "A", "--interface", "nosuch"], "python-can offers: "),
    (["run", "--controller", "Q"], "unknown controller"),
    (["run", "--controller", "A", "--dbc", "/nonexistent.dbc"], "DBC file not found"),
    (["run", "--controller", "A", "--set", "ground.mu_z=1"], "unknown key ground.mu_z"),
    (["controller", "--controller", "A", "--bus", "socketcan", "--channel", "nocan0"],
     "cannot open socketcan"),
])
def test_bad_bus_input_is_one_line_exit_2(argv, text, tmp_path, capsys) -> None:
    assert main([*argv, *(["--out", str(tmp_path)] if argv[0] == "run" else [])]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skidbench: error:") and text in err and "\n" not in err


def test_broken_dbc_is_one_line_exit_2(tmp_path, capsys) -> None:
    bad = tmp_path / "broken.dbc"
    bad.write_text('VERSION ""\nBO_ 385 X: 8 Y\n SG_ broken')
    assert main(["run", "--controller", "A", "--dbc", str(bad), "--out", str(tmp_path)]) == 2
    assert "broken.dbc" in capsys.readouterr().err


@pytest.mark.subprocess
@pytest.mark.wallclock
def test_udp_multicast_two_processes_still_work(tmp_path) -> None:
    """The other two-process choice (reachable from the network: see docs/CAN_BENCH.md)."""
    group = _group()
    plant = subprocess.Popen(CLI + ["plant", "--bus", "udp_multicast", "--channel", group,
                                    "--mode", "realtime", *SHORT],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=_env())
    try:
        wait_until_on_bus(plant)
        ctrl = subprocess.run(CLI + ["controller", "--controller", "A", "--bus",
                                     "udp_multicast", "--channel", group, "--mode",
                                     "realtime", "--out", str(tmp_path), *SHORT],
                              capture_output=True, text=True, timeout=120, env=_env())
        assert ctrl.returncode == 0, ctrl.stderr
    finally:
        plant.send_signal(signal.SIGTERM)
        plant.communicate(timeout=30)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["bus_stats"]["foreign_frames"] == {}  # its own echoes are not foreign
    assert m["bus_stats"]["echoes_dropped"] > 0.9 * m["bus_stats"]["frames_sent"]


@pytest.mark.subprocess
@pytest.mark.wallclock
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupting_a_run_stops_safely_and_keeps_everything(sig, tmp_path) -> None:
    """Ctrl-C / SIGTERM mid-run: exit 130, drives stopped, trace complete, results written."""
    run = subprocess.Popen(CLI + ["run", "--controller", "B", "--mode", "realtime", "--quiet",
                                  "--out", str(tmp_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_lines(tmp_path / "trace.partial.log", 1500, run)  # mid-run, whatever the load
    run.send_signal(sig)
    out, err = run.communicate(timeout=60)
    assert run.returncode == 130, err
    assert "stopped safely" in err and "Traceback" not in err
    # a partial run says so, and prints no index table as if it were complete
    assert "partial run: controller B stopped after" in out
    assert "e_p,max" not in out and "rank in brackets" not in out
    msgs = list(can.LogReader(str(tmp_path / "trace.log")))
    lines = (tmp_path / "trace.log").read_text().splitlines()
    assert len(msgs) == len(lines) > 1000  # every line complete and readable
    assert any(m.arbitration_id == 0 and bytes(m.data) == b"\x80\x00" for m in msgs[-80:])
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["outcome"]["exit_code"] == 130
    assert m["complete"] is False and m["reason"].startswith("interrupted")
    assert (tmp_path / "timeseries.csv").stat().st_size > 0
    assert not (tmp_path / "trace.partial.log").exists()  # renamed once complete
