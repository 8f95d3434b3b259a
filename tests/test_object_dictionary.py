"""The drives' and sensor nodes' object dictionaries (EDS) and SDO servers, frame level.

SDO requests come from canopen's own client (``canopen.sdo.SdoClient``) wired
straight to the device (no bus, no thread): the stock client exercises the
server, and hand-made frames exercise what a well-behaved client never sends.
"""

from __future__ import annotations

import itertools
import math
import struct

import canopen
import pytest
from canopen.objectdictionary import ODVariable, import_od
from canopen.sdo import SdoAbortedError, SdoClient
from skidbench.canbus import Frame, RawFrame
from skidbench.firmware_model import pdo
from skidbench.firmware_model.cia402 import Cia402State
from skidbench.firmware_model.dictionary import (
    DRIVE_EDS,
    SENSOR_EDS,
    DeviceDictionary,
    load_dictionary,
)
from skidbench.firmware_model.drive import DriveConfig, DriveDevice
from skidbench.firmware_model.nmt import NmtState
from skidbench.firmware_model.sensor_nodes import GnssNode, ImuNode, RefPoseNode

from skidbench import dbc

CODEC = dbc.default_codec()
NODE = 2
TS = 0.005
RPDO1 = dbc.drive_frame_name("RPDO1", NODE)
HB = dbc.heartbeat_frame_name(NODE)
EMCY = dbc.emcy_frame_name(NODE)


class Wire:
    """canopen's SDO client talking straight to a device's ``on_sdo`` (time ``t``)."""

    def __init__(self, device, node: int, od=None) -> None:
        self.device = device
        self.t = 0.0
        self.frames: list = []  # everything the device answered, SDO and other frames
        self.client = SdoClient(0x600 + node, 0x580 + node, od or canopen.ObjectDictionary())
        self.client.network = self
        self.client.RESPONSE_TIMEOUT = 0.01

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        out = self.device.on_sdo(bytes(data), self.t)
        self.frames += out
        for f in out:
            if isinstance(f, RawFrame) and f.name.startswith("SDO_RESP"):
                self.client.on_response(can_id, f.data, self.t)

    def abort_code(self, call, *args) -> int:
        with pytest.raises(SdoAbortedError) as info:
            call(*args)
        return info.value.code


def raw_sdo(device, data: bytes, t: float = 0.0) -> list[bytes]:
    """A hand-made SDO request: the answers' data bytes."""
    return [f.data for f in device.on_sdo(data, t) if isinstance(f, RawFrame)]


def booted(**kw) -> DriveDevice:
    d = DriveDevice(DriveConfig(node_id=NODE, **kw))
    d.boot(0.0)
    return d


def rpdo(d: DriveDevice, cw: int, volts: float = 0.0, t: float = 0.0) -> list:
    return d.on_frame(RPDO1, CODEC.encode(RPDO1, {"Controlword": cw, "VoltageCommand": volts}), t)


def start(d: DriveDevice, t: float = 0.0) -> None:
    d.on_frame(dbc.NMT, {"NMT_Command": 1, "NMT_Node": 0}, t)


def enable(d: DriveDevice, t: float = 0.0) -> None:
    start(d, t)
    rpdo(d, 0x06, t=t)
    rpdo(d, 0x0F, t=t)
    assert d.cia402_state is Cia402State.OPERATION_ENABLED


def tpdos(frames: list) -> dict[str, dict]:
    return {f.name: CODEC.decode(CODEC.frame_id(f.name), f.data)[1]
            for f in frames if isinstance(f, RawFrame) and f.name.startswith("TPDO")}


@pytest.fixture()
def drive() -> DriveDevice:
    return booted()


@pytest.fixture()
def wire(drive: DriveDevice) -> Wire:
    return Wire(drive, NODE, load_dictionary(DRIVE_EDS, NODE))


# ------------------------------------------------------------------------ the EDS

