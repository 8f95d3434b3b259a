"""A cycle's frames: what it waits for, how long, and what it went without.

Two strategies, one per time model. :class:`LockstepCollector` waits (wall
``frame_timeout`` at most) for every frame it expects: the PDOs of each drive
that answered last cycle (a drive silent last cycle is not waited for again) and
the frames learned to come every cycle. :class:`RealtimeCollector` waits for
every drive's PDOs and the learned frames until all are in or the compute point
(``collect_fraction`` of Ts after SYNC) has come; frames received by then count,
all of them (a held loop gets a node's whole answer at once); a loop that came
after the last moment to collect still waits ``MIN_COLLECT``. Drive PDOs missing
at the compute point are counted (``missing_frames``), those that come before
the next SYNC are ``late_frames``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Protocol

from skidbench.canbus import CanPort, Frame
from skidbench.controllers.frames import FrameDispatch
from skidbench.dbc import IMU_ACCEL, IMU_GYRO, REF_POSE, REF_VELOCITY

MIN_COLLECT = 0.2
"""Real time: part of Ts a cycle still collects when its loop came after the compute point."""
SEND_MARGIN = 0.1
"""Real time: part of Ts kept before the next SYNC for computing and sending the commands."""

_EVERY_CYCLE = frozenset({IMU_ACCEL, IMU_GYRO, REF_POSE, REF_VELOCITY})
"""Frames sent every control period: awaited each cycle once they have come."""


class _Timing(Protocol):
    """The counters of ``node.Timing`` a collector keeps."""

    drive_pdos_due: int
    missing_frames: int
    late_frames: int


class Collector:
    """What both strategies share: the frames of this cycle, silence counters."""

    def __init__(self, port: CanPort, dispatch: FrameDispatch,
                 drive_pdos: dict[int, tuple[str, str]], timing: _Timing) -> None:
        self.port = port
        self.dispatch = dispatch
        self.drive_pdo_names = drive_pdos  # drive -> (TPDO1, TPDO2), in cfg.drives order
        self.timing = timing
        self.seen: set[str] = set()  # names of the frames of this cycle
        self.missing: set[str] = set()  # drive PDOs missing at the last compute point
        self.silent = dict.fromkeys(drive_pdos, 0)  # consecutive cycles without a drive PDO
        self._drive_pdos = {name for names in drive_pdos.values() for name in names}
        self._expected: frozenset[str] = frozenset()
        self._wanted_cache: dict[tuple[tuple[bool, ...], frozenset[str]], frozenset[str]] = {}
        self._all_live = (True,) * len(drive_pdos)
        self._live = self._all_live  # per drive: silent last cycle? (``wanted_now``)

    def wanted(self) -> set[str]:
        """The frames this cycle waits for."""
        raise NotImplementedError

    def wanted_now(self) -> frozenset[str]:
        """This cycle's awaited frames (``wanted``), cached per live drives and expected set.

        ``_live`` is ``silent`` as live flags, kept by ``count_cycle``.
        """
        key = (self._live, self._expected)
        wanted = self._wanted_cache.get(key)
        if wanted is None:
            wanted = self._wanted_cache[key] = frozenset(self.wanted())
        return wanted

    async def collect(self) -> None:
        """Gather this cycle's frames: all due ones, or until the wait ends."""
        raise NotImplementedError

    def take(self, f: Frame) -> None:
        """Handle a frame of this cycle."""
        self.dispatch.handle(f)
        self.seen.add(f.name)

    def queued(self) -> Iterator[Frame]:
        """Every frame already received (frames on own IDs are counted by the port)."""
        port = self.port
        while True:
            before = port.foreign_total
            f = port.recv_nowait()
            if f is None:
                if port.foreign_total == before:
                    return
                continue
            yield f

    def drain(self) -> None:
        """Take every frame already received (the port counts those on own IDs).

        ``take`` for each frame of ``queued``, in one loop: every frame of a
        lockstep cycle passes here (tests hold the two equal).
        """
        port, dispatch = self.port, self.dispatch
        recv, handlers, seen_add = port.recv_nowait, dispatch.handlers, self.seen.add
        foreign = port.foreign_total
        while True:
            f = recv()
            if f is None:
                if port.foreign_total == foreign:
                    return
                foreign = port.foreign_total  # a frame on an own ID: the rest still counts
                continue
            dispatch.seq += 1
            name = f.name
            seen_add(name)
            on_frame = handlers.get(name)
            if on_frame is not None:
                on_frame(f.signals)

    def count_cycle(self, controlling: bool) -> None:
        """After collecting: missing drive PDOs, silence counters, the frames expected next."""
        seen = self.seen
        self.missing = set()
        if self._drive_pdos <= seen:  # every drive answered: the normal case
            if controlling:
                self.timing.drive_pdos_due += len(self._drive_pdos)
            if any(self.silent.values()):
                self.silent.update(dict.fromkeys(self.silent, 0))
                self._live = self._all_live
        else:
            missing = self._drive_pdos - seen
            if controlling:
                timing = self.timing
                timing.drive_pdos_due += len(self._drive_pdos)
                timing.missing_frames += len(missing)
                self.missing = missing
            for n, (t1, t2) in self.drive_pdo_names.items():
                silent = t1 not in seen and t2 not in seen
                self.silent[n] = self.silent[n] + 1 if silent else 0
            self._live = tuple([c == 0 for c in self.silent.values()])
        # frames that come every cycle are expected from now on (learned, 5 ms frames)
        self._expected = _EVERY_CYCLE if seen >= _EVERY_CYCLE else frozenset(seen & _EVERY_CYCLE)


