"""Frames on the controller's own IDs it did not send, odd and malformed frames, echoes."""

from __future__ import annotations

import json
import os
import socket

import can
import pytest
from conftest import TINY_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.interfaces import BusSettings, open_bus
from skidbench.canbus.port import CanPort

from skidbench import dbc

TINY = [*TINY_MOTION, "motion.settle_time=0.3"]


@pytest.fixture(scope="module")
def tiny():
    return load_scenario(overrides=TINY)


def _inject(settings: BusSettings, at_cycle: int, messages: list[can.Message]):
    """A setup hook: a third node on the bus sends ``messages`` at control cycle ``at_cycle``."""
    opened: list = []

    def setup(robot_node, node) -> None:
        bus = open_bus(settings)
        opened.append(bus)
        progress = node.on_cycle

        def on_cycle(k, n):
            if k == at_cycle:
                for msg in messages:
                    bus.send(msg)
            if progress is not None:
                progress(k, n)

        node.on_cycle = on_cycle

    return setup, opened


def _run(tiny, settings, messages, at_cycle=40, **kw):
    setup, opened = _inject(settings, at_cycle, messages)
    try:
        return run_on_bus(tiny, "A", interface=settings, setup=setup, **kw)
    finally:
        for bus in opened:
            bus.shutdown()


def _frame(fid: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw)


def test_a_forged_rpdo_is_traced_counted_and_stops_the_run(tiny, tmp_path) -> None:
    """2000 RPDOs 201#0F00C05D (24 V) from a third node: not acted on silently any more."""
    settings = BusSettings("virtual", "own-rpdo")
    trace = tmp_path / "t.log"
    forged = [_frame(0x201, bytes.fromhex("0F00C05D"))] * 2000
    res = _run(tiny, settings, forged, trace_path=trace)
    assert res.outcome.exit_code == 1
    assert res.outcome.reason.startswith("RPDO1_1 on the controller's own ID 0x201, not sent "
                                         "by this controller: an ID collision")
    assert 40 <= res.outcome.cycles <= 42
    assert res.bus_stats["foreign_frames"] == {"0x201 RPDO1_1": 2000}
    lines = trace.read_text().splitlines()
    assert sum(line.endswith(" 201#0F00C05D") for line in lines) == 2000  # all traced


def test_a_forged_nmt_reset_is_reported_as_such(tiny) -> None:
    res = _run(tiny, BusSettings("virtual", "own-nmt"), [_frame(0x000, b"\x81\x00")])
    assert res.outcome.exit_code == 1
    assert res.outcome.reason.startswith("NMT reset node for all nodes on the controller's own "
                                         "ID 0x000, not sent by this controller")


def test_a_forged_emcy_is_told_from_a_real_one(tiny) -> None:
    """An EMCY on drive 1's ID while drive 1 goes on reporting Operation enabled."""
    res = _run(tiny, BusSettings("virtual", "own-emcy"),
               [_frame(0x081, bytes.fromhex("1023020000000000"))])
    assert res.outcome.exit_code == 1
    assert "EMCY 0x2310 (overcurrent) on drive 1's ID 0x081 while drive 1 still reports " \
           "Operation enabled: a forged EMCY" in res.outcome.reason
    assert res.outcome.cycles <= 42  # stopped at once (0 V meanwhile)


def test_extended_remote_and_error_frames_are_not_taken_for_data_frames(tiny) -> None:
    """29-bit 0x181 with a Fault statusword, remote 0x182, an error frame: counted, ignored."""
    fault = bytes.fromhex("0802000000000000")
    odd = [can.Message(arbitration_id=0x181, data=fault, is_extended_id=True),
           can.Message(arbitration_id=0x182, is_extended_id=False, is_remote_frame=True, dlc=8),
           can.Message(arbitration_id=0x181, is_error_frame=True, is_extended_id=False,
                       data=fault),
           _frame(0x7AB, b"\x01\x02"), _frame(0x181, b"\x01")]  # unknown ID, short data
    res = _run(tiny, BusSettings("virtual", "own-odd"), odd)
    assert res.outcome.exit_code == 0, res.outcome.reason
    assert res.bus_stats["malformed_frames"] == {
        "0x181": {"error frame": 1, "extended ID": 1, "short data": 1},
        "0x182": {"remote frame": 1}, "0x7AB": {"unknown ID": 1}}
    assert res.bus_stats["foreign_frames"] == {}


@pytest.fixture()
def udp(tmp_path):
    """udp_multicast on a group and port of this test's own."""
    port = 20000 + (os.getpid() * 7 + 13) % 30000
    group = f"239.74.{163 + os.getpid() % 50}.{1 + (os.getpid() // 50) % 250}"
    return BusSettings("udp_multicast", group, None, {"port": port})


def test_own_echoes_on_udp_multicast_are_dropped_and_forged_frames_are_not(tiny, udp,
                                                                           capfd) -> None:
    """udp_multicast hands a node its own frames back: the ledger drops exactly those."""
    clean = run_on_bus(tiny, "A", interface=udp)
    assert clean.outcome.exit_code == 0, clean.outcome.reason
    assert clean.bus_stats["foreign_frames"] == {}
    assert clean.bus_stats["echoes_dropped"] == clean.bus_stats["frames_sent"]
    forged = _run(tiny, udp, [_frame(0x201, bytes.fromhex("0F00C05D"))])
    assert forged.outcome.exit_code == 1 and "0x201" in forged.outcome.reason
    assert forged.bus_stats["foreign_frames"] == {"0x201 RPDO1_1": 1}
    capfd.readouterr()


