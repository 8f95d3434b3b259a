"""Replay a candump trace: decode it with the DBC and recompute the quality indexes.

``parse_trace`` reads ``candump -L`` / ``candump -l`` log lines (and candump's
screen format) without ever raising on content: every line it cannot use is
counted under a reason. ``replay`` groups the frames into control cycles by
SYNC and rebuilds two sets of columns on the control grid (t = k Ts, k counted
from the first cycle that carries the controller's CTRL_DESIRED frame):

* the controller's view (what ``bench.can_run.bus_metrics`` uses): the last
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
"""

from __future__ import annotations

import itertools
import math
import re
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import dbc
from bench.metrics import INDEX_KEYS, quality_indexes
from bench.outputs import write_json
from bench.scenario import Scenario, load_scenario
from bench.timeseries import Recorder
from controllers.cia402_master import drive_state

__all__ = ["ParseReport", "ReplayError", "TraceFrame", "parse_line", "parse_trace", "replay"]

MAX_LINE = 4096
"""Longest line read as one (longer ones are skipped as 'overlong line')."""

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
_SYNC_COUNTER_MAX = 240
_MAX_LOST_SYNCS = 20  # a larger SYNC counter jump is taken as a counter reset, not a loss

# candump -L / -l:  (1700000000.123456) can0 181#2700E80300000000 [T|R]
_LOG_RE = re.compile(r"^\((?P<ts>[^()\s]*)\)\s+(?P<ch>\S+)\s+(?P<frame>\S+)(?:\s+(?P<flag>[TR]))?$")
# candump screen format: [(ts)]  can0  181   [8]  27 00 E8 03 00 00 00 00
_SCREEN_RE = re.compile(r"^(?:\((?P<ts>[^()]*)\)\s+)?(?P<ch>\S+)\s+(?P<id>[0-9A-Fa-f]+)\s+"
                        r"\[(?P<dlc>\d{1,2})\](?P<rest>.*)$")
_HEX_RE = re.compile(r"^[0-9A-Fa-f]*$")


class ReplayError(ValueError):
    """The trace file cannot be read at all (missing, a directory, no permission)."""


@dataclass(frozen=True)
class TraceFrame:
    """One decoded frame of a trace."""

    line: int  # 1-based line number in the file
    t: float | None  # candump timestamp (s), None if the line had none
    channel: str
    can_id: int
    name: str  # DBC message name
    signals: Mapping[str, float]


@dataclass
class ParseReport:
    """What ``parse_trace`` read and what it left out (and why)."""

    lines: int = 0
    frames: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    unknown_ids: Counter[str] = field(default_factory=Counter)
    channels: Counter[str] = field(default_factory=Counter)

    @property
    def skipped_lines(self) -> int:
        """Lines that gave no usable frame (blank lines and comments are not counted)."""
        return sum(self.skipped.values())

    def as_dict(self) -> dict[str, Any]:
        """JSON form (the ``replay`` block's first keys)."""
        return {"lines": self.lines, "frames": self.frames, "skipped_lines": self.skipped_lines,
                "skipped_reasons": dict(self.skipped.most_common()),
                "unknown_ids": dict(sorted(self.unknown_ids.items())),
                "channels": dict(self.channels)}


