"""The emulated robot: plant physics + drive firmware + sensor nodes, speaking CAN.

:class:`EmulatedRobot` is the frame-level core (no I/O). In lockstep, SYNC k
advances the plant to k·Ts and every device samples and answers. In real time
the physics runs on the robot's own clock whether SYNC comes or not: ``tick``
(called between frames, at least every control period) advances it to the
clock, with the voltages the drives applied since the last advance, in
sub-steps no longer than the nominal ones (:func:`skidbench.bench.plant.plant.substep_count`)
whatever the gap; a frame that changes what a drive applies (a fault, a
disable, NMT) closes the interval at that moment; SYNC only samples. The
drives supervise the controller in both time models: RPDO timeout (SYNCs
without a command) and heartbeat consumer, on SYNC time in lockstep and on the
robot's clock in real time. In lockstep that time stands still when the
controller dies, so :class:`RobotNode` keeps a wall-clock watchdog: no SYNC
for ``RobotOptions.watchdog`` wall seconds while a drive is enabled acts as a
lost heartbeat (EMCY 0x8130, 0 V, Fault).

The bench-only frame ``BENCH_RESET`` (``Reset_World``, COB-ID 0x20C, to the
reference-pose node 12) resets the emulated world: a new plant at rest at the
origin, every device powered on again with the same noise streams (boot-up
messages follow), the robot's clock back at 0. A controller session that
sends it first (``skidbench controller --reset-world``) runs exactly as the
first session on a fresh plant did.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

import can
import numpy as np
from skidbench.bench.plant.observe import N_OBSERVATION, N_RECORDED, O_I, O_OMEGA, O_THETA, O_U, O_X
from skidbench.bench.plant.plant import Plant, PlantSnapshot
from skidbench.bench.scenario import Scenario
from skidbench.bench.sensors import make_sensors
from skidbench.canbus.frame import Frame, RawFrame
from skidbench.canbus.port import CanPort
from skidbench.firmware_model.drive import DriveConfig, DriveDevice
from skidbench.firmware_model.sensor_nodes import GnssNode, ImuNode, RefPoseNode

from skidbench import dbc

RESET_WORLD = 1
"""BENCH_RESET's ResetCommand for resetting the whole emulated world."""
RECORD_LENGTH = 1 + N_RECORDED
"""A record row: the SYNC index, then the plant columns (bench.timeseries.PLANT_COLUMNS)."""

_SYNC = dbc.SYNC
_NODE_IDS = {name: node for node, name in dbc.NODE_NAMES.items()}
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobotOptions:
    """How the emulated robot is built (beyond the scenario's physics)."""

    ideal_sensors: bool = False  # True: IMU and GNSS without noise, bias or scale error
    reference_pose: bool = True  # publish REF_POSE / REF_VELOCITY (bench ground truth)
    drive_heartbeat_period: float = 0.1  # power-on 0x1017 of the drives (s)
    controller_heartbeat_timeout: float = 0.5  # power-on 0x1016:1 of the drives (s)
    rpdo_timeout_syncs: int = 10  # power-on RPDO deadline 0x1400:5, in control periods
    overcurrent_trip: float | None = None  # A; default 1.5 I_max
    silent_drives: tuple[int, ...] = ()  # fault injection: these drives never boot
    watchdog: float = 1.0
    """Lockstep: wall s without SYNC while a drive is enabled before the drives fault as on a
    lost controller heartbeat (0 disables). Real time needs none: the heartbeat consumer runs
    on the robot's clock."""


