"""One node's access to the CAN bus: DBC encode/decode, asyncio receive, trace, supervision.

The same code path serves every python-can interface: buses with a file
descriptor (socketcan, udp_multicast, skidbench-unix) wake the event loop
through ``add_reader``; buses without one (``virtual``, the in-process
``skidbench`` interface, most adapters) are read directly with ``recv(0)``,
polled cooperatively (in lockstep the poll yields with ``sleep(0)``, so the
other node runs at once, or has the pair's ``InProcessScheduler`` run it; in
real time the scheduler ``wake``s the other ports of the process after each
send, so they do not wait for the next poll). No
``can.Notifier`` sits in between: it would add a thread hop and about 30 us a
frame.

Time, ``simulated=True`` (lockstep, ``canbus/lockstep.py``): the n-th SYNC
this port sends or receives is at n·``cycle_period``; every frame starts when the previous one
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
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
from skidbench.canbus.accounting import (
    MALFORMED_KEYS,
    OTHER_IDS,
    UNREADABLE,
    ForeignFrame,
    FrameAccounting,
)
from skidbench.canbus.busload import DEFAULT_BITRATE, frame_bits
from skidbench.canbus.dispatch import CodecDispatch, TxEntry
from skidbench.canbus.echo import LEDGER_SIZE, EchoLedger
from skidbench.canbus.frame import Frame, RawFrame
from skidbench.canbus.lockstep import LockstepClock
from skidbench.canbus.scheduler import InProcessScheduler
from skidbench.canbus.speedups import WireData
from skidbench.canbus.trace import TraceWriter
from skidbench.canbus.tracereader import frame_problem
from skidbench.dbc import Codec
from skidbench.dbc.errors import SkidbenchError

__all__ = ["LEDGER_SIZE", "MALFORMED_KEYS", "OTHER_IDS", "UNREADABLE", "CanPort",
           "ForeignFrame", "Frame", "PortStats", "RawFrame", "WireData"]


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




class CanPort:
    """Encode, send, receive and decode DBC frames for one node.

    The composition of its parts: ``dispatch`` (codec entries per message and ID, own
    IDs), ``clock`` (the lockstep wire clock), ``accounting`` (frames not handed over
    as data), ``ledger`` (echoes of own frames), the trace hand-off, and the asyncio
    receive plumbing. Ports sharing one process and event loop take turns through an
    ``InProcessScheduler`` (``scheduler``).
    """

    def __init__(self, bus: can.BusABC, codec: Codec, *, trace: TraceWriter | None = None,
                 simulated: bool = True, cycle_period: float | None = None,
                 poll_interval: float = 0.0, wall_clock: Callable[[], float] = time.time,
                 echoes: bool = False, bitrate: int = DEFAULT_BITRATE) -> None:
        """``cycle_period``: lockstep SYNC period (s); None: only ``start_cycle`` sets time.

        ``echoes``: the interface hands a node its own frames back (udp_multicast).
        """
        if not bitrate > 0:
            raise ValueError(f"bitrate must be > 0 bit/s, got {bitrate}")
        self.codec = codec
        self.simulated = simulated
        self.poll_interval = poll_interval
        self.wall_clock = wall_clock
        self.echoes = echoes
        self.bitrate = bitrate
        self.dispatch = CodecDispatch(codec, bitrate)
        self._tx = self.dispatch.tx  # the dispatch's tables, read by the hot paths
        self._rx = self.dispatch.rx
        self.clock = LockstepClock(cycle_period)
        self._wire_by_dlc = tuple(frame_bits(n) / bitrate for n in range(9))  # per DLC (s)
        self.accounting = FrameAccounting()
        self.ledger = EchoLedger()
        self._trace_write: Callable[..., None] | None = None
        self.trace = trace
        self._lock: threading.Lock | contextlib.nullcontext[None] = contextlib.nullcontext()
        self._threadsafe = False  # True: sends and trace writes take ``_lock``
        self.scheduler: InProcessScheduler | None = None
        """The scheduler of the ports sharing this process and loop (None: alone)."""
        self._sent_hook: Callable[[CanPort], None] | None = None  # the scheduler's ``sent``
        self._queue: deque[can.Message] = deque()
        self._event: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread = 0
        self._woken = False  # a port in this process wakes this one (see ``wake``)
        self.use_bus(bus)

    def use_bus(self, bus: Any) -> None:
        """Talk to ``bus`` from now on (a fault layer wrapping the bus; before ``recv``)."""
        self.bus = bus
        self._bus_send = bus.send
        self._bus_recv = bus.recv
        try:
            self._fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            self._fd = -1

    def use_scheduler(self, scheduler: InProcessScheduler) -> None:
        """Take turns with the other ports of this process through ``scheduler``."""
        self.scheduler = scheduler
        self._sent_hook = scheduler.sent if scheduler.wakes_on_send else None

    @property
    def cycle_period(self) -> float | None:
        """The lockstep SYNC period (s); None: only ``start_cycle`` sets time."""
        return self.clock.cycle_period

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
    def foreign_total(self) -> int:
        """Frames on own IDs this node did not send, so far."""
        return self.accounting.foreign_total

    @property
    def foreign_frames(self) -> deque[ForeignFrame]:
        """The latest frames on own IDs this node did not send (the node reads them)."""
        return self.accounting.foreign_frames

    @property
    def stats(self) -> PortStats:
        """Frames sent and received, per message name, and their worst-case bits."""
        by_name, sent, decoded = self.dispatch.counts()
        bits = sum(n * frame_bits(self.codec.dlc(name)) for name, n in by_name.items())
        acct = self.accounting
        received = decoded + acct.received  # echoes of own frames excepted
        return PortStats(sent=sent, received=received, unknown=acct.unknown,
                         undecodable=acct.undecodable, bits=bits, by_name=by_name,
                         foreign=dict(acct.foreign), malformed=dict(acct.malformed),
                         echoes=self.ledger.matched, short=dict(acct.short))

    def claim(self, names: Iterable[str]) -> None:
        """Declare messages this node sends: their IDs are its own from now on.

        A frame on an own ID that this port did not send is foreign (see the module doc).
        IDs the port sends are claimed as they are first sent.
        """
        self.dispatch.claim(names)

    def claim_sender(self, node: str) -> None:
        """Claim every message the DBC lists as sent by ``node`` (e.g. ``CONTROLLER``)."""
        self.claim(m.name for m in self.codec.db.messages if node in (m.senders or ()))

    def deliver_raw(self, names: Iterable[str]) -> None:
        """Hand these messages over undecoded: ``Frame.signals`` is their data bytes.

        For nodes that unpack a message themselves (a CANopen device's RPDOs from its
        own mapping, SDO requests for canopen's server). A frame shorter than the DBC's
        length is still counted and dropped.
        """
        self.dispatch.deliver_raw(names)

    # time ------------------------------------------------------------------------
    def start_cycle(self, t: float) -> None:
        """Simulated time of the current SYNC cycle (lockstep); time never goes back."""
        self.clock.start_cycle(t)

    def cycle_time(self) -> float:
        """The current SYNC cycle's start (simulated) or the wall clock."""
        return self.clock.cycle_start if self.simulated else self.wall_clock()

    def now(self) -> float:
        """When the next frame would start on the wire (simulated) or the wall clock."""
        return self.clock.now() if self.simulated else self.wall_clock()

    # sending ---------------------------------------------------------------------
    def send(self, name: str, values: Mapping[str, float | int | str]) -> float:
        """Encode ``values`` with the DBC (saturating) and put the frame on the bus.

        Returns the frame's time stamp (simulated time, or the wall clock).
        """
        try:
            entry = self._tx[name]
        except KeyError:  # the first frame of that message
            entry = self.dispatch.tx_entry(name)
        if self._threadsafe or self._sent_hook is not None:
            return self._transmit(entry, entry[1](values))
        return self._put(entry, entry[1](values))  # one thread, nobody to wake

    def send_data(self, name: str, data: bytes) -> float:
        """Put a frame a node packed itself on the bus, under its DBC message's ID."""
        try:
            entry = self._tx[name]
        except KeyError:  # the first frame of that message
            entry = self.dispatch.tx_entry(name)
        if self._threadsafe or self._sent_hook is not None:
            return self._transmit(entry, data)
        return self._put(entry, data)

    def _transmit(self, entry: TxEntry, data: bytes) -> float:
        """``_put`` under the lock once ``make_threadsafe``, then tell the scheduler."""
        if self._threadsafe:
            with self._lock:
                ts = self._put(entry, data)
        else:  # one thread: no lock to take (the hot path of every frame sent)
            ts = self._put(entry, data)
        if self._sent_hook is not None:
            self._sent_hook(self)
        return ts

    def _put(self, entry: TxEntry, data: bytes) -> float:
        """Time, send, trace and count one frame (the caller holds the lock if there is one)."""
        fid, _, is_sync, counter = entry
        if self.simulated:
            clock = self.clock
            if is_sync:
                clock.sync()
            ts = clock.occupy(self._wire_by_dlc[len(data)])
        else:
            ts = self.wall_clock()
        if self.echoes:
            self.ledger.remember(fid, bytes(data))
        wire = WireData(data)  # the frame's own copy, with the cheap deep copy a virtual bus takes
        self._bus_send(can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=False,
                                   data=wire))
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
        """A port in this process sent a frame: stop waiting for the next poll (any thread)."""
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
            self.accounting.count_unreadable(exc)
            raise _Unreadable from None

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

    def _odd(self, msg: can.Message) -> None:
        """Count and trace a frame that is not a classic 11-bit data frame."""
        self.accounting.count_odd(msg.arbitration_id,
                                  frame_problem(msg) or "not a classic data frame")
        if self.simulated:
            ts = self.clock.occupy(frame_bits(min(len(msg.data), 8)) / self.bitrate)
        else:
            ts = msg.timestamp or self.wall_clock()
        if self._trace is not None:
            with self._lock:
                self._trace.write_message(msg, ts)

    def _own(self, msg: can.Message) -> bool:
        """An own-ID message: True if it is the echo of a frame sent here (dropped)."""
        if self.echoes and not msg.is_extended_id:
            with self._lock:  # the timing thread may be sending
                return self.ledger.take(msg.arbitration_id, bytes(msg.data))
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
            entry = self.dispatch.rx_entry(fid)
        name, decode, wire, is_sync, own, counter = entry
        data = msg.data
        if self.simulated:
            clock = self.clock
            if decode is None:  # an unknown ID: its wire time from its data
                wire = frame_bits(min(len(data), 8)) / self.bitrate
            elif is_sync:
                clock.sync()
            ts = clock.occupy(wire)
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
            self.accounting.count_unknown(fid)
            return None
        try:
            signals = decode(data)
        except Exception:
            if own:
                self.accounting.count_foreign(fid, name, bytes(data), ts, None)
            else:
                self.accounting.count_undecodable(fid, name, len(data), self.codec.dlc(name))
            return None
        if own:
            self.accounting.count_foreign(fid, name, bytes(data), ts, signals)
            return None
        counter[0] += 1
        return Frame(name, signals, ts, None)

    def recv_nowait(self) -> Frame | None:
        """The next decodable frame already received, else None (never blocks).

        Also None as soon as a frame on an own ID from someone else was taken
        (``foreign_total`` grew), so that the node can act on it at once.
        """
        queue = self._queue
        own = self.dispatch.own_ids
        acct = self.accounting
        foreign = acct.foreign_total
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
                    acct.count_unreadable(exc)
                    return None  # a bus that keeps failing cannot hold the node
                if msg is None:
                    return None
            if self.echoes and msg.arbitration_id in own and self._own(msg):
                continue
            frame = self._decode(msg)
            if frame is not None:
                return frame
            if acct.foreign_total != foreign:
                return None

    async def recv(self, timeout: float | None = None) -> Frame | None:
        """Wait up to ``timeout`` wall seconds for a frame (None: wait forever).

        None on timeout, or early when a foreign frame on an own ID arrived.
        """
        acct = self.accounting
        foreign = acct.foreign_total
        frame = self.recv_nowait()
        if frame is not None or acct.foreign_total != foreign:
            return frame
        self._attach()
        scheduler = self.scheduler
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
                    if frame is not None or acct.foreign_total != foreign:
                        return frame
                    remaining = min(remaining, self.poll_interval * 5)
                try:
                    await asyncio.wait_for(self._event.wait(),
                                           None if math.isinf(remaining) else remaining)
                except TimeoutError:
                    if self._fd >= 0:
                        return None
            elif scheduler is None or not scheduler.serve(self):
                await asyncio.sleep(self.poll_interval)
            frame = self.recv_nowait()
            if frame is not None or acct.foreign_total != foreign:
                return frame
            if scheduler is not None and scheduler.idle(self):
                return None


class _Unreadable(SkidbenchError):  # noqa: N818 - internal signal, counted where raised
    """The bus raised on a read; the reason is already counted."""