REQUIRED = {  # index, sub -> (data type, access)
    (0x1000, 0): (0x7, "ro"), (0x1001, 0): (0x5, "ro"), (0x1008, 0): (0x9, "const"),
    (0x1016, 1): (0x7, "rw"), (0x1017, 0): (0x6, "rw"),
    **{(0x1018, s): (0x7, "ro") for s in (1, 2, 3, 4)},
    (0x1400, 1): (0x7, "rw"), (0x1400, 2): (0x5, "rw"), (0x1400, 5): (0x6, "rw"),
    (0x1800, 1): (0x7, "rw"), (0x1801, 1): (0x7, "rw"),
    **{(m, s): (0x7, "rw") for m in (0x1600, 0x1A00, 0x1A01) for s in range(1, 9)},
    (0x2F00, 0): (0x3, "wo"), (0x2F01, 0): (0x3, "ro"), (0x30D1, 1): (0x4, "ro"),
    (0x30D1, 2): (0x4, "ro"), (0x603F, 0): (0x6, "ro"), (0x6040, 0): (0x6, "rw"),
    (0x6041, 0): (0x6, "ro"), (0x6060, 0): (0x2, "rw"), (0x6061, 0): (0x2, "ro"),
    (0x6064, 0): (0x4, "ro"), (0x606C, 0): (0x4, "ro"), (0x6078, 0): (0x3, "ro"),
}


def test_drive_eds_has_every_object_with_its_type_and_access() -> None:
    d = DeviceDictionary(NODE, DRIVE_EDS)
    for (index, sub), (dtype, access) in REQUIRED.items():
        var = d.variable(index, sub)
        assert (var.data_type, var.access_type) == (dtype, access), hex(index)
    assert d.get(0x1000) == 0x00020192  # CiA 402 servo drive
    assert d.get(0x1018, 4) == NODE  # serial number from $NODEID
    assert d.get(0x1800, 1) == 0x182 and d.get(0x1801, 1) == 0x282 and d.get(0x1400, 1) == 0x202
    assert len(d.get(0x1008).encode()) > 4  # a segmented upload


def test_sensor_eds_is_minimal() -> None:
    od = import_od(str(SENSOR_EDS), 10)
    assert sorted(od.keys()) == [0x1000, 0x1001, 0x1008, 0x1017, 0x1018]


@pytest.mark.parametrize("node", dbc.DRIVE_NODES)
def test_every_mapped_object_is_the_dbc_signal_it_appears_as(node: int) -> None:
    """Start bit, length, sign, byte order, scale and unit of each mapping entry = the DBC's."""
    d = DeviceDictionary(node, DRIVE_EDS)
    channels = (("TPDO1", 0x1800, 0x1A00), ("TPDO2", 0x1801, 0x1A01), ("RPDO1", 0x1400, 0x1600))
    for kind, comm, mapping in channels:
        name = dbc.drive_frame_name(kind, node)
        msg = CODEC.message(name)
        assert d.get(comm, 1) == msg.frame_id  # valid, the DBC's COB-ID
        entries = pdo.read_mapping(d, mapping)
        assert [e.start for e in entries] == sorted(s.start for s in msg.signals)
        assert sum(e.length for e in entries) == 8 * msg.length
        for entry in entries:
            sig = next(s for s in msg.signals if s.start == entry.start)
            var = d.variable(entry.index, entry.subindex)
            assert CODEC.canopen_object(name, sig.name) == (entry.index, entry.subindex)
            assert entry.length == sig.length == len(var), sig.name
            assert sig.byte_order == "little_endian"
            assert sig.is_signed == (var.data_type in canopen.objectdictionary.SIGNED_TYPES)
            assert sig.scale == var.factor and sig.offset == 0, sig.name
            assert (sig.unit or "") == (var.unit or ""), sig.name
            assert var.pdo_mappable and (var.readable if kind.startswith("T") else var.writable)


def test_the_drive_frames_name_objects_of_the_eds_only() -> None:
    """Every CANopenObject the DBC names for a drive signal exists in the EDS."""
    d = DeviceDictionary(1, DRIVE_EDS)
    for kind in ("TPDO1", "TPDO2", "RPDO1"):
        name = dbc.drive_frame_name(kind, 1)
        for sig in CODEC.signal_names(name):
            address = CODEC.canopen_object(name, sig)
            assert address is not None and isinstance(d.variable(*address), ODVariable)


# ------------------------------------------------------------------- SDO services


def test_expedited_uploads(drive: DriveDevice, wire: Wire) -> None:
    assert wire.client[0x1000].raw == 0x00020192
    assert [wire.client[0x1018][s].raw for s in (1, 2, 3, 4)] == [0, 1, 0x00010000, NODE]
    assert wire.client[0x1017].raw == 100
    assert wire.client[0x1016][1].raw == 0x007F01F4  # node 127, 500 ms