class EmulatedRobot:
    """Frame-in, frames-out robot. Time comes from SYNC (lockstep) or ``clock``."""

    def __init__(self, scenario: Scenario, options: RobotOptions | None = None, *,
                 clock: Callable[[], float] | None = None,
                 record: Callable[[np.ndarray], None] | None = None,
                 codec: dbc.Codec | None = None) -> None:
        """``record``: called at every SYNC with a fresh row (float array of RECORD_LENGTH:
        the SYNC index, then the plant's PLANT_COLUMNS), e.g. ``Recorder.add``."""
        self.scenario = scenario
        self.options = options or RobotOptions()
        self.codec = codec if codec is not None else dbc.default_codec()
        self.Ts = scenario.control.Ts
        self.clock = clock  # None: lockstep (SYNC k is at k Ts)
        self.record = record
        self.resets = 0  # BENCH_RESETs obeyed
        ids = {m.name: m.frame_id for m in self.codec.db.messages}
        self._sort_key = lambda frame: ids[frame[0]]
        self._controller_heartbeat = dbc.heartbeat_frame_name(dbc.CONTROLLER_NODE)
        self._clock0 = 0.0
        self.faults: RobotFaults | None = None
        """Faults acting inside the robot (drives, sensors, supply, ground): see bench.faults."""
        self._build()

    def _build(self) -> None:
        """A robot at rest at the origin, every device powered off (``boot`` starts them)."""
        opt, sc = self.options, self.scenario
        self.plant = Plant(sc)
        d = sc.drives
        trip = opt.overcurrent_trip if opt.overcurrent_trip is not None else 1.5 * d.I_max
        self.drives = [DriveDevice(DriveConfig(
            node_id=n, gear_ratio=d.n, encoder_increments=d.encoder_increments, U_max=d.U_max,
            heartbeat_period=opt.drive_heartbeat_period,
            controller_heartbeat_timeout=opt.controller_heartbeat_timeout,
            rpdo_timeout=opt.rpdo_timeout_syncs * self.Ts, overcurrent_trip=trip), self.codec)
            for n in dbc.DRIVE_NODES]
        # the same sensor models and noise streams as the direct loop (bench.sensors)
        self.sensor_models = make_sensors(sc, ideal=opt.ideal_sensors)
        self.imu = ImuNode()
        self.gnss = GnssNode()
        self.ref = RefPoseNode() if opt.reference_pose else None
        self.sensors = [s for s in (self.imu, self.gnss, self.ref) if s is not None]
        self.syncs = 0
        self._drive_by_rx = {dbc.drive_frame_name("RPDO1", dev.node_id): dev
                             for dev in self.drives}
        self._sdo_by_rx = {dev.sdo_request_name: dev for dev in (*self.drives, *self.sensors)}
        self._routes = self._make_routes()
        # SYNC index then the plant's observation: observed in place, a record row is one copy
        self._row = np.zeros(1 + N_OBSERVATION)
        self._observation = self._row[1:]
        self._record_row = self._row[:RECORD_LENGTH]
        if self.clock is not None:
            self._clock0 = self.clock()

    def _make_routes(self) -> dict[str, Callable[[Any], list[Frame | RawFrame]]]:
        """Message name -> what the robot does with its signals; other messages are ignored.

        SYNC is not listed: ``on_frame`` takes it first, as the frame of every cycle.
        """
        routes: dict[str, Callable[[Any], list[Frame | RawFrame]]] = {
            name: dev.on_rpdo for name, dev in self._drive_by_rx.items()}
        for name, node in self._sdo_by_rx.items():
            routes[name] = partial(self._on_sdo, node)
        routes[dbc.NMT] = self._on_nmt
        routes[self._controller_heartbeat] = self._on_controller_heartbeat
        routes[dbc.BENCH_RESET] = self._on_bench_reset
        return routes

    @property
    def read_messages(self) -> frozenset[str]:
        """Every message the robot acts on (SYNC included); it ignores the others."""
        return frozenset((_SYNC, *self._routes))

    @property
    def raw_messages(self) -> tuple[str, ...]:
        """Messages the devices unpack themselves (RPDOs by their mapping, SDO requests)."""
        return (*self._drive_by_rx, *self._sdo_by_rx)

    def now(self) -> float:
        """The robot's time: the plant's (lockstep) or its own clock (real time)."""
        return self.plant.t if self.clock is None else self.clock() - self._clock0

    @property
    def any_enabled(self) -> bool:
        """Some drive may apply voltage (NMT Operational and Operation enabled)."""
        return any(dev.enabled for dev in self.drives)

    def _demands(self) -> list[float]:
        return [dev.voltage_demand for dev in self.drives]

    def _advance(self, demands: Sequence[float]) -> None:
        """Real time: integrate the plant to the robot's clock with ``demands`` held."""
        dt = self.now() - self.plant.t
        if dt > 0:
            self.plant.step(demands, dt)

    def boot(self) -> list[Frame]:
        """Power-on: every node sends its boot-up heartbeat."""
        t = self.now()
        out: list[Frame] = []
        for dev in self.drives:
            if dev.node_id not in self.options.silent_drives:
                out += dev.boot(t)
        for s in self.sensors:
            out += s.boot(t)
        return out

    def reset_world(self) -> list[Frame]:
        """The bench-only reset: a new robot at rest at the origin, powered on (boot-ups)."""
        self.resets += 1
        self._build()
        return self.boot()

    def tick(self) -> list[Frame | RawFrame]:
        """Time-driven duties between SYNCs (real time): physics, heartbeats, consumers.

        The plant is advanced to the clock once it lags by a control period or when a
        device's duty changes what a drive applies (a heartbeat-lost fault).
        """
        before = self._demands()
        if self.now() - self.plant.t >= self.Ts:
            self._advance(before)
        t = self.now()
        out: list[Frame | RawFrame] = []
        for dev in self.drives:
            out += dev.tick(t)
        for s in self.sensors:
            out += s.tick(t)
        if self.clock is not None and self._demands() != before:
            self._advance(before)
        return out

    def controller_lost(self) -> list[Frame]:
        """The lockstep watchdog fired: every drive faults as on a lost heartbeat."""
        out: list[Frame] = []
        for dev in self.drives:
            out += dev.controller_lost()
        return out

    def on_frame(self, name: str, signals: Any) -> list[Frame | RawFrame]:
        """React to one frame from the bus; returns the frames to send.

        ``signals``: DBC-decoded values, or the data bytes of ``raw_messages``.
        """
        if name == _SYNC:
            return self._on_sync()
        route = self._routes.get(name)
        if route is None:
            return []
        if self.clock is None:
            return route(signals)
        before = self._demands()
        out = route(signals)
        if self._demands() != before:  # applied voltages change now: physics up to here
            self._advance(before)
        return out

    def _on_nmt(self, signals: Any) -> list[Frame | RawFrame]:
        t = self.now()
        out: list[Frame | RawFrame] = []
        cmd, node = int(signals["NMT_Command"]), int(signals["NMT_Node"])
        for dev in self.drives:
            out += dev.on_frame(dbc.NMT, signals, t)
        for s in self.sensors:
            out += s.on_nmt(cmd, node, t)
        return out

    def _on_controller_heartbeat(self, signals: Any) -> list[Frame | RawFrame]:
        t = self.now()
        out: list[Frame | RawFrame] = []
        for dev in self.drives:
            out += dev.on_frame(self._controller_heartbeat, signals, t)
        return out

    def _on_bench_reset(self, signals: Any) -> list[Frame | RawFrame]:
        if int(signals["ResetCommand"]) == RESET_WORLD:
            return self.reset_world()
        return []

    def _on_sdo(self, node: Any, data: bytes) -> list[Frame | RawFrame]:
        return node.on_sdo(data, self.now())  # type: ignore[no-any-return]

    def _on_sync(self) -> list[Frame | RawFrame]:
        """SYNC: the plant to this instant, every device samples and answers (one burst).

        The plant's observation is read as a list (no PlantSnapshot unless faults act).
        """
        plant, lockstep = self.plant, self.clock is None
        t_target = self.syncs * self.Ts if lockstep else self.now()
        self.syncs += 1
        dt = t_target - plant.t
        if dt > 0:
            plant.step(self._demands(), dt)
        t = plant.t if lockstep else t_target
        o = plant.observe(self._observation).tolist()
        out: list[Frame | RawFrame] = []
        faults = self.faults
        if faults is None:
            theta, current = o[O_THETA:O_THETA + 4], o[O_I:O_I + 4]
        else:  # what the drives' sensors read; the plant's next interval
            s = PlantSnapshot.from_observation(o)
            theta, current = faults.at_sync(self, t, s)
        for dev, angle, amps, volts in zip(self.drives, theta, current, o[O_U:O_U + 4],
                                           strict=True):
            dev.on_sync_into(out, t, angle, amps, volts)
            dev.tick_into(out, t)
        accel, gyro, fix = self.sensor_models.measure(o)
        if faults is not None:
            accel, gyro, fix = faults.sensed(t, accel, gyro, fix)
            out += faults.after_sync(self, t, s)
        out += self.imu.on_sync(accel, gyro)
        if fix is not None:  # a GNSS fix is due at 10 Hz
            out += self.gnss.on_sync(fix)
        if self.ref is not None:  # X, Y, psi, vx, vy, Omega
            out += self.ref.on_sync(*o[O_X:O_OMEGA + 1])
        for sensor in self.sensors:
            sensor.tick_into(out, t)
        if self.record is not None:
            self._row[0] = self.syncs - 1
            self.record(self._record_row.copy())
        out.sort(key=self._sort_key)  # simultaneous frames leave in ID order
        return out


