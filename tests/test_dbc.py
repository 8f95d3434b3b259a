"""The bus definition (dbc/granite.dbc) and its loader/codec."""

from __future__ import annotations

import math
import random
from pathlib import Path

import cantools
import pytest
from skidbench.dbc import Codec, DbcError, load_database

from skidbench import dbc

CONTROL_PERIOD_MS = 5
SAMPLE_RATE_HZ = 1000 / CONTROL_PERIOD_MS
NYQUIST_BW_HZ = SAMPLE_RATE_HZ / 2
G = 9.80665

# Sensor noise (docs/DESIGN.md "Defaults"), rms at the 200 Hz sample rate.
ACCEL_NOISE_RMS = 100e-6 * G * math.sqrt(NYQUIST_BW_HZ)  # ≈ 0.0098 m/s²
GYRO_NOISE_RMS = math.radians(0.004) * math.sqrt(NYQUIST_BW_HZ)  # ≈ 0.0007 rad/s
GNSS_SIGMA_VEL = 0.02
GNSS_SIGMA_POS = 0.02
# Encoder: 4096 increments/rev; one increment per control period, in rpm.
ENCODER_VEL_QUANT_RPM = 60.0 / 4096 / (CONTROL_PERIOD_MS / 1000)  # ≈ 2.93 rpm

DRIVES = (1, 2, 3, 4)
NODES = {
    1: "DRIVE1",
    2: "DRIVE2",
    3: "DRIVE3",
    4: "DRIVE4",
    10: "IMU",
    11: "GNSS",
    12: "REFPOSE",
    127: "CONTROLLER",
}
SLAVES = {name for n, name in NODES.items() if n != 127}


def _expected_frames() -> dict[str, tuple[int, int, str, int | None]]:
    """name → (COB-ID, DLC, sender, cycle time ms or None for event frames)."""
    f: dict[str, tuple[int, int, str, int | None]] = {
        "NMT": (0x000, 2, "CONTROLLER", None),
        "SYNC": (0x080, 1, "CONTROLLER", 5),
        "IMU_ACCEL": (0x18A, 6, "IMU", 5),
        "IMU_GYRO": (0x28A, 6, "IMU", 5),
        "GNSS_VELOCITY": (0x18B, 8, "GNSS", 100),
        "GNSS_POSITION": (0x28B, 8, "GNSS", 100),
        "REF_POSE": (0x18C, 8, "REFPOSE", 5),
        "REF_VELOCITY": (0x28C, 6, "REFPOSE", 5),
        "CTRL_DESIRED": (0x38F, 8, "CONTROLLER", 5),
        "CTRL_ESTIMATE": (0x48F, 8, "CONTROLLER", 5),
        "BENCH_RESET": (0x20C, 1, "CONTROLLER", None),  # the bench's own, to node 12
    }
    for n in DRIVES:
        f[f"TPDO1_{n}"] = (0x180 + n, 8, f"DRIVE{n}", 5)
        f[f"TPDO2_{n}"] = (0x280 + n, 6, f"DRIVE{n}", 5)
        f[f"RPDO1_{n}"] = (0x200 + n, 4, "CONTROLLER", 5)
    for n, node in NODES.items():
        if n != 127:
            f[f"EMCY_{n}"] = (0x080 + n, 8, node, None)
            f[f"SDO_RESP_{n}"] = (0x580 + n, 8, node, None)  # server -> client
            f[f"SDO_REQ_{n}"] = (0x600 + n, 8, "CONTROLLER", None)  # client -> server
        f[f"HEARTBEAT_{n}"] = (0x700 + n, 1, node, 100)
    return f


EXPECTED = _expected_frames()

