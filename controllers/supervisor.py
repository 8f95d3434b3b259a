"""Drive supervision: what ends a run, and the reason it gives.

A drive that sent no PDO by the compute point gets 0 V that cycle; one silent for
``silent_limit`` cycles in a row (the plant lost) ends the run. A drive without a
heartbeat for ``drive_heartbeat_timeout``, a drive in Fault and a drive EMCY end
it too (the drive's next statusword tells a genuine EMCY from a forged one).
Frames on the controller's own IDs that it did not send, and a boot-up from a
drive already running (a second producer of its IDs), end the run or refuse the
start. Each check raises :class:`StopRun` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from typing import Protocol

from skidbench.canbus import CanPort
from skidbench.canbus.port import ForeignFrame
from skidbench.controllers.frames import DriveView, FrameDispatch, Handler
from skidbench.controllers.stop import StopRun
from skidbench.dbc import NMT, NODE_NAMES, SYNC, emcy_frame_name, heartbeat_frame_name

EMCY_TEXT = {0x2310: "overcurrent", 0x4310: "motor over-temperature", 0x8130: "heartbeat lost",
             0x8250: "RPDO timeout", 0x3210: "overvoltage", 0x5000: "device hardware",
             0xFF00: "device specific"}
NMT_TEXT = {0x01: "start", 0x02: "stop", 0x80: "enter pre-operational", 0x81: "reset node",
            0x82: "reset communication"}


class _SyncClock(Protocol):
    @property
    def index(self) -> int: ...

    @property
    def time(self) -> float: ...


def emcy_text(n: int, code: int) -> str:
    """An EMCY of drive ``n`` in words."""
    return f"drive {n} sent EMCY 0x{code:04X} ({EMCY_TEXT.get(code, 'error')})"


class DriveSupervisor:
    """Watches the drives and the controller's own IDs; each check raises ``StopRun``."""

    def __init__(self, port: CanPort, drives: dict[int, DriveView], sync: _SyncClock,
                 dispatch: FrameDispatch, silent: dict[int, int], *, Ts: float,
                 silent_limit: int, heartbeat_timeout: float) -> None:
        self.port = port
        self.drives = drives
        self.sync = sync
        self.dispatch = dispatch  # its ``seq`` orders an EMCY against a statusword
        self.silent = silent  # consecutive cycles without a drive PDO (kept by the collector)
        self.Ts = Ts
        self.silent_limit = silent_limit
        self.heartbeat_timeout = heartbeat_timeout
        self.controlling = False  # True once every drive is in Operation enabled
        self.tolerated_emcy: list[str] = []  # EMCYs outside control: start-up (reset), stop
        self.emcy: dict[int, tuple[int, int, int]] = {}  # drive -> (code, seq, SYNC index)
        self.fault_seen = False  # a TPDO1 reported Fault since the last check
        self._heartbeat_floor = -math.inf  # at most every drive's last heartbeat
        self._foreign_seen = 0
        self.second_producer: str | None = None  # a boot-up from a drive already running

    # frames ------------------------------------------------------------------------
    def handlers(self) -> dict[str, Handler]:
        """The drives' heartbeat and EMCY handlers, per message name."""
        handlers: dict[str, Handler] = {}
        for n, d in self.drives.items():
            handlers[heartbeat_frame_name(n)] = partial(self._on_heartbeat, d)
            handlers[emcy_frame_name(n)] = partial(self._on_emcy, n)
        return handlers

    def _on_heartbeat(self, d: DriveView, s: Mapping[str, float]) -> None:
        d.nmt = nmt = int(s["NMT_State"])
        d.last_heartbeat = self.sync.time
        if nmt == 0:  # a boot-up
            now = self.dispatch.seq
            seq, d.boot_seq = d.boot_seq, now
            if d.boot_expected:
                d.boot_expected = False
            elif seq == now - 1:
                pass  # the same boot-up again at once: a frame received twice, not a producer
            elif d.running and self.second_producer is None:
                n = d.node
                self.second_producer = (
                    f"node {n} ({NODE_NAMES.get(n, n)}) sent a boot-up although it was running "
                    f"and not reset: a second producer of node {n}'s IDs is on this bus "
                    "(another plant on this channel, or a replayed trace), or the drive "
                    "restarted")
            d.running = True
        elif not d.boot_expected:
            d.running = True

    def _on_emcy(self, n: int, s: Mapping[str, float]) -> None:
        code = int(s["ErrorCode"])
        if code == 0:
            return
        if not self.controlling:  # before control: the enable sequence resets it
            self.tolerated_emcy.append(emcy_text(n, code))
            return
        self.emcy.setdefault(n, (code, self.dispatch.seq, self.sync.index))

    # checks ------------------------------------------------------------------------
    def check_emcy(self) -> None:
        """A drive EMCY ends the run; the drive's next statusword says whether it was real.

        The statusword of the SYNC after the EMCY shows Fault for a genuine one (an EMCY
        raised between two samples is followed by a statusword taken before it); a drive
        still in Operation enabled then did not send it.
        """
        for n, (code, seq, cycle) in self.emcy.items():
            d = self.drives[n]
            text = emcy_text(n, code)
            after = d.status_seq > seq
            if after and d.state in ("Fault", "Fault reaction active"):
                raise StopRun(text)
            if d.status_cycle > cycle:  # a statusword sampled after the EMCY: no fault
                fid = self.port.codec.frame_id(emcy_frame_name(n))
                raise StopRun(f"EMCY 0x{code:04X} ({EMCY_TEXT.get(code, 'error')}) on drive "
                              f"{n}'s ID 0x{fid:03X} while drive {n} still reports {d.state}: "
                              "a forged EMCY or an ID collision")
            if self.sync.index - cycle >= self.silent_limit:
                raise StopRun(f"{text}; no statusword from it since")

    def check_fault(self) -> None:
        """A drive in Fault ends the run (looked at when a TPDO1 reported Fault)."""
        for n, d in self.drives.items():
            if d.state == "Fault":
                raise StopRun(f"drive {n} is in Fault")
        self.fault_seen = False

    def check_silence(self) -> list[int]:
        """Drives that sent nothing this cycle (0 V for them); the plant lost: stop."""
        if not any(self.silent.values()):
            return []
        silent = [n for n, c in self.silent.items() if c]
        limit = self.silent_limit
        gone = [n for n in silent if self.silent[n] >= limit]
        if gone:
            if len(gone) == len(self.drives):
                raise StopRun(f"plant lost: no drive answered SYNC for {limit} cycles "
                              f"({limit * self.Ts * 1e3:g} ms)")
            names = ", ".join(str(n) for n in gone)
            raise StopRun(f"drive {names} stopped answering SYNC (no PDO for {limit} cycles)")
        return silent

    def check_heartbeats(self) -> None:
        """A drive without a heartbeat for ``heartbeat_timeout`` ends the run.

        ``_heartbeat_floor`` is at most every drive's last heartbeat (each only moves
        on), so a cycle within the timeout of it needs no look at each drive.
        """
        t = self.sync.time
        if t - self._heartbeat_floor <= self.heartbeat_timeout:
            return
        for n, d in self.drives.items():
            if d.last_heartbeat == -math.inf:
                d.last_heartbeat = t  # start the watch at the first control cycle
            elif t - d.last_heartbeat > self.heartbeat_timeout:
                raise StopRun(f"drive {n} heartbeat lost (none for "
                              f"{t - d.last_heartbeat:.3f} s)")
        self._heartbeat_floor = min(d.last_heartbeat for d in self.drives.values())

    # the controller's own IDs --------------------------------------------------------
    def foreign_reason(self, ff: ForeignFrame) -> str:
        """A frame on the controller's own IDs it did not send, in words."""
        port = self.port
        count = port.stats.foreign.get(ff.frame_id, 0)
        ident = f"0x{ff.frame_id:03X}"
        many = f" ({count} seen)" if count > 1 else ""
        sig = ff.signals or {}
        if ff.name == NMT and sig:
            node = int(sig["NMT_Node"])
            cmd = int(sig["NMT_Command"])
            what = NMT_TEXT.get(cmd, f"command 0x{cmd:02X}")
            target = "all nodes" if node == 0 else f"node {node}"
            return (f"NMT {what} for {target} on the controller's own ID {ident}, not sent by "
                    f"this controller: another NMT master or a forged frame{many}")
        if ff.name == SYNC:
            return (f"SYNC on the controller's own ID {ident} from another node: another "
                    f"controller is producing SYNC on this bus, or a forged frame{many}")
        label = ff.name or "frame"
        return (f"{label} on the controller's own ID {ident}, not sent by this controller: "
                f"an ID collision (another controller?) or a forged frame{many}")

    def check_foreign(self, starting: bool = False) -> None:
        """Stop (or refuse to start) on frames on own IDs this controller did not send,
        and on a second producer of a drive's node ID (a boot-up from a drive running)."""
        if self.second_producer is not None:
            raise StopRun(("refusing to start: " if starting else "") + self.second_producer)
        total = self.port.foreign_total
        if total == self._foreign_seen:
            return
        self._foreign_seen = total
        ff = self.port.foreign_frames[-1]
        reason = self.foreign_reason(ff)
        if starting:
            reason = f"refusing to start: {reason}"
        raise StopRun(reason)
