"""The controller node: what runs on the robot.

asyncio + python-can through :class:`skidbench.canbus.port.CanPort`. It configures the
drives over SDO while they are Pre-operational (identity, PDO mapping against
the DBC, heartbeat consumer time, RPDO timeout: :mod:`skidbench.controllers.canopen_master`;
``NodeConfig.configure=False`` skips it), starts the
drives (NMT start, CiA 402 enable sequence), produces SYNC, collects each
cycle's frames, runs the estimator and the wheel law (A-D), sends the RPDOs
and its own heartbeat. On finish, Ctrl-C or any fault it stops safely: zero
voltage, disable, NMT pre-operational, and reports why.

Time: in ``lockstep`` the SYNC clock is simulated (k Ts) and each cycle waits
for the frames it expects (a drive silent last cycle is not waited for
again). In ``realtime`` a dedicated thread (:mod:`skidbench.controllers.realtime`) sends
SYNC on absolute wall-clock deadlines; each cycle waits for the frames due
(every drive's two TPDOs and the learned 5 ms frames) until all are in or its
compute point (``collect_fraction`` of Ts after SYNC) has come; what was received
by then counts, all of it (a held loop gets a node's whole answer at once), and
a loop that came after the last moment to collect still waits ``MIN_COLLECT``
(a plant in the same process was held with it). Drive PDOs
missing at the compute point are counted (``missing_frames``); those that come
before the next SYNC are ``late_frames``, the rest are lost; when they exceed
1 % of the drive PDOs due the run is marked degraded.

Supervision: a drive that sent no PDO by the compute point gets 0 V that cycle
(no wheel is driven on held data); a drive silent for ``silent_limit`` (3)
cycles in a row, i.e. the plant lost, ends the run safely. A drive EMCY ends
it too; the drive's next statusword tells a genuine EMCY (Fault) from a forged
one (still Operation enabled). Frames on the controller's own IDs that it did
not send (another SYNC producer, another NMT master, RPDOs of another
controller, a forged frame) end the run with that reason, or refuse the start.

A session never continues someone else's motion: another controller on the
bus refuses the start, and a robot found moving gets 0 V and disabled drives
until it is at rest (at most ``rest_timeout`` s, else the start is refused).
``reset_world`` first sends the bench-only BENCH_RESET, which puts an emulated
robot back at rest at the origin (never sent to a real robot unless asked).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from operator import attrgetter

import can
from skidbench.canbus import CanPort, Frame
from skidbench.canbus.port import ForeignFrame
from skidbench.controllers.canopen_master import ConfigurationError, DriveIdentity, configure_drives
from skidbench.controllers.cia402_master import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    NMT_PRE_OPERATIONAL,
    NMT_START,
    drive_state,
    next_controlword,
)
from skidbench.controllers.estimator import Estimator, PlatformEstimate, SensorSample
from skidbench.controllers.realtime import SPIN_S, SyncClock
from skidbench.controllers.trajectory import DesiredSample, DesiredTrajectory
from skidbench.controllers.uncertainty import estimate_sd, nees3
from skidbench.controllers.wheel_law import ControlOutput, WheelController
from skidbench.dbc import (
    BENCH_RESET,
    CONTROLLER_NODE,
    CTRL_DESIRED,
    CTRL_ESTIMATE,
    GNSS_POSITION,
    GNSS_VELOCITY,
    IMU_ACCEL,
    IMU_GYRO,
    NMT,
    NODE_NAMES,
    REF_POSE,
    REF_VELOCITY,
    SYNC,
    drive_frame_name,
    emcy_frame_name,
    heartbeat_frame_name,
)

EMCY_TEXT = {0x2310: "overcurrent", 0x4310: "motor over-temperature", 0x8130: "heartbeat lost",
             0x8250: "RPDO timeout", 0x3210: "overvoltage", 0x5000: "device hardware",
             0xFF00: "device specific"}
NMT_TEXT = {0x01: "start", 0x02: "stop", 0x80: "enter pre-operational", 0x81: "reset node",
            0x82: "reset communication"}
REST_OMEGA = 0.05
"""rad/s: a wheel slower than this is at rest (13 encoder increments per 5 ms period)."""
REST_SPEED = 0.01
"""m/s and rad/s: platform speed and yaw rate below which the robot is at rest."""
START_POSE_TOLERANCE = 0.05
"""m and rad: a robot further than this from the path's start is reported (a note)."""
MIN_COLLECT = 0.2
"""Real time: part of Ts a cycle still collects when its loop came after the compute point."""
SEND_MARGIN = 0.1
"""Real time: part of Ts kept before the next SYNC for computing and sending the commands."""
DEGRADED_FRACTION = 0.01
"""Late or missing drive PDOs above this share of those due mark a run degraded."""

