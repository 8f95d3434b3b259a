"""candump ``-L`` text of many classic frames at once: the trace writer's batch formatter.

Formatting a line per frame in Python costs about 0.6 us (an f-string, a zero-padded
field, a hex conversion, a file write); this builds every line of a batch in a few
numpy passes instead: each line is a row of a byte matrix whose fields sit in
fixed columns, padded with NUL bytes that are dropped at the end. Each field is
copied as one opaque item a row (a ``V3`` microsecond half, the ``) can0 181#``
prefix of the ID), gathered from a table made once per channel: a copy a row,
not one per byte.
``tests/test_candump_batch.py`` holds the text equal to the one-line-per-frame
reference (:func:`candump_line`) on random frames.

A speed trick kept for its measured gain (see also ``canbus/speedups.py``): on
4096 random frames, best of 7, 1.1 us a frame against 8.1 for a line at a time
on the loaded 2-core machine (about 0.12 against 0.6 when idle); in
``benchmarks/speed.py --quick`` the "candump trace" row of a lockstep cycle was
189 us with a line at a time against 27-48 us with this formatter in four runs
of the same minutes (about 3 % of a cycle).
"""

from __future__ import annotations

import binascii
import functools
from collections.abc import Sequence

import numpy as np

CLASSIC_IDS = 0x800
"""11-bit identifiers: the IDs with a row in a formatter's prefix table."""
MAX_DATA = 64
"""The longest data field a batch lays out (CAN FD); longer ones take the reference path."""

_HEX_PAIRS = np.frombuffer(b"".join(f"{b:02X}".encode() for b in range(256)), np.uint16)
"""Byte value -> its two upper-case hex digits, as one native uint16 of ASCII."""
_TRIPLES = np.frombuffer(b"".join(f"{k:03d}".encode() for k in range(1000)), "V3")
"""0..999 -> its three decimal digits in ASCII, one 3-byte item each (a microsecond field
is two of them)."""
_PRESENT = np.arange(MAX_DATA) < np.arange(MAX_DATA + 1)[:, None]
"""Row n: True for the first n of MAX_DATA data bytes (which hex columns a frame fills)."""
_NEWLINE = 10


def candump_line(us: int, arbitration_id: int, data: bytes | bytearray, channel: str) -> str:
    """One candump ``-L`` line: ``(1700000000.000065) can0 181#2700E803`` and a newline.

    ``us``: the timestamp in integer microseconds. The reference the batch is held to.
    """
    second, micro = divmod(us, 1_000_000)
    return f"({second}.{micro:06d}) {channel} {arbitration_id:03X}#{data.hex().upper()}\n"


def _field(rows: np.ndarray, start: int, width: int) -> np.ndarray:
    """Columns ``start:start + width`` of a byte matrix as one ``V<width>`` item a row."""
    return rows[:, start:start + width].view(f"V{width}")[:, 0]