# (message, signal) → (bits, signed, max LSB, unit, min |range| required)
SIGNAL_SPECS: dict[tuple[str, str], tuple[int, bool, float, str, float]] = {
    ("TPDO1_1", "VelocityActual"): (32, True, min(1.0, ENCODER_VEL_QUANT_RPM / 10), "rpm", 2e4),
    ("TPDO1_1", "CurrentActual"): (16, True, 1.0, "mA", 12_000),
    ("TPDO2_1", "PositionActual"): (32, True, 1.0, "inc", 2**31 - 1),
    ("TPDO2_1", "VoltageApplied"): (16, True, 0.001, "V", 24.0),
    ("RPDO1_1", "VoltageCommand"): (16, True, 0.001, "V", 24.0),
    ("IMU_ACCEL", "AccelX"): (16, True, 0.0005, "m/s2", 16.0),
    ("IMU_ACCEL", "AccelY"): (16, True, 0.0005, "m/s2", 16.0),
    ("IMU_ACCEL", "AccelZ"): (16, True, 0.0005, "m/s2", 16.0),
    ("IMU_GYRO", "GyroX"): (16, True, 0.0002, "rad/s", 6.0),
    ("IMU_GYRO", "GyroY"): (16, True, 0.0002, "rad/s", 6.0),
    ("IMU_GYRO", "GyroZ"): (16, True, 0.0002, "rad/s", 6.0),
    ("GNSS_VELOCITY", "VelX"): (16, True, 0.001, "m/s", 30.0),
    ("GNSS_VELOCITY", "VelY"): (16, True, 0.001, "m/s", 30.0),
    ("GNSS_POSITION", "PosX"): (24, True, 0.001, "m", 8000.0),
    ("GNSS_POSITION", "PosY"): (24, True, 0.001, "m", 8000.0),
    ("REF_POSE", "RefX"): (24, True, 0.001, "m", 4000.0),
    ("REF_POSE", "RefY"): (24, True, 0.001, "m", 4000.0),
    ("REF_POSE", "RefPsi"): (16, True, 0.0002, "rad", math.pi),
    ("REF_VELOCITY", "RefVx"): (16, True, 0.0005, "m/s", 10.0),
    ("REF_VELOCITY", "RefVy"): (16, True, 0.0005, "m/s", 10.0),
    ("REF_VELOCITY", "RefOmega"): (16, True, 0.0002, "rad/s", 6.0),
    ("CTRL_DESIRED", "OmegaDesired1"): (16, True, 0.001, "rad/s", 32.0),
    ("CTRL_DESIRED", "OmegaDesired4"): (16, True, 0.001, "rad/s", 32.0),
    ("CTRL_ESTIMATE", "EstVx"): (16, True, 0.0005, "m/s", 10.0),
    ("CTRL_ESTIMATE", "EstOmega"): (16, True, 0.0002, "rad/s", 6.0),
    ("CTRL_ESTIMATE", "DesiredVx"): (16, True, 0.0005, "m/s", 10.0),
    ("CTRL_ESTIMATE", "DesiredOmega"): (16, True, 0.0002, "rad/s", 6.0),
}

SIGNALS: dict[str, list[str]] = {
    "NMT": ["NMT_Command", "NMT_Node"],
    "SYNC": ["SYNC_Counter"],
    "TPDO1_1": ["Statusword", "VelocityActual", "CurrentActual"],
    "TPDO2_1": ["PositionActual", "VoltageApplied"],
    "RPDO1_1": ["Controlword", "VoltageCommand"],
    "EMCY_1": ["ErrorCode", "ErrorRegister", "VendorData"],
    "IMU_ACCEL": ["AccelX", "AccelY", "AccelZ"],
    "IMU_GYRO": ["GyroX", "GyroY", "GyroZ"],
    "GNSS_VELOCITY": ["VelX", "VelY", "VelZ", "FixStatus"],
    "GNSS_POSITION": ["PosX", "PosY", "FixStatus"],
    "REF_POSE": ["RefX", "RefY", "RefPsi"],
    "REF_VELOCITY": ["RefVx", "RefVy", "RefOmega"],
    "CTRL_DESIRED": [f"OmegaDesired{i}" for i in DRIVES],
    "CTRL_ESTIMATE": ["EstVx", "EstOmega", "DesiredVx", "DesiredOmega"],
    "HEARTBEAT_127": ["NMT_State"],
    "SDO_REQ_1": ["SdoCommand", "SdoIndex", "SdoSubIndex", "SdoData"],
    "SDO_RESP_12": ["SdoCommand", "SdoIndex", "SdoSubIndex", "SdoData"],
}


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return load_database(strict=True)


@pytest.fixture(scope="module")
def codec(db: cantools.database.Database) -> Codec:
    return Codec(db)


def _raw_range(sig: cantools.database.Signal) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


# --- loading -----------------------------------------------------------------


def test_packaged_path_and_strict_load(db: cantools.database.Database) -> None:
    assert dbc.DBC_PATH.name == "granite.dbc"
    assert dbc.DBC_PATH.is_file()
    assert dbc.DBC_PATH.parent == Path(dbc.__file__).parent
    assert isinstance(db, cantools.database.Database)
    # Loading again with cantools directly and strict=True must also work.
    cantools.database.load_file(dbc.DBC_PATH, strict=True)


def test_missing_file_raises_dbc_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.dbc"
    with pytest.raises(DbcError, match=r"nope\.dbc"):
        load_database(missing)


def test_broken_file_raises_dbc_error(tmp_path: Path) -> None:
    text = dbc.DBC_PATH.read_text()
    broken = tmp_path / "broken.dbc"
    broken.write_text(text.replace("BO_ 385 TPDO1_1: 8 DRIVE1", "BO_ 385 TPDO1_1 8 DRIVE1 ]["))
    with pytest.raises(DbcError, match=r"broken\.dbc") as info:
        load_database(broken)
    assert "\n" not in str(info.value)


