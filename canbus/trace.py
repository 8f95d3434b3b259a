"""Trace files in every format python-can writes, and an exact candump ``-L`` writer.

The file name picks the format, as python-can's ``can.Logger`` does: ``.log``
candump ``-L``, ``.asc`` (Vector ASCII), ``.blf`` (Vector binary), ``.csv``,
``.db`` (SQLite), ``.mf4`` (ASAM MDF, needs python-can's ``mf4`` extra:
asammdf), ``.trc`` (PEAK), each of the text ones also gzip-compressed
(``.asc.gz``...). Only formats python-can also reads are offered, so every trace
the bench writes can be replayed: python-can's ``.txt`` printer, which it cannot
read back, is refused.

``.log`` is written by :class:`CandumpWriter`, a ``can.CanutilsLogWriter``
whose timestamps are exact integer microseconds (``1700000000.000065``, never
a float's rounding), so two lockstep runs give byte-identical traces. Being
a python-can Listener, it plugs into a ``can.Notifier`` like the others.

Lockstep traces count simulated time from :data:`SIM_EPOCH`. Text traces are
flushed at least every 50 ms and completed on close, which a crash or Ctrl-C
still reaches, so the trace is complete up to that moment (a hard kill loses
at most the last 50 ms); BLF and MF4 are written in blocks and completed on
close. A ``staged`` trace is written under its partial name
(``trace.partial.log`` for ``trace.log``, :func:`partial_path`) and renamed to
its own name when closed: a hard kill never leaves a half trace under the name
of a complete one, and an earlier run's trace stays whole until the new one is
done.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import importlib.util
import os
import threading
import time
from array import array
from pathlib import Path
from typing import Any

import can
import numpy as np
from can.io.logger import MESSAGE_WRITERS
from skidbench.canbus.candump_text import formatter

SIM_EPOCH = 1_700_000_000
"""Seconds added to simulated (lockstep) time in a trace: candump timestamps are epoch
times, and tools such as log2asc treat a 0 s timestamp as 'not started yet'."""

CANDUMP = ".log"
FLUSH_INTERVAL = 0.05
"""Seconds of wall time a text trace may stay in memory before it is written out."""
PENDING_FRAMES = 16384
"""Frames a candump trace holds at most before it formats and writes them (about 0.7 MB
of text, 0.5 MB held). A lockstep run's 50 ms flush comes first (after about 5500
frames), so each flush is one batch: a batch costs about 0.1 ms plus 0.12 us a frame
(cold caches, as within a run)."""
NO_GZIP = frozenset({".blf", ".db", ".mf4"})
"""Formats python-can cannot write gzip-compressed."""


PARTIAL = ".partial"
"""Inserted before a staged trace's format suffix while it is being written."""


def partial_path(path: str | Path) -> Path:
    """Where a staged trace is written until it is complete: ``trace.log`` -> ``trace.partial.log``.

    The format suffix (``.log``, ``.asc``...) stays last, so the partial file is
    readable as the format it is; compressed ones keep exactly their two suffixes
    (``trace.asc.gz`` -> ``trace-partial.asc.gz``), as python-can needs.
    """
    p = Path(path)
    fmt = trace_format(p)
    stem = p.name[: len(p.name) - len(fmt)]
    # python-can picks a writer by the last suffix, a compressed one by exactly two
    mark = PARTIAL if not fmt.endswith(".gz") else "-" + PARTIAL.lstrip(".")
    return p.with_name(stem.replace(".", "-") + mark + p.name[len(stem):]
                       if fmt.endswith(".gz") else stem + mark + p.name[len(stem):])


class TraceError(ValueError):
    """A trace file name python-can has no writer for (exit code 2 at the CLI)."""


@functools.cache
def _load_writer_plugins() -> None:
    """Register python-can's writer plugins (entry points), once a process: a scan of the
    installed packages' metadata costs about 2 ms, and every trace opened asks."""
    from can.io.logger import _update_writer_plugins

    _update_writer_plugins()


@functools.cache
def _readable() -> frozenset[str]:
    """File extensions python-can reads (its readers and reader plugins), scanned once."""
    from skidbench.canbus.tracereader import reader_formats

    return frozenset(reader_formats())


def trace_formats() -> list[str]:
    """File extensions python-can both writes and reads (writers, readers and their plugins):
    the traces the bench writes and can replay."""
    _load_writer_plugins()
    return sorted(set(MESSAGE_WRITERS) & _readable())