CONTROL_LOG_COLUMNS = (
    ["sync", "t", "X_d", "Y_d", "psi_d", "vx_d", "Omega_d"]
    + [f"omega_d{j}" for j in range(1, 5)] + [f"e{j}" for j in range(1, 5)]
    + [f"u_cmd{j}" for j in range(1, 5)] + [f"shat{j}" for j in range(1, 5)]
    + ["vx_hat", "vy_hat", "Omega_hat", "vx_hat_sd", "vy_hat_sd", "Omega_hat_sd"]
    + [f"shat_sd{j}" for j in range(1, 5)] + ["nees3"]
    + [f"omega_m{j}" for j in range(1, 5)] + [f"i_m{j}" for j in range(1, 5)]
    + [f"u_m{j}" for j in range(1, 5)]
    + ["X_ref", "Y_ref", "psi_ref", "vx_ref", "vy_ref", "Omega_ref"]
)
"""What the controller saw and did each cycle (measured values: *_m, reference: *_ref)."""

_EVERY_CYCLE = frozenset({IMU_ACCEL, IMU_GYRO, REF_POSE, REF_VELOCITY})
"""Frames sent every control period: awaited each cycle once they have come."""
_NAN3 = (math.nan, math.nan, math.nan)
_OMEGA, _CURRENT, _VOLTAGE = (attrgetter(a) for a in ("omega", "current", "voltage"))
"""A drive view's measured wheel speed, current and voltage."""


class StopRun(Exception):  # noqa: N818 - a request to stop, not an error type
    """Raised inside the loop to end the run safely with a reason."""

    def __init__(self, reason: str, exit_code: int = 1) -> None:
        super().__init__(reason)
        self.reason = reason
        self.exit_code = exit_code


@dataclass(frozen=True)
class NodeConfig:
    """Controller-node settings (seconds; lockstep timeouts are wall-clock)."""

    Ts: float = 0.005
    mode: str = "lockstep"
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