def test_strict_violation_raises_dbc_error(tmp_path: Path) -> None:
    # Shrinking TPDO1_1 to 4 bytes leaves its signals outside the frame.
    text = dbc.DBC_PATH.read_text()
    bad = tmp_path / "overlap.dbc"
    bad.write_text(text.replace("BO_ 385 TPDO1_1: 8 DRIVE1", "BO_ 385 TPDO1_1: 4 DRIVE1"))
    with pytest.raises(DbcError, match=r"overlap\.dbc"):
        load_database(bad, strict=True)


# --- frame table ---------------------------------------------------------------


def test_every_frame_has_id_dlc_sender_and_cycle(db: cantools.database.Database) -> None:
    names = {m.name for m in db.messages}
    assert names == set(EXPECTED)
    for name, (fid, dlc, sender, cycle) in EXPECTED.items():
        msg = db.get_message_by_name(name)
        assert msg.frame_id == fid, name
        assert not msg.is_extended_frame, name
        assert msg.frame_id < 0x800, name
        assert msg.length == dlc, name
        assert msg.senders == [sender], name
        assert msg.cycle_time == cycle, name


def test_ids_are_unique(db: cantools.database.Database) -> None:
    ids = [m.frame_id for m in db.messages]
    assert len(ids) == len(set(ids))


def test_receivers(db: cantools.database.Database) -> None:
    for n in DRIVES:
        assert set(db.get_message_by_name(f"RPDO1_{n}").receivers) == {f"DRIVE{n}"}
        for kind in ("TPDO1", "TPDO2"):
            assert set(db.get_message_by_name(f"{kind}_{n}").receivers) == {"CONTROLLER"}
    for name in ("NMT", "SYNC"):
        assert set(db.get_message_by_name(name).receivers) == SLAVES
    for name in (
        "IMU_ACCEL",
        "IMU_GYRO",
        "GNSS_VELOCITY",
        "GNSS_POSITION",
        "REF_POSE",
        "REF_VELOCITY",
        "EMCY_10",
        "HEARTBEAT_1",
    ):
        assert set(db.get_message_by_name(name).receivers) == {"CONTROLLER"}, name
    assert {f"DRIVE{n}" for n in DRIVES} <= set(db.get_message_by_name("HEARTBEAT_127").receivers)
    for n, node in NODES.items():
        if n != 127:
            assert db.get_message_by_name(f"SDO_REQ_{n}").receivers == {node}
            assert db.get_message_by_name(f"SDO_RESP_{n}").receivers == {"CONTROLLER"}


def test_node_ids_match_constants(db: cantools.database.Database) -> None:
    ids = {node.name: node.dbc.attributes["NodeId"].value for node in db.nodes}
    assert ids == {name: n for n, name in NODES.items()}
    assert dbc.NODE_NAMES == NODES
    assert set(dbc.DRIVE_NODES) == set(DRIVES)
    assert (dbc.IMU_NODE, dbc.GNSS_NODE, dbc.REFPOSE_NODE, dbc.CONTROLLER_NODE) == (
        10,
        11,
        12,
        127,
    )


def test_signal_names(db: cantools.database.Database) -> None:
    for name, sigs in SIGNALS.items():
        assert [s.name for s in db.get_message_by_name(name).signals] == sigs, name


def test_all_signals_little_endian_commented_and_fit(db: cantools.database.Database) -> None:
    for msg in db.messages:
        assert msg.comment, msg.name
        used = 0
        for sig in msg.signals:
            assert sig.byte_order == "little_endian", (msg.name, sig.name)
            assert sig.comment, (msg.name, sig.name)
            assert not sig.is_float
            assert sig.start + sig.length <= 8 * msg.length, (msg.name, sig.name)
            mask = ((1 << sig.length) - 1) << sig.start
            assert used & mask == 0, (msg.name, sig.name)
            used |= mask


def test_min_max_consistent_with_raw_type(db: cantools.database.Database) -> None:
    for msg in db.messages:
        for sig in msg.signals:
            rlo, rhi = _raw_range(sig)
            lo, hi = rlo * sig.scale + sig.offset, rhi * sig.scale + sig.offset
            eps = abs(sig.scale) * 1e-6
            assert sig.minimum is not None and sig.maximum is not None, (msg.name, sig.name)
            assert lo - eps <= sig.minimum < sig.maximum <= hi + eps, (msg.name, sig.name)


@pytest.mark.parametrize(("key", "spec"), SIGNAL_SPECS.items(), ids=lambda x: str(x))
def test_signal_resolution_and_range(
    db: cantools.database.Database,
    key: tuple[str, str],
    spec: tuple[int, bool, float, str, float],
) -> None:
    bits, signed, max_lsb, unit, span = spec
    sig = db.get_message_by_name(key[0]).get_signal_by_name(key[1])
    assert sig.length == bits
    assert sig.is_signed == signed
    assert 0 < sig.scale <= max_lsb * (1 + 1e-9)
    assert sig.offset == 0
    assert sig.unit == unit
    assert sig.minimum <= -span and sig.maximum >= span


