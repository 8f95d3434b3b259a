"""``skidbench``: an in-process python-can interface for fast lockstep runs.

A :class:`can.BusABC` registered under python-can's ``can.interface`` entry
point (see ``pyproject.toml``), so ``can.Bus(interface="skidbench",
channel="x")`` and every tool that takes an interface name opens it. Buses on
one named channel in one process see each other's frames (their own too when
``receive_own_messages=True``), in order, never lost.

It behaves as python-can's buses do (python-can's own bus tests pass on it):

- every receiver gets its own ``can.Message``: the sender's fields, its own
  copy of the data, ``channel`` the channel's name, ``is_rx`` False only on
  the sender's own echo. The copy is made slot by slot (about 0.9 us a frame a
  receiver; python-can's ``virtual`` bus deep-copies, about 10 us);
- timestamps: a frame keeps the timestamp its sender gave; one sent without a
  timestamp (0.0) is stamped with the time of reception (``time.time()``), as
  every python-can bus stamps what it receives. A bus opened with
  ``lockstep=True`` (the bench's lockstep runs) keeps 0.0 too: there the
  sender's timestamp is simulated time, and the lockstep clock starts at 0 s;
- the one exception to the copies: from one ``lockstep=True`` bus to another
  (the bench's own ports in a lockstep run, which build a fresh message for
  every frame they send and never change one they receive) the frame is handed
  over as it was sent (its ``channel`` and ``is_rx`` as the sending port set
  them), the hot path of every lockstep cycle;
- ``recv`` and ``send`` after ``shutdown`` raise ``can.CanOperationError``; a
  bus nobody refers to any more leaves its channel (python-can's ``__del__``
  shuts it down), so it does not keep queueing frames;
- ``recv`` blocks with a timeout like any bus (threads may send and
  receive); ``recv(0)`` on an empty queue returns at once. The bus has no file
  descriptor: asyncio users poll it (as ``skidbench.canbus.port.CanPort`` does);
- ``can.detect_available_configs(["skidbench"])`` lists the channels that
  have a bus in this process.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import can
from can.typechecking import AutoDetectedConfig, CanFilters

INTERFACE = "skidbench"
"""The name python-can knows this interface by."""

DEFAULT_CHANNEL = "skidbench"

_Message = can.Message
_new_object = object.__new__


class _Inbox:
    """One bus's receiving side: what its peers append to (it holds no reference to the bus,
    so a bus nobody uses can be collected and leave its channel)."""

    __slots__ = ("lockstep", "own", "queue", "ready", "receivers", "waiting")

    def __init__(self, own: bool, lockstep: bool) -> None:
        self.queue: deque[can.Message] = deque()
        self.ready = threading.Condition(threading.Lock())
        self.waiting = 0
        self.own = own
        self.lockstep = lockstep
        self.receivers: tuple[_Inbox, ...] = ()


_channels: dict[Any, list[_Inbox]] = {}
_channels_lock = threading.Lock()


def _refresh(inboxes: list[_Inbox]) -> None:
    """Recompute every inbox's receiver list on a channel (a bus joined or left; under the lock)."""
    for inbox in inboxes:
        inbox.receivers = tuple(i for i in inboxes if i is not inbox or inbox.own)


def _copy(msg: can.Message, channel: Any, is_rx: bool, keep_zero: bool) -> can.Message:
    """A receiver's own message: ``msg``'s fields slot by slot, its own data, the channel
    name; no timestamp (0.0) becomes the time of reception unless ``keep_zero``."""
    copy = _new_object(_Message)
    copy.timestamp = msg.timestamp or (0.0 if keep_zero else time.time())
    copy.arbitration_id = msg.arbitration_id
    copy.is_extended_id = msg.is_extended_id
    copy.is_remote_frame = msg.is_remote_frame
    copy.is_error_frame = msg.is_error_frame
    copy.channel = channel
    copy.is_fd = msg.is_fd
    copy.is_rx = is_rx
    copy.bitrate_switch = msg.bitrate_switch
    copy.error_state_indicator = msg.error_state_indicator
    copy.data = bytearray(msg.data)
    copy.dlc = msg.dlc
    return copy


