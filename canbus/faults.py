"""A fault layer between a node and the bus (CANoe's "fault interaction" idea).

:class:`FaultBus` wraps the python-can bus a :class:`skidbench.canbus.port.CanPort`
talks to. Each :class:`FrameFault` acts in its time window on the frames the
node sends (``direction="tx"``) or receives (``"rx"``), on every ID or on a
set of IDs:

- ``loss``: a matching frame is lost with probability ``rate`` (seeded); a loss
  that starts takes ``burst`` matching frames in a row;
- ``delay``: held for ``delay`` s plus a uniform jitter in [0, ``jitter``];
- ``duplicate``: passed on twice with probability ``rate``;
- ``reorder``: held until the next matching frame has passed (at most ``hold`` s);
- ``corrupt``: ``bits`` random data bits flipped, or the data cut or padded to
  ``dlc`` bytes (a wrong DLC), with probability ``rate``;
- ``babble``: frames on ``flood_id`` (a high-priority ID) injected into the
  node's receive path at ``frame_rate`` per second;
- ``random_frames``: ``count`` random frames (11- and 29-bit IDs, DLC 0-8,
  random data, remote and error frames) injected into the receive path, spread
  over the window (an open window: up to ``spread_end``, the run's planned end);
- ``silent``: every matching frame the node sends is lost;
- ``bus_off``: python-can's semantics for a controller in bus-off: ``send``
  raises :class:`can.CanOperationError` and nothing is received (on a set of
  IDs, e.g. one device of a node: its frames vanish); one error frame
  (``CAN_ERR_BUSOFF``) reaches the node's receive path at the onset.

Time: ``clock`` (simulated SYNC-cycle time in lockstep, wall time in real
time). In lockstep, a held frame comes out in the first cycle at or after its
due time. Every fault counts the frames it affected and the frames it created,
and remembers when it first and last acted (:meth:`FrameFault.record`).

An injecting fault can ask no more than the wire carries (:func:`check_capacity`):
frames of ``55 + 10·DLC`` bits (worst-case stuffing, :mod:`skidbench.canbus.busload`) back
to back at the bus's bit rate. So a run's injected frames per control cycle are
bounded, and with them the memory a flood takes.

With no fault configured there is no wrapper at all: the port talks to the bus
directly (zero cost on the hot path).
"""

from __future__ import annotations

import heapq
import math
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from can.interfaces.virtual import VirtualBus
from skidbench.canbus.busload import frame_bits

__all__ = ["FRAME_KINDS", "FaultBus", "FrameFault", "channel_idle_check", "check_capacity",
           "frame_capacity", "random_messages"]

FRAME_KINDS = ("loss", "delay", "duplicate", "reorder", "corrupt", "babble", "random_frames",
               "silent", "bus_off")
"""The frame-level fault kinds."""
CAN_ERR_BUSOFF = 0x040
"""The error class SocketCAN reports a bus-off with (linux/can/error.h), as the error frame's ID."""
_INJECTING = ("babble", "random_frames")
RANDOM_FRAME_DLC = 4
"""The mean DLC of random frames (uniform in 0..8): their capacity is that of DLC-4 frames."""


def frame_capacity(bitrate: float, dlc: int) -> float:
    """Frames per second the wire carries back to back: bit rate / (55 + 10·DLC) bits."""
    return bitrate / frame_bits(dlc)


def check_capacity(kind: str, bitrate: float, *, frame_rate: float = 0.0, dlc: int = 8,
                   count: int = 0, window: float = math.inf) -> None:
    """ValueError (one line, the capacity in it) when an injecting fault asks more frames
    than the wire carries: ``babble`` above the capacity for its frame's DLC,
    ``random_frames`` a ``count`` above the capacity for DLC-4 frames over ``window`` s."""
    if kind == "babble":
        cap = frame_capacity(bitrate, dlc)
        if frame_rate > cap:
            raise ValueError(f"frame_rate {frame_rate:g} frames/s is more than the wire carries: "
                             f"at most {cap:.0f} frames/s of {dlc}-byte frames at {bitrate:.0f} "
                             f"bit/s ({frame_bits(dlc)} bits a frame, worst-case stuffing)")
    elif kind == "random_frames" and window > 0 and math.isfinite(window):
        cap = frame_capacity(bitrate, RANDOM_FRAME_DLC)
        if count > cap * window:
            raise ValueError(f"count {count} in {window:g} s is more than the wire carries: at "
                             f"most {int(cap * window)} frames ({cap:.0f} frames/s of "
                             f"{frame_bits(RANDOM_FRAME_DLC)} bits, the mean random frame, at "
                             f"{bitrate:.0f} bit/s); lengthen the window or lower count")


