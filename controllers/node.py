"""The controller node: what runs on the robot.

asyncio + python-can through :class:`skidbench.canbus.port.CanPort`. The node is the
composition of one object per job, and ``_control`` is the cycle that ties them:

- :class:`~skidbench.controllers.startup.StartupSequence`: boot-up (``reset_world``:
  BENCH_RESET first), SDO configuration, NMT start, the CiA 402 enable sequence,
  never on someone else's motion;
- :class:`~skidbench.controllers.sync_producer.SyncProducer`: SYNC in the two time models
  (``lockstep``: simulated k Ts, sent from the event loop; ``realtime``: a timing
  thread on wall-clock deadlines) and the controller's heartbeat;
- :class:`~skidbench.controllers.collector.LockstepCollector` or
  :class:`~skidbench.controllers.collector.RealtimeCollector`: which frames a cycle waits
  for and how long; late and missing drive PDOs, silence counters;
- :class:`~skidbench.controllers.frames.FrameDispatch` (one handler lookup a frame), the
  :class:`~skidbench.controllers.frames.DriveView` of each drive and the
  :class:`~skidbench.controllers.frames.SensorBuffer` (one ``SensorSample`` a cycle);
- :class:`~skidbench.controllers.supervisor.DriveSupervisor`: heartbeats, silence, Fault,
  EMCY, frames on the controller's own IDs -> the reason the run stops;
- :class:`~skidbench.controllers.control_log.ControlLog`: one log row a cycle.

Each cycle: SYNC out, collect, supervise, sample, estimate, wheel law, RPDOs
(0 V for a drive that sent nothing this cycle: no wheel is driven on held
data), log. On finish, Ctrl-C or any fault it stops safely: zero voltage,
disable, NMT pre-operational, and reports why (:class:`Outcome`).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can
from skidbench.canbus import CanPort
from skidbench.controllers.canopen_master import DriveIdentity
from skidbench.controllers.cia402_master import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    NMT_PRE_OPERATIONAL,
)
from skidbench.controllers.collector import LockstepCollector, RealtimeCollector
from skidbench.controllers.config import TimeMode
from skidbench.controllers.control_log import (
    CONTROL_LOG_COLUMNS as CONTROL_LOG_COLUMNS,  # re-exported
)
from skidbench.controllers.control_log import ControlLog
from skidbench.controllers.estimator import Estimator
from skidbench.controllers.frames import DriveView, FrameDispatch, SensorBuffer, drive_pdo_handlers
from skidbench.controllers.realtime import SPIN_S
from skidbench.controllers.startup import StartupSequence
from skidbench.controllers.stop import StopRun
from skidbench.controllers.supervisor import DriveSupervisor
from skidbench.controllers.sync_producer import SyncProducer
from skidbench.controllers.trajectory import DesiredTrajectory
from skidbench.controllers.wheel_law import WheelController
from skidbench.dbc import (
    CONTROLLER_NODE,
    CTRL_DESIRED,
    CTRL_ESTIMATE,
    NMT,
    SYNC,
    drive_frame_name,
    heartbeat_frame_name,
)

START_POSE_TOLERANCE = 0.05
"""m and rad: a robot further than this from the path's start is reported (a note)."""
DEGRADED_FRACTION = 0.01
"""Late or missing drive PDOs above this share of those due mark a run degraded."""


@dataclass(frozen=True)
class NodeConfig:
    """Controller-node settings (seconds; lockstep timeouts are wall-clock)."""

    Ts: float = 0.005
    mode: TimeMode = "lockstep"
    drives: tuple[int, ...] = (1, 2, 3, 4)
    gear_ratio: float = 81.4
    enable_timeout: float = 1.0  # s of SYNC time for the CiA 402 enable sequence
    frame_timeout: float = 2.0  # lockstep: wall s to wait for a cycle's drive frames
    heartbeat_period: float = 0.1
    drive_heartbeat_timeout: float = 0.5  # s of SYNC time without a drive heartbeat
    collect_fraction: float = 0.6  # realtime: the compute point, part of Ts after SYNC
    boot_wait: float = 0.3  # wall s to listen for the drives' boot-up/heartbeat first
    use_reference_velocity: bool = True
    silent_limit: int = 3  # cycles in a row without a drive's PDOs that end the run
    reset_world: bool = False  # send the bench-only BENCH_RESET before starting
    rest_timeout: float = 10.0  # s of SYNC time a moving robot may take to come to rest
    sync_spin: float = SPIN_S  # realtime: the timing thread's spin before each deadline
    sync_fifo: bool = True  # realtime: ask SCHED_FIFO for the timing thread
    configure: bool = True  # SDO start-up configuration (False: drives configured elsewhere)
    sdo_timeout: float = 0.5  # wall s to wait for each SDO answer
    drive_consumer_time: float = 0.5  # s the drives may go without our heartbeat (0x1016:1)
    drive_rpdo_timeout_periods: int = 10  # control periods without RPDO (0x1400:5 = n Ts)