def test_drive_frames_identical_across_drives(db: cantools.database.Database) -> None:
    for kind in ("TPDO1", "TPDO2", "RPDO1", "EMCY", "HEARTBEAT"):
        ref = db.get_message_by_name(f"{kind}_1")
        for n in DRIVES[1:]:
            msg = db.get_message_by_name(f"{kind}_{n}")
            for a, b in zip(ref.signals, msg.signals, strict=True):
                assert (a.name, a.start, a.length, a.scale, a.is_signed, a.unit) == (
                    b.name,
                    b.start,
                    b.length,
                    b.scale,
                    b.is_signed,
                    b.unit,
                )


def test_quantization_below_sensor_noise(db: cantools.database.Database) -> None:
    def lsb(msg: str, sig: str) -> float:
        return db.get_message_by_name(msg).get_signal_by_name(sig).scale

    # Quantization rms is LSB/√12; require the LSB itself below the noise rms.
    for axis in "XYZ":
        assert lsb("IMU_ACCEL", f"Accel{axis}") < ACCEL_NOISE_RMS / 10
        assert lsb("IMU_GYRO", f"Gyro{axis}") < GYRO_NOISE_RMS
    for axis in "XYZ":
        assert lsb("GNSS_VELOCITY", f"Vel{axis}") < GNSS_SIGMA_VEL / 10
    for axis in "XY":
        assert lsb("GNSS_POSITION", f"Pos{axis}") < GNSS_SIGMA_POS / 10
    assert lsb("TPDO1_1", "VelocityActual") < ENCODER_VEL_QUANT_RPM / 100


def test_cyclic_frames_have_cycle_times(db: cantools.database.Database) -> None:
    for name, (_, _, _, cycle) in EXPECTED.items():
        if cycle is not None:
            assert db.get_message_by_name(name).cycle_time == cycle


# --- value tables --------------------------------------------------------------


def _choices(db: cantools.database.Database, msg: str, sig: str) -> dict[int, str]:
    choices = db.get_message_by_name(msg).get_signal_by_name(sig).choices
    assert choices, (msg, sig)
    return {int(k): str(v) for k, v in choices.items()}


def test_value_tables(db: cantools.database.Database) -> None:
    assert _choices(db, "NMT", "NMT_Command") == {
        0x01: "Start",
        0x02: "Stop",
        0x80: "Enter_PreOperational",
        0x81: "Reset_Node",
        0x82: "Reset_Communication",
    }
    for n in NODES:
        assert _choices(db, f"HEARTBEAT_{n}", "NMT_State") == {
            0x00: "Boot_Up",
            0x04: "Stopped",
            0x05: "Operational",
            0x7F: "Pre_Operational",
        }
    for n in DRIVES:
        assert _choices(db, f"RPDO1_{n}", "Controlword") == {
            0x0006: "Shutdown",
            0x0007: "Switch_On",
            0x000F: "Enable_Operation",
            0x0000: "Disable_Voltage",
            0x0080: "Fault_Reset",
        }
    emcy = {
        0x0000: "No_Error",
        0x2310: "Overcurrent",
        0x8130: "Heartbeat_Lost",
        0x8250: "RPDO_Timeout",
        0x3210: "Overvoltage",
        0x4310: "Excess_Temperature",
        0x5000: "Device_Hardware",
        0xFF00: "Device_Specific",
    }
    for n in (1, 2, 3, 4, 10, 11, 12):
        assert _choices(db, f"EMCY_{n}", "ErrorCode") == emcy
    fix = {0: "No_Fix", 1: "Fix_2D", 2: "Fix_3D", 4: "RTK_Fixed"}
    assert _choices(db, "GNSS_VELOCITY", "FixStatus") == fix
    assert _choices(db, "GNSS_POSITION", "FixStatus") == fix


def test_statusword_comment_has_cia402_masks(db: cantools.database.Database) -> None:
    comment = db.get_message_by_name("TPDO1_1").get_signal_by_name("Statusword").comment
    for text in (
        "0x004F 0x0040",
        "0x006F 0x0021",
        "0x006F 0x0023",
        "0x006F 0x0027",
        "0x004F 0x0008",
    ):
        assert text in comment


def test_codec_choice_lookup(codec: Codec) -> None:
    assert codec.choice("NMT", "NMT_Command", "Start") == 1
    assert codec.choice("RPDO1_2", "Controlword", "Enable_Operation") == 0x0F
    assert codec.choice("HEARTBEAT_127", "NMT_State", "Pre_Operational") == 0x7F
    assert codec.label("EMCY_1", "ErrorCode", 0x2310) == "Overcurrent"
    assert codec.label("EMCY_1", "ErrorCode", 0x1234) is None
    with pytest.raises(KeyError):
        codec.choice("NMT", "NMT_Command", "Launch")


