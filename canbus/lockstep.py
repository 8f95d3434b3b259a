"""The lockstep wire clock of one port: simulated time that looks like a real bus.

The n-th SYNC a port sends or receives is at n·``cycle_period``; every frame
starts when the previous one left the wire (its worst-case stuffed bits at the
bus's bitrate), never before the current SYNC. One clock per port: sending,
receiving and the frames the port cannot decode all take their time stamp here.
"""

from __future__ import annotations

__all__ = ["LockstepClock"]


class LockstepClock:
    """Simulated time of one port's frames (lockstep): SYNC cycles and wire occupancy."""

    __slots__ = ("cycle_period", "cycle_start", "free", "syncs")

    def __init__(self, cycle_period: float | None = None) -> None:
        """``cycle_period``: the SYNC period (s); None: only ``start_cycle`` sets the cycle."""
        self.cycle_period = cycle_period
        self.cycle_start = 0.0  # start of the current SYNC cycle
        self.free = 0.0  # when the wire is free again
        self.syncs = 0  # SYNCs seen

    def start_cycle(self, t: float) -> None:
        """The current SYNC cycle starts at ``t`` (the node's own count of cycles)."""
        self.cycle_start = t

    def sync(self) -> None:
        """A SYNC is on the wire: the next cycle starts (when the period is known)."""
        if self.cycle_period is not None:
            self.cycle_start = self.syncs * self.cycle_period
            self.syncs += 1

    def now(self) -> float:
        """When the next frame would start on the wire."""
        free = self.free
        return free if free > self.cycle_start else self.cycle_start

    def occupy(self, wire: float) -> float:
        """A frame of ``wire`` seconds goes on the wire: its start time."""
        free = self.free
        ts = free if free > self.cycle_start else self.cycle_start
        self.free = ts + wire
        return ts
