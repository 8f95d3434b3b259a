"""SYNC production, in the two time models, and the controller's own heartbeat.

``lockstep``: SYNC k is sent from the event loop when the cycle starts; its time
is k Ts (simulated). ``realtime``: a dedicated thread (:class:`SyncClock`) sends
SYNC on absolute wall-clock deadlines and wakes the event loop; time is wall
seconds since the start. Either way the controller's heartbeat goes out with the
first SYNC at or after it is due.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

from skidbench.canbus import CanPort
from skidbench.controllers.realtime import SyncClock
from skidbench.controllers.stop import StopRun
from skidbench.dbc import CONTROLLER_NODE, SYNC, heartbeat_frame_name

NMT_OPERATIONAL = 0x05
"""The controller's heartbeat state."""


class SyncProducer:
    """The SYNC index and clock of a run; sends SYNC and the controller heartbeat."""

    def __init__(self, port: CanPort, Ts: float, *, lockstep: bool, heartbeat_period: float,
                 spin: float, fifo: bool) -> None:
        self.port = port
        self.Ts = Ts
        self.lockstep = lockstep
        self.heartbeat_period = heartbeat_period
        self.spin = spin
        self.fifo = fifo
        self.index = 0  # SYNCs sent so far (the next one's index)
        self.sent = 0  # SYNC frames actually sent (real time may skip indices)
        self.t0_wall = 0.0
        self.deadline = 0.0  # real time: monotonic deadline of the current SYNC
        self._counter = 0
        self._next_heartbeat = 0.0
        self._heartbeat_name = heartbeat_frame_name(CONTROLLER_NODE)
        self._clock: SyncClock | None = None
        self._event: asyncio.Event | None = None
        self._latest: tuple[int, float, int] = (-1, 0.0, 0)  # SYNC index, frame time, sent
        self._thread_syncs = 0

    @property
    def time(self) -> float:
        """Time of the current SYNC: k Ts in lockstep, wall seconds since start otherwise."""
        if self.lockstep:
            return self.index * self.Ts
        return time.monotonic() - self.t0_wall

    def _next_counter(self) -> int:
        self._counter = self._counter % 240 + 1
        return self._counter

    def send(self) -> None:
        """Send the next SYNC from the event loop (lockstep; the safe stop)."""
        self.port.start_cycle(self.index * self.Ts)
        self.port.send(SYNC, {"SYNC_Counter": self._next_counter()})
        self.index += 1
        self.sent += 1
        self.heartbeat_when_due()

    def heartbeat_when_due(self) -> None:
        """The controller's heartbeat, every ``heartbeat_period`` of SYNC time."""
        t = self.time
        if t + 1e-9 >= self._next_heartbeat:
            self.port.send(self._heartbeat_name, {"NMT_State": NMT_OPERATIONAL})
            self._next_heartbeat = t + self.heartbeat_period

    # the real-time SYNC thread -----------------------------------------------------
    def _thread_sync(self, k: int) -> float:
        """In the timing thread: send SYNC k."""
        t = self.port.send(SYNC, {"SYNC_Counter": self._next_counter()})
        self._thread_syncs += 1
        return t

    def start_clock(self) -> dict[str, object]:
        """Start the timing thread (real time); what it got (priority, spin)."""
        loop = asyncio.get_running_loop()
        self._event = asyncio.Event()

        def arrived(k: int, t_frame: float, sent: int) -> None:
            self._latest = (k, t_frame, sent)
            assert self._event is not None
            self._event.set()

        def on_sync(k: int, t_frame: float) -> None:  # in the thread
            with contextlib.suppress(RuntimeError):  # the loop closed
                loop.call_soon_threadsafe(arrived, k, t_frame, self._thread_syncs)

        self.port.make_threadsafe()
        self._clock = SyncClock(self.Ts, self._thread_sync, on_sync, spin=self.spin,
                                fifo=self.fifo)
        # the first deadline still ahead: start-up time before it is no missed cycle
        first = math.floor((time.monotonic() - self.t0_wall) / self.Ts) + 1
        self._clock.start(self.t0_wall, max(self.index, first))
        return self._clock.setup.as_dict()

    def stop_clock(self) -> SyncClock | None:
        """Stop the timing thread; the stopped clock (its timing), None if none ran."""
        clock, self._clock = self._clock, None
        if clock is None:
            return None
        clock.stop()
        self.sent = self._thread_syncs
        return clock

    async def next_realtime(self) -> tuple[int, float]:
        """Wait for the timing thread's next SYNC: (SYNC indices skipped, its frame time)."""
        assert self._event is not None and self._clock is not None
        await self._event.wait()
        self._event.clear()
        k, t_frame, sent = self._latest
        if k < 0:
            raise StopRun(f"SYNC timing thread stopped: {self._clock.error}")
        skipped = k - self.index
        self.index = k + 1
        self.sent = sent
        self.deadline = self.t0_wall + k * self.Ts
        self.heartbeat_when_due()
        return skipped, t_frame

    @property
    def clock_running(self) -> bool:
        """The real-time timing thread was started (and not stopped)."""
        return self._clock is not None
