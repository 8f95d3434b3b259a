"""Start-up: the drives from boot-up to Operation enabled, never on someone else's motion.

Listen for the drives' boot-up or heartbeat (``reset_world``: send the bench-only
BENCH_RESET first and wait for the new world's boot-ups); configure them over SDO
while Pre-operational (:mod:`skidbench.controllers.canopen_master`; ``configure=False``
skips it); NMT start; then walk every drive through the CiA 402 enable sequence
in time. Another controller on the bus refuses the start; a robot found moving
is held (0 V, power stages off) until it is at rest (at most ``rest_timeout`` s).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

from skidbench.canbus import CanPort, Frame
from skidbench.controllers.canopen_master import ConfigurationError, configure_drives
from skidbench.controllers.cia402_master import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    NMT_START,
    next_controlword,
)
from skidbench.controllers.frames import DriveView, FrameDispatch, SensorBuffer
from skidbench.controllers.stop import StopRun
from skidbench.controllers.supervisor import DriveSupervisor
from skidbench.controllers.sync_producer import SyncProducer
from skidbench.dbc import BENCH_RESET, NMT, heartbeat_frame_name

if TYPE_CHECKING:
    from skidbench.controllers.node import NodeConfig, Outcome

REST_OMEGA = 0.05
"""rad/s: a wheel slower than this is at rest (13 encoder increments per 5 ms period)."""
REST_SPEED = 0.01
"""m/s and rad/s: platform speed and yaw rate below which the robot is at rest."""


class StartupSequence:
    """Boot-up, SDO configuration, NMT start and the CiA 402 enable sequence of a run."""

    def __init__(self, port: CanPort, cfg: NodeConfig, drives: dict[int, DriveView],
                 sync: SyncProducer, frames: FrameDispatch, supervisor: DriveSupervisor,
                 sensors: SensorBuffer, outcome: Outcome, *,
                 next_cycle: Callable[[], Awaitable[None]],
                 collect: Callable[[], Awaitable[None]],
                 send_rpdos: Callable[[dict[int, int], dict[int, float]], None]) -> None:
        self.port = port
        self.cfg = cfg
        self.drives = drives
        self.sync = sync
        self.frames = frames
        self.supervisor = supervisor
        self.sensors = sensors
        self.outcome = outcome
        self.lockstep = cfg.mode == "lockstep"
        self.next_cycle = next_cycle  # the node's cycle: SYNC out (and in), then collect
        self.collect = collect
        self.send_rpdos = send_rpdos
        self._last_cw = dict.fromkeys(cfg.drives, -1)

    async def _await_boot(self) -> None:
        """Listen until every drive has sent a boot-up or heartbeat (at most boot_wait).

        With ``reset_world``: send BENCH_RESET first and wait for the boot-ups of the
        new world. Frames on the controller's own IDs meanwhile refuse the start.
        """
        self.port.start_cycle(self.sync.time)
        wait = self.cfg.boot_wait
        if self.cfg.reset_world:
            if BENCH_RESET not in {m.name for m in self.port.codec.db.messages}:
                raise StopRun(f"resetting the emulated world needs the bench-only frame "
                              f"{BENCH_RESET} in the DBC")
            f = self.port.recv_nowait()  # what came before the reset: the old world's
            while f is not None:
                self._handle_quietly(f)
                f = self.port.recv_nowait()
            for d in self.drives.values():  # one boot-up each is due now, and only one
                d.boot_expected = True
            self.port.send(BENCH_RESET, {"ResetCommand": 1})
            wait *= 3
        deadline = time.monotonic() + wait
        hb = {heartbeat_frame_name(n) for n in self.drives}
        heard: set[str] = set()
        while not hb <= heard:
            f = await self.port.recv(max(deadline - time.monotonic(), 0.0))
            if f is None:
                break
            if not self.cfg.reset_world or int(f.signals.get("NMT_State", -1)) == 0:
                heard.add(f.name)
            self._handle_quietly(f)
        self.supervisor.check_foreign(starting=True)

    def _handle_quietly(self, f: Frame) -> None:
        with contextlib.suppress(StopRun):  # a stale EMCY before NMT start is no reason
            self.frames.handle(f)

    async def _configure(self) -> None:
        """SDO configuration of every drive before NMT start (StopRun naming the drive)."""
        self.port.start_cycle(self.sync.time)
        cfg = self.cfg
        try:
            await configure_drives(
                self.port, cfg.drives, consumer_time=cfg.drive_consumer_time,
                rpdo_timeout=cfg.drive_rpdo_timeout_periods * cfg.Ts, timeout=cfg.sdo_timeout,
                on_frame=self._handle_quietly, identities=self.outcome.identities)
        except ConfigurationError as exc:
            # two plants answering: say so, not the SDO
            self.supervisor.check_foreign(starting=True)
            raise StopRun(str(exc)) from None
        self.outcome.configured = True

    def _at_rest(self) -> tuple[bool, str]:
        """Whether the robot stands still (wheels, and the reference velocity if any)."""
        fastest = max(abs(d.omega) for d in self.drives.values())
        speed = None
        ref_vel = self.sensors.ref_vel
        if ref_vel is not None:
            vx, vy, om = ref_vel
            speed = math.hypot(vx, vy)
            if speed >= REST_SPEED or abs(om) >= REST_SPEED:
                return False, f"wheels up to {fastest:.2f} rad/s, platform {speed:.2f} m/s"
        if fastest >= REST_OMEGA:
            return False, f"wheels up to {fastest:.2f} rad/s"
        return True, ""

    def _holding_controlwords(self, states: dict[int, str]) -> dict[int, int]:
        """Controlwords that keep every drive's power stage off (faults reset on an edge)."""
        cws = {}
        for n, s in states.items():
            cw = CW_FAULT_RESET if s == "Fault" else CW_DISABLE_VOLTAGE
            if cw == CW_FAULT_RESET and self._last_cw[n] == CW_FAULT_RESET:
                cw = CW_DISABLE_VOLTAGE
            cws[n] = cw
        self._last_cw.update(cws)
        return cws

    async def run(self) -> None:
        """(Configure,) NMT start, then walk every drive to Operation enabled in time.

        A robot found moving is held (0 V, power stages off) until it is at rest.
        """
        await self._await_boot()
        if self.cfg.configure:
            await self._configure()
        self.port.start_cycle(self.sync.time)
        self.port.send(NMT, {"NMT_Command": NMT_START, "NMT_Node": 0})
        start = self.sync.time
        wall_start = time.monotonic()
        moving_since: float | None = None
        moving_cycles = 0
        while True:
            await self.next_cycle()
            await self.collect()
            states = {n: d.state for n, d in self.drives.items()}
            if all(d.seen_pdo for d in self.drives.values()):
                resting, how = self._at_rest()
                if not resting:
                    if moving_since is None:
                        moving_since = self.sync.time
                    moving_cycles += 1
                    if self.sync.time - moving_since > self.cfg.rest_timeout:
                        raise StopRun(
                            f"refusing to start: the robot is moving ({how}) and did not come "
                            f"to rest within {self.cfg.rest_timeout:g} s (another session's "
                            "motion?)")
                    self.send_rpdos(self._holding_controlwords(states), {})
                    start = self.sync.time  # the enable timeout counts from rest
                    continue
                # one sample can span the pause since a drive's last SYNC: motion is two
                if moving_cycles > 1 and moving_since is not None:
                    self.outcome.notes.append(
                        f"the robot was moving at start (another session's motion?): held "
                        f"with 0 V until it stood still, {self.sync.time - moving_since:.2f} s")
                moving_since = None
                moving_cycles = 0
            if all(s == "Operation enabled" for s in states.values()):
                return
            never = [n for n, d in self.drives.items() if not d.seen_pdo]
            others_ready = all(d.state == "Operation enabled"
                               for d in self.drives.values() if d.seen_pdo)
            no_answer = (self.lockstep and never and others_ready
                         and time.monotonic() - wall_start > self.cfg.frame_timeout)
            if no_answer or self.sync.time - start > self.cfg.enable_timeout:
                bad = [f"drive {n} ({'no PDO' if not self.drives[n].seen_pdo else s})"
                       for n, s in states.items() if s != "Operation enabled"]
                hint = ""
                if len(never) == len(self.drives):
                    hint = " (is the emulated robot or the robot on this bus?)"
                raise StopRun(f"{', '.join(bad)} did not reach Operation enabled within "
                              f"{self.cfg.enable_timeout:g} s{hint}")
            cws = {}
            for n, s in states.items():
                cw = next_controlword(s)
                cw = CW_ENABLE_OPERATION if cw is None else cw
                if cw == CW_FAULT_RESET and self._last_cw[n] == CW_FAULT_RESET:
                    cw = CW_DISABLE_VOLTAGE  # bit 7 low first: the reset acts on its edge
                cws[n] = cw
            self._last_cw.update(cws)
            self.send_rpdos(cws, {})
