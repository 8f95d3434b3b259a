"""CanPort: frames a node packs itself, messages handed over undecoded, short frames."""

from __future__ import annotations

import asyncio
import itertools
import logging

import can
import pytest
from skidbench.bench.can_run import port_summary
from skidbench.canbus import CanPort, RawFrame
from skidbench.canbus.interfaces import open_bus

from skidbench import dbc

CODEC = dbc.default_codec()
_channels = itertools.count()


@pytest.fixture()
def pair():
    channel = f"port-frames-{next(_channels)}"
    a, b = open_bus("skidbench", channel), open_bus("skidbench", channel)
    yield CanPort(a, CODEC, cycle_period=0.005), b
    a.shutdown()
    b.shutdown()


def send(bus: can.BusABC, fid: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def test_sync_without_data_is_a_sync(pair) -> None:
    port, other = pair
    send(other, 0x080, b"")
    send(other, 0x080, b"\x03")
    assert [(f.name, dict(f.signals)) for f in (port.recv_nowait(), port.recv_nowait())] == [
        ("SYNC", {}), ("SYNC", {"SYNC_Counter": 3})]
    assert port.stats.short == {} and port.stats.undecodable == 0


def test_short_frames_are_counted_per_id_and_said_once_per_port(pair, caplog) -> None:
    port, other = pair
    caplog.set_level(logging.WARNING, logger="skidbench.canbus.port")
    for data in (b"\x37\x02", b"\x37", b""):
        send(other, 0x181, data)
    send(other, 0x701, b"")
    send(other, 0x701, b"\x05")
    frames = [port.recv_nowait() for _ in range(2)]
    assert [f.name for f in frames if f is not None] == ["HEARTBEAT_1"]
    st = port.stats
    assert st.short == {0x181: 3, 0x701: 1} and st.undecodable == 4
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1  # once: the counts say the rest
    assert said[0].startswith("frame 0x181 (TPDO1_1) has 2 data bytes, the DBC's message "
                              "needs 8: dropped")
    summary = port_summary(port, 1.0)
    assert summary["short_frames"] == {"0x181": 3, "0x701": 1}


def test_raw_delivery_and_raw_sending(pair) -> None:
    port, other = pair
    port.deliver_raw(["RPDO1_1", "SDO_REQ_1"])
    send(other, 0x201, b"\x0f\x00\x10\x27")
    send(other, 0x201, b"\x0f\x00")  # shorter than the DBC's message: still dropped
    send(other, 0x601, bytes.fromhex("4000100000000000"))
    send(other, 0x202, b"\x0f\x00\x10\x27")  # not asked for: decoded as usual
    got = [port.recv_nowait() for _ in range(3)]
    assert [(f.name, f.signals) for f in got[:2]] == [
        ("RPDO1_1", b"\x0f\x00\x10\x27"), ("SDO_REQ_1", bytes.fromhex("4000100000000000"))]
    assert got[2].signals == {"Controlword": 15, "VoltageCommand": 10.0}
    assert port.stats.short == {0x201: 1}
    with pytest.raises(KeyError):
        port.deliver_raw(["NO_SUCH_MESSAGE"])
    port.start_cycle(0.0)
    t0 = port.now()
    port.send_frames([RawFrame("TPDO2_1", b"\x01\x00\x00\x00\xe8\x03")])
    msg = other.recv(0)
    assert (msg.arbitration_id, bytes(msg.data)) == (0x281, b"\x01\x00\x00\x00\xe8\x03")
    assert port.stats.by_name["TPDO2_1"] == 1
    port.send_data("SDO_RESP_1", bytes(8))
    assert other.recv(0).arbitration_id == 0x581
    assert port.now() - t0 == pytest.approx((55 + 60 + 55 + 80) / 1e6)  # wire times by DLC


def test_sent_data_deep_copies_as_an_independent_plain_bytearray() -> None:
    """The port's message data (cheap to deep-copy for python-can's virtual bus) is a bytearray."""
    import copy

    from skidbench.canbus.port import WireData

    data = WireData(b"\x01\x02\x03")
    twin = copy.deepcopy(data)
    assert isinstance(data, bytearray) and type(twin) is bytearray
    assert twin == data and twin is not data
    twin[0] = 9
    assert data[0] == 1


def test_sent_messages_are_python_cans_own() -> None:
    """The port builds its messages slot by slot: every slot as can.Message sets it."""
    from skidbench.canbus.port import WireData, _wire_message

    data = WireData(b"\x01\x02\x03")
    ours = _wire_message(0.25, 0x181, data)
    theirs = can.Message(timestamp=0.25, arbitration_id=0x181, is_extended_id=False, data=data)
    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    assert {s: getattr(ours, s) for s in slots} == {s: getattr(theirs, s) for s in slots}
    assert type(ours) is can.Message and ours.data is data


async def test_serve_peer_answers_a_wait_without_a_round_of_the_event_loop(pair) -> None:
    """Lockstep in one process: recv has the peer answer now instead of yielding to it."""
    port, other = pair
    rounds = 0

    async def count_rounds() -> None:
        nonlocal rounds
        while True:
            rounds += 1
            await asyncio.sleep(0)

    counter = asyncio.create_task(count_rounds())
    await asyncio.sleep(0)
    served = []

    def serve_peer() -> bool:
        served.append(rounds)
        send(other, 0x080, b"\x05")
        return True

    port.serve_peer = serve_peer
    start = rounds
    frame = await port.recv(1.0)
    assert frame is not None and frame.name == "SYNC" and frame.signals["SYNC_Counter"] == 5
    assert rounds == start and served == [start]  # no yield: the counter task never ran
    port.serve_peer = lambda: False  # a peer with nothing to say: the loop goes round
    assert await port.recv(0.01) is None
    assert rounds > start
    counter.cancel()


def test_an_id_claimed_after_its_frames_were_decoded_is_own_from_then_on(pair) -> None:
    """The receive entry caches whether an ID is own: claiming it (or sending on it, or
    taking it raw) rebuilds the entry, and the frames decoded before stay counted."""
    port, other = pair
    imu = CODEC.encode("IMU_GYRO", {"GyroX": 0.1, "GyroY": 0.2, "GyroZ": 0.3})
    rpdo = CODEC.encode("RPDO1_1", {"Controlword": 15, "VoltageCommand": 1.0})
    send(other, 0x28A, imu)
    send(other, 0x201, rpdo)
    assert [port.recv_nowait().name for _ in range(2)] == ["IMU_GYRO", "RPDO1_1"]
    port.claim(["IMU_GYRO"])
    port.send("RPDO1_1", {"Controlword": 15, "VoltageCommand": 1.0})  # own by sending
    port.deliver_raw(["IMU_GYRO"])
    send(other, 0x28A, imu)
    send(other, 0x201, rpdo)
    assert [port.recv_nowait(), port.recv_nowait()] == [None, None]  # each foreign
    assert port.foreign_total == 2
    assert [(f.frame_id, f.name) for f in port.foreign_frames] == [
        (0x28A, "IMU_GYRO"), (0x201, "RPDO1_1")]
    assert port.foreign_frames[0].signals == imu  # taken raw: its bytes
    st = port.stats
    assert st.by_name == {"IMU_GYRO": 1, "RPDO1_1": 2}  # 1 received + 1 sent
    assert st.foreign == {0x28A: 1, 0x201: 1} and st.received == 4


def test_every_frame_taken_from_the_bus_is_received_once_whatever_it_is(pair) -> None:
    """``stats.received`` sums the outcomes: odd, unknown ID, undecodable, foreign, decoded."""
    port, other = pair
    port.claim(["RPDO1_1"])
    other.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True))
    send(other, 0x7EE, b"\x01")  # no message of that ID
    send(other, 0x181, b"\x01")  # TPDO1_1, short
    send(other, 0x201, bytes(4))  # RPDO1_1: own, from someone else
    send(other, 0x080, b"\x01")  # SYNC
    taken = [port.recv_nowait() for _ in range(5)]
    assert [f.name for f in taken if f is not None] == ["SYNC"]
    st = port.stats
    assert (st.received, st.unknown, st.undecodable, port.foreign_total) == (5, 1, 1, 1)
    assert st.by_name == {"SYNC": 1}
