"""``skidbench-unix``: the local-only cross-process interface over Unix-domain sockets."""

from __future__ import annotations

import asyncio
import os
import socket
import stat
import subprocess
import sys
import threading
import time

import can
import cantools.logreader
import pytest
from skidbench.canbus.interfaces import available_interfaces
from skidbench.canbus.tracereader import read_trace
from skidbench.canbus.unixbus import UnixBus, channel_dir


def _msg(fid: int, data: bytes = b"", **kw) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kw.pop("ext", False), **kw)


@pytest.fixture()
def chan(tmp_path):
    return str(tmp_path / "bus")


def test_python_can_knows_it_and_opens_it(chan) -> None:
    assert "skidbench-unix" in available_interfaces()
    bus = can.Bus(interface="skidbench-unix", channel=chan)
    try:
        assert isinstance(bus, UnixBus)
        mode = stat.S_IMODE(os.stat(chan).st_mode)
        assert mode == 0o700  # the channel directory is the user's alone
        assert stat.S_IMODE(os.stat(bus.address).st_mode) == 0o600
    finally:
        bus.shutdown()
    assert [p for p in os.listdir(chan) if p.endswith(".sock")] == []  # left the channel


def test_frames_keep_order_flags_and_timestamps_between_buses(chan) -> None:
    a, b, c = (UnixBus(chan) for _ in range(3))
    try:
        for i in range(300):  # more than a datagram socket's queue of 10 would hold
            a.send(_msg(0x201, bytes([i % 256, 0, 0, 0]), timestamp=1000.0 + i))
        for bus in (b, c):
            got = [bus.recv(1.0) for _ in range(300)]
            assert [m.data[0] for m in got] == [i % 256 for i in range(300)]
            assert got[7].timestamp == 1007.0 and got[7].arbitration_id == 0x201
        b.send(_msg(0x1234567, ext=True, is_remote_frame=True, dlc=3))
        b.send(_msg(0x081, is_error_frame=True))
        remote, error = a.recv(1.0), a.recv(1.0)
        assert remote.is_extended_id and remote.is_remote_frame and remote.dlc == 3
        assert error.is_error_frame
        assert a.recv(0) is None and b.recv(0) is None  # nobody hears itself
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_receive_own_messages_and_filters(chan) -> None:
    a = UnixBus(chan, receive_own_messages=True, can_filters=[{"can_id": 0x80,
                                                               "can_mask": 0x7FF}])
    b = UnixBus(chan)
    try:
        a.send(_msg(0x80, b"\x01"))
        a.send(_msg(0x81, b"\x02"))
        assert a.recv(0.5).data == b"\x01" and a.recv(0.05) is None
        assert [b.recv(0.5).arbitration_id for _ in range(2)] == [0x80, 0x81]
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.subprocess
def test_a_bus_in_another_process_and_a_dead_one(chan) -> None:
    """Frames cross processes; the socket of a killed process is cleaned up by the next bus."""
    stale = os.path.join(chan, "99999999.1.sock")
    os.makedirs(chan, mode=0o700)
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    dead.bind(stale)
    dead.close()  # the file stays, nobody listens: a process that was killed
    here = UnixBus(chan)
    assert not os.path.exists(stale)
    code = ("import can, sys; b = can.Bus(interface='skidbench-unix', channel=sys.argv[1]);"
            "b.send(can.Message(arbitration_id=0x123, data=b'hi', is_extended_id=False));"
            "m = b.recv(5); print(m.arbitration_id, bytes(m.data)); b.shutdown()")
    child = subprocess.Popen([sys.executable, "-c", code, chan], stdout=subprocess.PIPE,
                             text=True)
    try:
        m = here.recv(10.0)
        assert m.arbitration_id == 0x123 and bytes(m.data) == b"hi"
        here.send(_msg(0x321, b"back"))
        out, _ = child.communicate(timeout=10)
        assert out.split() == ["801", "b'back'"]
    finally:
        here.shutdown()


def test_a_channel_others_could_enter_is_refused(tmp_path) -> None:
    open_dir = tmp_path / "open"
    open_dir.mkdir(mode=0o755)
    os.chmod(open_dir, 0o755)
    with pytest.raises(can.CanInitializationError, match=r"open to group or others.*0700"):
        UnixBus(str(open_dir))
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    if os.getuid() == 0:  # root can hand it to someone else
        os.chown(theirs, 65534, 65534)
        with pytest.raises(can.CanInitializationError, match="belongs to uid 65534"):
            UnixBus(str(theirs))