@dataclass
class Timing:
    """Real-time bookkeeping (seconds; frame counts are drive PDOs unless said)."""

    sync_jitter: list[float] = field(default_factory=list)  # actual - deadline
    sync_period: list[float] = field(default_factory=list)  # between SYNCs
    missed_cycles: int = 0  # SYNC deadlines skipped (the timing thread ran a period late)
    overruns: int = 0  # cycles not computed: the previous one was still running at SYNC
    drive_pdos_due: int = 0  # TPDO1 + TPDO2 of every drive, every control cycle
    missing_frames: int = 0  # due drive PDOs not in by the compute point (late + lost)
    late_frames: int = 0  # of those, the ones that came before the next SYNC
    zeroed_commands: int = 0  # drive commands set to 0 V: the drive sent nothing that cycle
    clock: dict[str, object] = field(default_factory=dict)  # what the timing thread got

    @property
    def lost_frames(self) -> int:
        """Due drive PDOs that never came (not even late)."""
        return self.missing_frames - self.late_frames

    @property
    def missing_fraction(self) -> float:
        """Share of the due drive PDOs the controller computed without (NaN: none due)."""
        return self.missing_frames / self.drive_pdos_due if self.drive_pdos_due else math.nan

    @property
    def degraded(self) -> bool:
        """Late or missing drive PDOs above 1 % of those due."""
        return bool(self.drive_pdos_due) and self.missing_fraction > DEGRADED_FRACTION


@dataclass
class Outcome:
    """How a run ended."""

    exit_code: int = 0
    reason: str = "finished"
    cycles: int = 0
    timing: Timing = field(default_factory=Timing)
    configured: bool = False  # the drives were configured over SDO at start-up
    identities: dict[int, DriveIdentity] = field(default_factory=dict)  # 0x1018 per drive
    notes: list[str] = field(default_factory=list)  # what the user should know (one line each)
    error: str | None = None  # an unexpected exception ended the run (a defect, not a fault)

    @property
    def complete(self) -> bool:
        """The manoeuvre ran to its end."""
        return self.exit_code == 0