class LockstepCollector(Collector):
    """Waits for every frame expected (wall ``frame_timeout`` at most)."""

    def __init__(self, port: CanPort, dispatch: FrameDispatch,
                 drive_pdos: dict[int, tuple[str, str]], timing: _Timing, *,
                 frame_timeout: float) -> None:
        super().__init__(port, dispatch, drive_pdos, timing)
        self.frame_timeout = frame_timeout

    def wanted(self) -> set[str]:
        """A drive that stayed silent last cycle is not waited for again."""
        live = [n for n in self.drive_pdo_names if self.silent[n] == 0]
        wanted = {name for n in live for name in self.drive_pdo_names[n]}
        return wanted | self._expected

    async def collect(self) -> None:
        """Wait for a frame, then take everything queued, until all wanted are in.

        The other node answers a SYNC in one go: after the first frame the rest of
        the answer is taken in one pass (as the frame-by-frame wait and a drain did).
        """
        wanted = self.wanted_now()
        deadline = time.monotonic() + self.frame_timeout
        seen, port = self.seen, self.port
        while not wanted <= seen:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            f = await port.recv(remaining)  # at once when a frame is queued already
            if f is None:  # the wait ended, or a frame on an own ID came
                break
            self.take(f)
            foreign = port.foreign_total
            self.drain()
            if port.foreign_total != foreign or wanted <= seen:  # act on an own ID at once
                return
        self.drain()


class RealtimeCollector(Collector):
    """Waits for the due frames until the compute point; counts the late ones."""

    def __init__(self, port: CanPort, dispatch: FrameDispatch,
                 drive_pdos: dict[int, tuple[str, str]], timing: _Timing, *,
                 Ts: float, collect_fraction: float) -> None:
        super().__init__(port, dispatch, drive_pdos, timing)
        self.Ts = Ts
        self.collect_fraction = collect_fraction
        self.sync_deadline = 0.0  # monotonic deadline of the current SYNC

    def wanted(self) -> set[str]:
        """Every drive's PDOs (a drive that missed a cycle is waited for again)."""
        return set(self._drive_pdos) | self._expected

    async def collect(self) -> None:
        """Take frames until all due ones are in or the compute point has come."""
        wanted = self.wanted_now()
        now = time.monotonic()
        Ts = self.Ts  # the compute point; a loop that came late still gives frames a chance
        deadline = self.sync_deadline + self.collect_fraction * Ts
        deadline = max(deadline, min(now + MIN_COLLECT * Ts,
                                     self.sync_deadline + (1 - SEND_MARGIN) * Ts))
        if deadline <= now:  # came after that too: a node held with it still answers
            deadline = now + MIN_COLLECT * Ts
        seen, port = self.seen, self.port
        while not wanted <= seen:
            if time.monotonic() >= deadline:
                break
            foreign = port.foreign_total
            f = port.recv_nowait()  # what is queued already: no coroutine, no loop round
            if f is None and port.foreign_total == foreign:
                f = await port.recv(deadline - time.monotonic())
            if f is None:  # the wait ended, or a frame on an own ID came: act on it now
                break
            self.take(f)
        if not wanted <= seen:
            # what came while the loop was held came at once (a node sends its answer in
            # one go); all of it is in when the cycle computes, not just the first
            self.drain()

    def begin_cycle(self, t_sync: float, sync_deadline: float, controlling: bool) -> None:
        """Frames queued when SYNC k is handled: cycle k-1's late ones, or k's."""
        self.sync_deadline = sync_deadline
        self.seen = set()
        pending = self.missing
        late = 0
        for f in self.queued():
            if f.timestamp is not None and f.timestamp < t_sync:
                if f.name in pending:
                    pending.discard(f.name)
                    late += 1
                self.dispatch.handle(f)  # a value from the last cycle, used from now on
            else:
                self.take(f)
        if controlling:
            self.timing.late_frames += late
        self.missing = set()
