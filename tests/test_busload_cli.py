"""`skidbench busload`: the DBC's bus load at a control rate, and what a run measures."""

from __future__ import annotations

import re

import pytest
from conftest import SHORT_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.cli import main
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.busload import compute_busload
from skidbench.dbc import default_database

from skidbench import dbc

LAST_LINE = re.compile(r"bus load: \d+\.\d % of \d+ bit/s")
SHORT = list(SHORT_MOTION)


def _run(capsys, *argv: str) -> tuple[int, list[str], str]:
    code = main(["busload", *argv])
    cap = capsys.readouterr()
    return code, cap.out.splitlines(), cap.err


def _load(last: str) -> float:
    return float(last.split()[2])


def test_default_load_and_last_line(capsys) -> None:
    code, out, err = _run(capsys)
    assert code == 0
    assert err == ""
    assert out[-1] == "bus load: 44.7 % of 1000000 bit/s"
    assert LAST_LINE.fullmatch(out[-1])
    assert 0 < _load(out[-1]) <= 50
    assert any(line.startswith("TPDO1_1") for line in out)
    assert any(line.startswith("total") for line in out)


def test_rate_400_warns(capsys) -> None:
    code, out, err = _run(capsys, "--rate", "400")
    assert code == 0
    assert LAST_LINE.fullmatch(out[-1])
    assert 50 < _load(out[-1]) <= 100
    assert err.splitlines()[0].startswith("warning:")


def test_rate_1000_fails_but_prints_total(capsys) -> None:
    code, out, err = _run(capsys, "--rate", "1000")
    assert code == 1
    assert LAST_LINE.fullmatch(out[-1])
    assert _load(out[-1]) > 100
    assert any(line.startswith("total") for line in out)
    assert len(err.splitlines()) == 1


def test_bitrate_option(capsys) -> None:
    code, out, _ = _run(capsys, "--bitrate", "500000")
    assert code == 0
    assert out[-1] == "bus load: 89.4 % of 500000 bit/s"


@pytest.mark.parametrize("argv", [
    ["--rate", "0"], ["--rate", "-200"], ["--rate", "abc"], ["--rate", "nan"],
    ["--rate", "inf"], ["--bitrate", "0"], ["--bitrate", "-1"], ["--bitrate", "fast"],
    ["--dbc", "/does/not/exist.dbc"],
])
def test_bad_input_is_one_line_exit_2(capsys, argv: list[str]) -> None:
    code, out, err = _run(capsys, *argv)
    assert code == 2
    assert out == []
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("skidbench: error:")


def test_measured_load_of_a_lockstep_run_agrees() -> None:
    res = run_on_bus(load_scenario(overrides=SHORT), "A", channel="busload-cli-test")
    assert res.outcome.exit_code == 0
    st = res.bus_stats
    measured = st["bus_load"]
    # The computed load counts only the DBC's cyclic frames at their cycle times, and only
    # those this run sends (no EMCY: nothing failed). The measured load (every frame the
    # controller sent or received, 55 + 10·DLC bits, over the SYNC-counted run time) also
    # holds the event frames the table counts as 0 Hz (NMT start/stop, boot-up heartbeats),
    # while the controller's own CTRL_* frames miss the first and last cycles; and the
    # 100 ms frames round to whole frames over a 5 s run. Each effect is well below 1 %.
    absent = {m.name: 0.0 for m in default_database().messages if m.name not in st["frames"]}
    computed = compute_busload(default_database(), rates=absent, control_rate=200.0)
    assert "NMT" in st["frames"] and computed.row("NMT").rate_hz == 0.0
    # nothing failed (no EMCY), nobody reset the emulated world (the bench-only BENCH_RESET),
    # and the controller configures the drives over SDO, not the sensor nodes
    sensor_sdo = {dbc.node_frame_name(kind, n) for kind in ("SDO_REQ", "SDO_RESP")
                  for n in (dbc.IMU_NODE, dbc.GNSS_NODE, dbc.REFPOSE_NODE)}
    assert all(name.startswith("EMCY") or name == "BENCH_RESET" or name in sensor_sdo
               for name in absent)
    assert measured == pytest.approx(computed.load, rel=0.10)
