"""Any python-can interface: names, python-can's configuration, bit rate, the in-process bus."""

from __future__ import annotations

import gc
import json
import threading
import time

import can
import pytest
from conftest import TINY_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.cli import main
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.inprocess import InProcessBus
from skidbench.canbus.interfaces import (
    BusError,
    BusSettings,
    available_interfaces,
    open_bus,
    resolve,
)

TINY = [*TINY_MOTION, "motion.settle_time=0.0"]


# --------------------------------------------------------------- names and errors
def test_every_python_can_interface_and_the_plugin_are_known() -> None:
    names = available_interfaces()
    for builtin in ("virtual", "udp_multicast", "socketcan", "pcan", "kvaser", "slcan",
                    "gs_usb", "vector"):
        assert builtin in names
    assert "skidbench" in names  # our entry point, seen by python-can itself
    assert "skidbench" in can.interfaces.VALID_INTERFACES
    bus = can.Bus(interface="skidbench", channel="plugin-test")
    try:
        assert isinstance(bus, InProcessBus)
    finally:
        bus.shutdown()


def test_unknown_interface_lists_what_python_can_offers() -> None:
    with pytest.raises(BusError) as err:
        resolve("carrier-pigeon")
    text = str(err.value)
    assert "\n" not in text and text.startswith("unknown interface 'carrier-pigeon'")
    for name in ("pcan", "kvaser", "slcan", "socketcan", "virtual", "skidbench"):
        assert name in text


def test_unknown_interface_from_the_environment_says_so(monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nosuchcan")
    with pytest.raises(BusError, match=r"unknown interface 'nosuchcan' .*environment"):
        resolve()


def test_a_bus_that_cannot_open_is_one_line() -> None:
    with pytest.raises(BusError, match=r"^cannot open socketcan channel 'nocan7': "):
        open_bus("socketcan", "nocan7")


# -------------------------------------------------------- python-can's configuration
def test_nothing_configured_gives_virtual() -> None:
    s = resolve()
    assert (s.interface, s.channel, s.bitrate) == ("virtual", "skidbench", None)
    assert resolve(default="skidbench").interface == "skidbench"


def test_configuration_from_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "skidbench")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    s = resolve()
    assert (s.interface, s.channel, s.bitrate) == ("skidbench", "from-env", 250000)
    bus = open_bus(s)
    try:
        assert bus.channel_id == "from-env" and bus.bitrate == 250000
    finally:
        bus.shutdown()
    # CAN_CONFIG: python-can's JSON form, for any other option
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"receive_own_messages": True}))
    assert resolve().options == {"receive_own_messages": True}


def test_given_options_override_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "skidbench")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    s = resolve("virtual", "given", 125000)
    assert (s.interface, s.channel, s.bitrate) == ("virtual", "given", 125000)


def test_configuration_from_a_file(tmp_path) -> None:
    ini = tmp_path / "can.ini"
    ini.write_text("[default]\ninterface = skidbench\nchannel = from-ini\nbitrate = 500000\n")
    s = resolve(config_file=ini)
    assert (s.interface, s.channel, s.bitrate) == ("skidbench", "from-ini", 500000)
    with pytest.raises(BusError, match="CAN config file not found"):
        resolve(config_file=tmp_path / "nope.ini")


def test_configuration_from_the_home_canrc(tmp_path, monkeypatch) -> None:
    """python-can's own locations (~/.canrc here), and the environment before them."""
    import can.util

    (tmp_path / ".canrc").write_text("[default]\ninterface = skidbench\nchannel = home\n")
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/.canrc"])
    s = resolve()
    assert (s.interface, s.channel) == ("skidbench", "home")
    monkeypatch.setenv("CAN_CHANNEL", "env-wins")
    assert resolve().channel == "env-wins"


def test_bitrate_reaches_the_bus(monkeypatch) -> None:
    """--bitrate is passed to can.Bus for every interface (virtual ignores it, as python-can
    documents; the in-process bus records it)."""
    seen = {}
    real_bus = can.Bus

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real_bus(*args, **kwargs)

    monkeypatch.setattr("skidbench.canbus.interfaces.can.Bus", spy)
    bus = open_bus(resolve("virtual", "rate-test", 125000))
    bus.shutdown()
    assert seen["bitrate"] == 125000 and seen["interface"] == "virtual"
    bus = open_bus(resolve("skidbench", "rate-test", 125000))
    try:
        assert bus.bitrate == 125000
    finally:
        bus.shutdown()
    with pytest.raises(BusError, match="bit rate must be > 0"):
        resolve("virtual", bitrate=0)


