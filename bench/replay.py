"""Replay a trace: decode it with the DBC and recompute the quality indexes.

The trace is read as a stream (:mod:`skidbench.canbus.tracereader`: python-can's readers
and cantools' log parser) and never held: each decoded frame updates the open
control cycle, and a closed cycle keeps only the few signals the indexes need
(a fixed row of floats), so memory grows with the run's length on the control
grid, not with the file's size. Reading never raises on content: every record
(a line of a text trace, a message of the others) it cannot use is counted
under a reason. Cycles are grouped by SYNC and rebuilt as two sets of columns
on the control grid (t = k Ts, k counted from the first cycle that carries the
controller's CTRL_DESIRED frame):

* the controller's view (what ``skidbench.bench.can_run.bus_metrics`` uses): the last
  value of every robot frame received before the controller answered the
  cycle, wheel speeds from VelocityActual. Its indexes go under ``"bus"``.
* the best reconstruction of the plant truth at each SYNC (the top-level
  indexes, as in a run): wheel speeds from the central difference of the
  encoder counts around each SYNC, i.e. the mean of two successive VelocityActual
  (one alone is a backward difference, an average half a period old), energy
  from the zero-order-hold sum of |u i|.

Both use the desired motion the controller put on the bus (CTRL_DESIRED,
CTRL_ESTIMATE) and the reference frames (REF_POSE, REF_VELOCITY); the desired
path is the integral of (DesiredVx, DesiredOmega) from the origin, the start of
every desired trajectory of the bench.

A trace that cannot give the run's indexes honestly makes the replay
``complete: false`` with each reason (metrics ``reasons``): frames logged twice
(same ID, data and timestamp; a SYNC counter repeated), a time gap of more than
GAP_PERIODS control periods between SYNCs, a file damaged before its end, and a
control phase shorter than the scenario's manoeuvre.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from skidbench.bench.metrics import INDEX_KEYS, quality_indexes
from skidbench.bench.outputs import write_json
from skidbench.bench.scenario import Scenario, load_scenario
from skidbench.bench.simulate import MAX_RUN_CYCLES
from skidbench.bench.timeseries import Recorder
from skidbench.canbus.frame import Frame
from skidbench.canbus.tracereader import TraceReadError, frame_problem, read_trace, record_unit
from skidbench.controllers.cia402_master import drive_state

from skidbench import dbc

__all__ = ["GAP_PERIODS", "ParseReport", "ReplayError", "parse_trace", "replay",
           "replay_trace", "write_replay"]

DRIVES = dbc.DRIVE_NODES
TPDO1 = tuple(dbc.drive_frame_name("TPDO1", n) for n in DRIVES)
TPDO2 = tuple(dbc.drive_frame_name("TPDO2", n) for n in DRIVES)
RPDO1 = tuple(dbc.drive_frame_name("RPDO1", n) for n in DRIVES)
ROBOT_FRAMES = (*TPDO1, *TPDO2, dbc.REF_POSE, dbc.REF_VELOCITY)
CTRL_FRAMES = (dbc.CTRL_DESIRED, dbc.CTRL_ESTIMATE)
NEEDED_FRAMES = (dbc.SYNC, *TPDO1, *TPDO2, dbc.REF_POSE, dbc.REF_VELOCITY, *CTRL_FRAMES)
"""The frame types the replay reads; ``missing`` lists those never seen."""

_SPLIT_ON_REPEAT = frozenset((*ROBOT_FRAMES, *CTRL_FRAMES, dbc.IMU_ACCEL, dbc.IMU_GYRO))
_OUTPUTS = frozenset((*CTRL_FRAMES, *RPDO1))
_ROBOT = frozenset(ROBOT_FRAMES)
_SYNC_COUNTER_MAX = 240
_MAX_LOST_SYNCS = 20  # a larger SYNC counter jump is taken as a counter reset, not a loss
GAP_PERIODS = 5
"""More than this many control periods between two SYNCs (by their timestamps, or
GAP_PERIODS - 1 SYNCs missing by the counter) is a gap: the replay is incomplete."""
MAX_RESTORED_GAP = 12_000
"""Longest gap (periods) rebuilt as empty cycles on the grid (60 s at 200 Hz); a longer
one, or a timestamp jump, keeps the grid contiguous and is only reported."""
MAX_CYCLES = 2 * MAX_RUN_CYCLES
"""Most cycles a replay holds (10 min at 200 Hz, twice the longest run the bench makes):
past them a trace is still read and counted but its cycles are not kept (incomplete)."""
MAX_CHANNELS = 8
"""Channels followed at once (the one with most SYNCs is replayed); frames of further
channels are skipped as 'other channel'."""
_MAX_EMCY_NOTES = 10
_END_TOLERANCE = 2  # control cycles a complete trace may lack against the planned count

_SLOTS: tuple[tuple[str, str], ...] = (
    *((dbc.CTRL_DESIRED, f"OmegaDesired{j}") for j in range(1, 5)),
    *((dbc.CTRL_ESTIMATE, s) for s in ("DesiredVx", "DesiredOmega", "EstVx", "EstOmega")),
    *((dbc.REF_VELOCITY, s) for s in ("RefVx", "RefVy", "RefOmega")),
    *((dbc.REF_POSE, s) for s in ("RefX", "RefY", "RefPsi")),
    *((t1, s) for t1 in TPDO1 for s in ("VelocityActual", "CurrentActual", "Statusword")),
    *((t2, "VoltageApplied") for t2 in TPDO2),
)
"""The (frame, signal) pairs a closed cycle keeps: every value the columns read."""
_NSLOT = len(_SLOTS)
_SLOT = {pair: i for i, pair in enumerate(_SLOTS)}
_SLOTS_OF: dict[str, tuple[tuple[int, str], ...]] = {
    name: tuple((i, sig) for i, (n, sig) in enumerate(_SLOTS) if n == name)
    for name in dict.fromkeys(n for n, _ in _SLOTS)}
_NAN_ROW = [math.nan] * _NSLOT


class ReplayError(ValueError):
    """The trace file cannot be read at all (missing, a directory, no permission)."""


@dataclass
class ParseReport:
    """What the trace reader read and what it left out (and why)."""

    lines: int = 0  # records: lines of a text trace, messages of the others
    frames: int = 0
    unit: str = "line"
    skipped: Counter[str] = field(default_factory=Counter)
    unknown_ids: Counter[str] = field(default_factory=Counter)
    channels: Counter[str] = field(default_factory=Counter)
    damaged_at: int | None = None  # record where the file became unreadable

    @property
    def skipped_lines(self) -> int:
        """Records that gave no usable frame (blank lines and comments are not counted)."""
        return sum(self.skipped.values())

    def as_dict(self) -> dict[str, Any]:
        """JSON form (the ``replay`` block's first keys)."""
        return {"lines": self.lines, "unit": self.unit, "frames": self.frames,
                "skipped_lines": self.skipped_lines,
                "skipped_reasons": dict(self.skipped.most_common()),
                "unknown_ids": dict(sorted(self.unknown_ids.items())),
                "channels": dict(self.channels)}


def decoded_frames(path: str | Path, report: ParseReport, codec: dbc.Codec | None = None
                   ) -> Iterator[tuple[Frame, int]]:
    """(frame, record number) of every usable record of a trace, as it is read.

    Counts what is skipped in ``report``; never raises on the file's content,
    raises ReplayError only if the file cannot be opened. A SYNC without data
    (a plain CANopen SYNC) is kept, without counter.
    """
    codec = codec or dbc.default_codec()
    p = Path(path)
    report.unit = record_unit(p)
    try:
        for rec in read_trace(p):
            report.lines = rec.position
            msg = rec.message
            if msg is None:
                reason = rec.reason or "unreadable"
                report.skipped[reason] += 1
                if reason.startswith("unreadable data"):
                    report.damaged_at = rec.position
                continue
            problem = frame_problem(msg)
            if problem is not None:
                report.skipped[problem] += 1
                continue
            can_id = msg.arbitration_id
            name = codec.name_of(can_id)
            if name is None:
                report.skipped["unknown ID"] += 1
                report.unknown_ids[f"{can_id:03X}"] += 1
                continue
            data = bytes(msg.data)
            try:  # an empty SYNC (no counter, CiA 301) decodes to no signals
                decoded = codec.decode(can_id, data)
                assert decoded is not None
                signals: Mapping[str, float] = decoded[1]
            except Exception:  # cantools' DecodeError and friends: the frame is too short
                short = len(data) < codec.dlc(name)
                report.skipped["short data" if short else "undecodable data"] += 1
                continue
            channel = None if msg.channel is None else str(msg.channel)
            yield Frame(name, signals, msg.timestamp if rec.timed else None, channel), \
                rec.position
    except TraceReadError as exc:
        raise ReplayError(str(exc)) from None
    except OSError as exc:
        raise ReplayError(f"cannot read trace {p}: {exc.strerror or exc}") from None


def parse_trace(path: str | Path, codec: dbc.Codec | None = None
                ) -> tuple[list[Frame], ParseReport]:
    """Every usable frame of a trace in a list, and the report (for tools and tests).

    The replay itself streams (:func:`decoded_frames`); this holds the whole file.
    Frames of channels other than the one carrying the most SYNCs are skipped.
    """
    report = ParseReport()
    frames = [f for f, _ in decoded_frames(path, report, codec)]
    channels = Counter(f.channel for f in frames)
    if len(channels) > 1:
        syncs = Counter(f.channel for f in frames if f.name == dbc.SYNC)
        main = max(channels, key=lambda c: (syncs[c], channels[c]))
        report.skipped["other channel"] += len(frames) - channels[main]
        frames = [f for f in frames if f.channel == main]
    report.channels = Counter(str(f.channel) for f in frames)
    report.frames = len(frames)
    return frames, report


# ----------------------------------------------------------------------- cycles
@dataclass
class _Open:
    """The cycle being read: the frames that followed one SYNC (``sync`` False: restored)."""

    t: float | None = None
    counter: int | None = None
    sync: bool = True
    restored: bool = False  # opened by a frame repeated after the controller's answer
    own: list[float] = field(default_factory=lambda: list(_NAN_ROW))
    present: int = 0  # bit mask of the frame names received in this cycle
    view: list[float] | None = None  # robot frames as the controller saw them at its answer
    answered: bool = False
    last: dict[str, tuple[float | None, Mapping[str, float]]] = field(default_factory=dict)


class _Cycles:
    """The closed cycles of one channel, each a fixed row of floats (no frame is kept).

    Per cycle: its own frames' values (``own``), the controller's view at its
    answer (``view``), the latest robot values at its end (``end``), the SYNC
    time, counter and flags, and which frame names it received (a bit mask).
    """

    def __init__(self, unit: str, Ts: float) -> None:
        self.unit, self.Ts = unit, Ts
        self.own, self.view, self.end, self.t = array("d"), array("d"), array("d"), array("d")
        self.counter: list[int | None] = []
        self.sync = bytearray()
        self.restored = bytearray()
        self.present: list[int] = []
        self.bits: dict[str, int] = {}
        self.state = list(_NAN_ROW)  # latest robot values (ROBOT_FRAMES only)
        self.cur: _Open | None = None
        self.frames = 0
        self.syncs = 0
        self.seen: set[str] = set()
        self.lost = self.repeats = self.dup = 0
        self.duplicates = 0  # frames logged twice: same ID, data and timestamp
        self.repeated_counters = 0
        self.first_repeat = ""
        self.jumps = 0
        self.first_jumps: list[str] = []  # the first five, for the note
        self.gaps: list[tuple[int, int, str, int]] = []  # first, last cycle, what, periods
        self.emcy: list[str] = []
        self.emcy_count = 0
        self.back = 0
        self.last_stamp: float | None = None
        self.last_sync_t: float | None = None
        self.previous: tuple[str, Mapping[str, float]] | None = None
        self.restored_total = 0  # cycles rebuilt from counter or time gaps
        self.unrestored = 0  # lost cycles not rebuilt: over the restore budget
        self.full = False  # MAX_CYCLES reached: later frames are counted, not kept

    def __len__(self) -> int:
        return len(self.sync)

    # -------------------------------------------------------------- building
    def _bit(self, name: str) -> int:
        bit = self.bits.get(name)
        if bit is None:
            bit = self.bits[name] = 1 << len(self.bits)
        return bit

    def _append(self, own: Sequence[float], view: Sequence[float], t: float | None,
                counter: int | None, sync: bool, restored: bool, present: int) -> None:
        if len(self.sync) >= MAX_CYCLES:
            self.full = True
            return
        self.own.extend(own)
        self.view.extend(view)
        self.end.extend(self.state)
        self.t.append(math.nan if t is None else t)
        self.counter.append(counter)
        self.sync.append(sync)
        self.restored.append(restored)
        self.present.append(present)

    def _close(self) -> None:
        c = self.cur
        if c is None:
            return
        self._append(c.own, c.view if c.view is not None else self.state, c.t, c.counter,
                     c.sync, c.restored, c.present)
        self.cur = None

    def _pop(self) -> tuple[array, int, array]:
        """Remove the last closed cycle: (its own row, its frame mask, its end row)."""
        n = _NSLOT
        own, end = self.own[-n:], self.end[-n:]
        for buf in (self.own, self.view, self.end):
            del buf[-n:]
        for buf in (self.t, self.counter, self.sync, self.restored):
            del buf[-1]
        return own, self.present.pop(), end

    def _merge_into_last(self, own: array, present: int, end: array) -> None:
        """The last cycle takes the frames of a removed one (theirs replace its own)."""
        base = (len(self) - 1) * _NSLOT
        for name, bit in self.bits.items():
            if present & bit:
                for slot, _ in _SLOTS_OF.get(name, ()):
                    self.own[base + slot] = own[slot]
        self.present[-1] |= present
        self.end[base:base + _NSLOT] = end

    def _lost_syncs(self, counter: int | None, t: float | None, position: int) -> int:
        """SYNCs missing before this one: from the counter, checked against the time."""
        prev = self.counter[-1] if len(self) else None
        dt = (t - self.last_sync_t if t is not None and self.last_sync_t is not None
              else None)
        if counter is None or prev is None:
            return 0
        gap = (counter - prev) % _SYNC_COUNTER_MAX
        if dt is not None and dt > 0:
            by_time = round(dt / self.Ts)
            if 1 <= by_time <= MAX_RESTORED_GAP and by_time % _SYNC_COUNTER_MAX == gap:
                return by_time - 1  # the counter wrapped: the time says how often
        if gap - 1 > _MAX_LOST_SYNCS:
            self.jumps += 1
            if len(self.first_jumps) < 5:
                self.first_jumps.append(f"{self.unit} {position}: {prev} -> {counter}")
            return 0
        if dt is None and gap - 1 >= GAP_PERIODS - 1:
            self.gaps.append((len(self), len(self) + gap - 1, f"{gap - 1} SYNC(s) missing by "
                              f"the counter before {self.unit} {position}", gap - 1))
        return max(gap - 1, 0)

    def feed(self, f: Frame, position: int) -> None:
        """One frame, in file order."""
        self.frames += 1
        if self.full:
            return
        self.seen.add(f.name)
        if f.timestamp is not None:
            if self.last_stamp is not None and f.timestamp < self.last_stamp:
                self.back += 1
            self.last_stamp = f.timestamp
        if f.name.startswith("EMCY_") and int(f.signals.get("ErrorCode", 0)) != 0:
            self.emcy_count += 1
            if len(self.emcy) < _MAX_EMCY_NOTES:
                self.emcy.append(f"{f.name} error code 0x{int(f.signals['ErrorCode']):04X} "
                                 f"at {self.unit} {position}")
        previous, self.previous = self.previous, (f.name, f.signals)
        if f.name == dbc.SYNC:
            self._sync(f, position, previous)
        else:
            self._frame(f, previous)

    def _sync(self, f: Frame, position: int, previous: Any) -> None:
        self.syncs += 1
        counter = f.signals.get("SYNC_Counter")
        counter = int(counter) if counter is not None else None
        cur = self.cur
        if cur is not None and not cur.present and counter == cur.counter:
            timed = f.timestamp is not None
            if (timed and f.timestamp == cur.t) or (not timed and counter is not None):
                self.duplicates += 1  # the same SYNC logged twice
                return
            if counter is not None:
                self.dup += 1  # the same SYNC counter twice, nothing between
                return
        self._close()
        if self.full:
            return
        lost = self._lost_syncs(counter, f.timestamp, position)
        prev = self.counter[-1] if len(self) else None
        if counter is not None and prev is not None and counter == prev:
            if self.restored[-1] and len(self) > 1:
                # the "next cycle" was only repeated frames: merge it back
                own, present, end = self._pop()
                self._merge_into_last(own, present, end)
                self.repeats -= 1
                self.dup += present.bit_count()
            else:
                self.repeated_counters += 1
                self.first_repeat = self.first_repeat or f"{self.unit} {position}"
        if lost and self.restored_total + lost > self.syncs + MAX_RESTORED_GAP:
            self.unrestored += lost  # more lost than read: a hostile or broken trace
            lost = 0
        self.restored_total += lost
        for i in range(1, lost + 1):
            self.lost += 1
            self._append(_NAN_ROW, self.state, None,
                         None if prev is None else (prev + i - 1) % _SYNC_COUNTER_MAX + 1,
                         False, False, 0)
        if f.timestamp is not None:
            self.last_sync_t = f.timestamp
        self.cur = _Open(t=f.timestamp, counter=counter)

    def _frame(self, f: Frame, previous: Any) -> None:
        name = f.name
        cur = self.cur
        slots = _SLOTS_OF.get(name, ())
        if cur is None:  # boot-up, NMT: before the first SYNC
            if name in _ROBOT:
                self._store(self.state, slots, f.signals)
            return
        bit = self._bit(name)
        if cur.present & bit:
            earlier = cur.last.get(name)
            if earlier is not None and earlier == (f.timestamp, f.signals) and (
                    f.timestamp is not None or previous == (name, f.signals)):
                self.duplicates += 1  # logged twice: same ID, data and time
                return
            if name in _SPLIT_ON_REPEAT:
                if cur.answered:  # the next cycle's frames: its SYNC line is lost
                    self._close()
                    cur = self.cur = _Open(sync=False, restored=True, counter=None
                                           if cur.counter is None
                                           else cur.counter % _SYNC_COUNTER_MAX + 1)
                    self.repeats += 1
                else:
                    self.dup += 1
        if name in _OUTPUTS and cur.view is None:
            cur.view = list(self.state)
            cur.answered = True
        cur.present |= bit
        cur.last[name] = (f.timestamp, f.signals)
        self._store(cur.own, slots, f.signals)
        if name in _ROBOT:
            self._store(self.state, slots, f.signals)

    @staticmethod
    def _store(row: list[float], slots: Sequence[tuple[int, str]],
               signals: Mapping[str, float]) -> None:
        for slot, sig in slots:
            value = signals.get(sig)
            row[slot] = math.nan if value is None else float(value)

    def finish(self, notes: list[str]) -> None:
        """Close the last cycle; the notes on what was restored or merged."""
        self._close()
        if self.lost or self.repeats:
            notes.append(f"{self.lost + self.repeats} SYNC frame(s) missing from the trace "
                         "were restored (SYNC counter gaps, frames repeated after the "
                         "controller's answer)")
        if self.jumps:
            notes.append("SYNC counter jumps taken as resets (no cycles restored): "
                         + "; ".join(self.first_jumps) + (" ..." if self.jumps > 5 else ""))
        if self.dup:
            notes.append(f"{self.dup} frame(s) arrived twice within a cycle; the later value "
                         "was used")

    def reasons(self, phase: tuple[int, int] | None) -> list[str]:
        """Why these cycles do not give the run's indexes honestly (empty: they do).

        Gaps count when they touch the control phase ``phase`` (its first and last
        cycle, and the one after it, which the wheel speeds read), or anywhere without one.
        """
        out = []
        if self.duplicates:
            out.append(f"{self.duplicates} frame(s) logged twice (same ID, data and "
                       "timestamp): dropped, but the trace is not what the bus carried")
        if self.repeated_counters:
            out.append(f"the SYNC counter repeats {self.repeated_counters} time(s) "
                       f"(first at {self.first_repeat}): cycles logged twice")
        if self.full:
            out.append(f"the trace holds more than {MAX_CYCLES} control cycles (twice the "
                       "longest run): the rest of it was read but not replayed")
        if self.unrestored:
            out.append(f"{self.unrestored} lost SYNC(s) not rebuilt: more than the trace's "
                       f"own SYNCs plus {MAX_RESTORED_GAP}")
        found = list(self.gaps)
        period = self.sync_period(0, len(self) - 1) or self.Ts
        t = np.frombuffer(self.t, dtype=float) if len(self.t) else np.zeros(0)
        index = np.flatnonzero(np.frombuffer(self.sync, dtype=np.uint8).astype(bool)
                               & np.isfinite(t))
        real = t[index]
        dt = np.diff(real)
        for i in np.flatnonzero(dt > GAP_PERIODS * period):
            found.append((int(index[i]) + 1, int(index[i + 1]),
                          f"{dt[i]:.3f} s without SYNC, {real[i] - real[0]:.3f} s after the "
                          "first SYNC", round(dt[i] / period) - 1))
        lo, hi = phase if phase is not None else (0, len(self))
        touching = sorted(g for g in found if g[0] <= hi + 1 and g[1] >= lo)
        gaps = [g[2] for g in touching]
        periods = sum(g[3] for g in touching)
        if gaps:
            out.append(f"{len(gaps)} gap(s) of more than {GAP_PERIODS} periods in the trace, "
                       f"{periods} control period(s) in all (first: {gaps[0]}): frames lost, "
                       "the indexes interpolate over them")
        return out

    def sync_period(self, lo: int, hi: int) -> float | None:
        """Median spacing of consecutive SYNC timestamps in lo..hi (None without two)."""
        if hi < lo:
            return None
        t = np.frombuffer(self.t, dtype=float)[lo:hi + 1]
        sync = np.frombuffer(self.sync, dtype=np.uint8)[lo:hi + 1].astype(bool)
        d = np.diff(np.where(sync, t, math.nan))
        d = d[d > 0]
        return float(np.median(d)) if len(d) else None

    # -------------------------------------------------------------- reading
    def rows(self, which: str) -> np.ndarray:
        """(cycles, slots) array of ``own``, ``view`` or ``end``."""
        buf = getattr(self, which)
        return np.frombuffer(buf, dtype=float).reshape(-1, _NSLOT) if len(buf) else \
            np.zeros((0, _NSLOT))

    def has(self, name: str) -> np.ndarray:
        """Per cycle: did it receive frame ``name``?"""
        bit = self.bits.get(name, 0)
        return np.array([bool(p & bit) for p in self.present], dtype=bool)

    def names(self, lo: int, hi: int) -> set[str]:
        """Frame names received in cycles lo..hi."""
        mask = 0
        for p in self.present[lo:hi + 1]:
            mask |= p
        return {n for n, b in self.bits.items() if mask & b}


def _control_phase(cyc: _Cycles, notes: list[str]) -> tuple[int, int] | None:
    """Index range [first, last] of the control cycles, or None."""
    for name, what in ((dbc.CTRL_DESIRED, "CTRL_DESIRED"),
                       (dbc.CTRL_ESTIMATE, "CTRL_ESTIMATE (no CTRL_DESIRED)")):
        idx = np.flatnonzero(cyc.has(name))
        if len(idx):
            if what != "CTRL_DESIRED":
                notes.append(f"control phase taken from the cycles with {what}")
            return int(idx[0]), int(idx[-1])
    # no controller diagnostics: the cycles after every drive reported Operation enabled
    end = cyc.rows("end")
    enabled = []
    for row in end:
        sw = [row[_SLOT[(n, "Statusword")]] for n in TPDO1]
        enabled.append(all(not math.isnan(s) and drive_state(int(s)) == "Operation enabled"
                           for s in sw))
    idx = [i + 1 for i in range(len(cyc) - 1) if enabled[i]]
    if not idx:
        return None
    notes.append("no controller diagnostics frames (CTRL_DESIRED, CTRL_ESTIMATE): control "
                 "phase taken from the drives' Operation enabled statuswords")
    return idx[0], idx[-1]


# ---------------------------------------------------------------------- columns
def _column(rows: np.ndarray, name: str, signal: str) -> np.ndarray | None:
    """One signal per cycle (NaN where never received yet); None if never present."""
    col = rows[:, _SLOT[(name, signal)]].copy()
    return None if np.all(np.isnan(col)) else col


def _fill(col: np.ndarray, interpolate: bool = False) -> np.ndarray:
    """Fill NaNs: hold the last value (or interpolate linearly inside); the ends are held."""
    bad = np.isnan(col)
    if not bad.any() or bad.all():
        return col.copy()
    i = np.arange(len(col))
    if interpolate:
        return np.interp(i, i[~bad], col[~bad])
    idx = np.where(~bad, i, 0)
    np.maximum.accumulate(idx, out=idx)
    out = col[idx]
    first = int(np.argmax(~bad))
    out[:first] = col[first]
    return out


def desired_path(t: np.ndarray, vx: np.ndarray, omega: np.ndarray,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0)
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate body velocities to the pose like DesiredTrajectory.path does.

    v and Omega are taken linear between samples (exact for the bench's
    trapezoid profiles away from the phase corners), psi is then quadratic, and
    (v cos psi, v sin psi) is integrated with 5-point Gauss-Legendre.
    """
    X0, Y0, psi0 = start
    n = len(t)
    if n == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    h = np.diff(t)
    v0, v1 = vx[:-1], vx[1:]
    w0, w1 = omega[:-1], omega[1:]
    psi = psi0 + np.concatenate(([0.0], np.cumsum(0.5 * h * (w0 + w1))))
    gx, gw = np.polynomial.legendre.leggauss(5)
    gx, gw = 0.5 * (gx + 1.0), 0.5 * gw
    dx = np.zeros(n - 1)
    dy = np.zeros(n - 1)
    for x, w in zip(gx, gw, strict=True):
        tau = x * h
        v = v0 + (v1 - v0) * x
        p = psi[:-1] + w0 * tau + 0.5 * (w1 - w0) * x * tau
        dx += w * v * np.cos(p)
        dy += w * v * np.sin(p)
    X = X0 + np.concatenate(([0.0], np.cumsum(dx * h)))
    Y = Y0 + np.concatenate(([0.0], np.cumsum(dy * h)))
    return X, Y, psi



def _columns(cyc: _Cycles, lo: int, hi: int, Ts: float, sc: Scenario,
             notes: list[str]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(truth-like columns, controller-view columns) of the control cycles lo..hi.

    Truth view: each cycle's own frames, a frame missing from the trace
    interpolated between its neighbours. Controller view: the last value received
    before the controller answered (held, as the controller holds it).
    """
    all_own = cyc.rows("own")
    own = all_own[lo:hi + 1]
    view = cyc.rows("view")[lo:hi + 1]
    t = np.arange(len(own)) * Ts
    bus: dict[str, np.ndarray] = {"t": t}
    truth: dict[str, np.ndarray] = {"t": t}

    def put(key: str, col: np.ndarray | None, target: dict[str, np.ndarray],
            interpolate: bool, scale: float = 1.0) -> None:
        if col is not None:
            target[key] = _fill(col * scale, interpolate)

    def both(key: str, name: str, signal: str, scale: float = 1.0) -> None:
        put(key, _column(view, name, signal), bus, False, scale)
        put(key, _column(own, name, signal), truth, True, scale)

    # the controller's own outputs: always sent, so a gap is a trace loss (interpolated)
    for key, name, signal in (
            *((f"omega_d{j}", dbc.CTRL_DESIRED, f"OmegaDesired{j}") for j in range(1, 5)),
            ("vx_d", dbc.CTRL_ESTIMATE, "DesiredVx"), ("Omega_d", dbc.CTRL_ESTIMATE,
                                                      "DesiredOmega"),
            ("vx_hat", dbc.CTRL_ESTIMATE, "EstVx"), ("Omega_hat", dbc.CTRL_ESTIMATE,
                                                     "EstOmega")):
        col = _column(own, name, signal)
        put(key, col, bus, True)
        put(key, col, truth, True)
    if "vx_d" in bus and "Omega_d" in bus:
        X_d, Y_d, psi_d = desired_path(t, bus["vx_d"], bus["Omega_d"])
        for target in (bus, truth):
            target.update(X_d=X_d, Y_d=Y_d, psi_d=psi_d)

    # reference (ground truth) frames
    for key, signal in (("vx", "RefVx"), ("vy", "RefVy"), ("Omega", "RefOmega")):
        both(key, dbc.REF_VELOCITY, signal)
    for key, signal in (("X", "RefX"), ("Y", "RefY")):
        both(key, dbc.REF_POSE, signal)
    for rows, target in ((view, bus), (own, truth)):
        psi = _column(rows, dbc.REF_POSE, "RefPsi")
        if psi is not None:
            target["psi"] = np.unwrap(_fill(psi))

    # drives
    rpm = 2 * math.pi / 60.0 / sc.drives.n
    fallback = 0
    for j, (t1, t2) in enumerate(zip(TPDO1, TPDO2, strict=True), start=1):
        both(f"omega_m{j}", t1, "VelocityActual", rpm)
        both(f"i_m{j}", t1, "CurrentActual", 1e-3)
        both(f"u_m{j}", t2, "VoltageApplied")
        if f"omega_m{j}" in bus:
            bus[f"omega{j}"] = bus[f"omega_m{j}"]
        # truth: the central difference of the encoder counts around each SYNC, i.e. the
        # mean of the drive's backward differences (VelocityActual) now and one SYNC later
        vel = _column(all_own, t1, "VelocityActual")
        if vel is not None:
            known = np.flatnonzero(np.isfinite(vel))
            inner = np.arange(known[0], known[-1] + 1)
            vel[inner] = np.interp(inner, known, vel[known])
            nxt = np.append(vel[1:], math.nan)
            omega = 0.5 * (vel[lo:hi + 1] + nxt[lo:hi + 1])
            bad = np.isnan(omega)
            omega[bad] = vel[lo:hi + 1][bad]
            fallback += int(np.sum(bad & np.isfinite(omega)))
            if not np.all(np.isnan(omega)):
                truth[f"omega{j}"] = _fill(omega * rpm)
        for target in (bus, truth):
            if f"u_m{j}" in target and f"i_m{j}" in target:
                target[f"P{j}"] = np.abs(target[f"u_m{j}"] * target[f"i_m{j}"])
    if fallback:
        notes.append(f"{fallback} wheel-speed sample(s) from VelocityActual (the drive's "
                     "backward difference alone): no TPDO1 one SYNC later")
    n = hi - lo + 1
    gaps = Counter({name: int(n - np.sum(cyc.has(name)[lo:hi + 1]))
                    for name in (*ROBOT_FRAMES, *CTRL_FRAMES)})
    gaps = Counter({k: v for k, v in gaps.items() if 0 < v < n})
    if gaps:
        notes.append("frames missing in some control cycles (controller's view: last value "
                     "held; truth: interpolated): "
                     + ", ".join(f"{k} {name}" for name, k in sorted(gaps.items())))
    return truth, bus


def _energy(cols: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """Per-wheel ∫|u i| dt with the zero-order hold the drives apply.

    The voltage a TPDO reports was applied over the period that ended at its
    SYNC, and the current settles within a fraction of a period (L_a/R_a), so
    each period's |u i| is best represented by the sample at its end.
    """
    if not all(f"P{j}" in cols for j in range(1, 5)):
        return None
    t = cols["t"]
    if len(t) < 2:
        return None
    h = np.diff(t)
    return np.array([float(np.sum(h * cols[f"P{j}"][1:])) for j in range(1, 5)])


_NEEDS = {
    ("e_omega_max", "eps_omega"): (("CTRL_DESIRED",), (*TPDO1,)),
    ("e_v_max", "eps_v", "e_Omega_max", "eps_Omega"): (("CTRL_ESTIMATE",), ("REF_VELOCITY",)),
    ("e_p_max", "eps_p"): (("CTRL_ESTIMATE",), ("REF_POSE",)),
    ("P_max", "E", "P_avg"): ((*TPDO1,), (*TPDO2,)),
}


def _why_missing(seen: set[str]) -> list[str]:
    notes = []
    for keys, groups in _NEEDS.items():
        lacking = [n for g in groups for n in g if n not in seen]
        if lacking:
            notes.append(f"{', '.join(keys)}: null, the trace has no {', '.join(lacking)} "
                         "frames in the control phase")
    return notes


def _nan_metrics() -> dict[str, Any]:
    out: dict[str, Any] = dict.fromkeys(INDEX_KEYS, math.nan)
    out["per_wheel"] = {k: [math.nan] * 4 for k in ("e_omega_max", "eps_omega", "P_max", "E")}
    out["T"] = math.nan
    return out


def _timeseries(truth: Mapping[str, np.ndarray], bus: Mapping[str, np.ndarray],
                sync_index: np.ndarray) -> Recorder:
    """timeseries.csv with the names every run uses (docs/TIMESERIES.md).

    The best reconstruction of the plant's truth at each SYNC takes the plant's
    names (X, omega1, i1, u1, P1, ...: the drives' samples of current and applied
    voltage stand for the plant's); what the controller saw takes the controller
    log's (X_ref, ..., omega_m1, i_m1, u_m1, ...).
    """
    truth_keys = [("t", "t"), ("X", "X"), ("Y", "Y"), ("psi", "psi"), ("vx", "vx"),
                  ("vy", "vy"), ("Omega", "Omega")]
    truth_keys += [(f"{name}{j}", f"{key}{j}") for name, key in
                   (("omega", "omega"), ("i", "i_m"), ("u", "u_m"), ("P", "P"))
                   for j in range(1, 5)]
    truth_keys += [(k, k) for k in ("X_d", "Y_d", "psi_d", "vx_d", "Omega_d",
                                    *(f"omega_d{j}" for j in range(1, 5)),
                                    "vx_hat", "Omega_hat")]
    view_keys = [(f"{k}_ref", k) for k in ("X", "Y", "psi", "vx", "vy", "Omega")]
    view_keys += [(f"{p}{j}", f"{p}{j}") for p in ("omega_m", "i_m", "u_m") for j in range(1, 5)]
    cols = [("sync", sync_index)] + [(name, truth[k]) for name, k in truth_keys if k in truth]
    cols += [(name, bus[k]) for name, k in view_keys if k in bus]
    names = [c for c, _ in cols]
    if not len(sync_index):
        return Recorder(names)
    return Recorder.adopt(names, np.column_stack([v for _, v in cols]).astype(float))


def _read_cycles(path: str | Path, Ts: float, codec: dbc.Codec | None
                 ) -> tuple[_Cycles, ParseReport]:
    """Stream the trace into per-channel cycles; the channel with most SYNCs is kept."""
    report = ParseReport()
    channels: dict[str | None, _Cycles] = {}
    for f, position in decoded_frames(path, report, codec):
        cyc = channels.get(f.channel)
        if cyc is None:
            if len(channels) >= MAX_CHANNELS:
                report.skipped["other channel"] += 1
                continue
            cyc = channels[f.channel] = _Cycles(report.unit, Ts)
        cyc.feed(f, position)
    if not channels:
        return _Cycles(report.unit, Ts), report
    main = max(channels, key=lambda c: (channels[c].syncs, channels[c].frames))
    report.skipped["other channel"] += sum(c.frames for k, c in channels.items() if k != main)
    if not report.skipped["other channel"]:
        del report.skipped["other channel"]
    report.frames = channels[main].frames
    report.channels = Counter({str(main): report.frames})
    return channels[main], report


def planned_cycles(sc: Scenario) -> int:
    """Control periods of the scenario's manoeuvre (what a complete run's trace covers)."""
    from skidbench.bench.simulate import run_steps
    from skidbench.controllers.trajectory import desired_trajectory

    return run_steps(desired_trajectory(sc.motion.spec), sc.control.Ts)


def replay_trace(path: str | Path, scenario: Scenario | None = None, *,
                 codec: dbc.Codec | None = None) -> tuple[dict[str, Any], Recorder]:
    """Recompute a run's indexes from its trace: (metrics, timeseries).

    The metrics: INDEX_KEYS, ``per_wheel`` and ``T`` (reconstructed truth at the
    SYNCs), ``"bus"`` (the controller's view, like a run's), ``complete`` and
    ``reasons`` (why the trace does not give the run's indexes honestly, empty
    when it does), and ``"replay"`` (records read, frames, cycles, skipped
    records by reason, unknown IDs, frame types never seen, notes). Indexes that
    the trace cannot give are NaN (null in JSON) with a note. Raises ReplayError
    only if the file cannot be read.
    """
    sc = scenario if scenario is not None else load_scenario()
    Ts = sc.control.Ts
    cyc, report = _read_cycles(path, Ts, codec)
    unit = report.unit
    notes: list[str] = list(cyc.emcy)
    if cyc.emcy_count > len(cyc.emcy):
        notes.append(f"... {cyc.emcy_count - len(cyc.emcy)} more EMCY frame(s) with an error "
                     "code")
    missing = [n for n in NEEDED_FRAMES if n not in cyc.seen]
    if cyc.back:
        notes.append(f"timestamps go backwards {cyc.back} time(s): the trace is not in time "
                     "order (frames are taken in file order)")
    cyc.finish(notes)
    phase = _control_phase(cyc, notes) if len(cyc) else None
    reasons = cyc.reasons(phase)
    if report.damaged_at is not None:
        reasons.append(f"the file is damaged at {unit} {report.damaged_at}: the rest of it "
                       "cannot be read")
    info: dict[str, Any] = {**report.as_dict(), "cycles": 0, "enable_cycles": 0,
                            "Ts": Ts, "Ts_trace": None, "missing": missing, "notes": notes}
    metrics: dict[str, Any]
    if phase is None or phase[1] - phase[0] < 1:
        notes.append("no control phase in the trace (needs SYNC frames and at least two "
                     "control cycles): every index is null")
        metrics = {**_nan_metrics(), "bus": _nan_metrics()}
        truth: dict[str, np.ndarray] = {}
        bus: dict[str, np.ndarray] = {}
        sync_index = np.zeros(0)
        reasons.append("no control phase in the trace")
    else:
        lo, hi = phase
        Ts_trace = cyc.sync_period(lo, hi)
        info["Ts_trace"] = Ts_trace
        if Ts_trace is not None and abs(Ts_trace - Ts) > 0.1 * Ts:
            notes.append(f"warning: SYNC period in the trace {Ts_trace * 1e3:.3f} ms differs "
                         f"from the scenario's Ts = {Ts * 1e3:.3f} ms by more than 10 %; "
                         "the scenario's Ts is used")
        notes.extend(_why_missing(cyc.names(lo, hi)))
        truth, bus = _columns(cyc, lo, hi, Ts, sc, notes)
        metrics = quality_indexes(truth, energy=_energy(truth))
        metrics["bus"] = quality_indexes(bus)
        end = cyc.rows("end")[lo]
        x, y = end[_SLOT[(dbc.REF_POSE, "RefX")]], end[_SLOT[(dbc.REF_POSE, "RefY")]]
        if not (math.isnan(x) or math.isnan(y)) and math.hypot(x, y) > 0.05:
            notes.append(f"the reference pose starts at ({x:.3f}, {y:.3f}) m, the desired "
                         "path at the origin (as the controller's): path errors include "
                         "that offset")
        info.update(cycles=hi - lo + 1, enable_cycles=lo)
        sync_index = np.arange(lo, hi + 1, dtype=float)
        planned = planned_cycles(sc)
        if hi - lo < planned - _END_TOLERANCE:
            reasons.append(f"the control phase covers {(hi - lo) * Ts:.3f} s, the scenario's "
                           f"manoeuvre {planned * Ts:.3f} s: the trace ends (or the controller "
                           "stopped) before the manoeuvre did")
    metrics["complete"] = not reasons
    metrics["reasons"] = reasons
    metrics["replay"] = info
    return metrics, _timeseries(truth, bus, sync_index)


def write_replay(out_dir: str | Path, metrics: dict[str, Any], series: Recorder) -> None:
    """metrics.json and timeseries.csv of a replay."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "metrics.json", metrics)
    series.write_csv(out / "timeseries.csv")


def replay(path: str | Path, scenario: Scenario | None = None,
           out_dir: str | Path | None = None, *, codec: dbc.Codec | None = None
           ) -> dict[str, Any]:
    """:func:`replay_trace`, writing metrics.json and timeseries.csv to ``out_dir`` if given."""
    metrics, series = replay_trace(path, scenario, codec=codec)
    if out_dir is not None:
        write_replay(out_dir, metrics, series)
    return metrics