class CandumpFormatter:
    """The candump ``-L`` lines of classic frames on one channel, a batch at a time.

    Holds the ``) {channel} {id:03X}#`` text of every 11-bit ID (a 2048-row table,
    built once, read-only), so a batch gathers each line's prefix with one copy.
    Get one with :func:`formatter` (one per channel and process).
    """

    def __init__(self, channel: str) -> None:
        if "\0" in channel:
            raise ValueError(f"a candump channel name cannot hold a NUL character: {channel!r}")
        self.channel = channel
        lead = f") {channel} ".encode()
        ids = np.arange(CLASSIC_IDS)
        table = np.empty((CLASSIC_IDS, len(lead) + 4), np.uint8)
        table[:, :len(lead)] = np.frombuffer(lead, np.uint8)
        table[:, len(lead)] = np.frombuffer(b"0123456789ABCDEF", np.uint8)[ids >> 8]
        table[:, len(lead) + 1:-1] = _HEX_PAIRS[ids & 0xFF].view(np.uint8).reshape(-1, 2)
        table[:, -1] = ord("#")
        self._prefix_width = table.shape[1]
        self._prefixes = table.view(f"V{table.shape[1]}").ravel()
        self._prefixes.flags.writeable = False

    def lines(self, us: np.ndarray, ids: Sequence[int], datas: Sequence[bytes | bytearray]
              ) -> str:
        """The lines of frames (integer-microsecond times), in order: exactly
        ``"".join(candump_line(...))`` of each frame."""
        n = len(ids)
        return self.joined_lines(us, np.fromiter(ids, np.int64, n),
                                 np.fromiter(map(len, datas), np.int64, n), b"".join(datas))

    def joined_lines(self, us: np.ndarray, ids: np.ndarray, lengths: np.ndarray,
                     joined: bytes | bytearray) -> str:
        """:meth:`lines` of frames given as arrays: their times, IDs, data lengths, and
        their data bytes one after the other (how a writer holds them)."""
        n = len(ids)
        if n == 0:
            return ""
        us = np.asarray(us, np.int64)
        width = int(lengths.max())
        if ids.min() < 0 or ids.max() >= CLASSIC_IDS or width > MAX_DATA:
            return self._line_at_a_time(us, ids.tolist(), _split(joined, lengths))
        second, micro = np.divmod(us, 1_000_000)
        milli, micro = np.divmod(micro, 1000)
        starts = [0, *(np.flatnonzero(second[1:] != second[:-1]) + 1).tolist()]
        heads = [f"({s}.".encode() for s in second[starts].tolist()]  # a run of one second
        head_width = max(map(len, heads))
        prefix_width = self._prefix_width
        rows = np.empty((n, head_width + 6 + prefix_width + 2 * width + 1), np.uint8)
        head = _field(rows, 0, head_width)
        for start, end, text in zip(starts, [*starts[1:], n], heads, strict=True):
            head[start:end] = text.ljust(head_width, b"\0")
        np.take(_TRIPLES, milli, out=_field(rows, head_width, 3), mode="clip")
        np.take(_TRIPLES, micro, out=_field(rows, head_width + 3, 3), mode="clip")
        column = head_width + 6
        np.take(self._prefixes, ids, out=_field(rows, column, prefix_width), mode="clip")
        _put_hex(rows[:, column + prefix_width:-1], lengths, joined)
        rows[:, -1] = _NEWLINE
        return str(rows[rows != 0].data, "utf-8")

    def _line_at_a_time(self, us: np.ndarray, ids: Sequence[int],
                        datas: Sequence[bytes | bytearray]) -> str:
        """The reference lines, for what the layout does not hold: an ID of 0x800 or more,
        data over MAX_DATA bytes (no CAN frame has either)."""
        return "".join(map(candump_line, us.tolist(), ids, datas, [self.channel] * len(ids)))


def _split(joined: bytes | bytearray, lengths: np.ndarray) -> list[bytes]:
    """The data fields of ``lengths`` cut from their concatenation."""
    ends = np.cumsum(lengths).tolist()
    return [bytes(joined[start:end]) for start, end in zip([0, *ends[:-1]], ends, strict=True)]


def _put_hex(columns: np.ndarray, lengths: np.ndarray, joined: bytes | bytearray) -> None:
    """Row i of ``columns`` (2 x the longest length wide): the hex digits of frame i's
    data (``lengths[i]`` bytes of ``joined``, in order), NUL after them."""
    digits = np.zeros((len(lengths), columns.shape[1] // 2), np.uint16)
    digits[np.take(_PRESENT[:, :digits.shape[1]], lengths, axis=0)] = np.frombuffer(
        binascii.hexlify(joined).upper(), np.uint16)  # a pair a byte, in order
    columns.view(np.uint16)[...] = digits


@functools.cache
def formatter(channel: str) -> CandumpFormatter:
    """The formatter of ``channel`` (made once a process: it holds only read-only tables)."""
    return CandumpFormatter(channel)


def candump_lines(us: np.ndarray, ids: Sequence[int], datas: Sequence[bytes | bytearray],
                  channel: str) -> str:
    """The candump ``-L`` lines of frames (timestamps in integer microseconds), in order.

    Exactly ``"".join(candump_line(...))`` of each frame. ``channel`` must not hold a
    NUL character (the padding).
    """
    return formatter(channel).lines(us, ids, datas)