def test_bitrate_sets_wire_times_and_bus_load() -> None:
    sc = load_scenario(overrides=TINY)
    fast = run_on_bus(sc, "A", interface="skidbench", channel="rate-1m")
    slow = run_on_bus(sc, "A", interface=BusSettings("skidbench", "rate-500k", 500_000))
    assert fast.bus_stats["bitrate"] == 1_000_000 and slow.bus_stats["bitrate"] == 500_000
    assert slow.bus_stats["bits"] == fast.bus_stats["bits"]
    assert slow.bus_stats["bus_load"] == pytest.approx(2 * fast.bus_stats["bus_load"])


def test_cli_takes_the_interface_from_the_environment(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "skidbench")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    argv = ["run", "--controller", "A", "--quiet", "--estimator", "ideal", "--out",
            str(tmp_path)]
    for item in TINY:
        argv += ["--set", item]
    assert main(argv) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["bus_interface"] == "skidbench" and m["bus_stats"]["bitrate"] == 500000


def test_cli_bad_bitrate_and_config_are_exit_2(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--controller", "A", "--bitrate", "fast", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert main(["run", "--controller", "A", "--can-config", str(tmp_path / "none.ini"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"skidbench: error: CAN config file not found: {tmp_path / 'none.ini'}"
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------- the in-process bus
def test_in_process_receivers_get_their_own_message_named_by_the_channel() -> None:
    a = InProcessBus("share", receive_own_messages=True)
    b, c = InProcessBus("share"), InProcessBus("share")
    other = InProcessBus("elsewhere")
    try:
        msg = can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False,
                          timestamp=12.5)
        a.send(msg)
        msg.data[0] = 0xFF  # the sender reuses its message: what was sent stays sent
        got = [bus.recv(0) for bus in (a, b, c)]
        assert len({id(m) for m in got} | {id(msg)}) == 4  # each its own message
        assert len({id(m.data) for m in got}) == 3  # and its own data
        for m in got:
            assert (m.arbitration_id, bytes(m.data), m.timestamp) == (0x181, b"\x01\x02", 12.5)
            assert m.channel == "share"
        assert [m.is_rx for m in got] == [False, True, True]  # a's is its own echo
        got[1].data[1] = 0x77
        assert bytes(got[2].data) == b"\x01\x02"  # a receiver changes only its own
        assert other.recv(0) is None  # channels are separate
        b.send(can.Message(arbitration_id=1))
        assert a.recv(0).arbitration_id == 1 and c.recv(0).arbitration_id == 1
    finally:
        for bus in (a, b, c, other):
            bus.shutdown()


def test_in_process_frames_without_a_timestamp_get_the_reception_time() -> None:
    a, b = InProcessBus("stamps"), InProcessBus("stamps")
    locked = InProcessBus("stamps", lockstep=True)
    try:
        before = time.time()
        a.send(can.Message(arbitration_id=2))  # no timestamp: 0.0
        after = time.time()
        assert before <= b.recv(0).timestamp <= after
        assert locked.recv(0).timestamp == 0.0  # lockstep: simulated time starts at 0 s
        a.send(can.Message(arbitration_id=3, timestamp=4.25))
        assert b.recv(0).timestamp == 4.25 and locked.recv(0).timestamp == 4.25
    finally:
        for bus in (a, b, locked):
            bus.shutdown()


def test_in_process_frames_pass_as_sent_only_between_lockstep_buses() -> None:
    """The bench's ports in a lockstep run (both buses lockstep=True) share a frame; a
    python-can user on the same channel still gets its own copy, and so does a lockstep
    port from a user's bus."""
    port_a, port_b = (InProcessBus("lockstep-share", lockstep=True) for _ in range(2))
    user = InProcessBus("lockstep-share")
    try:
        msg = can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False)
        port_a.send(msg)
        assert port_b.recv(0) is msg
        mine = user.recv(0)
        assert mine is not msg and mine.data is not msg.data and mine.timestamp > 0.0
        theirs = can.Message(arbitration_id=0x201, data=b"\x02", is_extended_id=False)
        user.send(theirs)
        got = [port_a.recv(0), port_b.recv(0)]
        assert all(m is not theirs and m.timestamp == 0.0 for m in got)
    finally:
        for bus in (port_a, port_b, user):
            bus.shutdown()


