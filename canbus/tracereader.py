"""Reading traces: every format python-can reads, plus candump's screen layout.

Binary and structured formats (``.asc``, ``.blf``, ``.csv``, ``.db``,
``.mf4``, ``.trc``, their ``.gz``) go through ``can.LogReader``. Text traces
(``.log``, ``.log.gz``, and files of any other name, e.g. ``candump can0 >
dump.txt``) are read line by line so one bad line costs only that line:
python-can's candump ``-L`` reader reads each line, and what it cannot read
goes to cantools' log parser (``cantools.logreader``: candump's screen layout
with or without timestamps, PCAN traces). Nothing is parsed by hand here.

:func:`read_trace` never raises on a file's content: every record that gives
no usable frame comes with the reason, for the caller to count.
"""

from __future__ import annotations

import datetime
import gzip
import io
import math
from collections.abc import Iterator
from pathlib import Path
from typing import IO, NamedTuple

import can
from can.io.player import MESSAGE_READERS
from cantools.logreader import Parser
from skidbench.dbc.errors import BadInputError

MAX_LINE = 4096
"""Longest text line read as one (longer ones are skipped as 'overlong line')."""
COMMENTS = ("#", ";", "//")


class TraceReadError(BadInputError):
    """The trace cannot be opened or its header is not the format its name says."""


class TraceRecord(NamedTuple):
    """One line (text traces) or one message (the others) of a trace."""

    position: int  # line or message number, from 1
    message: can.Message | None  # None: no frame here, ``reason`` says why
    reason: str | None = None
    timed: bool = True  # False: the line had no timestamp (candump's screen layout)


def reader_formats() -> list[str]:
    """File extensions python-can reads (its readers and reader plugins)."""
    from can.io.player import _update_reader_plugins

    _update_reader_plugins()
    return sorted(MESSAGE_READERS)


def _format_of(path: Path) -> tuple[str, bool]:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        return (suffixes[-2] if len(suffixes) > 1 else ""), True
    return (suffixes[-1] if suffixes else ""), False


def is_text_trace(path: str | Path) -> bool:
    """Read line by line: candump ``-L`` (``.log``) or a name python-can has no reader for."""
    fmt, _ = _format_of(Path(path))
    return fmt == ".log" or fmt not in reader_formats()


def record_unit(path: str | Path) -> str:
    """What a record position counts in this trace: 'line' or 'message'."""
    return "line" if is_text_trace(path) else "message"


def frame_problem(msg: can.Message) -> str | None:
    """Why a message is not a usable classic data frame with an 11-bit ID (None: it is)."""
    if msg.is_error_frame:
        return "error frame"
    if msg.is_fd:
        return "CAN FD frame"
    if msg.is_remote_frame:
        return "remote frame"
    if msg.is_extended_id:
        return "extended ID"
    if not 0 <= msg.arbitration_id <= 0x7FF:
        return "bad CAN ID"
    if len(msg.data) != msg.dlc:  # python-can's candump reader on an odd number of digits
        return "truncated data"
    if len(msg.data) > 8:
        return "data longer than 8 bytes"
    if not math.isfinite(msg.timestamp):
        return "bad timestamp"
    return None


def _candump_log_line(line: str) -> can.Message | None:
    """python-can's candump -L reader on one line (ValueError & co. when it cannot)."""
    return next(iter(can.CanutilsLogReader(io.StringIO(line))), None)


def _seconds(stamp: object) -> float | None:
    if isinstance(stamp, datetime.datetime):
        return stamp.timestamp()
    if isinstance(stamp, datetime.timedelta):
        return stamp.total_seconds()
    return None


def read_line(text: str, other: Parser | None = None) -> tuple[can.Message, bool] | None:
    """One text line -> (message, has a timestamp); None for a blank line or a comment.

    ``other``: the cantools parser for lines python-can's candump -L reader does
    not read (one per file: it keeps the layout it detected). Raises ValueError
    ("unparseable line") when neither reads the line.
    """
    line = text.strip()
    if not line or line.startswith(COMMENTS):
        return None
    try:
        msg = _candump_log_line(line)
        if msg is not None:
            return msg, True
    except (ValueError, IndexError, TypeError):
        pass
    frame = (other or Parser()).parse(line)
    if frame is None:
        raise ValueError("unparseable line")
    t = _seconds(frame.timestamp)
    msg = can.Message(timestamp=t or 0.0, arbitration_id=frame.frame_id,
                      is_extended_id=frame.is_extended_frame,
                      is_remote_frame=frame.is_remote_frame,
                      data=None if frame.is_remote_frame else frame.data,
                      channel=frame.channel, check=False)
    return msg, t is not None


def _text_lines(fh: IO[bytes]) -> Iterator[str | None]:
    """Text lines of a file; None for a line that is binary or not UTF-8, '' if overlong."""
    while True:
        chunk = fh.readline(MAX_LINE)
        if not chunk:
            return
        if len(chunk) == MAX_LINE and not chunk.endswith(b"\n"):
            while chunk and not chunk.endswith(b"\n"):  # drop the rest of the line
                chunk = fh.readline(MAX_LINE)
            yield ""
            continue
        if b"\x00" in chunk:
            yield None
            continue
        try:
            yield chunk.decode("utf-8")
        except UnicodeDecodeError:
            yield None


def _read_text(path: Path, gz: bool) -> Iterator[TraceRecord]:
    other = Parser()
    opener = gzip.open if gz else open
    with opener(path, "rb") as fh:
        lines = _text_lines(fh)  # type: ignore[arg-type]
        number = 0
        while True:
            try:
                text = next(lines)
            except StopIteration:
                return
            except (OSError, EOFError) as exc:  # a damaged .gz
                yield TraceRecord(number + 1, None, f"unreadable data ({exc})")
                return
            number += 1
            if text is None:
                yield TraceRecord(number, None, "non-text line")
                continue
            if text == "":
                yield TraceRecord(number, None, "overlong line")
                continue
            try:
                parsed = read_line(text, other)
            except ValueError as exc:
                yield TraceRecord(number, None, str(exc))
                continue
            if parsed is not None:
                yield TraceRecord(number, parsed[0], None, parsed[1])


def _read_messages(path: Path, fmt: str) -> Iterator[TraceRecord]:
    try:
        reader = can.LogReader(path)
    except Exception as exc:  # each reader raises its own types on a bad header
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise TraceReadError(f"cannot read {path} as {fmt or 'a trace'}: {reason}") from None
    number = 0
    try:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                return
            except Exception as exc:  # damaged content: the rest of the file is lost
                reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                yield TraceRecord(number + 1, None, f"unreadable data ({reason})")
                return
            number += 1
            yield TraceRecord(number, msg)
    finally:
        reader.stop()


def read_trace(path: str | Path) -> Iterator[TraceRecord]:
    """Every record of a trace in file order, with the reason for those that give no frame.

    Raises TraceReadError only if the file cannot be opened (missing, a directory,
    a header that is not its format).
    """
    p = Path(path)
    if not p.is_file():
        raise TraceReadError(f"trace file not found: {p}" if not p.exists()
                             else f"trace {p} is not a file")
    fmt, gz = _format_of(p)
    try:
        if is_text_trace(p):
            yield from _read_text(p, gz)
        else:
            yield from _read_messages(p, fmt + (".gz" if gz else ""))
    except PermissionError as exc:
        raise TraceReadError(f"cannot read trace {p}: {exc.strerror}") from None