def test_malformed_udp_datagrams_are_counted_without_a_traceback(tiny, udp, capfd) -> None:
    opened = []

    def setup(robot_node, node) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        opened.append(sock)
        progress = node.on_cycle

        def on_cycle(k, n):
            if 30 <= k < 80:  # 500 over 50 cycles (all at once would overflow the socket)
                for _ in range(10):
                    sock.sendto(b"\xc1 not msgpack", (udp.channel, udp.options["port"]))
            if progress is not None:
                progress(k, n)

        node.on_cycle = on_cycle

    try:
        res = run_on_bus(tiny, "A", interface=udp, setup=setup)
    finally:
        for sock in opened:
            sock.close()
    assert res.outcome.exit_code == 0, res.outcome.reason
    bad = res.bus_stats["malformed_frames"]["unreadable"]
    assert sum(bad.values()) == 500
    assert all(reason.startswith("unreadable: could not unpack") for reason in bad)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception in callback" not in err


def test_the_port_claims_the_dbc_senders_ids() -> None:
    """Before it ever sent one, a foreign frame on a claimed ID is foreign (not data)."""
    codec = dbc.default_codec()
    a, b = open_bus("virtual", "own-claim"), open_bus("virtual", "own-claim")
    try:
        mine = CanPort(a, codec)
        mine.claim_sender("CONTROLLER")
        b.send(_frame(0x080, b"\x05"))
        b.send(_frame(0x181, bytes(8)))
        assert mine.recv_nowait() is None  # the foreign SYNC: the node acts on it first
        assert mine.foreign_total == 1 and mine.foreign_frames[-1].name == "SYNC"
        assert mine.recv_nowait().name == "TPDO1_1"
        assert mine.recv_nowait() is None
        assert mine.stats.received == 2
    finally:
        a.shutdown()
        b.shutdown()


def test_metrics_json_lists_foreign_and_malformed_frames(tmp_path, monkeypatch) -> None:
    """The CLI writes what the port counted (per ID, per reason) into metrics.json."""
    import skidbench.bench.can_run as can_run
    from skidbench.bench.cli import main

    real = can_run.run_on_bus

    def with_injection(sc, letter, **kw):
        settings = kw["interface"]
        setup, opened = _inject(settings, 20, [_frame(0x7AB, b"\x01"),
                                               _frame(0x201, bytes(4))])
        try:
            return real(sc, letter, setup=setup, **kw)
        finally:
            for bus in opened:
                bus.shutdown()

    monkeypatch.setattr(can_run, "run_on_bus", with_injection)
    assert main(["run", "--controller", "A", "--quiet", "--out", str(tmp_path),
                 *[a for kv in TINY for a in ("--set", kv)]]) == 1
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["bus_stats"]["foreign_frames"] == {"0x201 RPDO1_1": 1}
    assert m["bus_stats"]["malformed_frames"] == {"0x7AB": {"unknown ID": 1}}
    assert m["complete"] is False and "0x201" in m["reason"]


def _capture_robot(setup):
    """``setup``, keeping the robot node for the test."""
    box: dict = {}

    def wrapped(robot_node, node) -> None:
        box["robot"] = robot_node
        setup(robot_node, node)

    return wrapped, box


def test_a_trace_replayed_onto_the_robots_ids_is_reported_by_the_plant_once(tiny,
                                                                            caplog) -> None:
    """What ``python -m can.player`` of a bench trace does to a live plant: its TPDOs twice."""
    settings = BusSettings("skidbench", "own-replay")
    tpdo = dbc.frame_id(dbc.drive_frame_name("TPDO1", 2))
    replayed = [_frame(tpdo, bytes(8))] * 300 + [_frame(0x702, b"\x05")] * 3
    setup, opened = _inject(settings, 40, replayed)
    setup, box = _capture_robot(setup)
    caplog.set_level("WARNING", logger="skidbench.bench.robot")
    try:
        run_on_bus(tiny, "A", interface=settings, setup=setup)
    finally:
        for bus in opened:
            bus.shutdown()
    report = box["robot"].second_producer
    assert report is not None and "node 2 (DRIVE2)" in report and f"0x{tpdo:03X}" in report
    warnings = [r for r in caplog.records if r.name == "skidbench.bench.robot"]
    assert len(warnings) == 1 and report in warnings[0].getMessage()  # once, for 303 frames
    assert box["robot"].port.stats.foreign[tpdo] == 300


def test_a_boot_up_of_a_running_drive_is_a_second_producer_for_both_nodes(tiny) -> None:
    """A second plant on the channel boots: the controller stops naming the node, and the
    plant reports the other producer of its IDs."""
    settings = BusSettings("skidbench", "own-boot")
    setup, opened = _inject(settings, 40, [_frame(0x703, b"\x00")])
    setup, box = _capture_robot(setup)
    try:
        res = run_on_bus(tiny, "A", interface=settings, setup=setup)
    finally:
        for bus in opened:
            bus.shutdown()
    assert res.outcome.exit_code == 1
    assert res.outcome.reason.startswith("node 3 (DRIVE3) sent a boot-up although it was "
                                         "running and not reset: a second producer of node 3")
    assert 40 <= res.outcome.cycles <= 42
    report = box["robot"].second_producer
    assert report is not None and "node 3 (DRIVE3)" in report and "0x703" in report
