"""Traces in every python-can format: writers by extension, the exact candump writer, replay."""

from __future__ import annotations

import importlib.util
import json
import math
import time

import can
import pytest
from conftest import TINY_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.cli import main
from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.replay import replay
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.busload import frame_bits
from skidbench.canbus.trace import SIM_EPOCH, CandumpWriter, TraceError, TraceWriter, trace_format

from skidbench import dbc

TINY = [*TINY_MOTION, "motion.settle_time=0.1"]
FORMATS = ["asc", "blf", "csv", "trc", "db", "log.gz", "asc.gz", "csv.gz"]
HAS_MF4 = importlib.util.find_spec("asammdf") is not None


@pytest.fixture(scope="module")
def sc():
    return load_scenario(overrides=TINY)


@pytest.fixture(scope="module")
def log_run(sc, tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "trace.log"
    res = run_on_bus(sc, "B", interface="skidbench", channel="traces-log", trace_path=path,
                     robot_trace_path=path.with_name("robot.log"))
    assert res.outcome.exit_code == 0, res.outcome.reason
    return res, path, replay(path, sc)


def _same_indexes(a: dict, b: dict) -> None:
    for k in INDEX_KEYS:
        assert a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k])), k


# ----------------------------------------------------------------- format by name
@pytest.mark.parametrize(("name", "fmt"), [
    ("t.log", ".log"), ("T.BLF", ".blf"), ("x/y/t.asc", ".asc"), ("t.csv", ".csv"),
    ("t.trc", ".trc"), ("t.db", ".db"), ("t.log.gz", ".log.gz"),
    ("run.2024.asc.gz", ".asc.gz")])
def test_trace_format_follows_the_extension(name, fmt) -> None:
    assert trace_format(name) == fmt


@pytest.mark.parametrize(("name", "text"), [
    ("t.pcap", "no trace writer for .pcap"), ("trace", "has no extension"),
    ("t.blf.gz", "cannot write .blf gzip-compressed"), ("t.gz", "no trace writer"),
    ("t.txt", "writes .txt .* but cannot read it back"),
    ("t.txt.gz", "writes .txt .* but cannot read it back")])
def test_trace_names_python_can_cannot_write(name, text) -> None:
    with pytest.raises(TraceError, match=text) as err:
        trace_format(name)
    assert "\n" not in str(err.value)


def test_every_offered_format_is_one_python_can_reads() -> None:
    """What the bench writes it can replay: the offered formats are python-can's readers'."""
    from can.io.logger import MESSAGE_WRITERS
    from skidbench.canbus.trace import trace_formats
    from skidbench.canbus.tracereader import reader_formats

    offered = set(trace_formats())
    assert offered <= set(reader_formats()) and offered <= set(MESSAGE_WRITERS)
    assert {".log", ".asc", ".blf", ".csv", ".trc", ".db"} <= offered
    assert ".txt" in MESSAGE_WRITERS and ".txt" not in offered


@pytest.mark.skipif(HAS_MF4, reason="asammdf is installed: .mf4 is writable here")
def test_mf4_without_asammdf_says_what_to_install() -> None:
    with pytest.raises(TraceError, match=r"python-can\[mf4\]"):
        trace_format("t.mf4")


# ------------------------------------------------------------ the candump writer
def test_candump_writer_is_a_python_can_listener(tmp_path) -> None:
    """It plugs into python-can like its own writers: a Notifier feeds it from a bus."""
    assert issubclass(CandumpWriter, can.CanutilsLogWriter)
    assert issubclass(CandumpWriter, can.Listener)
    path = tmp_path / "notifier.log"
    tx = can.Bus(interface="skidbench", channel="notifier")
    rx = can.Bus(interface="skidbench", channel="notifier")
    writer = CandumpWriter(path, channel="vcan0", epoch=SIM_EPOCH)
    notifier = can.Notifier(rx, [writer])
    try:
        tx.send(can.Message(timestamp=0.000065, arbitration_id=0x181, data=b"\x01\x02",
                            is_extended_id=False))
        tx.send(can.Message(timestamp=0.5, arbitration_id=0x18FEF100, data=b"\xAA",
                            is_extended_id=True))
        tx.send(can.Message(timestamp=0.25, arbitration_id=0x080, is_remote_frame=True,
                            is_extended_id=False))  # earlier: written at the last time
        for _ in range(500):  # the notifier's thread writes them
            if writer.frames == 3:
                break
            time.sleep(0.01)
    finally:
        notifier.stop()
        rx.shutdown()
        tx.shutdown()
        writer.stop()
    lines = path.read_text().splitlines()
    assert lines[0] == "(1700000000.000065) vcan0 181#0102"  # exact digits, no suffix
    assert lines[1].startswith("(1700000000.500000) vcan0 18FEF100#AA")
    assert lines[2].startswith("(1700000000.500000) vcan0 080#R")
    msgs = list(can.LogReader(str(path)))
    assert [m.arbitration_id for m in msgs] == [0x181, 0x18FEF100, 0x080]
    assert msgs[1].is_extended_id and msgs[2].is_remote_frame


