"""What a port counts of the frames it could not hand over as data (bounded).

Every frame taken from the bus is counted once: as odd (not a classic 11-bit
data frame), unknown ID, undecodable, foreign (an own ID, not sent here) or
decoded (the codec dispatch counts those per message). Malformed frames are
counted per (ID, reason) up to ``MALFORMED_KEYS`` pairs, then under
``OTHER_IDS``: a flood of random 29-bit IDs keeps the port's memory flat.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass

import can

__all__ = ["MALFORMED_KEYS", "OTHER_IDS", "UNREADABLE", "ForeignFrame", "FrameAccounting"]

UNREADABLE = -1
"""The ID under which datagrams the interface could not read at all are counted."""
OTHER_IDS = -2
"""The ID under which malformed frames are counted once MALFORMED_KEYS (ID, reason) pairs
are held."""
MALFORMED_KEYS = 1024
"""(ID, reason) pairs of malformed frames counted one by one; later new pairs go to
OTHER_IDS (every frame still counted)."""
FOREIGN_KEPT = 64
"""The latest foreign frames kept for the node to act on."""

_log = logging.getLogger("skidbench.canbus.port")


@dataclass(frozen=True)
class ForeignFrame:
    """A frame on one of this node's own IDs that this node did not send."""

    frame_id: int
    name: str | None  # the DBC message of that ID
    data: bytes
    timestamp: float
    signals: Mapping[str, float] | None  # decoded, when the data decodes


class FrameAccounting:
    """Counters of odd, unknown, undecodable, short, malformed and foreign frames."""

    def __init__(self) -> None:
        self.odd = 0  # not classic data frames
        self.unknown = 0
        self.undecodable = 0  # short ones included
        self.foreign: Counter[int] = Counter()
        self.foreign_frames: deque[ForeignFrame] = deque(maxlen=FOREIGN_KEPT)
        self.foreign_total = 0
        self.malformed: Counter[tuple[int, str]] = Counter()
        self.short: dict[int, int] = {}

    @property
    def received(self) -> int:
        """Frames counted here (the decoded ones are counted per message elsewhere)."""
        return self.odd + self.unknown + self.undecodable + self.foreign_total

    def count_malformed(self, fid: int, reason: str) -> None:
        """One malformed frame, per (ID, reason) up to MALFORMED_KEYS pairs, then OTHER_IDS."""
        key = (fid, reason)
        counts = self.malformed
        if key not in counts and len(counts) >= MALFORMED_KEYS:
            key = (OTHER_IDS, reason)
        counts[key] += 1

    def count_unreadable(self, exc: can.CanError) -> None:
        """A datagram the interface could not read (not a frame: never traced)."""
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        self.count_malformed(UNREADABLE, f"unreadable: {reason}")

    def count_odd(self, fid: int, reason: str) -> None:
        """A frame that is not a classic 11-bit data frame."""
        self.odd += 1
        self.count_malformed(fid, reason)

    def count_unknown(self, fid: int) -> None:
        """A classic data frame of an ID the DBC lacks."""
        self.unknown += 1
        self.count_malformed(fid, "unknown ID")

    def count_foreign(self, fid: int, name: str, data: bytes, ts: float,
                      signals: Mapping[str, float] | None) -> None:
        """A frame on an own ID this node did not send: counted and kept for the node."""
        self.foreign[fid] += 1
        self.foreign_total += 1
        self.foreign_frames.append(ForeignFrame(fid, name or None, data, ts, signals))

    def count_undecodable(self, fid: int, name: str, length: int, need: int) -> None:
        """A frame its message cannot be decoded from; short ones per ID, logged once.

        One log line per port, for the first short frame (a babbling node must not
        flood the log); every one is counted in ``short``.
        """
        self.undecodable += 1
        if length >= need:
            self.count_malformed(fid, "undecodable data")
            return
        self.count_malformed(fid, "short data")
        if not self.short:
            _log.warning("frame 0x%03X (%s) has %d data bytes, the DBC's message needs %d: "
                         "dropped; short frames are counted per ID in the run's bus "
                         "statistics (short_frames)", fid, name, length, need)
        self.short[fid] = self.short.get(fid, 0) + 1
