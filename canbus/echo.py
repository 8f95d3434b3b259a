"""The echo ledger: which frames on own IDs are this port's own frames handed back.

An interface that hands a node its own frames back (udp_multicast) makes an
echo look like any frame on an own ID. The ledger remembers every frame sent
(ID and data) with its send number; an echo takes the oldest number of its
(ID, data), so only true echoes are dropped and any other frame on an own ID
is foreign. Bounded: a frame whose echo never came is forgotten after
``LEDGER_SIZE`` later sends.
"""

from __future__ import annotations

from collections import deque

__all__ = ["LEDGER_SIZE", "EchoLedger"]

LEDGER_SIZE = 4096
"""Sent frames remembered for echo matching; older ones are forgotten."""


class EchoLedger:
    """Frames sent and not yet echoed back, bounded (the caller holds any lock)."""

    def __init__(self, size: int = LEDGER_SIZE) -> None:
        self.size = size
        self.matched = 0  # echoes recognised (and dropped by the port)
        self._pending: dict[tuple[int, bytes], deque[int]] = {}  # frame -> send numbers
        self._order: deque[tuple[int, tuple[int, bytes]]] = deque()
        self._seq = 0

    def remember(self, fid: int, data: bytes) -> None:
        """A frame was sent: its echo, if one comes, is recognised."""
        key = (fid, data)
        self._seq += 1
        seq = self._seq
        self._pending.setdefault(key, deque()).append(seq)
        order = self._order
        order.append((seq, key))
        if len(order) > self.size:
            old_seq, old_key = order.popleft()
            pending = self._pending.get(old_key)
            if pending and pending[0] == old_seq:  # its echo never came: expired
                pending.popleft()
                if not pending:
                    del self._pending[old_key]

    def take(self, fid: int, data: bytes) -> bool:
        """True if (``fid``, ``data``) is the echo of a frame sent and not yet echoed."""
        key = (fid, data)
        pending = self._pending.get(key)
        if not pending:
            return False
        pending.popleft()
        if not pending:
            del self._pending[key]
        self.matched += 1
        return True