class RobotFaults(Protocol):
    """Faults inside the emulated robot, called at every SYNC (bench.faults implements it)."""

    def at_sync(self, robot: EmulatedRobot, t: float, s: Any
                ) -> tuple[Sequence[float], Sequence[float]]:
        """The wheel angles and currents the drives sample now (the plant may be changed)."""
        ...

    def sensed(self, t: float, accel: Any, gyro: Any, fix: Any) -> tuple[Any, Any, Any]:
        """What the IMU and GNSS report now."""
        ...

    def after_sync(self, robot: EmulatedRobot, t: float, s: Any) -> list[Frame | RawFrame]:
        """Frames the faults cause now (an EMCY of a protection), after the devices sampled."""
        ...


class RobotNode:
    """Async adapter: the emulated robot on a bus until stopped.

    In lockstep the port's clock follows SYNC (``CanPort(cycle_period=Ts)``),
    so the robot's frames, boot-up included, carry their wire times, and the
    wall-clock watchdog (``RobotOptions.watchdog``) stands in for the heartbeat
    of a controller that stopped producing SYNC. In real time ``tick`` runs at
    least every control period: physics, heartbeats and heartbeat consumers on
    the robot's own clock.

    The port hands over undecoded what the devices unpack themselves
    (``EmulatedRobot.raw_messages``) and the controller's messages the robot
    ignores (``ignored``: CTRL_DESIRED, CTRL_ESTIMATE): nobody reads their signals.

    A frame on one of the robot's own IDs that it did not send (a second plant
    on the channel, a trace replayed onto the bus with ``python -m can.player``)
    is ignored and counted by the port (``foreign_frames``); the first one is
    reported once (``second_producer``, logged as a warning), naming the ID and
    the node.
    """

    def __init__(self, robot: EmulatedRobot, port: CanPort) -> None:
        self.robot = robot
        self.port = port
        messages = port.codec.db.messages
        own = {m.name for m in messages if set(m.senders or ()) - {"CONTROLLER"}}
        self.ignored = frozenset(m.name for m in messages
                                 if m.name not in robot.read_messages and m.name not in own)
        """The controller's messages the robot does not act on (delivered undecoded)."""
        port.deliver_raw((*robot.raw_messages, *self.ignored))
        self.running = True
        self.watchdog_trips = 0
        self.send_errors = 0  # frame batches the bus refused (bus-off)
        self.failure: BaseException | None = None
        """What stopped the robot while the controller's port had it answer (``serve``)."""
        self._watchdog = 0.0 if robot.clock is not None else robot.options.watchdog
        self._last_sync = time.monotonic()
        self.second_producer: str | None = None
        """The report of the first frame on an own ID from another producer (made once)."""
        self._foreign_seen = 0
        port.claim(own)

    async def run(self) -> None:
        """Boot, then answer frames until ``stop()`` (or the task is cancelled).

        A failure while the controller's port had the robot answer (``serve``) ends
        this task with that exception, as if it had been raised here.
        """
        port, robot = self.port, self.robot
        self._send(robot.boot())
        wait = min(0.01, robot.Ts) if robot.clock is not None else 0.05
        self._last_sync = time.monotonic()
        while self.running:
            self.serve()  # answer everything queued before yielding
            if not self.running:
                break
            f = await port.recv(wait)
            if f is not None:
                self._answer(f)
        if self.failure is not None:
            raise self.failure

    def serve(self) -> bool:
        """Answer every frame already received, then the idle duties; True if any frame came.

        The body of ``run``'s loop, without its wait. In lockstep in one process the
        controller's port calls it (``CanPort.serve_peer``) when it has nothing to
        read, so a cycle needs no round of the event loop; a failure then stops the
        robot (``failure``, raised by ``run``) instead of reaching the controller.
        """
        if not self.running:
            return False
        recv, answer = self.port.recv_nowait, self._answer
        answered = False
        try:
            f = recv()
            while f is not None:
                answer(f)
                answered = True
                f = recv()
            self._idle()
        except Exception as exc:
            self.failure = exc
            self.running = False
            return False
        return answered

    def _answer(self, f: Frame) -> None:
        """React to one frame: the frames it causes are sent."""
        name = f.name
        if self._watchdog and name == _SYNC:
            self._last_sync = time.monotonic()
        out = self.robot.on_frame(name, f.signals)
        if out:  # most frames (RPDOs, ignored ones) answer nothing
            self._send(out)

    def _idle(self) -> None:
        """Nothing queued: flush the trace; real time: tick; lockstep: the watchdog.

        Also the report of a second producer of the robot's IDs, the first time.
        """
        robot = self.robot
        if self.port.foreign_total != self._foreign_seen:
            self._check_second_producer()
        trace = self.port.trace
        if trace is not None:
            trace.flush()
        if robot.clock is not None:
            self._send(robot.tick())
        elif (self._watchdog and time.monotonic() - self._last_sync > self._watchdog
              and robot.any_enabled):
            self.watchdog_trips += 1
            self._send(robot.controller_lost())

    def _check_second_producer(self) -> None:
        """Report (once) the first frame on an own ID that this robot did not send."""
        port = self.port
        new = port.foreign_total - self._foreign_seen
        self._foreign_seen = port.foreign_total
        if self.second_producer is not None or not port.foreign_frames:
            return
        ff = port.foreign_frames[-min(new, len(port.foreign_frames))]  # the first of them
        try:
            sender = port.codec.db.get_message_by_frame_id(ff.frame_id).senders[0]
        except (KeyError, IndexError):
            sender = "?"
        node = _NODE_IDS.get(sender)
        who = f"node {node} ({sender})" if node is not None else sender
        self.second_producer = (
            f"another producer of {who} is on this bus: frame 0x{ff.frame_id:03X} "
            f"({ff.name or 'frame'}) came from elsewhere (a second plant on this channel, or "
            "a trace replayed onto it); its frames are ignored, counted as foreign frames")
        _log.warning("emulated robot: %s", self.second_producer)

    def _send(self, frames: list[Frame | RawFrame]) -> None:
        """Send frames; a bus that refuses (bus-off) loses them: counted, the robot goes on."""
        try:
            self.port.send_frames(frames)
        except can.CanError:
            self.send_errors += 1

    def stop(self) -> None:
        self.running = False
