"""One node's access to the CAN bus: DBC encode/decode, asyncio receive, trace, supervision.

The same code path serves every python-can interface: buses with a file
descriptor (socketcan, udp_multicast, skidbench-unix) wake the event loop
through ``add_reader``; buses without one (``virtual``, the in-process
``skidbench`` interface, most adapters) are read directly with ``recv(0)``,
polled cooperatively (in lockstep the poll yields with ``sleep(0)``, so the
other node runs at once; in real time a port that a peer in this process
``wake``s after each send does not wait for the next poll). No
``can.Notifier`` sits in between: it would add a thread hop and about 30 us a
frame.

Time, ``simulated=True`` (lockstep): the n-th SYNC this port sends or
receives is at n·``cycle_period``; every frame starts when the previous one
left the wire (its worst-case stuffed bits at ``bitrate``), never before the
current SYNC. Traces are then deterministic and look like a real bus, boot-up
included. Otherwise frames carry the wall clock (received ones the bus's
timestamp).

Supervision: the port knows which IDs are its node's own (``claim`` and every
ID it sends). On an interface that hands a node its own frames back
(``echoes``, udp_multicast) each echo is matched against a ledger of the
frames sent (ID and data), so only true echoes are dropped. Any other frame
on an own ID was sent by someone else (an ID collision or a forged frame): it
is traced, counted per ID (``foreign``) and kept for the node to act on
(``foreign_frames``), never handed over as data. Extended (29-bit), remote,
error and CAN FD frames are never decoded as the 11-bit data frame of the same
number; they, frames of unknown IDs, frames whose data does not decode and
datagrams the interface cannot read are counted per ID and reason
(``malformed``) and traced when they are frames.

The port talks to whatever ``can.BusABC`` it is given: a wrapper bus that
drops, delays or corrupts frames between a node and the real bus slots in
there (it should forward ``fileno`` when the bus has one).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
from cantools.database import DecodeError
from skidbench.canbus.busload import DEFAULT_BITRATE, frame_bits
from skidbench.canbus.frame import Frame, RawFrame
from skidbench.canbus.trace import TraceWriter
from skidbench.canbus.tracereader import frame_problem
from skidbench.dbc import Codec

from skidbench import dbc

__all__ = ["CanPort", "ForeignFrame", "Frame", "PortStats", "RawFrame", "WireData"]

LEDGER_SIZE = 4096
"""Sent frames remembered for echo matching (echoing interfaces); older ones are forgotten."""
UNREADABLE = -1
"""The ID under which datagrams the interface could not read at all are counted."""
OTHER_IDS = -2
"""The ID under which malformed frames are counted once MALFORMED_KEYS (ID, reason) pairs
are held: a flood of random 29-bit IDs keeps the port's memory flat."""
MALFORMED_KEYS = 1024
"""(ID, reason) pairs of malformed frames counted one by one; later new pairs go to
OTHER_IDS (every frame still counted)."""

_log = logging.getLogger(__name__)


@dataclass
class PortStats:
    """Counters a run reports."""

    sent: int = 0
    received: int = 0
    unknown: int = 0
    undecodable: int = 0  # short ones included
    bits: int = 0  # frame bits on the wire (worst-case stuffing), sent + received
    by_name: dict[str, int] = field(default_factory=dict)
    short: dict[int, int] = field(default_factory=dict)  # per CAN ID: data shorter than its message
    foreign: dict[int, int] = field(default_factory=dict)  # own IDs, frames not sent here
    malformed: dict[tuple[int, str], int] = field(default_factory=dict)  # (ID, reason) -> n
    echoes: int = 0  # own frames handed back by the interface and dropped


@dataclass(frozen=True)
class ForeignFrame:
    """A frame on one of this node's own IDs that this node did not send."""

    frame_id: int
    name: str | None  # the DBC message of that ID
    data: bytes
    timestamp: float
    signals: Mapping[str, float] | None  # decoded, when the data decodes


_RxEntry = tuple[str, Any, float, bool, bool, list[int]]  # name, decode, wire, SYNC?, own?, n
_UNKNOWN: _RxEntry = ("", None, 0.0, False, False, [0])
_TxEntry = tuple[int, Callable[[Mapping[str, Any]], bytes], bool, list[int]]
_new_frame = tuple.__new__  # Frame(...) without the NamedTuple's Python-level __new__
_Message = can.Message
_new_object = object.__new__