# --- names and ids ---------------------------------------------------------------


def test_name_helpers() -> None:
    assert dbc.drive_frame_name("TPDO1", 1) == "TPDO1_1"
    assert dbc.drive_frame_name("RPDO1", 4) == "RPDO1_4"
    assert dbc.emcy_frame_name(10) == "EMCY_10"
    assert dbc.heartbeat_frame_name(127) == "HEARTBEAT_127"
    assert dbc.node_frame_name("TPDO2", 3) == "TPDO2_3"
    with pytest.raises(ValueError):
        dbc.drive_frame_name("TPDO1", 10)
    with pytest.raises(ValueError):
        dbc.node_frame_name("TPDO3", 1)
    with pytest.raises(ValueError):
        dbc.emcy_frame_name(127)
    for kind, nodes in dbc.NODE_FRAME_KINDS.items():
        for n in nodes:
            assert dbc.node_frame_name(kind, n) in EXPECTED
    constants = [
        dbc.NMT,
        dbc.SYNC,
        dbc.IMU_ACCEL,
        dbc.IMU_GYRO,
        dbc.GNSS_VELOCITY,
        dbc.GNSS_POSITION,
        dbc.REF_POSE,
        dbc.REF_VELOCITY,
        dbc.CTRL_DESIRED,
        dbc.CTRL_ESTIMATE,
    ]
    assert all(c in EXPECTED for c in constants)


def test_frame_id() -> None:
    for name, (fid, dlc, _, _) in EXPECTED.items():
        assert dbc.frame_id(name) == fid
        assert dbc.default_codec().dlc(name) == dlc
        assert dbc.default_codec().name_of(fid) == name
    assert dbc.default_codec().name_of(0x7FF) is None
    with pytest.raises(KeyError):
        dbc.frame_id("NOPE")


# --- codec ---------------------------------------------------------------------


def test_round_trip_random_within_half_lsb(codec: Codec, db: cantools.database.Database) -> None:
    rng = random.Random(1234)
    for msg in db.messages:
        limits = codec.limits(msg.name)
        for _ in range(50):
            values = {s: rng.uniform(lo, hi) for s, (lo, hi) in limits.items()}
            data = codec.encode(msg.name, values)
            assert len(data) == msg.length
            decoded = codec.decode(msg.frame_id, data)
            assert decoded is not None
            name, out = decoded
            assert name == msg.name
            for sig in msg.signals:
                assert abs(out[sig.name] - values[sig.name]) <= sig.scale * 0.5 + 1e-9, (
                    msg.name,
                    sig.name,
                    values[sig.name],
                    out[sig.name],
                )


def test_round_trip_samples(codec: Codec) -> None:
    samples = {
        "TPDO1_3": {"Statusword": 0x0627, "VelocityActual": -3729.512, "CurrentActual": 8450},
        "TPDO2_1": {"PositionActual": -123_456_789, "VoltageApplied": 23.999},
        "RPDO1_2": {"Controlword": 0x000F, "VoltageCommand": -12.3456},
        "IMU_ACCEL": {"AccelX": 0.0123, "AccelY": -1.2345, "AccelZ": 9.80665},
        "IMU_GYRO": {"GyroX": 0.0007, "GyroY": -0.0003, "GyroZ": 1.2345},
        "GNSS_VELOCITY": {"VelX": 0.6, "VelY": -0.021, "VelZ": 0.0, "FixStatus": 4},
        "GNSS_POSITION": {"PosX": -7999.999, "PosY": 2.0005, "FixStatus": 2},
        "REF_POSE": {"RefX": 2.00049, "RefY": -1.5, "RefPsi": -math.pi},
        "REF_VELOCITY": {"RefVx": 0.6, "RefVy": -0.0125, "RefOmega": 0.4},
        "CTRL_DESIRED": {
            "OmegaDesired1": 4.8,
            "OmegaDesired2": -4.8,
            "OmegaDesired3": 31.9,
            "OmegaDesired4": 0.0,
        },
        "CTRL_ESTIMATE": {"EstVx": 0.59, "EstOmega": 0.399, "DesiredVx": 0.6, "DesiredOmega": 0.4},
        "EMCY_2": {"ErrorCode": 0x2310, "ErrorRegister": 0x03, "VendorData": 0x0102030405},
        "NMT": {"NMT_Command": 0x01, "NMT_Node": 0},
        "SYNC": {"SYNC_Counter": 240},
        "HEARTBEAT_127": {"NMT_State": 0x05},
    }
    for name, values in samples.items():
        fid = codec.frame_id(name)
        got_name, out = codec.decode(fid, codec.encode(name, values))  # type: ignore[misc]
        assert got_name == name
        for sig, v in values.items():
            lsb = codec.message(name).get_signal_by_name(sig).scale
            assert abs(out[sig] - v) <= lsb, (name, sig, v, out[sig])