class _Skip(Exception):  # noqa: N818 - internal signal, carries the reason
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# ------------------------------------------------------------------------ lines
def _timestamp(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        t = float(text)
    except ValueError:
        raise _Skip("bad timestamp") from None
    if not math.isfinite(t):
        raise _Skip("bad timestamp")
    return t


def _can_id(text: str) -> int:
    """11-bit ID from 3 hex digits; 8 digits are 29-bit (or error) frames, skipped."""
    if not text or not _HEX_RE.match(text):
        raise _Skip("bad CAN ID")
    if len(text) == 8:
        raise _Skip("error frame" if int(text, 16) & 0x20000000 else "extended ID")
    if len(text) != 3 or int(text, 16) > 0x7FF:
        raise _Skip("bad CAN ID")
    return int(text, 16)


def _frame(text: str) -> tuple[int, bytes]:
    """``ID#DATA`` (candump -L) → (ID, data); FD, remote and malformed frames skip."""
    ident, sep, rest = text.partition("#")
    if not sep:
        raise _Skip("unparseable line")
    can_id = _can_id(ident)
    if rest.startswith("#"):
        raise _Skip("CAN FD frame")
    if rest[:1] in ("R", "r"):
        raise _Skip("remote frame")
    if len(rest) >= 2 and rest[-2] == "_":  # classic CAN DLC > 8 hint, e.g. #11223344_9
        rest = rest[:-2]
    data = rest.replace(".", "")
    if not _HEX_RE.match(data):
        raise _Skip("bad hex data")
    if len(data) % 2:
        raise _Skip("truncated data")
    if len(data) > 16:
        raise _Skip("data longer than 8 bytes")
    return can_id, bytes.fromhex(data)


def _screen(m: re.Match[str]) -> tuple[int, bytes]:
    can_id = _can_id(m["id"])
    rest = m["rest"].strip()
    if "remote" in rest.lower():
        raise _Skip("remote frame")
    dlc = int(m["dlc"])
    parts = rest.split()
    if dlc > 8:
        raise _Skip("CAN FD frame")
    if len(parts) < dlc:
        raise _Skip("truncated data")
    parts = parts[:dlc]
    if not all(len(p) == 2 and _HEX_RE.match(p) for p in parts):
        raise _Skip("bad hex data")
    return can_id, bytes.fromhex("".join(parts))


def parse_line(text: str) -> tuple[float | None, str, int, bytes] | None:
    """One trace line → (timestamp, channel, ID, data); None for a blank line or comment.

    Raises ValueError (its message is the skip reason) for a line that is not a
    usable classic data frame with an 11-bit ID.
    """
    line = text.strip()
    if not line or line.startswith(("#", ";", "//")):
        return None
    m = _LOG_RE.match(line)
    try:
        if m is not None:
            return (_timestamp(m["ts"]), m["ch"], *_frame(m["frame"]))
        s = _SCREEN_RE.match(line)
        if s is not None:
            return (_timestamp(s["ts"]), s["ch"], *_screen(s))
        raise _Skip("unparseable line")
    except _Skip as skip:
        raise ValueError(skip.reason) from None


def _read_lines(path: Path) -> Iterator[str | None]:
    """Text lines of a file; None for a line that is binary, not UTF-8 or overlong."""
    with open(path, "rb") as fh:
        while True:
            chunk = fh.readline(MAX_LINE)
            if not chunk:
                return
            if len(chunk) == MAX_LINE and not chunk.endswith(b"\n"):
                while chunk and not chunk.endswith(b"\n"):  # drop the rest of the line
                    chunk = fh.readline(MAX_LINE)
                yield ""  # marker: overlong
                continue
            if b"\x00" in chunk:
                yield None
                continue
            try:
                yield chunk.decode("utf-8")
            except UnicodeDecodeError:
                yield None


def parse_trace(path: str | Path, codec: dbc.Codec | None = None
                ) -> tuple[list[TraceFrame], ParseReport]:
    """Decode every usable line of a candump trace; never raises on the file's content.

    Returns the decoded frames (DBC names, physical values) in file order and a
    report of what was skipped. Raises ReplayError only if the file cannot be
    opened. A SYNC without data (a plain CANopen SYNC) is kept, without counter.
    Frames of channels other than the one carrying the most SYNCs are skipped.
    """
    codec = codec or dbc.default_codec()
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"trace file not found: {p}" if not p.exists()
                          else f"trace {p} is not a file")
    report = ParseReport()
    frames: list[TraceFrame] = []
    sync_id = codec.frame_id(dbc.SYNC)
    try:
        for number, text in enumerate(_read_lines(p), start=1):
            report.lines += 1
            if text is None:
                report.skipped["non-text line"] += 1
                continue
            if text == "":
                report.skipped["overlong line"] += 1
                continue
            try:
                parsed = parse_line(text)
            except ValueError as exc:
                report.skipped[str(exc)] += 1
                continue
            if parsed is None:
                continue
            t, channel, can_id, data = parsed
            name = codec.name_of(can_id)
            if name is None:
                report.skipped["unknown ID"] += 1
                report.unknown_ids[f"{can_id:03X}"] += 1
                continue
            try:
                if can_id == sync_id and len(data) < codec.dlc(name):
                    signals: Mapping[str, float] = {}
                else:
                    decoded = codec.decode(can_id, data)
                    assert decoded is not None
                    signals = decoded[1]
            except Exception:  # cantools' DecodeError and friends: the frame is too short
                short = len(data) < codec.dlc(name)
                report.skipped["short data" if short else "undecodable data"] += 1
                continue
            frames.append(TraceFrame(number, t, channel, can_id, name, signals))
    except OSError as exc:
        raise ReplayError(f"cannot read trace {p}: {exc.strerror or exc}") from None
    channels = Counter(f.channel for f in frames)
    if len(channels) > 1:
        syncs = Counter(f.channel for f in frames if f.name == dbc.SYNC)
        main = max(channels, key=lambda c: (syncs[c], channels[c]))
        other = len(frames) - channels[main]
        frames = [f for f in frames if f.channel == main]
        report.skipped["other channel"] += other
    report.channels = Counter(f.channel for f in frames)
    report.frames = len(frames)
    return frames, report


