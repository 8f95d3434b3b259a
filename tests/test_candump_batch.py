"""The candump writer's batch formatter writes the very lines a line-at-a-time writer would."""

from __future__ import annotations

import random
import sys
import threading

import can
import numpy as np
import pytest
from skidbench.canbus import trace as trace_module
from skidbench.canbus.candump_text import CandumpFormatter, candump_line, candump_lines, formatter
from skidbench.canbus.trace import SIM_EPOCH, CandumpWriter, TraceWriter


def _random_frames(rng: random.Random, n: int) -> list[tuple[int, int, bytes | bytearray]]:
    frames = []
    for _ in range(n):
        length = rng.choice([0, 1, 2, 4, 6, 8, 8, 8, 12, 64])
        data = bytes(rng.randrange(256) for _ in range(length))
        frames.append((rng.randrange(-3_000_000, 4_000_000_000_000),
                       rng.randrange(0x800), bytearray(data) if rng.random() < 0.5 else data))
    return frames


@pytest.mark.parametrize("channel", ["can0", "vcan12", "bus-ü", "{x}"])
def test_batch_text_is_the_line_at_a_time_text(channel) -> None:
    rng = random.Random(channel)
    for n in (1, 2, 7, 300):
        frames = _random_frames(rng, n)
        us = np.array([u for u, _, _ in frames], np.int64)
        want = "".join(candump_line(u, fid, data, channel) for u, fid, data in frames)
        got = candump_lines(us, [f for _, f, _ in frames], [d for _, _, d in frames], channel)
        assert got == want
    assert candump_lines(np.array([], np.int64), [], [], channel) == ""


def test_batch_text_outside_the_table_is_the_line_at_a_time_text() -> None:
    """An ID of 0x800 or more (a malformed 11-bit frame) and data over 64 bytes: the
    reference lines; a batch of empty data fields: no hex columns at all."""
    us = np.array([1_700_000_000_000_001, 1_700_000_000_999_999, 1_700_000_001_000_000])
    for ids, datas in (([0x1234, 0x7FF, 0], [b"\x01", b"", b"\xff" * 8]),
                       ([0x181, 0x182, 0x183], [b"\x01", bytes(range(200)) * 2, b""]),
                       ([0x181, 0x182, 0x183], [b"", b"", bytearray()])):
        want = "".join(candump_line(u, i, d, "can0")
                       for u, i, d in zip(us.tolist(), ids, datas, strict=True))
        assert candump_lines(us, ids, datas, "can0") == want


def test_formatter_is_made_once_a_channel_and_cannot_change() -> None:
    """The writers of one channel share one formatter: its tables must be read-only."""
    assert formatter("can7") is formatter("can7")
    assert formatter("can7") is not formatter("can8")
    with pytest.raises(ValueError, match="read-only"):
        formatter("can7")._prefixes[0x181] = formatter("can7")._prefixes[0x182]
    fresh = CandumpFormatter("can7")
    us = np.arange(3, dtype=np.int64) * 65
    assert fresh.lines(us, [1, 2, 3], [b"a", b"b", b"c"]) == formatter("can7").lines(
        us, [1, 2, 3], [b"a", b"b", b"c"])


def _reference(stamps: list[float], epoch: int, channel: str, frames) -> str:
    """What the one-line-per-frame writer wrote: round(t * 1e6) + epoch, never going back."""
    last, out = -1, []
    for t, (fid, data) in zip(stamps, frames, strict=True):
        us = max(round(t * 1e6) + epoch * 1_000_000, last)
        last = us
        out.append(candump_line(us, fid, data, channel))
    return "".join(out)


@pytest.mark.parametrize("epoch", [0, SIM_EPOCH])
def test_writer_batches_hold_order_and_clamping(tmp_path, monkeypatch, epoch) -> None:
    monkeypatch.setattr(trace_module, "PENDING_FRAMES", 5)  # many batch boundaries
    rng = random.Random(epoch)
    stamps, frames = [], []
    t = 0.0
    for _ in range(53):
        t += rng.choice([0.0, 1e-6, 65e-6, 0.4999995, 1.0])
        stamps.append(t - rng.choice([0.0, 0.0, 2e-6]))  # some go back: clamped
        frames.append((rng.randrange(0x800), bytes(rng.randrange(256)
                                                   for _ in range(rng.randrange(9)))))
    path = tmp_path / "t.log"
    writer = CandumpWriter(path, channel="can1", epoch=epoch)
    for ts, (fid, data) in zip(stamps, frames, strict=True):
        writer.write_frame(ts, fid, data)
    assert writer.frames == 53  # held ones counted
    writer.stop()
    assert path.read_text() == _reference(stamps, epoch, "can1", frames)