def test_encode_bytes_are_little_endian(codec: Codec) -> None:
    data = codec.encode("RPDO1_1", {"Controlword": 0x000F, "VoltageCommand": -1.0})
    assert data == bytes([0x0F, 0x00]) + (-1000).to_bytes(2, "little", signed=True)
    data = codec.encode("NMT", {"NMT_Command": "Start", "NMT_Node": 0})
    assert data == b"\x01\x00"
    data = codec.encode("TPDO2_4", {"PositionActual": 4096, "VoltageApplied": 24.0})
    assert data == (4096).to_bytes(4, "little", signed=True) + (24000).to_bytes(
        2, "little", signed=True
    )


def test_saturation_never_wraps(codec: Codec, db: cantools.database.Database) -> None:
    for msg in db.messages:
        limits = codec.limits(msg.name)
        for sig in msg.signals:
            lo, hi = limits[sig.name]
            assert lo == pytest.approx(sig.minimum) and hi == pytest.approx(sig.maximum)
            for beyond, expect in (
                (hi + 1000 * sig.scale, hi),
                (1e15, hi),
                (lo - 1000 * sig.scale, lo),
                (-1e15, lo),
            ):
                values = {s: (a + b) / 2 for s, (a, b) in limits.items()}
                values[sig.name] = beyond
                _, out = codec.decode(msg.frame_id, codec.encode(msg.name, values))  # type: ignore[misc]
                assert out[sig.name] == pytest.approx(expect, abs=sig.scale * 0.5), (
                    msg.name,
                    sig.name,
                    beyond,
                )


def test_saturation_raw_bytes(codec: Codec) -> None:
    data = codec.encode("IMU_ACCEL", {"AccelX": 100.0, "AccelY": -100.0, "AccelZ": 16.3836})
    assert data == b"\xff\x7f" + b"\x00\x80" + b"\xff\x7f"
    data = codec.encode("SYNC", {"SYNC_Counter": 0})
    assert data == b"\x01"
    data = codec.encode("REF_POSE", {"RefX": 0, "RefY": 0, "RefPsi": 4.0})
    _, out = codec.decode(0x18C, data)  # type: ignore[misc]
    assert out["RefPsi"] == pytest.approx(3.1416)


def test_encode_errors(codec: Codec) -> None:
    with pytest.raises(KeyError, match="VoltageCommand"):
        codec.encode("RPDO1_1", {"Controlword": 0})
    with pytest.raises(KeyError, match="NOPE"):
        codec.encode("NOPE", {})
    with pytest.raises(ValueError, match="NaN"):
        codec.encode("RPDO1_1", {"Controlword": 0, "VoltageCommand": math.nan})
    # a label the value table lacks, and a label for a signal without a value table
    with pytest.raises(KeyError, match=r"no value 'Go' for NMT\.NMT_Command"):
        codec.encode("NMT", {"NMT_Command": "Go", "NMT_Node": 0})
    with pytest.raises(KeyError, match=r"no value 'fast' for RPDO1_1\.VoltageCommand"):
        codec.encode("RPDO1_1", {"Controlword": 0, "VoltageCommand": "fast"})
    # Extra keys are ignored.
    codec.encode("SYNC", {"SYNC_Counter": 1, "Other": 3})


def test_decode_unknown_id_and_bytearray(codec: Codec) -> None:
    assert codec.decode(0x7FF, b"\x00") is None
    assert codec.decode(0x123, b"") is None
    name, out = codec.decode(0x77F, bytearray(b"\x7f"))  # type: ignore[misc]
    assert name == "HEARTBEAT_127"
    assert out == {"NMT_State": 0x7F}


def test_decode_short_frame_raises(codec: Codec) -> None:
    # struct layouts (TPDO1) and bit-field layouts (REF_POSE, 24-bit signals) alike
    for name in ("TPDO1_1", "REF_POSE"):
        fid = codec.frame_id(name)
        with pytest.raises(cantools.database.DecodeError,
                           match=r"^Wrong data size: 2 instead of 8 bytes$"):
            codec.decode(fid, b"\x00\x00")
        # longer data is cut to the message length, as cantools' allow_excess
        assert codec.decode(fid, bytes(9)) == codec.decode(fid, bytes(8))
    with pytest.raises(cantools.database.DecodeError):
        codec.decode(0x601, b"\x40\x00\x10\x00")  # SDO frames have 8 bytes