def test_segmented_upload_of_the_device_name(drive: DriveDevice, wire: Wire) -> None:
    name = wire.client[0x1008].raw
    assert name == "skidbench EPOS-style voltage-mode wheel drive"
    segments = [f.data for f in wire.frames if f.data[0] & 0xE0 == 0x00]
    assert len(segments) == math.ceil(len(name) / 7)
    assert [s[0] & 0x10 for s in segments] == [0x10 * (k % 2) for k in range(len(segments))]
    assert segments[-1][0] & 0x01 and not any(s[0] & 0x01 for s in segments[:-1])


def test_statusword_is_live(drive: DriveDevice, wire: Wire) -> None:
    assert wire.client[0x6041].raw == 0x0240  # Switch on disabled, remote
    start(drive)
    rpdo(drive, 0x06)
    assert wire.client[0x6041].raw == 0x0221  # Ready to switch on, no SYNC in between
    wire.client[0x6040].raw = 0x0F  # controlword by SDO
    assert drive.cia402_state is Cia402State.OPERATION_ENABLED
    assert wire.client[0x6041].raw & 0x6F == 0x27
    assert wire.client[0x6040].raw == 0x0F
    assert wire.client[0x6061].raw == -16 and wire.client[0x6060].raw == -16


def test_sampled_values_by_sdo(drive: DriveDevice, wire: Wire) -> None:
    enable(drive)
    for k, amps in enumerate((1.0, 2.0, 3.0, 4.5, 6.0), 1):
        drive.on_sync(k * TS, 0.01 * k, amps, 2.345)
    assert wire.client[0x6078].raw == 6000 == wire.client[0x30D1][2].raw
    assert wire.client[0x30D1][1].raw == round((2000 + 3000 + 4500 + 6000) / 4)
    assert wire.client[0x2F01].raw == 2345
    assert wire.client[0x6064].raw == drive.position_actual
    assert wire.client[0x606C].raw == round(drive.velocity_actual * 1000)
    assert wire.client[0x1001].raw == 0 and wire.client[0x603F].raw == 0


def test_segmented_download(drive: DriveDevice, wire: Wire) -> None:
    wire.client.download(0x1017, 0, struct.pack("<H", 40), force_segment=True)
    assert any(f.data[0] & 0xE0 == 0x20 for f in wire.frames)  # segment acknowledged
    assert drive.heartbeat_period == 0.04


def test_abort_codes(drive: DriveDevice, wire: Wire) -> None:
    c = wire.client
    assert wire.abort_code(c.upload, 0x6099, 0) == 0x06020000  # object does not exist
    assert wire.abort_code(c.upload, 0x1018, 7) == 0x06090011  # sub-index does not exist
    assert wire.abort_code(c.upload, 0x1017, 1) == 0x06090011  # a VAR has sub-index 0 only
    assert wire.abort_code(c.download, 0x1000, 0, b"\0\0\0\0") == 0x06010002  # read-only
    assert wire.abort_code(c.download, 0x1008, 0, b"abcdef") == 0x06010002  # const
    assert wire.abort_code(c.upload, 0x2F00, 0) == 0x06010001  # write-only
    assert wire.abort_code(c.download, 0x1017, 0, b"\0\0\0\0") == 0x06070010  # length
    assert wire.abort_code(c.download, 0x6060, 0, b"\x01") == 0x06090030  # out of range
    assert wire.abort_code(c.download, 0x1016, 1, struct.pack("<L", 5 << 16 | 100)) == 0x06090030
    assert wire.abort_code(c.download, 0x1400, 2, b"\xff") == 0x06090030  # asynchronous RPDO
    assert drive.dictionary.get(0x6060) == -16 and drive.heartbeat_period == 0.1  # unchanged


def test_toggle_bit_abort_and_segments_without_a_transfer(drive: DriveDevice) -> None:
    (first,) = raw_sdo(drive, bytes([0x40, 0x08, 0x10, 0, 0, 0, 0, 0]))
    assert first[0] == 0x41  # segmented, size given
    (seg,) = raw_sdo(drive, bytes([0x60]) + bytes(7))
    assert seg[0] & 0xF0 == 0x00
    (abort,) = raw_sdo(drive, bytes([0x60]) + bytes(7))  # toggle not alternated
    assert abort[0] == 0x80 and struct.unpack_from("<HBL", abort, 1) == (0x1008, 0, 0x05030000)
    assert not drive.dictionary.transfer_open
    (abort,) = raw_sdo(drive, bytes([0x70]) + bytes(7))  # a segment, no transfer open
    assert abort[0] == 0x80 and struct.unpack_from("<L", abort, 4)[0] == 0x05040001
    assert raw_sdo(drive, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0])) == []  # 7 bytes: not an SDO