def test_a_batch_taken_while_frames_are_written_loses_none(tmp_path, monkeypatch) -> None:
    """write_pending in another thread while frames are held: every frame once, in order,
    each with its own time, ID and data (the time, data and length are held before the ID
    that makes the frame count)."""
    monkeypatch.setattr(trace_module, "PENDING_FRAMES", 10**9)  # only the other thread writes
    rng = random.Random(5)
    frames = [(k * 65e-6, rng.randrange(0x800), bytes(rng.randrange(256)
                                                   for _ in range(rng.randrange(9))))
              for k in range(20_000)]
    path = tmp_path / "t.log"
    writer = CandumpWriter(path, channel="can0", epoch=SIM_EPOCH)
    done = threading.Event()
    failures: list[BaseException] = []
    batches = [0]

    def take_batches() -> None:
        try:
            while not done.is_set():
                writer.write_pending()
                batches[0] += 1
        except BaseException as exc:  # reported by the asserts below
            failures.append(exc)

    taker = threading.Thread(target=take_batches)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often: inside write_frame too
    taker.start()
    try:
        for ts, fid, data in frames:
            writer.write_frame(ts, fid, data)
    finally:
        done.set()
        taker.join()
        sys.setswitchinterval(interval)
    writer.stop()
    assert not failures
    assert batches[0] > 10  # the frames were taken in many batches
    assert path.read_text() == _reference([t for t, _, _ in frames], SIM_EPOCH, "can0",
                                          [(f, d) for _, f, d in frames])


def test_a_message_without_a_timestamp_takes_the_last_one(tmp_path) -> None:
    """Classic and extended alike (python-can's writer writes the extended ones)."""
    path = tmp_path / "t.log"
    with CandumpWriter(path) as writer:
        for ts, fid, extended in ((None, 0x181, False), (0.25, 0x181, False),
                                  (None, 0x181, False), (None, 0x1ABCDE, True)):
            msg = can.Message(arbitration_id=fid, data=b"\x01", is_extended_id=extended)
            msg.timestamp = ts
            writer.on_message_received(msg)
    lines = path.read_text().splitlines()
    assert lines[:3] == [
        "(0.000000) can0 181#01", "(0.250000) can0 181#01", "(0.250000) can0 181#01"]
    assert lines[3].startswith("(0.250000) can0 001ABCDE#01")


def test_a_batch_whose_write_fails_stays_held(tmp_path) -> None:
    """A write that raises (a full disk, a second Ctrl-C) loses no frame: the next flush
    writes them, with the times they had."""
    path = tmp_path / "t.log"
    writer = CandumpWriter(path)
    real_write, calls = writer.file.write, []

    def failing_once(text: str) -> int:
        calls.append(text)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return real_write(text)

    writer.file.write = failing_once
    writer.write_frame(0.5, 0x181, b"\x01")
    writer.write_frame(0.7, 0x182, b"\x02")
    with pytest.raises(KeyboardInterrupt):
        writer.write_pending()
    assert writer.frames == 2
    writer.write_frame(0.6, 0x183, b"\x03")  # clamped to the last time, 0.7
    writer.stop()
    assert path.read_text().splitlines() == [
        "(0.500000) can0 181#01", "(0.700000) can0 182#02", "(0.700000) can0 183#03"]


def test_a_bad_frame_is_refused_and_the_next_ones_keep_their_times(tmp_path) -> None:
    path = tmp_path / "t.log"
    with CandumpWriter(path) as writer:
        writer.write_frame(1.0, 0x181, b"\x01")
        with pytest.raises(TypeError):
            writer.write_frame(2.0, 0x182, None)  # type: ignore[arg-type]
        with pytest.raises(TypeError):
            writer.write_frame(None, 0x182, b"\x02")  # type: ignore[arg-type]
        writer.write_frame(3.0, 0x183, b"\x03")
        assert writer.frames == 2
    assert path.read_text().splitlines() == ["(1.000000) can0 181#01",
                                             "(3.000000) can0 183#03"]


def test_the_data_is_copied_when_held(tmp_path) -> None:
    path = tmp_path / "t.log"
    data = bytearray(b"\x01\x02")
    with CandumpWriter(path) as writer:
        writer.write_frame(0.5, 0x181, data)
        data[0] = 0xFF  # the caller reuses its buffer
    assert path.read_text() == "(0.500000) can0 181#0102\n"


def test_other_frames_come_after_the_held_ones(tmp_path) -> None:
    """An extended frame is written by python-can's writer: the frames before it go first."""
    path = tmp_path / "t.log"
    with CandumpWriter(path, epoch=SIM_EPOCH) as writer:
        writer.write_frame(0.000010, 0x181, b"\x01")
        writer.write_frame(0.000020, 0x182, b"\x02")
        writer.on_message_received(can.Message(timestamp=0.000015, arbitration_id=0x1ABCDE,
                                               data=b"\xAA", is_extended_id=True))
        writer.write_frame(0.000012, 0x183, b"")  # before the last time: clamped
        assert writer.frames == 4
    lines = path.read_text().splitlines()
    assert lines[0] == "(1700000000.000010) can0 181#01"
    assert lines[1] == "(1700000000.000020) can0 182#02"
    assert lines[2].startswith("(1700000000.000020) can0 001ABCDE#AA")
    assert lines[3] == "(1700000000.000020) can0 183#"


def test_trace_writer_close_writes_the_held_frames(tmp_path) -> None:
    path = tmp_path / "t.log"
    writer = TraceWriter(path, staged=True)
    writer.write(0.5, 0x701, b"\x05", rx=False)
    assert writer.frames_written == 1
    writer.close()
    assert path.read_text() == "(0.500000) can0 701#05\n"


def test_nul_in_the_channel_name_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="NUL"):
        CandumpWriter(tmp_path / "t.log", channel="can\0")