def test_sync_counter_is_optional(codec: Codec) -> None:
    """CiA 301: SYNC with DLC 0 (canopen's network.sync.start()) or 1 (with the counter)."""
    assert codec.decode(0x080, b"") == ("SYNC", {})
    assert codec.decode(0x080, b"\x07") == ("SYNC", {"SYNC_Counter": 7})
    assert dbc.SYNC in dbc.OPTIONAL_DATA and len(dbc.OPTIONAL_DATA) == 1
    with pytest.raises(cantools.database.DecodeError):
        codec.decode(0x701, b"")  # other frames still need their data


def test_sdo_frames_decode_command_index_subindex_and_data(codec: Codec) -> None:
    assert dbc.sdo_request_name(3) == "SDO_REQ_3" and dbc.sdo_response_name(12) == "SDO_RESP_12"
    with pytest.raises(ValueError):
        dbc.sdo_request_name(127)
    data = bytes.fromhex("4b17100064000000")  # expedited upload answer: 0x1017:00 = 100
    assert codec.decode(0x582, data) == ("SDO_RESP_2", {
        "SdoCommand": 0x4B, "SdoIndex": 0x1017, "SdoSubIndex": 0, "SdoData": 100})
    assert codec.encode("SDO_RESP_2", codec.decode(0x582, data)[1]) == data
    assert codec.label("SDO_REQ_2", "SdoCommand", 0x40) == "Upload"
    assert codec.label("SDO_RESP_2", "SdoCommand", 0x80) == "Abort"
    segment = bytes.fromhex("10736b696462656e")  # any 8 bytes survive a round trip
    assert codec.encode("SDO_RESP_2", codec.decode(0x582, segment)[1]) == segment


def test_pdo_signals_name_their_objects(codec: Codec) -> None:
    objects = {"Statusword": (0x6041, 0), "VelocityActual": (0x606C, 0),
               "CurrentActual": (0x6078, 0), "PositionActual": (0x6064, 0),
               "VoltageApplied": (0x2F01, 0), "Controlword": (0x6040, 0),
               "VoltageCommand": (0x2F00, 0)}
    for n in DRIVES:
        for kind in ("TPDO1", "TPDO2", "RPDO1"):
            name = f"{kind}_{n}"
            for sig in codec.signal_names(name):
                assert codec.canopen_object(name, sig) == objects[sig]
    assert codec.canopen_object("IMU_ACCEL", "AccelX") is None
    assert dbc.parse_object("0x30D1:02") == (0x30D1, 2) == dbc.parse_object("30d1:2")
    for bad in ("", "0x6041:", "x:1", "0x10000:00", "0x6041:100"):
        with pytest.raises(ValueError):
            dbc.parse_object(bad)


def test_codec_default_database() -> None:
    c = Codec()
    assert c.frame_id("SYNC") == 0x080
    assert c.signal_names("TPDO1_1") == ("Statusword", "VelocityActual", "CurrentActual")


# --- the compiled packers against cantools ------------------------------------------


def _random_physical(rng: random.Random, msg, lo: float, hi: float, sig) -> float | int | str:
    """A value to encode: inside, at and beyond the limits, on half LSBs, or a label."""
    u = rng.random()
    if sig.choices and u < 0.1:
        return str(rng.choice(list(sig.choices.values())))
    if u < 0.2:
        return rng.choice([lo, hi, lo - 7 * sig.scale, hi + 1e6, -1e12, 0, 0.0])
    if u < 0.4:  # exactly between two raw values: cantools rounds half to even
        k = rng.randint(int((lo - sig.offset) / sig.scale), int((hi - sig.offset) / sig.scale))
        return (k + 0.5) * sig.scale + sig.offset
    if u < 0.5:
        return rng.randint(math.ceil(lo), math.floor(hi))
    return rng.uniform(lo, hi)


def test_every_message_has_a_compiled_packer(db: cantools.database.Database) -> None:
    from skidbench.dbc import packers

    assert all(packers.supported(m) for m in db.messages)
    # both kinds of packer are in use: struct (byte-aligned) and bit fields (24, 40 bit)
    struct_kind = {m.name for m in db.messages if packers._struct_format(
        [packers.layout(s, 0, 0) for s in m.signals], m.length) is not None}
    assert "TPDO1_1" in struct_kind and "REF_POSE" not in struct_kind


def test_compiled_encode_equals_cantools(codec: Codec, db: cantools.database.Database) -> None:
    rng = random.Random(99)
    for msg in db.messages:
        limits = codec.limits(msg.name)
        for _ in range(300):
            values = {s.name: _random_physical(rng, msg, *limits[s.name], s)
                      for s in msg.signals}
            clamped = {}
            for s in msg.signals:
                v = values[s.name]
                if isinstance(v, str):
                    v = codec.choice(msg.name, s.name, v)
                lo, hi = limits[s.name]
                clamped[s.name] = min(max(v, lo), hi)
            want = msg.encode(clamped, scaling=True, strict=False)
            assert codec.encode(msg.name, values) == want, (msg.name, values)