def test_in_process_send_periodic_with_a_modifier_does_not_change_received_frames() -> None:
    a, b = InProcessBus("cyclic"), InProcessBus("cyclic")

    def bump(msg: can.Message) -> None:
        msg.data[0] = (msg.data[0] + 1) % 256

    try:
        task = a.send_periodic(can.Message(arbitration_id=0x123, data=[0] * 8), 0.002,
                               modifier_callback=bump)
        got = [b.recv(5.0) for _ in range(6)]
        task.stop()
        assert [m.data[0] for m in got] == [1, 2, 3, 4, 5, 6]
    finally:
        a.shutdown()
        b.shutdown()


def test_in_process_closed_and_forgotten_buses() -> None:
    """recv after shutdown raises; a bus nobody holds leaves its channel (no queue grows)."""
    a, b = InProcessBus("closing"), InProcessBus("closing")
    a.send(can.Message(arbitration_id=5))
    b.shutdown()
    with pytest.raises(can.CanOperationError):
        b.recv(0)
    with pytest.raises(can.CanOperationError):
        b.recv(0.01)
    forgotten = InProcessBus("closing")
    inbox = forgotten._inbox
    del forgotten
    gc.collect()
    for _ in range(100):
        a.send(can.Message(arbitration_id=6))
    assert not inbox.queue and inbox not in a._inbox.receivers
    a.shutdown()
    assert {"interface": "skidbench", "channel": "closing"} not in \
        InProcessBus._detect_available_configs()


def test_detect_available_configs_lists_the_channels_that_exist(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    buses = [InProcessBus("found-here"), can.Bus(interface="skidbench-unix", channel="found")]
    try:
        configs = can.detect_available_configs(["skidbench", "skidbench-unix"])
        assert {"interface": "skidbench", "channel": "found-here"} in configs
        assert {"interface": "skidbench-unix", "channel": "found"} in configs
    finally:
        for bus in buses:
            bus.shutdown()
    configs = can.detect_available_configs(["skidbench", "skidbench-unix"])
    assert {"interface": "skidbench", "channel": "found-here"} not in configs
    assert {"interface": "skidbench-unix", "channel": "found"} not in configs


def test_in_process_receive_own_filters_order_and_shutdown() -> None:
    a = InProcessBus("own", receive_own_messages=True)
    b = InProcessBus("own", can_filters=[{"can_id": 0x200, "can_mask": 0x700}])
    try:
        for fid in (0x181, 0x201, 0x202):
            a.send(can.Message(arbitration_id=fid, is_extended_id=False))
        assert [a.recv(0).arbitration_id for _ in range(3)] == [0x181, 0x201, 0x202]
        assert b.recv(0).arbitration_id == 0x201  # 0x181 filtered out
        assert b.recv(0).arbitration_id == 0x202
        assert b.recv(0) is None
        assert {"interface": "skidbench", "channel": "own"} in \
            InProcessBus._detect_available_configs()
    finally:
        a.shutdown()
        b.shutdown()
        b.shutdown()  # twice is fine
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=1))


@pytest.mark.wallclock
def test_in_process_recv_waits_and_wakes_on_a_send_from_a_thread() -> None:
    a, b = InProcessBus("threads"), InProcessBus("threads")
    try:
        t0 = time.monotonic()
        assert b.recv(0.05) is None
        assert time.monotonic() - t0 >= 0.045
        sender = threading.Timer(0.05, lambda: a.send(can.Message(arbitration_id=7)))
        sender.start()
        t0 = time.monotonic()
        msg = b.recv(5.0)
        assert msg is not None and msg.arbitration_id == 7
        assert time.monotonic() - t0 < 2.0
        sender.join()
    finally:
        a.shutdown()
        b.shutdown()


def test_in_process_and_virtual_runs_give_byte_identical_traces(tmp_path) -> None:
    sc = load_scenario(overrides=TINY)
    for interface in ("virtual", "skidbench"):
        res = run_on_bus(sc, "B", interface=interface, channel=f"same-{interface}",
                         trace_path=tmp_path / f"{interface}.log")
        assert res.outcome.exit_code == 0, res.outcome.reason
    assert (tmp_path / "virtual.log").read_bytes() == (tmp_path / "skidbench.log").read_bytes()