# ----------------------------------------------------------------------- cycles
@dataclass
class _Cycle:
    """The frames that followed one SYNC (``sync`` False: a SYNC lost in the trace)."""

    t: float | None = None
    counter: int | None = None
    sync: bool = True
    frames: dict[str, Mapping[str, float]] = field(default_factory=dict)
    view: dict[str, Mapping[str, float]] | None = None  # controller's view at its answer
    end: dict[str, Mapping[str, float]] = field(default_factory=dict)  # latest at cycle end
    answered: bool = False
    restored: bool = False  # opened by a frame repeated after the controller's answer


def _cycles(frames: Sequence[TraceFrame], notes: list[str]) -> list[_Cycle]:
    """Group frames by SYNC; rebuild SYNCs lost from the trace (counter gaps, repeats)."""
    cycles: list[_Cycle] = []
    state: dict[str, Mapping[str, float]] = {}
    cur: _Cycle | None = None
    lost = repeats = dup = 0
    jumps: list[str] = []

    def close(c: _Cycle | None) -> None:
        if c is None:
            return
        if c.view is None:
            c.view = dict(state)
        c.end = dict(state)
        cycles.append(c)

    for f in frames:
        if f.name == dbc.SYNC:
            counter = f.signals.get("SYNC_Counter")
            counter = int(counter) if counter is not None else None
            if (cur is not None and not cur.frames and counter is not None
                    and counter == cur.counter):
                dup += 1  # the same SYNC line twice
                continue
            close(cur)
            cur = None
            prev = cycles[-1].counter if cycles else None
            if counter is not None and prev is not None:
                gap = (counter - prev) % _SYNC_COUNTER_MAX
                if gap == 0 and cycles[-1].restored and len(cycles) > 1:
                    # the "next cycle" was only repeated frames: merge it back
                    extra = cycles.pop()
                    cycles[-1].frames.update(extra.frames)
                    cycles[-1].end = extra.end
                    repeats -= 1
                    dup += len(extra.frames)
                elif gap - 1 > _MAX_LOST_SYNCS:
                    jumps.append(f"line {f.line}: {prev} -> {counter}")
                else:
                    for i in range(1, gap):
                        lost += 1
                        close(_Cycle(sync=False, restored=False,
                                     counter=(prev + i - 1) % _SYNC_COUNTER_MAX + 1))
            cur = _Cycle(t=f.t, counter=counter)
            continue
        if cur is None:  # boot-up, NMT: before the first SYNC
            if f.name in ROBOT_FRAMES:
                state[f.name] = f.signals
            continue
        if f.name in _SPLIT_ON_REPEAT and f.name in cur.frames:
            if cur.answered:  # the next cycle's frames: its SYNC line is lost
                close(cur)
                cur = _Cycle(sync=False, restored=True, counter=None if cur.counter is None
                             else cur.counter % _SYNC_COUNTER_MAX + 1)
                repeats += 1
            else:
                dup += 1
        if f.name in _OUTPUTS and cur.view is None:
            cur.view = dict(state)
            cur.answered = True
        cur.frames[f.name] = f.signals
        if f.name in ROBOT_FRAMES:
            state[f.name] = f.signals
    close(cur)
    if lost or repeats:
        notes.append(f"{lost + repeats} SYNC frame(s) missing from the trace were restored "
                     "(SYNC counter gaps, frames repeated after the controller's answer)")
    if jumps:
        notes.append("SYNC counter jumps taken as resets (no cycles restored): "
                     + "; ".join(jumps[:5]) + (" ..." if len(jumps) > 5 else ""))
    if dup:
        notes.append(f"{dup} frame(s) arrived twice within a cycle; the later value was used")
    return cycles