def test_compiled_decode_equals_cantools(codec: Codec, db: cantools.database.Database) -> None:
    rng = random.Random(7)
    for msg in db.messages:
        for k in range(300):
            data = rng.randbytes(msg.length + (2 if k % 10 == 0 else 0))  # excess is cut
            if k < 4:
                data = bytes([(0x00, 0xFF, 0x80, 0x7F)[k]]) * msg.length
            want = msg.decode_simple(data, False, True)
            name, got = codec.decode(msg.frame_id, data)  # type: ignore[misc]
            assert name == msg.name
            assert got == want, (msg.name, data.hex())
            assert [type(v) for v in got.values()] == [type(v) for v in want.values()]
            assert list(got) == list(want)


def test_compiled_round_trips_equal_cantools(codec: Codec, db: cantools.database.Database
                                             ) -> None:
    """encode -> decode and decode -> encode give what cantools gives in both directions."""
    rng = random.Random(3)
    for msg in db.messages:
        limits = codec.limits(msg.name)
        for _ in range(100):
            values = {s: rng.uniform(lo, hi) for s, (lo, hi) in limits.items()}
            data = codec.encode(msg.name, values)
            assert codec.decode(msg.frame_id, data)[1] == msg.decode_simple(data, False, True)
            raw = rng.randbytes(msg.length)
            phys = codec.decode(msg.frame_id, raw)[1]  # type: ignore[index]
            clamped = {s: min(max(v, limits[s][0]), limits[s][1]) for s, v in phys.items()}
            assert codec.encode(msg.name, phys) == msg.encode(clamped, strict=False)
            if clamped == phys:  # inside the DBC's [min, max]: back to the same values
                assert codec.decode(msg.frame_id, codec.encode(msg.name, phys))[1] == phys


def test_layouts_without_a_packer_go_through_cantools(tmp_path: Path) -> None:
    text = ('VERSION ""\nBS_:\nBU_: A B\n'
            'BO_ 256 BIG: 4 A\n SG_ Motor : 7|16@0- (0.5,10) [-1000|1000] "" B\n'
            ' SG_ Flag : 23|8@0+ (1,0) [0|255] "" B\n'
            'BO_ 257 FLT: 4 A\n SG_ Temp : 0|32@1- (1,0) [-100|100] "" B\n'
            'SIG_VALTYPE_ 257 Temp : 1;\n')
    path = tmp_path / "mixed.dbc"
    path.write_text(text)
    db = load_database(path)
    c = Codec(db)
    from skidbench.dbc import packers

    assert not any(packers.supported(m) for m in db.messages)
    big = db.get_message_by_name("BIG")
    data = c.encode("BIG", {"Motor": 2000.0, "Flag": 3})  # saturates to 1000
    assert data == big.encode({"Motor": 1000.0, "Flag": 3}, strict=False)
    assert c.decode(256, data) == ("BIG", big.decode_simple(data, False, True))
    flt = c.encode("FLT", {"Temp": 21.5})
    assert c.decode(257, flt) == ("FLT", {"Temp": 21.5})


def test_compiled_packers_on_odd_layouts(tmp_path: Path) -> None:
    """Offsets, integral scales and fields off byte boundaries, checked against cantools."""
    text = ('VERSION ""\nBS_:\nBU_: A B\n'
            'BO_ 300 ODD: 8 A\n'
            ' SG_ Small : 0|3@1+ (1,0) [0|7] "" B\n'
            ' SG_ Temp : 3|12@1- (0.25,-40) [-552|471.75] "" B\n'
            ' SG_ Count : 15|9@1+ (5,100) [100|2655] "" B\n'
            ' SG_ Wide : 24|40@1- (0.001,2.5) [-549755811.388|549755816.387] "" B\n')
    path = tmp_path / "odd.dbc"
    path.write_text(text)
    db = load_database(path)
    msg = db.get_message_by_name("ODD")
    c = Codec(db)
    from skidbench.dbc import packers

    assert packers.supported(msg)
    rng = random.Random(5)
    limits = c.limits("ODD")
    for _ in range(2000):
        values = {s.name: _random_physical(rng, msg, *limits[s.name], s) for s in msg.signals}
        clamped = {s: min(max(v, limits[s][0]), limits[s][1]) for s, v in values.items()}
        assert c.encode("ODD", values) == msg.encode(clamped, strict=False), values
        data = rng.randbytes(8)
        got = c.decode(300, data)[1]  # type: ignore[index]
        want = msg.decode_simple(data, False, True)
        assert got == want and [type(v) for v in got.values()] == [type(v) for v in
                                                                     want.values()]