class InProcessBus(can.BusABC):
    """One node's handle on a named in-process channel."""

    def __init__(self, channel: Any = DEFAULT_CHANNEL, *, receive_own_messages: bool = False,
                 bitrate: int | None = None, can_filters: CanFilters | None = None,
                 lockstep: bool = False, **kwargs: object) -> None:
        """``bitrate`` is recorded (``self.bitrate``), not enforced: frames take no wire time.

        ``lockstep``: frames received keep a 0.0 timestamp (simulated time) instead of
        being stamped with the time of reception, and frames between two lockstep buses
        are not copied (only the bench's ports, which neither reuse nor change a frame,
        may open a bus so).
        """
        self.channel_id = DEFAULT_CHANNEL if channel is None else channel
        self.channel_info = f"in-process channel {self.channel_id!r}"
        self.receive_own_messages = receive_own_messages
        self.bitrate = bitrate
        self.lockstep = lockstep
        self._open = True
        self._inbox = inbox = _Inbox(receive_own_messages, lockstep)
        self._queue = inbox.queue
        with _channels_lock:
            peers = _channels.setdefault(self.channel_id, [])
            peers.append(inbox)
            _refresh(peers)
        super().__init__(channel=self.channel_id, can_filters=can_filters, **kwargs)

    def _check_open(self) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue a copy of ``msg`` for every other bus on the channel (and this one's own)."""
        if not self._open:
            self._check_open()
        mine = self._inbox
        lockstep = mine.lockstep
        channel = self.channel_id
        for inbox in mine.receivers:
            if lockstep and inbox.lockstep:  # port to port in a lockstep run: as it was sent
                inbox.queue.append(msg)
            else:
                inbox.queue.append(_copy(msg, channel, inbox is not mine, inbox.lockstep))
            if inbox.waiting:
                with inbox.ready:
                    inbox.ready.notify_all()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame (filters applied), waiting up to ``timeout`` s (None: forever).

        Frames already queued are read here without python-can's generic loop
        (which gives up after one filtered-out frame when ``timeout`` is 0).
        """
        queue = self._queue
        if self._filters is None:
            if queue:
                return queue.popleft()
        else:
            while queue:
                msg = queue.popleft()
                if self._matches_filters(msg):
                    return msg
        if timeout is not None and timeout <= 0:
            if not self._open:
                self._check_open()
            return None
        return super().recv(timeout)

    def channel_idle(self) -> bool:
        """No frame waits in any bus on this channel (every frame sent has been read)."""
        return not any(inbox.queue for inbox in _channels.get(self.channel_id, ()))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        inbox = self._inbox
        queue = inbox.queue
        if queue:
            return queue.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        with inbox.ready:
            inbox.waiting += 1
            try:
                while not queue:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None, False
                    inbox.ready.wait(remaining)
                    if not self._open:  # shut down while waiting: nothing came
                        return None, False
            finally:
                inbox.waiting -= 1
        return queue.popleft(), False

    def shutdown(self) -> None:
        """Leave the channel (queued frames are dropped); safe to call twice."""
        if getattr(self, "_open", False):
            self._open = False
            inbox = self._inbox
            with _channels_lock:
                peers = _channels.get(self.channel_id, [])
                if inbox in peers:
                    peers.remove(inbox)
                if not peers:
                    _channels.pop(self.channel_id, None)
                _refresh(peers)
                inbox.receivers = ()
            inbox.queue.clear()
            with inbox.ready:
                inbox.ready.notify_all()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """The channels with a bus on them in this process."""
        with _channels_lock:
            names = list(_channels)
        return [{"interface": INTERFACE, "channel": name} for name in names]