class WireData(bytearray):
    """A sent frame's data: a bytearray, as ``can.Message`` keeps it, with a cheap deep copy.

    python-can's ``virtual`` bus deep-copies every message for every receiver,
    and ``copy.deepcopy`` rebuilds a bytearray through ``__reduce_ex__`` (about
    3 us a frame); this makes the same plain bytearray copy in one call.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> bytearray:
        return bytearray(self)


def _wire_message(timestamp: float, arbitration_id: int, data: bytearray) -> can.Message:
    """The classic 11-bit data frame ``can.Message(timestamp, arbitration_id, False, ...,
    data=data)`` builds, slot by slot: 0.15 us instead of 0.35 (its argument handling).

    ``tests/test_port_frames.py`` holds every slot equal to python-can's own.
    """
    msg = _new_object(_Message)
    msg.timestamp = timestamp
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = False
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = data
    msg.dlc = len(data)
    return msg


def _raw_decoder(length: int) -> Callable[[bytes], bytes]:
    """The data bytes of a frame at least ``length`` bytes long (DecodeError otherwise)."""
    def raw(data: bytes) -> bytes:
        if len(data) < length:
            raise DecodeError(f"Wrong data size: {len(data)} instead of "
                                          f"{length} bytes")
        return bytes(data)
    return raw


class CanPort:
    """Encode, send, receive and decode DBC frames for one node."""

    def __init__(self, bus: can.BusABC, codec: Codec, *, trace: TraceWriter | None = None,
                 simulated: bool = True, cycle_period: float | None = None,
                 poll_interval: float = 0.0, wall_clock: Callable[[], float] = time.time,
                 echoes: bool = False, bitrate: int = DEFAULT_BITRATE) -> None:
        """``cycle_period``: lockstep SYNC period (s); None: only ``start_cycle`` sets time.

        ``echoes``: the interface hands a node its own frames back (udp_multicast).
        """
        if not bitrate > 0:
            raise ValueError(f"bitrate must be > 0 bit/s, got {bitrate}")
        self.bus = bus
        self.codec = codec
        self._trace_write: Callable[..., None] | None = None
        self.trace = trace
        self.simulated = simulated
        self.cycle_period = cycle_period
        self.poll_interval = poll_interval
        self.wall_clock = wall_clock
        self.echoes = echoes
        self.bitrate = bitrate
        self._bus_send = bus.send
        self._bus_recv = bus.recv
        self._own_ids: set[int] = set()
        self._ledger: dict[tuple[int, bytes], deque[int]] = {}  # frame -> send numbers
        self._ledger_order: deque[tuple[int, tuple[int, bytes]]] = deque()
        self._ledger_seq = 0
        self._tx: dict[str, _TxEntry] = {}  # per message: id, encoder, SYNC?, count
        self._rx: dict[int, _RxEntry] = {}  # per CAN ID received (see _rx_entry)
        self._sync_id = codec.frame_id(dbc.SYNC) if dbc.SYNC in {
            m.name for m in codec.db.messages} else -1
        self._odd_frames = 0  # not classic data frames (each frame taken from the bus is
        # counted once: odd, unknown, undecodable, foreign or decoded; see ``stats``)
        self._unknown = 0
        self._undecodable = 0
        self._echoes = 0
        self._foreign: Counter[int] = Counter()
        self.foreign_frames: deque[ForeignFrame] = deque(maxlen=64)
        """The latest frames on own IDs this node did not send (the node reads them)."""
        self.foreign_total = 0
        self._malformed: Counter[tuple[int, str]] = Counter()
        self._short: dict[int, int] = {}
        self._raw: set[str] = set()
        self._wire_by_dlc = tuple(frame_bits(n) / bitrate for n in range(9))
        self._cycle_t = 0.0  # start of the current SYNC cycle (simulated)
        self._free = 0.0  # when the wire is free again (simulated)
        self._syncs = 0  # SYNCs seen (simulated)
        self._queue: deque[can.Message] = deque()
        self._event: asyncio.Event | None = None
        self._fd = -1
        try:
            self._fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            self._fd = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread = 0
        self._lock: threading.Lock | contextlib.nullcontext[None] = contextlib.nullcontext()
        self._threadsafe = False  # True: sends and trace writes take ``_lock``
        self._woken = False  # a peer in this process wakes this port (see ``wake``)
        self.peers: list[CanPort] = []
        """Ports in this process woken after each frame this port sends (fd-less buses)."""
        self.idle: Callable[[], bool] | None = None
        """Lockstep in one process: True when no frame can come any more now (``recv``
        returns at once then instead of waiting out its timeout; a fault layer sets it)."""
        self.serve_peer: Callable[[], bool] | None = None
        """Lockstep in one process: have the peer node answer what it has received, now;
        True if it did (``recv`` then looks again instead of yielding to the event loop for
        the peer's turn: a cycle needs no round of the loop)."""

    def use_bus(self, bus: Any) -> None:
        """Talk to ``bus`` from now on (a fault layer wrapping the bus; before ``recv``)."""
        self.bus = bus
        self._bus_send = bus.send
        self._bus_recv = bus.recv
        try:
            self._fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            self._fd = -1

    @property
    def trace(self) -> TraceWriter | None:
        """Where this port records every frame it sends and receives (None: nowhere)."""
        return self._trace

    @trace.setter
    def trace(self, trace: TraceWriter | None) -> None:
        self._trace = trace
        self._trace_write = trace.write if trace is not None else None

    def make_threadsafe(self) -> None:
        """Let another thread send through this port (real time: the SYNC timing thread).

        Sends and trace writes then hold a lock (a ~0.1 us uncontended cost per frame).
        """
        if not self._threadsafe:
            self._lock = threading.Lock()
            self._threadsafe = True

    # bookkeeping --------------------------------------------------------------------
    @property
    def stats(self) -> PortStats:
        """Frames sent and received, per message name, and their worst-case bits."""
        by_name = {name: n for name, (_, _, _, (n,)) in self._tx.items() if n}
        sent = sum(by_name.values())
        decoded = 0
        for name, _, _, _, _, (n,) in self._rx.values():
            if n:
                by_name[name] = by_name.get(name, 0) + n
                decoded += n
        bits = sum(n * frame_bits(self.codec.dlc(name)) for name, n in by_name.items())
        received = (decoded + self._odd_frames + self._unknown + self._undecodable
                    + self.foreign_total)  # echoes of own frames excepted
        return PortStats(sent=sent, received=received, unknown=self._unknown,
                         undecodable=self._undecodable, bits=bits, by_name=by_name,
                         foreign=dict(self._foreign), malformed=dict(self._malformed),
                         echoes=self._echoes, short=dict(self._short))

    def claim(self, names: Iterable[str]) -> None:
        """Declare messages this node sends: their IDs are its own from now on.

        A frame on an own ID that this port did not send is foreign (see the module doc).
        IDs the port sends are claimed as they are first sent.
        """
        for name in names:
            self._make_own(self.codec.frame_id(name))

    def claim_sender(self, node: str) -> None:
        """Claim every message the DBC lists as sent by ``node`` (e.g. ``CONTROLLER``)."""
        self.claim(m.name for m in self.codec.db.messages if node in (m.senders or ()))

    def deliver_raw(self, names: Iterable[str]) -> None:
        """Hand these messages over undecoded: ``Frame.signals`` is their data bytes.

        For nodes that unpack a message themselves (a CANopen device's RPDOs from its
        own mapping, SDO requests for canopen's server). A frame shorter than the DBC's
        length is still counted and dropped.
        """
        names = set(names)
        for name in names:
            self.codec.message(name)  # KeyError for a name the DBC lacks
        self._raw |= names
        for fid, entry in list(self._rx.items()):
            if entry[0] in names:
                self._rx_entry(fid, entry[-1])

    def _tx_entry(self, name: str) -> _TxEntry:
        fid = self.codec.frame_id(name)
        entry = (fid, self.codec.encoder(name), fid == self._sync_id, [0])
        self._tx[name] = entry
        self._make_own(fid)
        return entry

    def _make_own(self, fid: int) -> None:
        """``fid`` is one of this node's own IDs from now on (its receive entry says so).

        Claim what another thread will send before it starts (the controller claims its
        SYNC when built): an entry built by the receiving thread while that thread's
        first send claims the ID could keep the old answer.
        """
        self._own_ids.add(fid)
        entry = self._rx.get(fid)
        if entry is not None and entry is not _UNKNOWN:
            self._rx_entry(fid, entry[-1])

    def _rx_entry(self, fid: int, counter: list[int] | None = None) -> _RxEntry:
        """What a received frame of ``fid`` needs, looked up once: its message name, its
        decoder (None: an unknown ID), wire time, whether it is the SYNC and an own ID,
        and the count of its frames decoded (``counter``: the count so far when the
        entry is rebuilt after ``claim`` or ``deliver_raw``)."""
        found = self.codec.decoder(fid)
        if found is None:
            entry = _UNKNOWN
        else:
            name, decode = found
            if name in self._raw:
                decode = _raw_decoder(self.codec.dlc(name))
            entry = (name, decode, frame_bits(self.codec.dlc(name)) / self.bitrate,
                     fid == self._sync_id, fid in self._own_ids,
                     [0] if counter is None else counter)
        self._rx[fid] = entry
        return entry

    # time ------------------------------------------------------------------------
    def start_cycle(self, t: float) -> None:
        """Simulated time of the current SYNC cycle (lockstep); time never goes back."""
        self._cycle_t = t

    def cycle_time(self) -> float:
        """The current SYNC cycle's start (simulated) or the wall clock."""
        return self._cycle_t if self.simulated else self.wall_clock()

    def now(self) -> float:
        """When the next frame would start on the wire (simulated) or the wall clock."""
        if self.simulated:
            return self._free if self._free > self._cycle_t else self._cycle_t
        return self.wall_clock()

    # sending ---------------------------------------------------------------------
    def send(self, name: str, values: Mapping[str, float | int | str]) -> float:
        """Encode ``values`` with the DBC (saturating) and put the frame on the bus.

        Returns the frame's time stamp (simulated time, or the wall clock).
        """
        try:
            entry = self._tx[name]
        except KeyError:  # the first frame of that message
            entry = self._tx_entry(name)
        if self._threadsafe or self.peers:
            return self._transmit(entry, entry[1](values))
        return self._put(entry, entry[1](values))  # one thread, nobody to wake

    def send_data(self, name: str, data: bytes) -> float:
        """Put a frame a node packed itself on the bus, under its DBC message's ID."""
        try:
            entry = self._tx[name]
        except KeyError:  # the first frame of that message
            entry = self._tx_entry(name)
        if self._threadsafe or self.peers:
            return self._transmit(entry, data)
        return self._put(entry, data)

    def _transmit(self, entry: _TxEntry, data: bytes) -> float:
        """``_put`` under the lock once ``make_threadsafe``, then wake the ``peers``."""
        if self._threadsafe:
            with self._lock:
                ts = self._put(entry, data)
        else:  # one thread: no lock to take (the hot path of every frame sent)
            ts = self._put(entry, data)
        for peer in self.peers:
            peer.wake()
        return ts

    def _put(self, entry: _TxEntry, data: bytes) -> float:
        """Time, send, trace and count one frame (the caller holds the lock if there is one)."""
        fid, _, is_sync, counter = entry
        if self.simulated:  # the lockstep clock, inlined
            if is_sync and self.cycle_period is not None:
                self._cycle_t = self._syncs * self.cycle_period
                self._syncs += 1
            free = self._free
            ts = free if free > self._cycle_t else self._cycle_t
            self._free = ts + self._wire_by_dlc[len(data)]
        else:
            ts = self.wall_clock()
        if self.echoes:
            self._remember(fid, bytes(data))
        wire = WireData(data)  # the frame's own copy, with the cheap deep copy a virtual bus takes
        self._bus_send(_wire_message(ts, fid, wire))
        if self._trace_write is not None:
            self._trace_write(ts, fid, wire, False)
        counter[0] += 1
        return ts

    def send_frames(self, frames: list[Frame | RawFrame]) -> None:
        """Send frames built by a device, in order (a RawFrame's bytes as they are).

        Each through ``send`` or ``send_data``, so a wrapper put on them sees every frame.
        """
        send, send_data = self.send, self.send_data  # looked up once a batch
        for f in frames:
            if f.__class__ is RawFrame:
                send_data(f.name, f.data)  # type: ignore[arg-type]
            else:
                send(f.name, f.signals)  # type: ignore[arg-type]

    def _remember(self, fid: int, data: bytes) -> None:
        """Ledger of sent frames, to tell their echoes from foreign frames (bounded).

        Each frame sent gets a number; an echo takes the oldest number of its (ID, data).
        A frame whose echo never came is forgotten after LEDGER_SIZE later sends.
        """
        key = (fid, data)
        self._ledger_seq += 1
        seq = self._ledger_seq
        self._ledger.setdefault(key, deque()).append(seq)
        order = self._ledger_order
        order.append((seq, key))
        if len(order) > LEDGER_SIZE:
            old_seq, old_key = order.popleft()
            pending = self._ledger.get(old_key)
            if pending and pending[0] == old_seq:  # its echo never came: expired
                pending.popleft()
                if not pending:
                    del self._ledger[old_key]

    # receiving -------------------------------------------------------------------
    def _attach(self) -> None:
        if self._loop is not None:
            return
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._event = asyncio.Event()
        if self._fd >= 0:
            self._loop.add_reader(self._fd, self._readable)

    def wake(self) -> None:
        """A peer in this process sent a frame: stop waiting for the next poll (any thread)."""
        self._woken = True
        loop, event = self._loop, self._event
        if loop is None or event is None:
            return
        if threading.get_ident() == self._loop_thread:
            event.set()
        else:
            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(event.set)

    def _read_bus(self) -> can.Message | None:
        """One message from the bus now (None: none); unreadable datagrams are counted."""
        try:
            return self._bus_recv(0)
        except can.CanError as exc:  # e.g. udp_multicast: a datagram that is not msgpack
            self._count_unreadable(exc)
            raise _Unreadable from None

    def _count_unreadable(self, exc: can.CanError) -> None:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        self._count_malformed(UNREADABLE, f"unreadable: {reason}")

    def _count_malformed(self, fid: int, reason: str) -> None:
        """One malformed frame, per (ID, reason) up to MALFORMED_KEYS pairs, then OTHER_IDS."""
        key = (fid, reason)
        counts = self._malformed
        if key not in counts and len(counts) >= MALFORMED_KEYS:
            key = (OTHER_IDS, reason)
        counts[key] += 1

    def _readable(self) -> None:
        while True:
            try:
                msg = self._read_bus()
            except _Unreadable:
                break  # one per wake-up: a bus that keeps failing cannot hold the loop
            if msg is None:
                break
            self._queue.append(msg)
        if self._queue and self._event is not None:
            self._event.set()

    def detach(self) -> None:
        """Stop watching the bus's file descriptor (before closing the bus)."""
        if self._loop is not None and self._fd >= 0:
            with contextlib.suppress(ValueError, OSError, RuntimeError):
                self._loop.remove_reader(self._fd)
        self._loop = None

    def _stamp(self, msg: can.Message, wire: float) -> float:
        if self.simulated:
            free = self._free
            ts = free if free > self._cycle_t else self._cycle_t
            self._free = ts + wire
            return ts
        return msg.timestamp or self.wall_clock()

    def _odd(self, msg: can.Message) -> None:
        """Count and trace a frame that is not a classic 11-bit data frame."""
        reason = frame_problem(msg) or "not a classic data frame"
        self._odd_frames += 1
        self._count_malformed(msg.arbitration_id, reason)
        ts = self._stamp(msg, frame_bits(min(len(msg.data), 8)) / self.bitrate)
        if self._trace is not None:
            with self._lock:
                self._trace.write_message(msg, ts)

    def _own(self, msg: can.Message) -> bool:
        """An own-ID message: True if it is the echo of a frame sent here (dropped)."""
        if self.echoes and not msg.is_extended_id:
            key = (msg.arbitration_id, bytes(msg.data))
            with self._lock:  # the timing thread may be sending
                pending = self._ledger.get(key)
                if pending:
                    pending.popleft()
                    if not pending:
                        del self._ledger[key]
                    self._echoes += 1
                    return True
        return False

    def _decode(self, msg: can.Message) -> Frame | None:
        """Stamp, trace, count and decode one received message (None: not a frame of ours).

        Counts it once, as odd, unknown, undecodable, foreign or decoded (its message's
        counter): ``stats.received`` is their sum.
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self._odd(msg)
            return None
        fid = msg.arbitration_id
        try:
            entry = self._rx[fid]
        except KeyError:  # the first frame of that ID
            entry = self._rx_entry(fid)
        name, decode, wire, is_sync, own, counter = entry
        data = msg.data
        if self.simulated:  # the lockstep clock, inlined: the hot path of every frame
            if decode is None:  # an unknown ID: its wire time from its data
                wire = frame_bits(min(len(data), 8)) / self.bitrate
            elif is_sync and self.cycle_period is not None:
                self._cycle_t = self._syncs * self.cycle_period
                self._syncs += 1
            free = self._free
            ts = free if free > self._cycle_t else self._cycle_t
            self._free = ts + wire
        else:
            ts = msg.timestamp or self.wall_clock()
        write = self._trace_write
        if write is not None:
            if self._threadsafe:
                with self._lock:
                    write(ts, fid, data, True)
            else:
                write(ts, fid, data, True)
        if decode is None:
            self._unknown += 1
            self._count_malformed(fid, "unknown ID")
            return None
        try:
            signals = decode(data)
        except Exception:
            if own:
                self._foreign_frame(fid, name, bytes(data), ts, None)
            else:
                self._reject(fid, name, data)
            return None
        if own:
            self._foreign_frame(fid, name, bytes(data), ts, signals)
            return None
        counter[0] += 1
        return _new_frame(Frame, (name, signals, ts, None))

    def _foreign_frame(self, fid: int, name: str, data: bytes, ts: float,
                       signals: Mapping[str, float] | None) -> None:
        self._foreign[fid] += 1
        self.foreign_total += 1
        self.foreign_frames.append(ForeignFrame(fid, name or None, data, ts, signals))

    def _reject(self, fid: int, name: str, data: bytes) -> None:
        """Count a frame its message cannot be decoded from; short ones per ID, logged once.

        One log line per port, for the first short frame (a babbling node must not
        flood the log); every one is counted in ``stats.short``.
        """
        self._undecodable += 1
        need = self.codec.dlc(name)
        if len(data) >= need:
            self._count_malformed(fid, "undecodable data")
            return
        self._count_malformed(fid, "short data")
        if not self._short:
            _log.warning("frame 0x%03X (%s) has %d data bytes, the DBC's message needs %d: "
                         "dropped; short frames are counted per ID in the run's bus "
                         "statistics (short_frames)", fid, name, len(data), need)
        self._short[fid] = self._short.get(fid, 0) + 1

    def recv_nowait(self) -> Frame | None:
        """The next decodable frame already received, else None (never blocks).

        Also None as soon as a frame on an own ID from someone else was taken
        (``foreign_total`` grew), so that the node can act on it at once.
        """
        queue = self._queue
        own = self._own_ids
        foreign = self.foreign_total
        read = self._bus_recv
        while True:
            if queue:
                msg = queue.popleft()
            elif self._fd >= 0:
                return None
            else:
                try:
                    msg = read(0)  # as _read_bus, without its call per frame
                except can.CanError as exc:
                    self._count_unreadable(exc)
                    return None  # a bus that keeps failing cannot hold the node
                if msg is None:
                    return None
            if self.echoes and msg.arbitration_id in own and self._own(msg):
                continue
            frame = self._decode(msg)
            if frame is not None:
                return frame
            if self.foreign_total != foreign:
                return None

    async def recv(self, timeout: float | None = None) -> Frame | None:
        """Wait up to ``timeout`` wall seconds for a frame (None: wait forever).

        None on timeout, or early when a foreign frame on an own ID arrived.
        """
        foreign = self.foreign_total
        frame = self.recv_nowait()
        if frame is not None or self.foreign_total != foreign:
            return frame
        self._attach()
        deadline = math.inf if timeout is None else time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            if self._fd >= 0 or (self._woken and self.poll_interval > 0):
                assert self._event is not None
                self._event.clear()
                if self._fd < 0:  # fd-less, woken by peers: poll as a fallback
                    frame = self.recv_nowait()
                    if frame is not None or self.foreign_total != foreign:
                        return frame
                    remaining = min(remaining, self.poll_interval * 5)
                try:
                    await asyncio.wait_for(self._event.wait(),
                                           None if math.isinf(remaining) else remaining)
                except TimeoutError:
                    if self._fd >= 0:
                        return None
            elif self.serve_peer is None or not self.serve_peer():
                await asyncio.sleep(self.poll_interval)
            frame = self.recv_nowait()
            if frame is not None or self.foreign_total != foreign:
                return frame
            if self.idle is not None and self.idle():
                return None


class _Unreadable(Exception):  # noqa: N818 - internal signal, counted where raised
    """The bus raised on a read; the reason is already counted."""