@dataclass
class _DriveView:
    node: int
    statusword: int = 0
    state: str = "unknown"
    omega: float = 0.0
    current: float = 0.0
    voltage: float = 0.0
    position: float = 0.0
    nmt: int | None = None
    last_heartbeat: float = -math.inf
    seen_pdo: bool = False
    status_seq: int = 0  # frame sequence number of the last TPDO1
    status_cycle: int = -1  # SYNC index of the cycle it came in
    running: bool = False  # a boot-up or heartbeat heard (since the last expected boot-up)
    boot_expected: bool = False  # BENCH_RESET sent: one boot-up is due, old heartbeats are not
    boot_seq: int = -1  # frame sequence number of its last boot-up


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
        self.record = record
        self.on_cycle = on_cycle
        self.lockstep = cfg.mode == "lockstep"
        self.drives = {n: _DriveView(n) for n in cfg.drives}
        self.outcome = Outcome()
        self.sync_index = 0  # SYNCs sent so far (the next one's index)
        self._sync_counter = 0
        self._t0_wall = 0.0
        self._next_heartbeat = 0.0
        self._expected: frozenset[str] = frozenset()
        self._wanted_cache: dict[tuple[tuple[bool, ...], frozenset[str]], frozenset[str]] = {}
        self._silent = dict.fromkeys(cfg.drives, 0)  # consecutive cycles without a drive PDO
        self._all_live = (True,) * len(cfg.drives)
        self._live = self._all_live  # per drive: silent last cycle? (``_wanted_now``)
        self._controlling = False  # True once every drive is in Operation enabled
        self.tolerated_emcy: list[str] = []  # EMCYs outside control: start-up (reset), stop
        self.syncs_sent = 0  # SYNC frames actually sent (real time may skip indices)
        self._last_cw = dict.fromkeys(cfg.drives, -1)
        self._seen: set[str] = set()
        self._seq = 0  # frames handled so far (orders an EMCY against a statusword)
        self._emcy: dict[int, tuple[int, int, int]] = {}  # drive -> (code, seq, SYNC index)
        self._foreign_seen = 0
        self._second_producer: str | None = None  # a boot-up from a drive already running
        self._missing: set[str] = set()  # drive PDOs missing at the last compute point
        self._clock: SyncClock | None = None
        self._sync_event: asyncio.Event | None = None
        self._latest: tuple[int, float, int] = (-1, 0.0, 0)  # SYNC index, frame time, sent
        self._thread_syncs = 0
        self._sync_deadline = 0.0  # real time: monotonic deadline of the current SYNC
        self._ref_pose: tuple[float, float, float] | None = None
        self._ref_vel: tuple[float, float, float] | None = None
        self._accel: tuple[float, float, float] | None = None
        self._gyro: tuple[float, float, float] | None = None
        self._gnss_vel: tuple[float, ...] | None = None
        self._gnss_pos: tuple[float, ...] | None = None
        self._gnss_fix: bool | None = None
        self._names = {n: (drive_frame_name("TPDO1", n), drive_frame_name("TPDO2", n),
                           drive_frame_name("RPDO1", n)) for n in cfg.drives}
        self._drive_pdos = {name for n in cfg.drives for name in self._names[n][:2]}
        self._drive_list = tuple(self.drives.values())  # in cfg.drives order
        self._rpdo_values = [(self._names[n][2], {"Controlword": 0, "VoltageCommand": 0.0})
                             for n in cfg.drives]
        self._fault_seen = False  # a TPDO1 reported Fault since the last check
        self._heartbeat_floor = -math.inf  # at most every drive's last heartbeat
        self._handlers = self._frame_handlers()
        self._no_cov_uncertainty: list[float] | None = None  # ``_uncertainty`` without cov
        port.claim_sender("CONTROLLER")
        port.claim([SYNC, NMT, heartbeat_frame_name(CONTROLLER_NODE),
                    *(self._names[n][2] for n in cfg.drives)])

    # clock -----------------------------------------------------------------------
    @property
    def sync_time(self) -> float:
        """Time of the current SYNC: k Ts in lockstep, wall seconds since start otherwise."""
        if self.lockstep:
            return self.sync_index * self.cfg.Ts
        return time.monotonic() - self._t0_wall

    @staticmethod
    def _empty_sample(t: float) -> SensorSample:
        return SensorSample(t=t, omega=(0.0, 0.0, 0.0, 0.0))

    # frames ----------------------------------------------------------------------
    def _frame_handlers(self) -> dict[str, Callable[[Mapping[str, float]], None]]:
        """Per message name, what a received frame's signals update (one lookup a frame)."""
        handlers: dict[str, Callable[[Mapping[str, float]], None]] = {
            IMU_ACCEL: self._on_accel, IMU_GYRO: self._on_gyro,
            GNSS_VELOCITY: self._on_gnss_velocity, GNSS_POSITION: self._on_gnss_position,
            REF_POSE: self._on_ref_pose, REF_VELOCITY: self._on_ref_velocity}
        for n, (t1, t2, _) in self._names.items():
            d = self.drives[n]
            handlers[t1] = self._tpdo1_handler(d)
            handlers[t2] = self._tpdo2_handler(d)
            handlers[heartbeat_frame_name(n)] = partial(self._on_heartbeat, d)
            handlers[emcy_frame_name(n)] = partial(self._on_emcy, n)
        return handlers

    def _handle(self, f: Frame) -> None:
        """Take in what a frame tells (frames of no interest are only counted)."""
        self._seq += 1
        on_frame = self._handlers.get(f.name)
        if on_frame is not None:
            on_frame(f.signals)

    def _tpdo1_handler(self, d: _DriveView) -> Callable[[Mapping[str, float]], None]:
        """TPDO1 of drive ``d``: statusword (state), wheel speed, current (a closure: the
        handler of four frames a cycle, one call each)."""
        gear_ratio, pi = self.cfg.gear_ratio, math.pi

        def on_tpdo1(s: Mapping[str, float]) -> None:
            d.statusword = statusword = int(s["Statusword"])
            d.state = state = drive_state(statusword)
            if state == "Fault":
                self._fault_seen = True
            d.omega = s["VelocityActual"] * 2 * pi / 60.0 / gear_ratio
            d.current = s["CurrentActual"] / 1000.0
            d.seen_pdo = True
            d.status_seq = self._seq
            d.status_cycle = self.sync_index
        return on_tpdo1

    @staticmethod
    def _tpdo2_handler(d: _DriveView) -> Callable[[Mapping[str, float]], None]:
        """TPDO2 of drive ``d``: position and applied voltage."""
        def on_tpdo2(s: Mapping[str, float]) -> None:
            d.position = s["PositionActual"]
            d.voltage = s["VoltageApplied"]
        return on_tpdo2

    def _on_heartbeat(self, d: _DriveView, s: Mapping[str, float]) -> None:
        d.nmt = nmt = int(s["NMT_State"])
        d.last_heartbeat = self.sync_time
        if nmt == 0:  # a boot-up
            seq, d.boot_seq = d.boot_seq, self._seq
            if d.boot_expected:
                d.boot_expected = False
            elif seq == self._seq - 1:
                pass  # the same boot-up again at once: a frame received twice, not a producer
            elif d.running and self._second_producer is None:
                n = d.node
                self._second_producer = (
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
        if not self._controlling:  # before control: the enable sequence resets it
            self.tolerated_emcy.append(self._emcy_text(n, code))
            return
        self._emcy.setdefault(n, (code, self._seq, self.sync_index))

    def _on_accel(self, s: Mapping[str, float]) -> None:
        self._accel = (s["AccelX"], s["AccelY"], s["AccelZ"])

    def _on_gyro(self, s: Mapping[str, float]) -> None:
        self._gyro = (s["GyroX"], s["GyroY"], s["GyroZ"])

    def _on_gnss_velocity(self, s: Mapping[str, float]) -> None:
        self._gnss_vel = (s["VelX"], s["VelY"])
        self._gnss_fix = int(s["FixStatus"]) != 0

    def _on_gnss_position(self, s: Mapping[str, float]) -> None:
        self._gnss_pos = (s["PosX"], s["PosY"])
        self._gnss_fix = int(s["FixStatus"]) != 0

    def _on_ref_pose(self, s: Mapping[str, float]) -> None:
        self._ref_pose = (s["RefX"], s["RefY"], s["RefPsi"])

    def _on_ref_velocity(self, s: Mapping[str, float]) -> None:
        self._ref_vel = (s["RefVx"], s["RefVy"], s["RefOmega"])

    def _take(self, f: Frame) -> None:
        """Handle a frame of this cycle."""
        self._handle(f)
        self._seen.add(f.name)

    def _queued(self) -> Iterator[Frame]:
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

    def _drain(self) -> None:
        """Take every frame already received (the port counts those on own IDs).

        ``_take`` for each frame of ``_queued``, in one loop: every frame of a
        lockstep cycle passes here (tests hold the two equal).
        """
        port = self.port
        recv, handlers, seen_add = port.recv_nowait, self._handlers, self._seen.add
        foreign = port.foreign_total
        while True:
            f = recv()
            if f is None:
                if port.foreign_total == foreign:
                    return
                foreign = port.foreign_total  # a frame on an own ID: the rest still counts
                continue
            self._seq += 1
            name = f.name
            seen_add(name)
            on_frame = handlers.get(name)
            if on_frame is not None:
                on_frame(f.signals)

    @staticmethod
    def _emcy_text(n: int, code: int) -> str:
        return f"drive {n} sent EMCY 0x{code:04X} ({EMCY_TEXT.get(code, 'error')})"

    def _check_emcy(self) -> None:
        """A drive EMCY ends the run; the drive's next statusword says whether it was real.

        The statusword of the SYNC after the EMCY shows Fault for a genuine one (an EMCY
        raised between two samples is followed by a statusword taken before it); a drive
        still in Operation enabled then did not send it.
        """
        for n, (code, seq, cycle) in self._emcy.items():
            d = self.drives[n]
            text = self._emcy_text(n, code)
            after = d.status_seq > seq
            if after and d.state in ("Fault", "Fault reaction active"):
                raise StopRun(text)
            if d.status_cycle > cycle:  # a statusword sampled after the EMCY: no fault
                fid = self.port.codec.frame_id(emcy_frame_name(n))
                raise StopRun(f"EMCY 0x{code:04X} ({EMCY_TEXT.get(code, 'error')}) on drive "
                              f"{n}'s ID 0x{fid:03X} while drive {n} still reports {d.state}: "
                              "a forged EMCY or an ID collision")
            if self.sync_index - cycle >= self.cfg.silent_limit:
                raise StopRun(f"{text}; no statusword from it since")

    # the controller's own IDs --------------------------------------------------------
    def _foreign_reason(self, ff: ForeignFrame) -> str:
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

    def _check_foreign(self, starting: bool = False) -> None:
        """Stop (or refuse to start) on frames on own IDs this controller did not send,
        and on a second producer of a drive's node ID (a boot-up from a drive running)."""
        if self._second_producer is not None:
            raise StopRun(("refusing to start: " if starting else "") + self._second_producer)
        total = self.port.foreign_total
        if total == self._foreign_seen:
            return
        self._foreign_seen = total
        ff = self.port.foreign_frames[-1]
        reason = self._foreign_reason(ff)
        if starting:
            reason = f"refusing to start: {reason}"
        raise StopRun(reason)

    # cycles ----------------------------------------------------------------------
    def _wanted(self) -> set[str]:
        """The frames this cycle waits for."""
        if self.lockstep:  # a drive that stayed silent last cycle is not waited for again
            live = [n for n in self.drives if self._silent[n] == 0]
            wanted = {name for n in live for name in self._names[n][:2]}
        else:
            wanted = set(self._drive_pdos)
        return wanted | self._expected

    def _wanted_now(self) -> frozenset[str]:
        """This cycle's awaited frames (``_wanted``), cached per live drives and expected set.

        ``_live`` is ``_silent`` as live flags, kept by ``_count_cycle``.
        """
        key = (self._live, self._expected)
        wanted = self._wanted_cache.get(key)
        if wanted is None:
            wanted = self._wanted_cache[key] = frozenset(self._wanted())
        return wanted

    async def _collect(self) -> None:
        """Gather this cycle's frames: all due ones, or until the wait ends."""
        wanted = self._wanted_now()
        if self.lockstep:
            await self._collect_lockstep(wanted)
        else:
            await self._collect_realtime(wanted)
        self._check_foreign(starting=not self._controlling)
        self._count_cycle()

    async def _collect_lockstep(self, wanted: frozenset[str]) -> None:
        """Wait for a frame, then take everything queued, until all wanted are in.

        The other node answers a SYNC in one go: after the first frame the rest of
        the answer is taken in one pass (as the frame-by-frame wait and a drain did).
        """
        deadline = time.monotonic() + self.cfg.frame_timeout
        seen, port = self._seen, self.port
        while not wanted <= seen:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            f = await port.recv(remaining)  # at once when a frame is queued already
            if f is None:  # the wait ended, or a frame on an own ID came
                break
            self._take(f)
            foreign = port.foreign_total
            self._drain()
            if port.foreign_total != foreign or wanted <= seen:  # act on an own ID at once
                return
        self._drain()

    async def _collect_realtime(self, wanted: frozenset[str]) -> None:
        """Take frames until all due ones are in or the compute point has come."""
        now = time.monotonic()
        Ts = self.cfg.Ts  # the compute point; a loop that came late still gives frames a chance
        deadline = self._sync_deadline + self.cfg.collect_fraction * Ts
        deadline = max(deadline, min(now + MIN_COLLECT * Ts,
                                     self._sync_deadline + (1 - SEND_MARGIN) * Ts))
        if deadline <= now:  # came after that too: a node held with it still answers
            deadline = now + MIN_COLLECT * Ts
        seen, port = self._seen, self.port
        while not wanted <= seen:
            if time.monotonic() >= deadline:
                break
            foreign = port.foreign_total
            f = port.recv_nowait()  # what is queued already: no coroutine, no loop round
            if f is None and port.foreign_total == foreign:
                f = await port.recv(deadline - time.monotonic())
            if f is None:  # the wait ended, or a frame on an own ID came: act on it now
                break
            self._take(f)
        if not wanted <= seen:
            # what came while the loop was held came at once (a node sends its answer in
            # one go); all of it is in when the cycle computes, not just the first
            self._drain()

    def _count_cycle(self) -> None:
        """After collecting: missing drive PDOs, silence counters, the frames expected next."""
        seen = self._seen
        self._missing = set()
        if self._drive_pdos <= seen:  # every drive answered: the normal case
            if self._controlling:
                self.outcome.timing.drive_pdos_due += len(self._drive_pdos)
            if any(self._silent.values()):
                self._silent.update(dict.fromkeys(self._silent, 0))
                self._live = self._all_live
        else:
            missing = self._drive_pdos - seen
            if self._controlling:
                timing = self.outcome.timing
                timing.drive_pdos_due += len(self._drive_pdos)
                timing.missing_frames += len(missing)
                self._missing = missing
            for n in self.drives:
                t1, t2, _ = self._names[n]
                silent = t1 not in seen and t2 not in seen
                self._silent[n] = self._silent[n] + 1 if silent else 0
            self._live = tuple([c == 0 for c in self._silent.values()])
        # frames that come every cycle are expected from now on (learned, 5 ms frames)
        self._expected = _EVERY_CYCLE if seen >= _EVERY_CYCLE else frozenset(seen & _EVERY_CYCLE)

    def _begin_cycle(self, t_sync: float) -> None:
        """Real time: frames queued when SYNC k is handled: cycle k-1's late ones, or k's."""
        self._seen = set()
        pending = self._missing
        late = 0
        for f in self._queued():
            if f.timestamp is not None and f.timestamp < t_sync:
                if f.name in pending:
                    pending.discard(f.name)
                    late += 1
                self._handle(f)  # a value from the last cycle, used from now on
            else:
                self._take(f)
        if self._controlling:
            self.outcome.timing.late_frames += late
        self._missing = set()

    # sending ---------------------------------------------------------------------
    def _next_sync_counter(self) -> int:
        self._sync_counter = self._sync_counter % 240 + 1
        return self._sync_counter

    def _send_sync(self) -> None:
        """Send the next SYNC from the event loop (lockstep; the safe stop)."""
        self.port.start_cycle(self.sync_index * self.cfg.Ts)
        self.port.send(SYNC, {"SYNC_Counter": self._next_sync_counter()})
        self.sync_index += 1
        self.syncs_sent += 1
        self._heartbeat_when_due()

    def _heartbeat_when_due(self) -> None:
        t = self.sync_time
        if t + 1e-9 >= self._next_heartbeat:
            self.port.send(heartbeat_frame_name(CONTROLLER_NODE), {"NMT_State": 0x05})
            self._next_heartbeat = t + self.cfg.heartbeat_period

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

    # the real-time SYNC thread -----------------------------------------------------
    def _thread_sync(self, k: int) -> float:
        """In the timing thread: send SYNC k."""
        t = self.port.send(SYNC, {"SYNC_Counter": self._next_sync_counter()})
        self._thread_syncs += 1
        return t

    def _start_clock(self) -> None:
        if self.lockstep or self._clock is not None:
            return
        loop = asyncio.get_running_loop()
        self._sync_event = asyncio.Event()

        def arrived(k: int, t_frame: float, sent: int) -> None:
            self._latest = (k, t_frame, sent)
            assert self._sync_event is not None
            self._sync_event.set()

        def on_sync(k: int, t_frame: float) -> None:  # in the thread
            with contextlib.suppress(RuntimeError):  # the loop closed
                loop.call_soon_threadsafe(arrived, k, t_frame, self._thread_syncs)

        self.port.make_threadsafe()
        self._clock = SyncClock(self.cfg.Ts, self._thread_sync, on_sync,
                                spin=self.cfg.sync_spin, fifo=self.cfg.sync_fifo)
        # the first deadline still ahead: start-up time before it is no missed cycle
        first = math.floor((time.monotonic() - self._t0_wall) / self.cfg.Ts) + 1
        self._clock.start(self._t0_wall, max(self.sync_index, first))
        self.outcome.timing.clock = self._clock.setup.as_dict()

    def _stop_clock(self) -> None:
        clock, self._clock = self._clock, None
        if clock is None:
            return
        clock.stop()
        timing = self.outcome.timing
        timing.sync_jitter = clock.timing.jitter
        timing.sync_period = clock.timing.period
        timing.missed_cycles = clock.timing.missed
        timing.clock = clock.setup.as_dict()
        self.syncs_sent = self._thread_syncs

    async def _next_cycle(self) -> None:
        """SYNC k is out: lockstep sends it now; real time waits for the timing thread."""
        if self.lockstep:
            self._send_sync()
            self._seen = set()
            return
        self._start_clock()
        assert self._sync_event is not None and self._clock is not None
        await self._sync_event.wait()
        self._sync_event.clear()
        k, t_frame, sent = self._latest
        if k < 0:
            raise StopRun(f"SYNC timing thread stopped: {self._clock.error}")
        if self._controlling and k > self.sync_index:
            self.outcome.timing.overruns += k - self.sync_index
        self.sync_index = k + 1
        self.syncs_sent = sent
        self._sync_deadline = self._t0_wall + k * self.cfg.Ts
        self._heartbeat_when_due()
        self._begin_cycle(t_frame)

    # phases ----------------------------------------------------------------------
    async def _await_boot(self) -> None:
        """Listen until every drive has sent a boot-up or heartbeat (at most boot_wait).

        With ``reset_world``: send BENCH_RESET first and wait for the boot-ups of the
        new world. Frames on the controller's own IDs meanwhile refuse the start.
        """
        self.port.start_cycle(self.sync_time)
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
        self._check_foreign(starting=True)

    def _handle_quietly(self, f: Frame) -> None:
        with contextlib.suppress(StopRun):  # a stale EMCY before NMT start is no reason
            self._handle(f)

    async def _configure(self) -> None:
        """SDO configuration of every drive before NMT start (StopRun naming the drive)."""
        self.port.start_cycle(self.sync_time)
        cfg = self.cfg
        try:
            await configure_drives(
                self.port, cfg.drives, consumer_time=cfg.drive_consumer_time,
                rpdo_timeout=cfg.drive_rpdo_timeout_periods * cfg.Ts, timeout=cfg.sdo_timeout,
                on_frame=self._handle_quietly, identities=self.outcome.identities)
        except ConfigurationError as exc:
            self._check_foreign(starting=True)  # two plants answering: say so, not the SDO
            raise StopRun(str(exc)) from None
        self.outcome.configured = True

    def _at_rest(self) -> tuple[bool, str]:
        """Whether the robot stands still (wheels, and the reference velocity if any)."""
        fastest = max(abs(d.omega) for d in self.drives.values())
        speed = None
        if self._ref_vel is not None:
            vx, vy, om = self._ref_vel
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

    async def _start_drives(self) -> None:
        """(Configure,) NMT start, then walk every drive to Operation enabled in time.

        A robot found moving is held (0 V, power stages off) until it is at rest.
        """
        await self._await_boot()
        if self.cfg.configure:
            await self._configure()
        self.port.start_cycle(self.sync_time)
        self.port.send(NMT, {"NMT_Command": NMT_START, "NMT_Node": 0})
        start = self.sync_time
        wall_start = time.monotonic()
        moving_since: float | None = None
        moving_cycles = 0
        while True:
            await self._next_cycle()
            await self._collect()
            states = {n: d.state for n, d in self.drives.items()}
            if all(d.seen_pdo for d in self.drives.values()):
                resting, how = self._at_rest()
                if not resting:
                    if moving_since is None:
                        moving_since = self.sync_time
                    moving_cycles += 1
                    if self.sync_time - moving_since > self.cfg.rest_timeout:
                        raise StopRun(
                            f"refusing to start: the robot is moving ({how}) and did not come "
                            f"to rest within {self.cfg.rest_timeout:g} s (another session's "
                            "motion?)")
                    self._send_rpdos(self._holding_controlwords(states), {})
                    start = self.sync_time  # the enable timeout counts from rest
                    continue
                # one sample can span the pause since a drive's last SYNC: motion is two
                if moving_cycles > 1 and moving_since is not None:
                    self.outcome.notes.append(
                        f"the robot was moving at start (another session's motion?): held "
                        f"with 0 V until it stood still, {self.sync_time - moving_since:.2f} s")
                moving_since = None
                moving_cycles = 0
            if all(s == "Operation enabled" for s in states.values()):
                return
            never = [n for n, d in self.drives.items() if not d.seen_pdo]
            others_ready = all(d.state == "Operation enabled"
                               for d in self.drives.values() if d.seen_pdo)
            no_answer = (self.lockstep and never and others_ready
                         and time.monotonic() - wall_start > self.cfg.frame_timeout)
            if no_answer or self.sync_time - start > self.cfg.enable_timeout:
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
            self._send_rpdos(cws, {})

    def _check_heartbeats(self) -> None:
        """A drive without a heartbeat for ``drive_heartbeat_timeout`` ends the run.

        ``_heartbeat_floor`` is at most every drive's last heartbeat (each only moves
        on), so a cycle within the timeout of it needs no look at each drive.
        """
        t = self.sync_time
        if t - self._heartbeat_floor <= self.cfg.drive_heartbeat_timeout:
            return
        for n, d in self.drives.items():
            if d.last_heartbeat == -math.inf:
                d.last_heartbeat = t  # start the watch at the first control cycle
            elif t - d.last_heartbeat > self.cfg.drive_heartbeat_timeout:
                raise StopRun(f"drive {n} heartbeat lost (none for "
                              f"{t - d.last_heartbeat:.3f} s)")
        self._heartbeat_floor = min(d.last_heartbeat for d in self.drives.values())

    def _check_fault(self) -> None:
        """A drive in Fault ends the run (looked at when a TPDO1 reported Fault)."""
        for n, d in self.drives.items():
            if d.state == "Fault":
                raise StopRun(f"drive {n} is in Fault")
        self._fault_seen = False

    def _check_silence(self) -> list[int]:
        """Drives that sent nothing this cycle (0 V for them); the plant lost: stop."""
        if not any(self._silent.values()):
            return []
        silent = [n for n, c in self._silent.items() if c]
        limit = self.cfg.silent_limit
        gone = [n for n in silent if self._silent[n] >= limit]
        if gone:
            if len(gone) == len(self.drives):
                raise StopRun(f"plant lost: no drive answered SYNC for {limit} cycles "
                              f"({limit * self.cfg.Ts * 1e3:g} ms)")
            names = ", ".join(str(n) for n in gone)
            raise StopRun(f"drive {names} stopped answering SYNC (no PDO for {limit} cycles)")
        return silent

    def _note_start_pose(self, des) -> None:
        """A robot that is not where the path starts (an earlier session moved it)."""
        if self._ref_pose is None:
            return
        x, y, psi = self._ref_pose
        off = math.hypot(x - des.X, y - des.Y)
        turn = abs((psi - des.psi + math.pi) % (2 * math.pi) - math.pi)
        if off > START_POSE_TOLERANCE or turn > START_POSE_TOLERANCE:
            self.outcome.notes.append(
                f"the robot starts {off:.2f} m and {math.degrees(turn):.1f} deg from the start "
                "of the desired path (an earlier session moved it?): the path errors include "
                "that offset; against the emulated robot --reset-world starts from the origin")

    def _sample_now(self, t: float) -> SensorSample:
        """This cycle's measurements; the sensor frames are used once (None until new ones)."""
        sample = SensorSample(  # positional, in field order: t, omega, reference velocity, ...
            t, tuple(map(_OMEGA, self._drive_list)),  # type: ignore[arg-type]
            self._ref_vel if self.cfg.use_reference_velocity else None,
            self._ref_pose, self._accel, self._gyro, self._gnss_vel, self._gnss_pos,
            self._gnss_fix)
        self._accel = self._gyro = None
        self._gnss_vel = self._gnss_pos = None
        self._gnss_fix = None
        return sample

    def _log(self, k: int, t: float, d: DesiredSample, out: ControlOutput,
             est: PlatformEstimate) -> None:
        if self.record is None:
            return
        dv = self._drive_list
        _, vx_d, Omega_d, _, _, X_d, Y_d, psi_d = d  # DesiredSample's fields, in order
        u, omega_d, error, slip_hat = out[:4]
        self.record([self.syncs_sent - 1, t, X_d, Y_d, psi_d, vx_d, Omega_d, *omega_d,
                     *error, *u, *slip_hat, est.v_x, est.v_y, est.Omega,
                     *self._uncertainty(est),
                     *map(_OMEGA, dv), *map(_CURRENT, dv), *map(_VOLTAGE, dv),
                     *(self._ref_pose or _NAN3), *(self._ref_vel or _NAN3)])

    def _uncertainty(self, est: PlatformEstimate) -> list[float]:
        """The log's 1-sigma and NEES columns of an estimate (``estimate_sd``, ``nees3``).

        An estimate without covariance (the ideal estimator's, every cycle) has them
        all NaN: that row is computed once, by the same two functions.
        """
        if est.cov is None:
            row = self._no_cov_uncertainty
            if row is None:
                row = self._no_cov_uncertainty = [*estimate_sd(est, self.law.geometry),
                                                  nees3(est, None)]
            return row
        return [*estimate_sd(est, self.law.geometry), nees3(est, self._ref_vel)]

    async def _control(self) -> None:
        enabled = (CW_ENABLE_OPERATION,) * len(self.drives)
        self._controlling = True
        k0 = self.sync_index  # SYNC index of the first control cycle
        timing = self.outcome.timing
        k = 0
        while k <= self.n_cycles:
            await self._next_cycle()
            k = self.sync_index - 1 - k0  # missed cycles move the manoeuvre on with the clock
            if k > self.n_cycles:
                break
            await self._collect()
            if self._emcy:
                self._check_emcy()
            if self._fault_seen:
                self._check_fault()
            silent = self._check_silence()
            self._check_heartbeats()
            t = k * self.cfg.Ts
            des = self.trajectory.sample(t)
            if k == 0:
                self._note_start_pose(des)
            sample = self._sample_now(t)
            est = self.estimator.update(sample)
            out = self.law.step(des.v_x, des.Omega, sample.omega, est)
            volts = out.u
            if self._emcy:  # until the drive's next statusword says what it was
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
            self._log(k, t, des, out, est)
            trace = self.port.trace
            if trace is not None:
                trace.flush()
            self.outcome.cycles += 1
            if self.on_cycle is not None:
                self.on_cycle(k, self.n_cycles)
            k += 1

    async def _safe_stop(self) -> None:
        """Zero voltage, disable the power stages, NMT pre-operational (each step tried)."""
        self._controlling = False
        self._stop_clock()
        steps = (
            ("zero voltage", lambda: self._send_rpdos(
                dict.fromkeys(self.drives, CW_ENABLE_OPERATION), {})),
            ("SYNC", self._send_sync),  # the zero command takes effect at this SYNC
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
                self._drain()
        except Exception as exc:
            failed.append(f"after stop: {exc}")
        if self.port.trace is not None:
            self.port.trace.flush()
        if failed and self.outcome.exit_code == 0:
            self.outcome.exit_code = 1
            self.outcome.reason = "safe stop incomplete: " + "; ".join(failed)

    async def run(self) -> Outcome:
        """Start, control ``n_cycles`` periods, stop safely; never raises for a fault."""
        self._t0_wall = time.monotonic()
        try:
            await self._start_drives()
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