def trace_format(path: str | Path) -> str:
    """The writer's extension for ``path`` (``.blf``, ``.asc.gz``...); TraceError if none.

    Checks what would stop the writer before anything is created: an unknown
    extension, gzip of a binary format, ``.mf4`` without asammdf.
    """
    suffixes = [s.lower() for s in Path(path).suffixes]
    known = trace_formats()
    listing = ", ".join(known) + " (text ones also as .gz)"
    if not suffixes:
        raise TraceError(f"trace file {str(path)!r} has no extension; python-can writes "
                         f"{listing}")
    gz = suffixes[-1] == ".gz"
    fmt = suffixes[-2] if gz and len(suffixes) > 1 else suffixes[-1]
    if fmt in MESSAGE_WRITERS and fmt not in known:
        raise TraceError(f"python-can writes {fmt} ({Path(path).name}) but cannot read it back, "
                         f"so it could not be replayed; the bench writes {listing}")
    if fmt not in known:
        raise TraceError(f"no trace writer for {''.join(suffixes[-2:] if gz else suffixes[-1:])}"
                         f" ({Path(path).name}); python-can writes {listing}")
    if gz and fmt in NO_GZIP:
        raise TraceError(f"python-can cannot write {fmt} gzip-compressed ({Path(path).name})")
    if fmt == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise TraceError("writing .mf4 needs asammdf: pip install 'python-can[mf4]'")
    return fmt + (".gz" if gz else "")