def test_sdo_timeout_aborts_a_transfer_left_open(drive: DriveDevice) -> None:
    raw_sdo(drive, bytes([0x40, 0x08, 0x10, 0, 0, 0, 0, 0]), t=1.0)
    raw_sdo(drive, bytes([0x60]) + bytes(7), t=1.2)
    assert [f for f in drive.tick(2.1) if isinstance(f, RawFrame)] == []  # 0.9 s: still open
    out = [f.data for f in drive.tick(2.3) if isinstance(f, RawFrame)]
    assert len(out) == 1 and struct.unpack_from("<BHBL", out[0]) == (0x80, 0x1008, 0, 0x05040000)
    assert not [f for f in drive.tick(5.0) if isinstance(f, RawFrame)]  # aborted once


def test_no_sdo_in_stopped_or_before_boot() -> None:
    d = DriveDevice(DriveConfig(node_id=NODE))
    request = bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0])
    assert d.on_sdo(request, 0.0) == []  # Initialising
    d.boot(0.0)
    assert len(d.on_sdo(request, 0.0)) == 1
    d.on_frame(dbc.NMT, {"NMT_Command": 2, "NMT_Node": NODE}, 0.0)  # Stopped
    assert d.nmt_state is NmtState.STOPPED and d.on_sdo(request, 0.0) == []


# ------------------------------------------------------ writes that take effect


def heartbeat_times(d: DriveDevice, t0: float, t1: float, dt: float = 0.001) -> list[float]:
    times = []
    for k in range(round((t1 - t0) / dt)):
        t = t0 + k * dt
        times += [t for f in d.tick(t) if isinstance(f, Frame) and f.name == HB]
    return times


def test_producer_heartbeat_time_takes_effect_when_written(drive: DriveDevice,
                                                           wire: Wire) -> None:
    before = heartbeat_times(drive, 0.0, 0.55)
    assert [round(b - a, 3) for a, b in itertools.pairwise(before)] == [0.1] * 4
    wire.t = 0.55
    wire.client[0x1017].raw = 30
    after = heartbeat_times(drive, 0.55, 0.7)
    assert after[0] == pytest.approx(0.58)
    assert [round(b - a, 3) for a, b in itertools.pairwise(after)] == [0.03] * 3
    wire.client[0x1017].raw = 0
    assert heartbeat_times(drive, 0.7, 1.0) == []


def test_consumer_heartbeat_time_takes_effect_when_written(drive: DriveDevice,
                                                           wire: Wire) -> None:
    hb_ctrl = dbc.heartbeat_frame_name(dbc.CONTROLLER_NODE)
    wire.client[0x1016][1].raw = dbc.CONTROLLER_NODE << 16 | 200
    assert drive.controller_heartbeat_timeout == 0.2
    drive.on_frame(hb_ctrl, {"NMT_State": 5}, 1.0)
    assert [f for f in drive.tick(1.19) if f.name == EMCY] == []
    (emcy,) = [f for f in drive.tick(1.21) if f.name == EMCY]
    assert emcy.signals["ErrorCode"] == 0x8130
    wire.client[0x1016][1].raw = 0  # entry unused: the controller is no longer watched
    assert drive.controller_heartbeat_timeout == 0.0


def test_rpdo_deadline_takes_effect_when_written(drive: DriveDevice, wire: Wire) -> None:
    wire.client[0x1400][5].raw = 20  # ms: 4 SYNC periods
    assert drive.rpdo_timeout == 0.02
    enable(drive)
    drive.on_sync(0.0, 0.0, 0.0, 0.0)
    out = []
    for k in range(1, 4):
        assert [f for f in drive.on_sync(k * TS, 0.0, 0.0, 0.0) if f.name == EMCY] == []
    out = drive.on_sync(4 * TS, 0.0, 0.0, 0.0)
    assert [f.signals["ErrorCode"] for f in out if f.name == EMCY] == [0x8250]