@dataclass
class FrameFault:
    """One frame-level fault: kind, window [start, end), target and parameters; its counters."""

    kind: str
    start: float = 0.0
    end: float = math.inf
    direction: str = "rx"
    ids: frozenset[int] | None = None  # None: every ID
    rate: float = 1.0
    burst: int = 1
    delay: float = 0.0
    jitter: float = 0.0
    hold: float = 0.05
    bits: int = 1
    dlc: int | None = None
    flood_id: int = 0x001
    frame_rate: float = 4000.0
    data: bytes = b"\xff" * 8
    count: int = 0
    spread_end: float = math.inf  # random_frames with an open window: spread up to here
    seed: int = 0
    label: str = ""
    affected: int = 0  # frames dropped, held, changed or blocked
    injected: int = 0  # frames this fault created (duplicates, floods, random frames, errors)
    first: float = math.nan  # when it first acted
    last: float = math.nan
    _rng: np.random.Generator = field(init=False, repr=False)
    _burst_left: int = field(default=0, init=False, repr=False)
    _announced: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in FRAME_KINDS:
            raise ValueError(f"unknown frame fault {self.kind!r} (one of {', '.join(FRAME_KINDS)})")
        if self.direction not in ("rx", "tx"):
            raise ValueError(f"direction must be rx or tx, got {self.direction!r}")
        self._rng = np.random.default_rng(self.seed)

    def active(self, now: float) -> bool:
        """Inside the window."""
        return self.start <= now < self.end

    def matches(self, fid: int) -> bool:
        """The fault applies to frames of this ID."""
        return self.ids is None or fid in self.ids

    def _mark(self, now: float, n: int = 1) -> None:
        self.affected += n
        if self.first != self.first:
            self.first = now
        self.last = now

    def record(self) -> dict[str, Any]:
        """What was injected, when, how many frames it affected (metrics.json)."""
        return {"kind": self.kind, "label": self.label, "direction": self.direction,
                "ids": None if self.ids is None else [f"0x{i:03X}" for i in sorted(self.ids)],
                "window": [self.start, None if math.isinf(self.end) else self.end],
                "frames_affected": self.affected, "frames_injected": self.injected,
                "first": None if self.first != self.first else self.first,
                "last": None if self.last != self.last else self.last}


def random_messages(rng: np.random.Generator, n: int, t: float = 0.0) -> list[can.Message]:
    """``n`` random frames: 11- or 29-bit IDs, DLC 0-8, random data, remote and error frames."""
    ext = rng.random(n) < 0.5
    ids = np.where(ext, rng.integers(0, 1 << 29, n), rng.integers(0, 1 << 11, n))
    dlc = rng.integers(0, 9, n)
    kind = rng.random(n)
    payload = rng.integers(0, 256, (n, 8), dtype=np.uint8).tobytes()
    out = []
    for k in range(n):
        remote, error = bool(0.90 <= kind[k] < 0.95), bool(kind[k] >= 0.95)
        d = int(dlc[k])
        out.append(can.Message(timestamp=t, arbitration_id=int(ids[k]),
                               is_extended_id=bool(ext[k]), is_remote_frame=remote,
                               is_error_frame=error, dlc=d,
                               data=None if remote else payload[8 * k:8 * k + d],
                               check=False))
    return out


