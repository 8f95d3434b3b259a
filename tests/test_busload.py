"""Bus load from the DBC (canbus/busload.py)."""

from __future__ import annotations

import pytest
from skidbench.canbus.busload import (
    BusLoad,
    compute_busload,
    format_table,
    frame_bits,
    frame_bits_exact,
)
from skidbench.dbc import load_database

FIVE_MS = [
    "SYNC",
    "IMU_ACCEL",
    "IMU_GYRO",
    "REF_POSE",
    "REF_VELOCITY",
    "CTRL_DESIRED",
    "CTRL_ESTIMATE",
] + [f"{k}_{n}" for k in ("TPDO1", "TPDO2", "RPDO1") for n in (1, 2, 3, 4)]


@pytest.fixture(scope="module")
def default() -> BusLoad:
    return compute_busload(load_database())


def test_frame_bits_hand_computed() -> None:
    # DLC 8: 47 fixed + 64 data + floor((34 + 64 - 1) / 4) = 24 stuff bits = 135.
    assert frame_bits(8) == 135
    assert frame_bits(0) == 55
    assert frame_bits(1) == 65
    assert frame_bits(6) == 115


@pytest.mark.parametrize("dlc", range(9))
def test_approximation_matches_field_count(dlc: int) -> None:
    assert frame_bits(dlc) == frame_bits_exact(dlc) == 55 + 10 * dlc


def test_frame_bits_rejects_bad_dlc() -> None:
    with pytest.raises(ValueError):
        frame_bits(9)


def test_default_load_within_budget(default: BusLoad) -> None:
    assert default.bitrate == 1_000_000
    assert default.load <= 0.50
    assert default.total_bits_per_s == pytest.approx(sum(r.bits_per_s for r in default.rows))


def test_default_total_hand_computed(default: BusLoad) -> None:
    # Per 5 ms: SYNC 65 + 4 TPDO1 135 + 4 TPDO2 115 + 4 RPDO1 95 + IMU 2·115
    # + REF_POSE 135 + REF_VELOCITY 115 + CTRL 2·135 = 2195 bits → 439 000 bit/s.
    per_cycle = 65 + 4 * 135 + 4 * 115 + 4 * 95 + 2 * 115 + 135 + 115 + 2 * 135
    gnss = 2 * 135 * 10
    heartbeats = 8 * 65 * 10
    assert default.total_bits_per_s == pytest.approx(per_cycle * 200 + gnss + heartbeats)
    assert default.load == pytest.approx(0.4469)


def test_rows(default: BusLoad) -> None:
    row = default.row("TPDO1_1")
    assert (row.frame_id, row.dlc, row.bits, row.rate_hz, row.bits_per_s) == (
        0x181,
        8,
        135,
        200.0,
        27_000.0,
    )
    assert default.row("GNSS_POSITION").rate_hz == 10.0
    assert default.row("HEARTBEAT_127").rate_hz == 10.0
    assert default.row("NMT").rate_hz == 0.0
    assert default.row("EMCY_1").bits_per_s == 0.0
    assert [r.frame_id for r in default.rows] == sorted(r.frame_id for r in default.rows)
    with pytest.raises(KeyError):
        default.row("NOPE")


def test_control_rate_rescales_only_control_frames(default: BusLoad) -> None:
    fast = compute_busload(control_rate=400.0)
    for name in FIVE_MS:
        assert fast.row(name).rate_hz == 400.0
    assert fast.row("GNSS_VELOCITY").rate_hz == 10.0
    assert fast.row("HEARTBEAT_1").rate_hz == 10.0
    slow_part = sum(default.row(n).bits_per_s for n in FIVE_MS)
    assert fast.total_bits_per_s == pytest.approx(default.total_bits_per_s + slow_part)


def test_rates_override(default: BusLoad) -> None:
    r = compute_busload(rates={"SYNC": 0.0, "EMCY_1": 1.0}, control_rate=200.0)
    assert r.row("SYNC").rate_hz == 0.0
    assert r.total_bits_per_s == pytest.approx(default.total_bits_per_s - 13_000 + 135)
    with pytest.raises(ValueError, match="NOPE"):
        compute_busload(rates={"NOPE": 1.0})


def test_bitrate_argument() -> None:
    r = compute_busload(bitrate=500_000)
    assert r.load == pytest.approx(2 * compute_busload().load)


def test_format_table(default: BusLoad) -> None:
    text = format_table(default)
    assert "TPDO1_1" in text and "0x181" in text
    assert "total" in text
    assert "44.69%" in text
    assert len(text.splitlines()) == len(default.rows) + 5