def test_resets_restore_the_power_on_values(drive: DriveDevice, wire: Wire) -> None:
    wire.client[0x1017].raw = 20
    wire.client[0x1400][5].raw = 7
    assert (drive.heartbeat_period, drive.rpdo_timeout) == (0.02, 0.007)
    drive.on_frame(dbc.NMT, {"NMT_Command": 0x82, "NMT_Node": 0}, 1.0)  # reset communication
    assert (drive.heartbeat_period, drive.rpdo_timeout) == (0.1, 0.05)
    assert wire.client[0x1017].raw == 100
    custom = booted(heartbeat_period=0.25, controller_heartbeat_timeout=0.3, rpdo_timeout=0.015)
    w = Wire(custom, NODE)
    assert struct.unpack("<H", w.client.upload(0x1017, 0))[0] == 250
    assert struct.unpack("<L", w.client.upload(0x1016, 1))[0] == 127 << 16 | 300
    assert struct.unpack("<H", w.client.upload(0x1400, 5))[0] == 15


# ---------------------------------------------------------------- PDO mapping


def remap_tpdo1(wire: Wire, entries: list[int]) -> None:
    """The CiA 301 procedure, with canopen's client: invalidate, clear, write, count, enable."""
    c = wire.client
    c[0x1800][1].raw = 0x80000182
    c[0x1A00][0].raw = 0
    for k, entry in enumerate(entries, 1):
        c[0x1A00][k].raw = entry
    c[0x1A00][0].raw = len(entries)
    c[0x1800][1].raw = 0x182


def test_the_tpdo_carries_what_its_mapping_says(drive: DriveDevice, wire: Wire) -> None:
    enable(drive)
    remap_tpdo1(wire, [0x60640020, 0x30D10220])  # position actual, current (32 bit)
    start(drive)
    out = [f for f in drive.on_sync(TS, 0.5, -2.5, 0.0) if f.name == "TPDO1_2"]
    assert len(out) == 1 and len(out[0].data) == 8
    pos, current = struct.unpack("<ii", out[0].data)
    assert (pos, current) == (drive.position_actual, -2500)
    # transmission type 2: TPDO1 at every second SYNC only
    wire.client[0x1800][2].raw = 2
    sent = [any(f.name == "TPDO1_2" for f in drive.on_sync(k * TS, 0.5, 0.0, 0.0))
            for k in range(2, 8)]
    assert sent == [True, False, True, False, True, False]


def test_positional_tpdo_packer_equals_the_named_one(drive: DriveDevice) -> None:
    """The drive packs its TPDOs from values in mapping order: the same bytes as by name."""
    import random

    rng = random.Random(11)
    mappings = [pdo.read_mapping(drive.dictionary, ch.mapping)
                for ch in drive._channels if ch.transmit]
    mappings += [pdo.place([(0x6064, 0, 32), (0x30D1, 2, 32)]),  # remapped as in the test above
                 pdo.place([(0x6041, 0, 16), (0x2F01, 0, 16), (0x606C, 0, 32)])]
    od = drive.dictionary.od
    for mapping in mappings:
        named = pdo.compile_encoder(od, mapping, "TPDO")
        positional = pdo.compile_encoder(od, mapping, "TPDO", positional=True)
        for _ in range(300):  # within, near and beyond every object's range (saturated)
            values = [rng.choice([rng.uniform(-1, 1), rng.uniform(-1e5, 1e5),
                                  float(rng.randrange(-2**40, 2**40))]) for _ in mapping]
            assert positional(values) == named(dict(zip((o.key for o in mapping), values,
                                                        strict=True)))


def test_an_invalid_pdo_is_neither_sent_nor_received(drive: DriveDevice, wire: Wire) -> None:
    wire.client[0x1801][1].raw = 0x80000282
    wire.client[0x1400][1].raw = 0x80000202
    start(drive)
    assert set(tpdos(drive.on_sync(TS, 0.0, 0.0, 0.0))) == {"TPDO1_2"}
    rpdo(drive, 0x06)
    assert drive.cia402_state is Cia402State.SWITCH_ON_DISABLED and drive.rpdo_ignored == 1