def channel_idle_check(bus: Any) -> Callable[[], bool] | None:
    """For a bus whose channel lives in this process (skidbench's in-process bus,
    python-can's ``virtual``): a check that no frame waits on the channel; else None."""
    check = getattr(bus, "channel_idle", None)
    if check is not None:
        return check
    if isinstance(bus, VirtualBus):
        queues = bus.channel  # the channel's receive queues, one a bus
        return lambda: all(q.empty() for q in queues)
    return None


class FaultBus:
    """A python-can bus seen through faults (``send``, ``recv``, ``fileno``, ``shutdown``).

    ``clock``: the time the fault windows are in. ``observer``: called with every
    frame the node sends, before the faults (what the node did, for measurements).
    """

    def __init__(self, bus: Any, faults: Iterable[FrameFault],
                 clock: Callable[[], float] | None = None,
                 observer: Callable[[can.Message], None] | None = None) -> None:
        self.bus = bus
        self.faults = list(faults)
        self.clock = clock or time.monotonic
        self.observer = observer
        self._tx = [f for f in self.faults if f.direction == "tx" and f.kind not in _INJECTING]
        self._rx = [f for f in self.faults if f.direction == "rx" and f.kind not in _INJECTING]
        self._inject = [f for f in self.faults if f.kind in _INJECTING]
        self._bus_off = [f for f in self.faults if f.kind == "bus_off"]
        self._held_rx: list[tuple[float, int, can.Message]] = []
        self._held_tx: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self._ready: deque[can.Message] = deque()
        self._reorder: dict[int, tuple[float, int, can.Message] | None] = {}
        self.delivered = 0  # frames handed to the node (after the faults, injected ones too)
        self.channel_info = f"faults over {getattr(bus, 'channel_info', bus)}"

    # python-can's bus surface -----------------------------------------------------------
    def fileno(self) -> int:
        """The wrapped bus's file descriptor (NotImplementedError when it has none)."""
        return self.bus.fileno()

    def shutdown(self) -> None:
        """Shut the wrapped bus down."""
        self.bus.shutdown()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` through the transmit faults (bus-off raises, as python-can does)."""
        if self.observer is not None:
            self.observer(msg)
        now = self.clock()
        self._announce_bus_off(now)
        self._flush_tx(now)
        for f in self._bus_off:
            if f.direction == "tx" and f.ids is None and f.active(now):
                f._mark(now)
                raise can.CanOperationError("bus-off: the CAN controller does not transmit")
        for m in self._apply(self._tx, msg, now, self._held_tx):
            self.bus.send(m, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame through the receive faults (injected frames first)."""
        now = self.clock()
        self._announce_bus_off(now)
        self._flush_tx(now)
        ready = self._ready
        self._release(self._held_rx, now, ready.append)
        self._flood(now)
        if ready:
            self.delivered += 1
            return ready.popleft()
        wait = timeout
        while True:
            msg = self.bus.recv(wait)
            if msg is None:
                return None
            wait = 0
            out = self._apply(self._rx, msg, now, self._held_rx)
            if out:
                ready.extend(out[1:])
                self.delivered += 1
                return out[0]

    # state --------------------------------------------------------------------------------
    def idle(self) -> bool:
        """Nothing for this node now: no frame ready or due here, the in-process channel empty.

        (Lockstep on the in-process bus, both nodes in one event loop: the other node has
        answered everything it was sent.)
        """
        if self._ready or self._pending_flood(self.clock()):
            return False
        now = self.clock()
        if self._held_rx and self._held_rx[0][0] <= now:
            return False
        channel_idle = channel_idle_check(self.bus)
        return bool(channel_idle is not None and channel_idle())

    def records(self) -> list[dict[str, Any]]:
        """Every fault's record (what, when, how many frames)."""
        return [f.record() for f in self.faults]

    # internals --------------------------------------------------------------------------------
    def _announce_bus_off(self, now: float) -> None:
        for f in self._bus_off:
            if not f._announced and f.active(now):
                f._announced = True
                f.injected += 1
                f._mark(now, 0)
                self._ready.append(can.Message(
                    timestamp=now, arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                    is_extended_id=False, dlc=8, data=bytes(8), check=False))

    def _push(self, heap: list, due: float, msg: can.Message) -> None:
        self._seq += 1
        heapq.heappush(heap, (due, self._seq, msg))

    @staticmethod
    def _release(heap: list, now: float, emit: Callable[[can.Message], None]) -> None:
        while heap and heap[0][0] <= now:
            emit(heapq.heappop(heap)[2])

    def _flush_tx(self, now: float) -> None:
        if self._held_tx:
            self._release(self._held_tx, now, self.bus.send)

    def _pending_flood(self, now: float) -> bool:
        return any(self._due(f, now) > 0 for f in self._inject)

    @staticmethod
    def _due(f: FrameFault, now: float) -> int:
        """Frames an injecting fault owes by ``now``."""
        if now < f.start:
            return 0
        if f.kind == "babble":
            span = min(now, f.end) - f.start
            return int(span * f.frame_rate) + 1 - f.injected if now < f.end or f.injected else 0
        end = f.end if math.isfinite(f.end) else f.spread_end
        if math.isinf(end) or end <= f.start:
            return f.count - f.injected
        share = min(1.0, (now - f.start) / (end - f.start))
        return max(min(f.count, math.ceil(share * f.count)) - f.injected, 0)

    def _flood(self, now: float) -> None:
        for f in self._inject:
            n = self._due(f, now)
            if n <= 0:
                continue
            if f.kind == "babble":
                msgs = [can.Message(timestamp=now, arbitration_id=f.flood_id,
                                    is_extended_id=False, data=f.data, check=False)
                        for _ in range(n)]
            else:
                msgs = random_messages(f._rng, n, now)
            f.injected += n
            f._mark(now, n)
            self._ready.extend(msgs)

    def _apply(self, faults: list[FrameFault], msg: can.Message, now: float,
               held: list) -> list[can.Message]:
        """The frames that go on for ``msg`` (none, it, a changed copy, two); holds some."""
        out = [msg]
        for f in faults:
            if not out:
                break
            if not f.active(now):
                continue
            nxt: list[can.Message] = []
            for m in out:
                if not f.matches(m.arbitration_id):
                    nxt.append(m)
                    continue
                nxt.extend(self._one(f, m, now, held))
            out = nxt
        return out

    def _one(self, f: FrameFault, m: can.Message, now: float, held: list) -> list[can.Message]:
        kind = f.kind
        if kind in ("silent", "bus_off"):
            f._mark(now)
            return []
        if kind == "loss":
            if f._burst_left > 0:
                f._burst_left -= 1
                f._mark(now)
                return []
            if f._rng.random() < f.rate:
                f._burst_left = f.burst - 1
                f._mark(now)
                return []
            return [m]
        if kind == "delay":
            extra = f._rng.uniform(0.0, f.jitter) if f.jitter > 0 else 0.0
            f._mark(now)
            self._push(held, now + f.delay + extra, m)
            return []
        if kind == "duplicate":
            if f._rng.random() < f.rate:
                f._mark(now)
                f.injected += 1
                return [m, m]
            return [m]
        if kind == "reorder":
            key = id(f)
            waiting = self._reorder.get(key)
            if waiting is None:
                f._mark(now)
                entry = (now + f.hold, self._seq + 1, m)
                self._reorder[key] = entry
                self._push(held, entry[0], m)
                return []
            self._reorder[key] = None
            for i, item in enumerate(held):  # the held one goes out right after this one
                if item[2] is waiting[2]:
                    held.pop(i)
                    heapq.heapify(held)
                    return [m, waiting[2]]
            return [m]  # it was released already (hold expired)
        if kind == "corrupt":
            if f._rng.random() >= f.rate:
                return [m]
            f._mark(now)
            data = bytearray(m.data)
            if f.dlc is not None:
                data = (data + bytes(8))[:f.dlc]
            elif data:
                for bit in f._rng.choice(len(data) * 8, size=min(f.bits, len(data) * 8),
                                         replace=False):
                    data[int(bit) // 8] ^= 1 << (int(bit) % 8)
            return [can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                is_extended_id=m.is_extended_id, data=bytes(data),
                                dlc=len(data), check=False)]
        return [m]