def test_named_channels_live_under_the_runtime_dir(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert channel_dir("bench") == tmp_path / "skidbench-can" / "bench"
    bus = UnixBus("bench")
    try:
        assert stat.S_IMODE(os.stat(tmp_path / "skidbench-can").st_mode) == 0o700
        assert UnixBus._detect_available_configs() == [
            {"interface": "skidbench-unix", "channel": "bench"}]
    finally:
        bus.shutdown()


def test_a_malformed_packet_is_a_can_error_and_a_long_path_is_refused(chan, tmp_path) -> None:
    bus = UnixBus(chan)
    try:
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        raw.connect(bus.address)
        raw.send(b"garbage")
        with pytest.raises(can.CanOperationError, match="malformed skidbench-unix packet"):
            bus.recv(1.0)
        raw.close()
    finally:
        bus.shutdown()
    with pytest.raises(can.CanInitializationError, match="longer than the 107 bytes"):
        UnixBus(str(tmp_path / ("x" * 120)))


def test_received_frames_carry_the_channel_name_and_the_reception_time(tmp_path,
                                                                       monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    a, b = UnixBus("bench"), UnixBus("bench")
    locked = UnixBus("bench", lockstep=True)
    try:
        before = time.time()
        a.send(_msg(0x181, b"\x01"))  # no timestamp: 0.0
        m = b.recv(2.0)
        assert before <= m.timestamp <= time.time()
        assert m.channel == "bench" and m.is_rx
        assert locked.recv(2.0).timestamp == 0.0  # lockstep: simulated time starts at 0 s
    finally:
        for bus in (a, b, locked):
            bus.shutdown()
    path = str(tmp_path / "by-path")
    a, b = UnixBus(path), UnixBus(path)
    try:
        a.send(_msg(0x182, timestamp=3.5))
        m = b.recv(2.0)
        assert m.channel == path and m.timestamp == 3.5
    finally:
        a.shutdown()
        b.shutdown()


def test_a_logged_trace_reads_back_in_python_can_cantools_and_the_bench(tmp_path,
                                                                       monkeypatch) -> None:
    """What ``python -m can.logger -i skidbench-unix`` writes: one token per channel."""
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    a, b = UnixBus("logged"), UnixBus("logged")
    trace = tmp_path / "t.log"
    try:
        with can.Logger(str(trace)) as log:
            for i in range(3):
                a.send(_msg(0x200 + i, bytes([i, 1])))
                log(b.recv(2.0))
    finally:
        a.shutdown()
        b.shutdown()
    back = list(can.LogReader(str(trace)))
    assert [(m.arbitration_id, bytes(m.data), m.channel) for m in back] == [
        (0x200 + i, bytes([i, 1]), "logged") for i in range(3)]
    parsed = [cantools.logreader.Parser().parse(line) for line in trace.read_text().splitlines()]
    assert [(f.frame_id, f.channel) for f in parsed] == [(0x200 + i, "logged") for i in range(3)]
    records = list(read_trace(trace))
    assert [r.message.arbitration_id for r in records if r.message is not None] == \
        [0x200, 0x201, 0x202]


@pytest.mark.wallclock
def test_an_own_echo_reaches_a_recv_blocked_in_another_thread(chan) -> None:
    bus = UnixBus(chan, receive_own_messages=True)
    got: list[can.Message | None] = []
    try:
        reader = threading.Thread(target=lambda: got.append(bus.recv(5.0)))
        reader.start()
        time.sleep(0.1)  # the reader is blocked in recv
        bus.send(_msg(0x123, b"me"))
        reader.join(6.0)
        assert got and got[0] is not None and bytes(got[0].data) == b"me"
        assert not got[0].is_rx  # its own echo
    finally:
        bus.shutdown()


def test_an_asyncio_notifier_sees_own_messages(chan) -> None:
    async def run() -> can.Message:
        with UnixBus(chan, receive_own_messages=True) as bus:
            reader = can.AsyncBufferedReader()
            notifier = can.Notifier(bus, [reader], 0.1, loop=asyncio.get_running_loop())
            try:
                bus.send(_msg(0x124, b"loop"))
                return await asyncio.wait_for(reader.get_message(), 2.0)
            finally:
                notifier.stop()

    assert bytes(asyncio.run(run()).data) == b"loop"


def test_a_channel_with_a_slash_is_an_absolute_path_under_a_private_parent(
        tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    for relative in ("sub/bus", "./bus"):
        with pytest.raises(can.CanInitializationError, match="relative path"):
            UnixBus(relative)
    assert list(tmp_path.iterdir()) == []  # nothing created in the working directory
    with pytest.raises(can.CanInitializationError, match=r"parent directory .* does not exist"):
        UnixBus(str(tmp_path / "missing" / "bus"))
    assert not (tmp_path / "missing").exists()  # parents are not created
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o755)
    with pytest.raises(can.CanInitializationError,
                       match=r"channel parent directory .* open to group or others"):
        UnixBus(str(shared / "bus"))
    assert not (shared / "bus").exists()
    bus = UnixBus(str(tmp_path / "bus"))  # tmp_path is private (0700)
    bus.shutdown()


def test_detect_available_configs_skips_a_channel_whose_buses_died(tmp_path,
                                                                    monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    live = UnixBus("live")
    dead_dir = tmp_path / "skidbench-can" / "dead"
    dead_dir.mkdir(mode=0o700)
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    dead.bind(str(dead_dir / "99999999.1.sock"))
    dead.close()  # its file stays: a process that was killed
    try:
        assert UnixBus._detect_available_configs() == [
            {"interface": "skidbench-unix", "channel": "live"}]
    finally:
        live.shutdown()