def test_every_frame_of_a_lockstep_trace_has_its_wire_time(log_run) -> None:
    """No two frames share a timestamp: each starts when the previous one left the wire."""
    _, path, _ = log_run
    codec = dbc.default_codec()
    for trace in (path, path.with_name("robot.log")):
        msgs = list(can.LogReader(str(trace)))
        assert len(msgs) > 1000
        us = [round(m.timestamp * 1e6) for m in msgs]
        for prev, cur, m in zip(us, us[1:], msgs, strict=False):
            assert cur - prev >= frame_bits(len(m.data)), (trace.name, prev, cur)
        # boot-up: 701..704 then the sensors, 65 us (55 + 10 bits) apart, from the epoch
        assert us[:4] == [SIM_EPOCH * 1_000_000 + 65 * k for k in range(4)]
        # SYNC k at k Ts exactly, when the bus is free
        syncs = [u for u, m in zip(us, msgs, strict=True) if m.arbitration_id == 0x080]
        assert (syncs[50] - syncs[49]) == 5000
        names = {codec.name_of(m.arbitration_id) for m in msgs}
        assert {"SYNC", "TPDO1_1", "RPDO1_1", "HEARTBEAT_1"} <= names


def test_the_emulated_robot_writes_what_it_saw(log_run) -> None:
    _, path, _ = log_run
    robot = list(can.LogReader(str(path.with_name("robot.log"))))
    ctrl = list(can.LogReader(str(path)))
    # the same frames cross the bus; the robot's trace ends when it stops listening
    assert len(robot) <= len(ctrl) and len(robot) > 0.95 * len(ctrl)
    assert {m.arbitration_id for m in robot} == {m.arbitration_id for m in ctrl}


# --------------------------------------------------------- run -> format -> replay
@pytest.mark.parametrize("ext", FORMATS)
def test_every_format_replays_to_the_same_indexes(ext, sc, log_run, tmp_path) -> None:
    _, _, want = log_run
    path = tmp_path / f"trace.{ext}"
    res = run_on_bus(sc, "B", interface="skidbench", channel=f"traces-{ext}",
                     trace_path=path)
    assert res.outcome.exit_code == 0
    got = replay(path, sc)
    assert got["replay"]["frames"] == want["replay"]["frames"] > 1000  # not "0 frames"
    assert got["replay"]["cycles"] == want["replay"]["cycles"]
    assert got["replay"]["skipped_lines"] == 0
    _same_indexes(got, want)
    _same_indexes(got["bus"], want["bus"])


@pytest.mark.skipif(not HAS_MF4, reason="asammdf not installed (pip install python-can[mf4])")
def test_mf4_replays_to_the_same_indexes(sc, log_run, tmp_path) -> None:
    path = tmp_path / "trace.mf4"
    run_on_bus(sc, "B", interface="skidbench", channel="traces-mf4", trace_path=path)
    _same_indexes(replay(path, sc), log_run[2])


@pytest.mark.wallclock
def test_trace_writer_flushes_text_within_50_ms_and_closes_twice(tmp_path) -> None:
    from skidbench.canbus.trace import FLUSH_INTERVAL

    for name in ("t.asc", "t.log"):
        w = TraceWriter(tmp_path / name)
        w.write(0.0, 0x181, b"\x01", rx=False)
        time.sleep(FLUSH_INTERVAL + 0.01)
        w.flush()
        assert "181" in (tmp_path / name).read_text()
        w.close()
        w.close()


# ---------------------------------------------------------------------------- CLI
def _tiny(argv: list[str]) -> list[str]:
    for item in TINY:
        argv += ["--set", item]
    return argv


def test_cli_run_trace_in_blf_is_not_an_abbreviation(tmp_path, capsys) -> None:
    trace = tmp_path / "t.blf"
    assert main(_tiny(["run", "--controller", "A", "--interface", "skidbench", "--quiet",
                       "--trace", str(trace), "--out", str(tmp_path / "o")])) == 0
    assert sum(1 for _ in can.LogReader(str(trace))) > 1000
    assert not (tmp_path / "o" / "trace.log").exists()
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["trace"] == str(trace)
    assert "t.blf" in capsys.readouterr().out


def test_cli_bad_trace_name_is_exit_2_before_anything_is_written(tmp_path, capsys) -> None:
    assert main(["run", "--controller", "A", "--trace", "t.pcap",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no trace writer for .pcap" in err[0]
    assert not (tmp_path / "o").exists()
    assert main(["compare", "--trace", "sub/t.asc", "--out", str(tmp_path / "c")]) == 2
    assert "give a file name" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_cli_replay_of_every_format(tmp_path, log_run, capsys) -> None:
    trace = tmp_path / "t.asc"
    assert main(_tiny(["run", "--controller", "B", "--interface", "skidbench", "--quiet",
                       "--estimator", "ideal", "--trace", str(trace),
                       "--out", str(tmp_path / "o")])) == 0
    assert main(_tiny(["replay", str(trace), "--out", str(tmp_path / "r")])) == 0
    out = capsys.readouterr().out
    assert f"{log_run[2]['replay']['frames']} frames" in out and "skipped 0 message(s)" in out


@pytest.mark.parametrize(("content", "text"), [
    (b"", "no frame of this bus in 0"),
    (b"garbage\n(1.0) can0 7E5#00\n", "no frame of this bus in 2 line(s) (skipped: "),
    (b"(1.0) can0 701#00\n(1.0) can0 080#01\n(1.005) can0 080#02\n",
     "3 frames but no control cycle"),
])
def test_cli_replay_without_frames_or_cycles_is_exit_2(tmp_path, capsys, content, text) -> None:
    trace = tmp_path / "t.log"
    trace.write_bytes(content)
    assert main(["replay", str(trace), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err
    assert not (tmp_path / "r").exists()


def test_cli_replay_of_a_damaged_blf_is_one_line(tmp_path, capsys) -> None:
    trace = tmp_path / "t.blf"
    trace.write_bytes(b"LOGG" + bytes(200))
    assert main(["replay", str(trace), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skidbench: error:")