def test_the_rpdo_is_unpacked_as_its_mapping_says(drive: DriveDevice, wire: Wire) -> None:
    c = wire.client
    c[0x1400][1].raw = 0x80000202
    c[0x1600][0].raw = 0
    c[0x1600][1].raw = 0x2F000010  # the voltage first, then the controlword
    c[0x1600][2].raw = 0x60400010
    c[0x1600][0].raw = 2
    c[0x1400][1].raw = 0x202
    start(drive)
    for cw in (0x06, 0x0F):
        drive.on_frame(RPDO1, struct.pack("<hH", 4321, cw), 0.0)
    assert drive.cia402_state is Cia402State.OPERATION_ENABLED
    assert drive.pending_voltage == pytest.approx(4.321)
    assert drive.on_frame(RPDO1, b"\x0f\x00", 0.0) == [] and drive.rpdo_short == 1


def test_mapping_writes_are_checked(drive: DriveDevice, wire: Wire) -> None:
    c = wire.client
    code = wire.abort_code
    assert code(c.download, 0x1A00, 1, struct.pack("<L", 0x60640020)) == 0x08000022  # enabled
    c[0x1A00][0].raw = 0
    assert code(c.download, 0x1A00, 1, struct.pack("<L", 0x10000020)) == 0x06040041  # 0x1000
    assert code(c.download, 0x1A00, 1, struct.pack("<L", 0x60990010)) == 0x06040041  # absent
    assert code(c.download, 0x1A00, 1, struct.pack("<L", 0x2F000010)) == 0x06040041  # an input
    assert code(c.download, 0x1600, 1, struct.pack("<L", 0x60410010)) == 0x08000022
    assert code(c.download, 0x1A00, 1, struct.pack("<L", 0x60640010)) == 0x06040043  # 16 of 32
    for k in (1, 2, 3):
        c[0x1A00][k].raw = 0x60640020
    assert code(c.download, 0x1A00, 0, b"\x03") == 0x06040042  # 96 bits
    assert code(c.download, 0x1A00, 0, b"\x09") == 0x06090030  # 8 entries at most
    c[0x1A00][3].raw = 0
    assert code(c.download, 0x1A00, 0, b"\x03") == 0x06040043  # an empty entry
    c[0x1A00][0].raw = 2
    assert code(c.download, 0x1800, 1, struct.pack("<L", 0x183)) == 0x06090030  # another ID
    assert code(c.download, 0x1800, 1, struct.pack("<L", 0x20000182)) == 0x06090030  # 29 bit


def test_rpdo_shorter_than_its_mapping_is_not_processed(drive: DriveDevice) -> None:
    start(drive)
    assert drive.on_frame(RPDO1, b"\x06\x00\x10", 0.0) == []
    assert drive.rpdo_short == 1 and drive.rpdo_received == 0
    assert drive.cia402_state is Cia402State.SWITCH_ON_DISABLED


# ------------------------------------------------------------------ sensor nodes


@pytest.mark.parametrize(("make", "node", "name"), [
    (ImuNode, 10, "skidbench IMU"), (GnssNode, 11, "skidbench GNSS receiver"),
    (RefPoseNode, 12, "skidbench reference pose")])
def test_sensor_nodes_answer_sdo(make, node: int, name: str) -> None:
    sensor = make()
    sensor.boot(0.0)
    w = Wire(sensor, node, load_dictionary(SENSOR_EDS, node))
    assert w.client[0x1008].raw == name
    assert w.client[0x1018][2].raw == 0x10 + node - 10
    assert w.client[0x1018][4].raw == node and w.client[0x1000].raw == 0
    assert w.abort_code(w.client.upload, 0x6041, 0) == 0x06020000
    w.t = 1.0
    w.client[0x1017].raw = 250
    beats = [t / 100 for t in range(100, 200) if sensor.tick(t / 100)]
    assert beats == [1.25, 1.5, 1.75]
    sensor.on_nmt(0x82, 0, 2.0)  # reset communication: back to 100 ms
    assert w.client[0x1017].raw == 100