class ControllerNode:
    """Drives one manoeuvre over CAN with controller A, B, C or D."""

    def __init__(self, port: CanPort, law: WheelController, trajectory: DesiredTrajectory,
                 estimator: Estimator, cfg: NodeConfig, *, n_cycles: int,
                 record: Callable[[list[float]], None] | None = None,
                 on_cycle: Callable[[int, int], None] | None = None) -> None:
        self.port = port
        self.law = law
        self.trajectory = trajectory
        self.estimator = estimator
        self.cfg = cfg
        self.n_cycles = n_cycles
        self.on_cycle = on_cycle
        self.lockstep = cfg.mode == "lockstep"
        self.outcome = Outcome()
        self.drives = {n: DriveView(n) for n in cfg.drives}
        self.sync = SyncProducer(port, cfg.Ts, lockstep=self.lockstep,
                                 heartbeat_period=cfg.heartbeat_period, spin=cfg.sync_spin,
                                 fifo=cfg.sync_fifo)
        self.frames = FrameDispatch()
        pdos = {n: (drive_frame_name("TPDO1", n), drive_frame_name("TPDO2", n))
                for n in cfg.drives}
        timing = self.outcome.timing
        self.collector: LockstepCollector | RealtimeCollector = (
            LockstepCollector(port, self.frames, pdos, timing, frame_timeout=cfg.frame_timeout)
            if self.lockstep else
            RealtimeCollector(port, self.frames, pdos, timing, Ts=cfg.Ts,
                              collect_fraction=cfg.collect_fraction))
        self.supervisor = DriveSupervisor(
            port, self.drives, self.sync, self.frames, self.collector.silent, Ts=cfg.Ts,
            silent_limit=cfg.silent_limit, heartbeat_timeout=cfg.drive_heartbeat_timeout)
        drive_list = tuple(self.drives.values())  # in cfg.drives order
        self.sensors = SensorBuffer(drive_list, cfg.use_reference_velocity)
        self.log = ControlLog(record, law.geometry, drive_list)
        handlers = self.frames.handlers
        handlers.update(self.sensors.handlers())
        for n, (t1, t2) in pdos.items():
            handlers[t1], handlers[t2] = drive_pdo_handlers(
                self.drives[n], self.frames, self.sync, self.supervisor, cfg.gear_ratio)
        handlers.update(self.supervisor.handlers())
        rpdos = [drive_frame_name("RPDO1", n) for n in cfg.drives]
        self._rpdo_values = [(name, {"Controlword": 0, "VoltageCommand": 0.0})
                             for name in rpdos]
        self.startup = StartupSequence(
            port, cfg, self.drives, self.sync, self.frames, self.supervisor, self.sensors,
            self.outcome, next_cycle=self._next_cycle, collect=self._collect,
            send_rpdos=self._send_rpdos)
        port.claim_sender("CONTROLLER")
        port.claim([SYNC, NMT, heartbeat_frame_name(CONTROLLER_NODE), *rpdos])

    # clock -----------------------------------------------------------------------
    @property
    def sync_time(self) -> float:
        """Time of the current SYNC (``SyncProducer.time``)."""
        return self.sync.time

    @property
    def sync_index(self) -> int:
        """SYNCs sent so far (the next one's index)."""
        return self.sync.index

    @property
    def syncs_sent(self) -> int:
        """SYNC frames actually sent (real time may skip indices)."""
        return self.sync.sent

    # cycles ----------------------------------------------------------------------
    async def _collect(self) -> None:
        """Gather this cycle's frames (the collector's strategy), then check own IDs."""
        await self.collector.collect()
        controlling = self.supervisor.controlling
        self.supervisor.check_foreign(starting=not controlling)
        self.collector.count_cycle(controlling)

    # sending ---------------------------------------------------------------------
    def _send_rpdos(self, controlwords: dict[int, int], volts: dict[int, float]) -> None:
        """Every drive's RPDO1: its controlword and voltage (0 V where ``volts`` has none)."""
        self._send_commands([controlwords[n] for n in self.drives],
                            [volts.get(n, 0.0) for n in self.drives])

    def _send_commands(self, controlwords: Sequence[int], volts: Sequence[float]) -> None:
        """RPDO1 of each drive in ``cfg.drives`` order: controlword and voltage.

        One values mapping per drive, refilled each time: the port encodes it at once.
        """
        send = self.port.send
        for (name, values), cw, u in zip(self._rpdo_values, controlwords, volts, strict=True):
            values["Controlword"] = cw
            values["VoltageCommand"] = u
            send(name, values)

    def _stop_clock(self) -> None:
        clock = self.sync.stop_clock()
        if clock is None:
            return
        timing = self.outcome.timing
        timing.sync_jitter = clock.timing.jitter
        timing.sync_period = clock.timing.period
        timing.missed_cycles = clock.timing.missed
        timing.clock = clock.setup.as_dict()

    async def _next_cycle(self) -> None:
        """SYNC k is out: lockstep sends it now; real time waits for the timing thread."""
        sync = self.sync
        if self.lockstep:
            sync.send()
            self.collector.seen = set()
            return
        if not sync.clock_running:
            self.outcome.timing.clock = sync.start_clock()
        skipped, t_frame = await sync.next_realtime()
        controlling = self.supervisor.controlling
        if controlling and skipped > 0:
            self.outcome.timing.overruns += skipped
        collector = self.collector
        assert isinstance(collector, RealtimeCollector)  # the real-time strategy's own step
        collector.begin_cycle(t_frame, sync.deadline, controlling)

    def _note_start_pose(self, des) -> None:
        """A robot that is not where the path starts (an earlier session moved it)."""
        if self.sensors.ref_pose is None:
            return
        x, y, psi = self.sensors.ref_pose
        off = math.hypot(x - des.X, y - des.Y)
        turn = abs((psi - des.psi + math.pi) % (2 * math.pi) - math.pi)
        if off > START_POSE_TOLERANCE or turn > START_POSE_TOLERANCE:
            self.outcome.notes.append(
                f"the robot starts {off:.2f} m and {math.degrees(turn):.1f} deg from the start "
                "of the desired path (an earlier session moved it?): the path errors include "
                "that offset; against the emulated robot --reset-world starts from the origin")

    async def _control(self) -> None:
        enabled = (CW_ENABLE_OPERATION,) * len(self.drives)
        supervisor, sensors, sync = self.supervisor, self.sensors, self.sync
        check_silence, check_heartbeats = supervisor.check_silence, supervisor.check_heartbeats
        sample_now = sensors.sample
        supervisor.controlling = True
        k0 = sync.index  # SYNC index of the first control cycle
        timing = self.outcome.timing
        write_log = self.log.write
        k = 0
        while k <= self.n_cycles:
            await self._next_cycle()
            k = sync.index - 1 - k0  # missed cycles move the manoeuvre on with the clock
            if k > self.n_cycles:
                break
            await self._collect()
            if supervisor.emcy:
                supervisor.check_emcy()
            if supervisor.fault_seen:
                supervisor.check_fault()
            silent = check_silence()
            check_heartbeats()
            t = k * self.cfg.Ts
            des = self.trajectory.sample(t)
            if k == 0:
                self._note_start_pose(des)
            sample = sample_now(t)
            est = self.estimator.update(sample)
            out = self.law.step(des.v_x, des.Omega, sample.omega, est)
            volts = out.u
            if supervisor.emcy:  # until the drive's next statusword says what it was
                silent = list(self.drives)
            if silent:  # never drive a wheel on held data
                volts = tuple([0.0 if n in silent else u
                               for n, u in zip(self.drives, volts, strict=True)])
                timing.zeroed_commands += len(silent)
            self._send_commands(enabled, volts)
            w1, w2, w3, w4 = out.omega_d
            self.port.send(CTRL_DESIRED, {"OmegaDesired1": w1, "OmegaDesired2": w2,
                                          "OmegaDesired3": w3, "OmegaDesired4": w4})
            self.port.send(CTRL_ESTIMATE, {"EstVx": est.v_x, "EstOmega": est.Omega,
                                           "DesiredVx": des.v_x, "DesiredOmega": des.Omega})
            write_log(sync.sent - 1, t, des, out, est, sensors.ref_pose, sensors.ref_vel)
            trace = self.port.trace
            if trace is not None:
                trace.flush()
            self.outcome.cycles += 1
            if self.on_cycle is not None:
                self.on_cycle(k, self.n_cycles)
            k += 1

    async def _safe_stop(self) -> None:
        """Zero voltage, disable the power stages, NMT pre-operational (each step tried)."""
        self.supervisor.controlling = False
        self._stop_clock()
        steps = (
            ("zero voltage", lambda: self._send_rpdos(
                dict.fromkeys(self.drives, CW_ENABLE_OPERATION), {})),
            ("SYNC", self.sync.send),  # the zero command takes effect at this SYNC
            ("disable", lambda: self._send_rpdos(
                dict.fromkeys(self.drives, CW_DISABLE_VOLTAGE), {})),
            ("NMT pre-operational", lambda: self.port.send(
                NMT, {"NMT_Command": NMT_PRE_OPERATIONAL, "NMT_Node": 0})),
        )
        failed = []
        for name, step in steps:
            try:
                step()
            except Exception as exc:  # the bus may be gone: try the rest, report, never mask
                failed.append(f"{name}: {exc}")
        try:
            for _ in range(50):  # let an in-process plant answer; keep its frames in the trace
                await asyncio.sleep(0)
                self.collector.drain()
        except Exception as exc:
            failed.append(f"after stop: {exc}")
        if self.port.trace is not None:
            self.port.trace.flush()
        if failed and self.outcome.exit_code == 0:
            self.outcome.exit_code = 1
            self.outcome.reason = "safe stop incomplete: " + "; ".join(failed)

    async def run(self) -> Outcome:
        """Start, control ``n_cycles`` periods, stop safely; never raises for a fault."""
        self.sync.t0_wall = time.monotonic()
        try:
            await self.startup.run()
            await self._control()
        except StopRun as stop:
            self.outcome.exit_code = stop.exit_code
            self.outcome.reason = stop.reason
        except (asyncio.CancelledError, KeyboardInterrupt):
            self.outcome.exit_code = 130
            self.outcome.reason = "interrupted (Ctrl-C or SIGTERM)"
            await self._safe_stop()
            raise
        except can.CanError as exc:  # the bus refused (bus-off, interface gone): no defect
            self.outcome.exit_code = 1
            self.outcome.reason = (f"CAN bus error, the controller cannot send ({exc}); the "
                                   "drives stop on their own RPDO timeout and heartbeat consumer")
        except Exception as exc:
            self.outcome.exit_code = 1
            self.outcome.reason = f"{type(exc).__name__}: {exc}"
            self.outcome.error = self.outcome.reason
        await self._safe_stop()
        return self.outcome