class CandumpWriter(can.CanutilsLogWriter):
    """candump ``-L`` lines with exact integer-microsecond timestamps.

    ``(1700000000.000065) can0 181#2700E80300000000``: the line candump -L
    writes (no direction suffix), read by ``canplayer``, ``log2asc``,
    ``cantools decode`` and python-can's ``LogReader``. ``epoch``: whole
    seconds added to every timestamp (SIM_EPOCH for simulated time).
    Timestamps never go backwards (candump order). Extended, remote, FD and
    error frames are written as python-can's own writer writes them.

    Classic data frames are held and written in batches (about 0.2 us a frame
    instead of 0.8 for a line at a time): when :data:`PENDING_FRAMES` are held,
    on :meth:`write_pending` (a :class:`TraceWriter` calls it on every flush) and
    on ``stop``; the file's bytes are the same. A frame is held as its time,
    length and ID and its data bytes copied into flat arrays, not as the
    objects it came in: the batch then reads them without chasing one object
    (long out of the cache) a frame. ``write_frame`` is called by one thread at
    a time (a port holds its lock, a ``can.Notifier`` its own);
    ``write_pending`` may run in any thread meanwhile.
    """

    def __init__(self, file: Any, channel: str = "can0", epoch: int = 0,
                 append: bool = False) -> None:
        self._format = formatter(channel).joined_lines  # ValueError for a NUL in the name
        super().__init__(file, channel=channel, append=append)
        self._epoch_us = int(epoch) * 1_000_000
        self._last_us = -1
        # the held frames, appended in this order (the IDs last: their count is the
        # number of whole frames, whatever another thread appends meanwhile)
        self._stamps = array("d")
        self._data = bytearray()  # every held frame's data bytes, in order
        self._lengths: list[int] = []
        self._ids: list[int] = []
        self._hold = (self._stamps.append, self._data.extend, self._lengths.append,
                      self._ids.append)
        self._written = 0
        self._batch_lock = threading.Lock()  # one batch at a time, in order

    @property
    def frames(self) -> int:
        """Frames written so far (held ones included)."""
        return self._written + len(self._ids)

    def on_message_received(self, msg: can.Message) -> None:
        """python-can Listener entry: write one received or sent message."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_fd or msg.is_error_frame:
            self._write_other(msg)
        else:  # no timestamp: 0, then never before the last one (as python-can's writer)
            self.write_frame(msg.timestamp or 0.0, msg.arbitration_id, msg.data)

    def write_frame(self, timestamp: float, arbitration_id: int, data: bytes | bytearray,
                    rx: bool = True) -> None:
        """Write a classic 11-bit data frame (the port's fast path; ``rx`` is not written).

        ``data`` is copied: the caller may reuse it.
        """
        stamp, extend, length, identifier = self._hold
        timestamp, size = float(timestamp), len(data)  # a bad argument raises here, ...
        extend(data)  # ... or here, holding nothing: the arrays stay in step
        stamp(timestamp)
        length(size)
        identifier(arbitration_id)
        if len(self._ids) >= PENDING_FRAMES:
            self.write_pending()

    def write_pending(self) -> None:
        """Format the frames held so far and hand their text to the file (any thread)."""
        with self._batch_lock:
            n = len(self._ids)  # a frame another thread adds meanwhile stays held
            if not n:
                return
            stamps = self._stamps[:n]
            ids = np.fromiter(self._ids, np.int64, n)
            lengths = np.fromiter(self._lengths, np.int64, n)
            size = int(lengths.sum())
            data = self._data[:size]
            us = self._microseconds(stamps)
            # written first, then let go: a batch whose write fails (a full disk, a
            # second Ctrl-C) stays held for the next flush or the close
            self.file.write(self._format(us, ids, lengths, data))
            self._last_us = int(us[-1])
            for held, taken in ((self._stamps, n), (self._lengths, n), (self._ids, n),
                                (self._data, size)):
                del held[:taken]
            self._written += n

    def _microseconds(self, stamps: array[float]) -> np.ndarray:
        """Integer-microsecond trace times (``round(t * 1e6)`` + epoch), never going back."""
        scaled = np.frombuffer(stamps, np.float64) * 1e6
        us = np.rint(scaled, out=scaled).astype(np.int64)
        us += self._epoch_us
        if us[0] < self._last_us:
            us[0] = self._last_us
        np.maximum.accumulate(us, out=us)
        return us

    def _write_other(self, msg: can.Message) -> None:
        self.write_pending()  # the lines before it first, and their last time
        us = max(round((msg.timestamp or 0.0) * 1e6) + self._epoch_us, self._last_us)
        self._last_us = us
        shifted = copy.copy(msg)
        shifted.timestamp = us / 1e6
        shifted.channel = None  # every line names this trace's channel, as classic frames do
        self.last_timestamp = shifted.timestamp
        super().on_message_received(shifted)
        self._written += 1

    def file_size(self) -> int:
        """Bytes in the file, the held frames written first."""
        self.write_pending()
        return super().file_size()

    def stop(self) -> None:
        """Write the held frames, then close the file."""
        if not self.file.closed:
            self.write_pending()
        super().stop()


def _drain(writer: can.BufferedReader, timeout: float = 60.0) -> None:
    """Wait until a threaded writer (python-can's SqliteWriter) has taken every queued frame.

    Its thread stops at the first batch boundary after ``stop()``: frames still
    queued then would be lost.
    """
    deadline = time.monotonic() + timeout
    while not writer.buffer.empty() and time.monotonic() < deadline:
        time.sleep(0.01)


class TraceWriter:
    """One trace file, in the format its name says; what a port writes its frames to."""

    def __init__(self, path: str | Path, channel: str = "can0", epoch: int = 0,
                 staged: bool = False) -> None:
        """``channel``: the name in a ``.log`` trace; ``epoch`` s added to every timestamp.

        ``staged``: write to :func:`partial_path` and rename to ``path`` on close.
        """
        self.path = Path(path)
        self.format = trace_format(self.path)
        self.writing = partial_path(self.path) if staged else self.path
        """The file being written now (the partial name of a staged trace)."""
        self._epoch = epoch
        self.writer: can.io.generic.MessageWriter
        if self.format == CANDUMP:
            self.writer = CandumpWriter(self.writing, channel, epoch)
            self.write = self.writer.write_frame  # type: ignore[method-assign]
        else:
            try:
                self.writer = can.Logger(self.writing)
            except (ImportError, NotImplementedError) as exc:  # e.g. asammdf missing
                raise TraceError(f"cannot write {self.path.name}: {exc}") from None
        self.frames = 0
        self._closed = False
        self._flushed = time.monotonic()

    def write(self, timestamp: float, arbitration_id: int, data: bytes | bytearray,
              rx: bool = True) -> None:
        """Record one classic 11-bit data frame (``rx`` False: this node sent it)."""
        self.writer.on_message_received(can.Message(
            timestamp=timestamp + self._epoch, arbitration_id=arbitration_id,
            is_extended_id=False, data=data, is_rx=rx))
        self.frames += 1

    def write_message(self, msg: can.Message, timestamp: float | None = None) -> None:
        """Record any message as it is (extended, remote, error, FD frames included)."""
        shifted = copy.copy(msg)
        if timestamp is not None:
            shifted.timestamp = timestamp
        if not isinstance(self.writer, CandumpWriter):  # CandumpWriter adds its epoch itself
            shifted.timestamp += self._epoch
        self.writer.on_message_received(shifted)
        self.frames += 1

    @property
    def frames_written(self) -> int:
        """Frames written so far."""
        if isinstance(self.writer, CandumpWriter):
            return self.writer.frames
        return self.frames

    def flush(self) -> None:
        """Push buffered text to the file, at most every FLUSH_INTERVAL s of wall time.

        Called once per control cycle: in real time the file is at most 50 ms
        behind; a lockstep run, hundreds of cycles a second, does not pay a
        write per cycle.
        """
        now = time.monotonic()
        if now - self._flushed < FLUSH_INTERVAL:
            return
        self._flushed = now
        if isinstance(self.writer, CandumpWriter):
            self.writer.write_pending()
        fh = getattr(self.writer, "file", None)
        if fh is not None and not fh.closed and self.format != ".blf":
            fh.flush()

    def close(self, commit: bool = True) -> None:
        """Complete the file (flush, fsync, close, a staged one renamed); safe to call twice.

        ``commit`` False (the run failed): a staged trace is completed under its partial
        name and never renamed, so an earlier complete trace under ``path`` stays.
        """
        if self._closed:
            return
        self._closed = True
        completed = False
        try:
            self._complete()
            completed = True
        finally:
            if (commit and completed and self.writing != self.path
                    and self.writing.exists()):
                os.replace(self.writing, self.path)

    def _complete(self) -> None:
        if isinstance(self.writer, CandumpWriter) and not self.writer.file.closed:
            self.writer.write_pending()
        fh = getattr(self.writer, "file", None)
        if fh is not None and not getattr(fh, "closed", True):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                if self.format != ".blf":
                    fh.flush()
                    os.fsync(fh.fileno())
        if isinstance(self.writer, can.BufferedReader):
            _drain(self.writer)
        self.writer.stop()

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(commit=exc_type is None)