def _control_phase(cycles: Sequence[_Cycle], notes: list[str]) -> tuple[int, int] | None:
    """Index range [first, last] of the control cycles, or None."""
    for names, what in (((dbc.CTRL_DESIRED,), "CTRL_DESIRED"),
                        ((dbc.CTRL_ESTIMATE,), "CTRL_ESTIMATE (no CTRL_DESIRED)")):
        idx = [i for i, c in enumerate(cycles) if any(n in c.frames for n in names)]
        if idx:
            if what != "CTRL_DESIRED":
                notes.append(f"control phase taken from the cycles with {what}")
            return idx[0], idx[-1]
    # no controller diagnostics: the cycles after every drive reported Operation enabled
    enabled = []
    for c in cycles:
        sw = [c.end.get(n, {}).get("Statusword") for n in TPDO1]
        enabled.append(all(s is not None and drive_state(int(s)) == "Operation enabled"
                           for s in sw))
    idx = [i + 1 for i in range(len(cycles) - 1) if enabled[i]]
    if not idx:
        return None
    notes.append("no controller diagnostics frames (CTRL_DESIRED, CTRL_ESTIMATE): control "
                 "phase taken from the drives' Operation enabled statuswords")
    return idx[0], idx[-1]


# ---------------------------------------------------------------------- columns
def _column(rows: Sequence[Mapping[str, Mapping[str, float]]], name: str, signal: str
            ) -> np.ndarray | None:
    """One signal per cycle (NaN where never received yet); None if never present."""
    col = np.array([float(r[name][signal]) if name in r and signal in r[name] else math.nan
                    for r in rows])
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


