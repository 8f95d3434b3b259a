"""candump ``-L`` text of many classic frames at once: the trace writer's batch formatter.

Formatting a line per frame in Python costs about 0.6 us (an f-string, a zero-padded
field, a hex conversion, a file write); this builds every line of a batch in a few
numpy passes instead: each line is a row of a byte matrix whose fields sit in
fixed columns, padded with NUL bytes that are dropped at the end.
``tests/test_traces.py`` holds the text equal to the one-line-per-frame reference
(:func:`candump_line`) on random frames.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

_HEX_PAIRS = np.frombuffer(b"".join(f"{b:02X}".encode() for b in range(256)), np.uint16)
"""Byte value -> its two upper-case hex digits, as one little-endian uint16 of ASCII."""
_TRIPLES = np.frombuffer(b"".join(f"{k:03d}".encode() for k in range(1000)),
                         np.uint8).reshape(1000, 3)
"""0..999 -> its three decimal digits in ASCII (a microsecond field is two of them)."""
_NEWLINE = 10


def candump_line(us: int, arbitration_id: int, data: bytes | bytearray, channel: str) -> str:
    """One candump ``-L`` line: ``(1700000000.000065) can0 181#2700E803`` and a newline.

    ``us``: the timestamp in integer microseconds. The reference the batch is held to.
    """
    second, micro = divmod(us, 1_000_000)
    return f"({second}.{micro:06d}) {channel} {arbitration_id:03X}#{data.hex().upper()}\n"


def _padded_rows(texts: Sequence[str]) -> np.ndarray:
    """A (len(texts), longest) matrix of the UTF-8 texts, NUL-padded on the right."""
    encoded = [t.encode() for t in texts]
    width = max(map(len, encoded))
    return np.frombuffer(b"".join(e.ljust(width, b"\0") for e in encoded),
                         np.uint8).reshape(len(encoded), width)


def _per_row(values: np.ndarray, text: Callable[[int], str]) -> np.ndarray:
    """Row i: ``text(values[i])``, built once per distinct value."""
    distinct, which = np.unique(values, return_inverse=True)
    return _padded_rows([text(v) for v in distinct.tolist()])[which.ravel()]


def _hex_digits(datas: Sequence[bytes | bytearray]) -> np.ndarray:
    """Row i: the upper-case hex digits of datas[i], NUL-padded to the longest."""
    n = len(datas)
    lengths = np.fromiter(map(len, datas), np.int64, n)
    width = int(lengths.max())
    present = np.arange(width) < lengths[:, None]
    data = np.zeros((n, width), np.uint8)
    data[present] = np.frombuffer(b"".join(datas), np.uint8)  # row-major: in frame order
    return np.where(present, _HEX_PAIRS[data], 0).view(np.uint8)


def candump_lines(us: np.ndarray, ids: Sequence[int], datas: Sequence[bytes | bytearray],
                  channel: str) -> str:
    """The candump ``-L`` lines of frames (timestamps in integer microseconds), in order.

    Exactly ``"".join(candump_line(...))`` of each frame. ``channel`` must not hold a
    NUL character (the padding).
    """
    n = len(ids)
    if n == 0:
        return ""
    second, micro = np.divmod(np.asarray(us, np.int64), 1_000_000)
    milli, micro = np.divmod(micro, 1000)
    rows = np.concatenate([
        _per_row(second, lambda s: f"({s}."),
        _TRIPLES[milli], _TRIPLES[micro],
        _per_row(np.fromiter(ids, np.int64, n), lambda i: f") {channel} {i:03X}#"),
        _hex_digits(datas),
        np.full((n, 1), _NEWLINE, np.uint8)], axis=1)
    return rows[rows != 0].tobytes().decode()