def test_pdos_are_recompiled_exactly_when_what_they_depend_on_is_written(
        drive: DriveDevice, wire: Wire) -> None:
    """Times (0x1016, 0x1017, 0x1400:5) take effect without recompiling the PDOs; mapping,
    COB-ID and transmission type writes recompile them; either way the PDOs in force are
    what a full recompile of the dictionary gives."""
    def compiled() -> tuple:
        return (tuple((name, enc, every) for name, enc, every, _ in drive._tpdos),
                drive._rpdo_decode)

    def recompiled() -> tuple:
        """What a full recompile gives now (the drive's own PDOs left as they were)."""
        kept = drive._tpdos, drive._rpdo_decode
        drive._compile_pdos()
        full = compiled()
        drive._tpdos, drive._rpdo_decode = kept
        return full

    c = wire.client
    for write, recompiles in ((lambda: setattr(c[0x1400][5], "raw", 20), False),
                              (lambda: setattr(c[0x1017], "raw", 50), False),
                              (lambda: setattr(c[0x1016][1], "raw", 127 << 16 | 300), False),
                              (lambda: setattr(c[0x1800][2], "raw", 2), True),
                              (lambda: remap_tpdo1(wire, [0x60640020]), True),
                              (lambda: setattr(c[0x1801][1], "raw", 0x80000282), True)):
        tpdos = drive._tpdos
        write()
        assert (drive._tpdos is not tpdos) is recompiles
        assert compiled() == recompiled()
    assert (drive.rpdo_timeout, drive.heartbeat_period) == (0.02, 0.05)
    assert drive.controller_heartbeat_timeout == 0.3
    assert [name for name, *_ in drive._tpdos] == ["TPDO1_2"]


def _fingerprint(od) -> list:
    """Every attribute of every entry of a parsed dictionary (to tell it was not changed)."""
    def entry(var) -> dict:
        return {k: dict(v) if isinstance(v, dict) else v
                for k, v in vars(var).items() if k != "parent"}

    out = []
    for index in sorted(od.indices):
        obj = od.indices[index]
        members = obj.values() if hasattr(obj, "subindices") else [obj]
        out.append((index, [entry(var) for var in members]))
    return out


def test_the_shared_parsed_dictionaries_are_left_as_parsed_by_a_run(
        short_overrides) -> None:
    """Devices of a node id share its parsed dictionary, run after run: a bus run (SDO
    configuration included) changes none of it, and a value one drive is given by SDO is
    not the next robot's (it starts from the EDS defaults)."""
    from skidbench.bench.can_run import run_on_bus
    from skidbench.bench.robot import EmulatedRobot
    from skidbench.bench.scenario import load_scenario

    short_scenario = load_scenario(overrides=short_overrides)
    ods = [load_dictionary(DRIVE_EDS, n) for n in dbc.DRIVE_NODES]
    ods += [load_dictionary(SENSOR_EDS, n) for n in (dbc.IMU_NODE, dbc.GNSS_NODE,
                                                     dbc.REFPOSE_NODE)]
    before = [_fingerprint(od) for od in ods]
    res = run_on_bus(short_scenario, "A", interface="skidbench", channel="shared-od")
    assert res.outcome.exit_code == 0 and res.outcome.configured
    first = EmulatedRobot(short_scenario)
    first.boot()
    drive = first.drives[0]
    Wire(drive, drive.node_id, ods[0]).client[0x1017].raw = 20
    assert drive.heartbeat_period == 0.02
    assert [_fingerprint(od) for od in ods] == before
    second = EmulatedRobot(short_scenario)
    second.boot()
    assert all(d.dictionary.od is od for d, od in zip(second.drives, ods, strict=False))
    assert [d.heartbeat_period for d in second.drives] == [0.1] * 4
    assert [d.dictionary.get(0x1017) for d in second.drives] == [100] * 4


def test_an_edited_eds_is_parsed_again(tmp_path) -> None:
    """The parsed-dictionary cache is keyed on the file's path, size and modification time."""
    import os

    eds = tmp_path / "drive.eds"
    text = DRIVE_EDS.read_text()
    eds.write_text(text)
    first = load_dictionary(eds, NODE)
    assert load_dictionary(eds, NODE) is first  # parsed once
    assert first[0x1017].default == 100
    edited = text.replace("ParameterName=Producer heartbeat time\n",
                          "ParameterName=Producer heartbeat time (edited)\n")
    assert edited != text
    eds.write_text(edited)
    os.utime(eds, ns=(os.stat(eds).st_atime_ns, os.stat(eds).st_mtime_ns + 1_000_000))
    again = load_dictionary(eds, NODE)
    assert again is not first and again[0x1017].name == "Producer heartbeat time (edited)"