def _columns(cycles: Sequence[_Cycle], lo: int, hi: int, Ts: float, sc: Scenario,
             notes: list[str]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(truth-like columns, controller-view columns) of the control cycles lo..hi.

    Truth view: each cycle's own frames, a frame missing from the trace
    interpolated between its neighbours. Controller view: the last value received
    before the controller answered (held, as the controller holds it).
    """
    ctrl = cycles[lo:hi + 1]
    t = np.arange(len(ctrl)) * Ts
    view = [c.view or {} for c in ctrl]
    own = [c.frames for c in ctrl]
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
    all_own = [c.frames for c in cycles]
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
    gaps = Counter({name: sum(name not in c.frames for c in ctrl)
                    for name in (*ROBOT_FRAMES, *CTRL_FRAMES)})
    gaps = Counter({n: k for n, k in gaps.items() if 0 < k < len(ctrl)})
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


def _sync_period(cycles: Sequence[_Cycle]) -> float | None:
    """Median spacing of consecutive SYNC timestamps (None without two of them)."""
    ts = [(c.t if c.sync else None) for c in cycles]
    d = [b - a for a, b in itertools.pairwise(ts)
         if a is not None and b is not None and b > a]
    return float(np.median(d)) if d else None


def _timeseries(truth: Mapping[str, np.ndarray], bus: Mapping[str, np.ndarray],
                sync_index: np.ndarray) -> Recorder:
    """timeseries.csv: the truth-like columns, then the controller's view as ``bus_*``."""
    keys = ["t", "X", "Y", "psi", "vx", "vy", "Omega"]
    keys += [f"{p}{j}" for p in ("omega", "omega_m", "i_m", "u_m", "P") for j in range(1, 5)]
    keys += ["X_d", "Y_d", "psi_d", "vx_d", "Omega_d"] + [f"omega_d{j}" for j in range(1, 5)]
    keys += ["vx_hat", "Omega_hat"]
    cols = [("sync", sync_index)] + [(k, truth[k]) for k in keys if k in truth]
    bus_keys = ["X", "Y", "psi", "vx", "vy", "Omega"] + [
        f"{p}{j}" for p in ("omega_m", "i_m", "u_m") for j in range(1, 5)]
    cols += [(f"bus_{k}", bus[k]) for k in bus_keys if k in bus]
    rec = Recorder([c for c, _ in cols])
    if len(sync_index):
        rec.rows = np.column_stack([v for _, v in cols]).tolist()
    return rec


def replay(path: str | Path, scenario: Scenario | None = None,
           out_dir: str | Path | None = None, *, codec: dbc.Codec | None = None
           ) -> dict[str, Any]:
    """Recompute a run's indexes from its trace; write metrics.json, timeseries.csv.

    Returns the metrics: INDEX_KEYS, ``per_wheel`` and ``T`` (reconstructed
    truth at the SYNCs), ``"bus"`` (the controller's view, like a run's), and
    ``"replay"`` (frames, cycles, skipped lines by reason, unknown IDs, frame
    types never seen, notes). Indexes that the trace cannot give are NaN (null
    in JSON) with a note. Raises ReplayError only if the file cannot be read.
    """
    sc = scenario if scenario is not None else load_scenario()
    frames, report = parse_trace(path, codec)
    notes: list[str] = []
    seen_all = {f.name for f in frames}
    missing = [n for n in NEEDED_FRAMES if n not in seen_all]
    for f in frames:
        if f.name.startswith("EMCY_") and int(f.signals.get("ErrorCode", 0)) != 0:
            notes.append(f"{f.name} error code 0x{int(f.signals['ErrorCode']):04X} "
                         f"at line {f.line}")
    stamps = [f.t for f in frames if f.t is not None]
    back = sum(b < a for a, b in itertools.pairwise(stamps))
    if back:
        notes.append(f"timestamps go backwards {back} time(s): the trace is not in time "
                     "order (frames are taken in file order)")
    cycles = _cycles(frames, notes)
    phase = _control_phase(cycles, notes) if cycles else None
    Ts = sc.control.Ts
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
    else:
        lo, hi = phase
        Ts_trace = _sync_period(cycles[lo:hi + 1])
        info["Ts_trace"] = Ts_trace
        if Ts_trace is not None and abs(Ts_trace - Ts) > 0.1 * Ts:
            notes.append(f"warning: SYNC period in the trace {Ts_trace * 1e3:.3f} ms differs "
                         f"from the scenario's Ts = {Ts * 1e3:.3f} ms by more than 10 %; "
                         "the scenario's Ts is used")
        seen = {n for c in cycles[lo:hi + 1] for n in c.frames}
        notes.extend(_why_missing(seen))
        truth, bus = _columns(cycles, lo, hi, Ts, sc, notes)
        metrics = quality_indexes(truth, energy=_energy(truth))
        metrics["bus"] = quality_indexes(bus)
        first_pose = cycles[lo].end.get(dbc.REF_POSE)
        if first_pose is not None:
            x, y = float(first_pose["RefX"]), float(first_pose["RefY"])
            if math.hypot(x, y) > 0.05:
                notes.append(f"the reference pose starts at ({x:.3f}, {y:.3f}) m, the desired "
                             "path at the origin (as the controller's): path errors include "
                             "that offset")
        info.update(cycles=hi - lo + 1, enable_cycles=lo)
        sync_index = np.arange(lo, hi + 1, dtype=float)
    metrics["replay"] = info
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "metrics.json", metrics)
        _timeseries(truth, bus, sync_index).write_csv(out / "timeseries.csv")
    return metrics
