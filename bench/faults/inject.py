"""Putting configured faults into a run: the fault layer on the buses, faults inside the robot.

:class:`FaultRun` turns :class:`skidbench.bench.faults.spec.FaultSpec` records into

- :class:`skidbench.canbus.faults.FaultBus` wrappers around the controller's and the
  emulated robot's buses (frame faults; a node name targets the IDs the DBC
  lists for that node: what it sends, or what is addressed to it alone);
- :class:`RobotFaultSet`, called by the emulated robot at every SYNC: encoder
  glitch and loss and an over-current as the drive's sensors read them, the
  winding-temperature model and its over-temperature trip, the battery's sag,
  a friction step or a ground patch that appears, a stuck or saturated IMU;
- GNSS dropouts and jumps as the scenario's own [gnss] events
  (:func:`scenario_with_faults`).

It also watches the run from outside the controller (what the controller sent
on the wire, what the drives applied at every SYNC) so that
:func:`reaction` can say how many SYNC periods after a fault's onset the
controller reacted and the robot stood without voltage.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
from skidbench.bench.faults.spec import FaultSpec
from skidbench.bench.scenario import Scenario
from skidbench.bench.terrain import GroundPatch
from skidbench.canbus.faults import FaultBus, FrameFault, channel_idle_check, check_capacity
from skidbench.firmware_model.thermal import ThermalParams, WindingTemperature

from skidbench import dbc

DEVICE_NODES = {"drive1": "DRIVE1", "drive2": "DRIVE2", "drive3": "DRIVE3", "drive4": "DRIVE4",
                "imu": "IMU", "gnss": "GNSS", "refpose": "REFPOSE"}


def scenario_with_faults(sc: Scenario, specs: Iterable[FaultSpec]) -> Scenario:
    """The scenario with its GNSS faults as [gnss] dropouts and outliers (the GNSS model's own)."""
    dropouts, outliers = list(sc.gnss.dropouts), list(sc.gnss.outliers)
    period = 1.0 / sc.gnss.rate_hz
    for spec in specs:
        end = spec.end if math.isfinite(spec.end) else spec.start + 3600.0
        if spec.kind == "gnss_dropout":
            dropouts.append((spec.start, end))
        elif spec.kind == "gnss_jump":
            t = spec.start
            while t < end - 1e-9 and t < spec.start + 3600.0:
                outliers.append((t, spec.param("dx"), spec.param("dy")))
                t += period
    gnss = dataclasses.replace(sc.gnss, dropouts=tuple(dropouts), outliers=tuple(outliers))
    return dataclasses.replace(sc, gnss=gnss)


def _message_ids(codec: dbc.Codec, token: int | str) -> set[int]:
    if isinstance(token, int):
        return {token}
    lo, dash, hi = token.partition("-")
    if dash:
        try:
            a, b = int(lo, 0), int(hi, 0)
        except ValueError:
            raise ValueError(f"ids: {token!r} is not a range lo-hi") from None
        if not 0 <= a <= b <= 0x7FF:
            raise ValueError(f"ids: range {token!r} must be 0 <= lo <= hi <= 0x7FF")
        return set(range(a, b + 1))
    try:
        return {int(token, 0)}
    except ValueError:
        pass
    try:
        return {codec.frame_id(token)}
    except KeyError:
        raise ValueError(f"ids: {token!r} is neither a CAN ID nor a message of the DBC") from None


def frame_target(spec: FaultSpec, codec: dbc.Codec) -> tuple[str, str, frozenset[int] | None]:
    """(side, direction, IDs) of a frame fault: side 'controller' or 'robot'; None: every ID."""
    from skidbench.bench.faults.spec import DEFAULT_NODE

    node, direction = DEFAULT_NODE.get(spec.kind, ("robot", "tx"))
    node = spec.node or node
    direction = spec.direction or direction
    ids: set[int] | None = None
    if spec.ids is not None:
        ids = set()
        for token in spec.ids:
            ids |= _message_ids(codec, token)
    device = DEVICE_NODES.get(node)
    if device is not None:
        msgs = codec.db.messages
        if direction == "tx":
            own = {m.frame_id for m in msgs if device in (m.senders or ())}
        else:  # addressed to this device alone (broadcasts reach every device: node=robot)
            own = {m.frame_id for m in msgs
                   if {r for s in m.signals for r in s.receivers} == {device}}
        ids = own if ids is None else ids & own
        node = "robot"
    return node, direction, None if ids is None else frozenset(ids)


def _frame_fault(spec: FaultSpec, direction: str, ids: frozenset[int] | None, seed: int
                 ) -> FrameFault:
    p = dict(spec.params)
    kw: dict[str, Any] = {}
    for key in ("rate", "burst", "delay", "jitter", "hold", "bits", "dlc", "frame_rate",
                "data", "count"):
        if key in p and p[key] is not None:
            kw[key] = p[key]
    if "id" in p:
        kw["flood_id"] = p["id"]
    return FrameFault(spec.kind, start=spec.start, end=spec.end, direction=direction,
                      ids=ids, seed=p.get("seed", 0) or seed, label=spec.label, **kw)


@dataclass
class _Act:
    """One robot fault's counters: SYNC samples it acted on, first and last time."""

    spec: FaultSpec
    samples: int = 0
    first: float = math.nan
    last: float = math.nan
    state: dict[str, Any] = field(default_factory=dict)

    def mark(self, t: float) -> None:
        self.samples += 1
        if self.first != self.first:
            self.first = t
        self.last = t

    def active(self, t: float) -> bool:
        eps = 1e-9
        return self.spec.start - eps <= t < self.spec.end - eps

    def record(self) -> dict[str, Any]:
        out = {"kind": self.spec.kind, "label": self.spec.label,
               "window": [self.spec.start, None if math.isinf(self.spec.end) else self.spec.end],
               "params": {k: v for k, v in self.spec.params if v is not None},
               "samples_affected": self.samples,
               "first": None if self.first != self.first else self.first,
               "last": None if self.last != self.last else self.last}
        out.update({k: v for k, v in self.state.items() if not k.startswith("_")})
        return out


class RobotFaultSet:
    """Faults inside the emulated robot (bench.robot.RobotFaults), acting at every SYNC."""

    def __init__(self, specs: Sequence[FaultSpec], scenario: Scenario) -> None:
        self.acts = [_Act(s) for s in specs]
        for act in self.acts:  # a patch is checked before the run (ScenarioError), not at onset
            if act.spec.kind == "terrain_patch":
                act.state["_patch"] = _patch(act.spec)
        self.scenario = scenario
        d = scenario.drives
        self.inc_per_rad = d.encoder_increments * d.n / (2 * math.pi)
        self.R_a = d.R_a
        self._t_prev: float | None = None
        self.log: list[tuple[float, bool, bool]] = []  # per SYNC: t, all demands 0, hb lost
        self._frames: list[Any] = []

    # the robot's hooks ---------------------------------------------------------------------
    def at_sync(self, robot: Any, t: float, s: Any) -> tuple[Sequence[float], Sequence[float]]:
        theta, current = list(s.theta), list(s.current)
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        self._t_prev = t
        for act in self.acts:
            kind, on = act.spec.kind, act.active(t)
            if kind == "overtemp":
                self._overtemp(act, robot, t, s, dt)
                continue
            if kind in ("mu_step", "terrain_patch", "supply_sag"):
                self._plant_fault(act, robot, t, s, on)
                continue
            if not on:
                continue
            j = act.spec.param("drive") - 1 if "drive" in dict(act.spec.params) else 0
            if kind == "encoder_glitch":
                theta[j] += act.spec.param("counts") / self.inc_per_rad
                act.mark(t)
            elif kind == "encoder_loss":
                frozen = act.state.setdefault("_theta", theta[j])
                theta[j] = frozen
                act.mark(t)
            elif kind == "emcy_overcurrent":
                current[j] = math.copysign(act.spec.param("current"), current[j] or 1.0)
                act.mark(t)
        return theta, current

    def sensed(self, t: float, accel: Any, gyro: Any, fix: Any) -> tuple[Any, Any, Any]:
        for act in self.acts:
            kind = act.spec.kind
            if kind not in ("imu_stuck", "imu_saturated") or not act.active(t):
                continue
            act.mark(t)
            if kind == "imu_stuck":
                accel, gyro = act.state.setdefault("_held", (accel, gyro))
            else:
                a, g = act.spec.param("accel"), act.spec.param("gyro")
                accel = (min(max(accel[0], -a), a), min(max(accel[1], -a), a), *accel[2:])
                gyro = tuple(min(max(v, -g), g) for v in gyro)
        return accel, gyro, fix

    def after_sync(self, robot: Any, t: float, s: Any) -> list[Any]:
        out, self._frames = self._frames, []
        drives = robot.drives
        zero = all(dev.voltage_demand == 0.0 for dev in drives)
        hb_lost = any(dev.HEARTBEAT_LOST in dev.active_errors for dev in drives)
        self.log.append((t, zero, hb_lost))
        return out

    # the faults -----------------------------------------------------------------------------
    def _overtemp(self, act: _Act, robot: Any, t: float, s: Any, dt: float) -> None:
        sp = act.spec
        j = sp.param("drive") - 1
        model = act.state.get("_model")
        if not act.active(t):
            return
        if model is None:
            model = WindingTemperature(ThermalParams(T_max=sp.param("T_max")),
                                       ambient=sp.param("ambient"), winding=sp.param("winding"),
                                       housing=sp.param("housing"))
            act.state["_model"] = model
            dt = 0.0
        act.mark(t)
        T = model.step(s.current[j] ** 2 * self.R_a, dt)
        act.state["winding_max"] = max(act.state.get("winding_max", -math.inf), T)
        if model.params.T_max < T and "tripped_at" not in act.state:
            act.state["tripped_at"] = t
            dev = robot.drives[j]
            self._frames += dev.raise_error(dev.OVERTEMPERATURE)

    def _plant_fault(self, act: _Act, robot: Any, t: float, s: Any, on: bool) -> None:
        sp, plant = act.spec, robot.plant
        applied = "_saved" in act.state
        if sp.kind == "supply_sag":
            if not on:
                if applied:
                    plant.set_supply(act.state.pop("_saved"))
                return
            if not applied:
                act.state["_saved"] = plant.p.U_max
            U_oc = sp.param("U_oc") or plant.p.U_max
            R_i = sp.param("R_i")
            power = sum(u * i for u, i in zip(s.u, s.current, strict=True))
            disc = U_oc * U_oc - 4.0 * R_i * power  # U = U_oc - R_i P / U
            U = 0.5 * (U_oc + math.sqrt(disc)) if disc > 0 else 0.5 * U_oc
            plant.set_supply(U)
            act.state["supply_min"] = min(act.state.get("supply_min", math.inf), U)
            act.state["supply_max"] = max(act.state.get("supply_max", -math.inf), U)
            act.mark(t)
            return
        if on and not applied:
            act.state["_saved"] = plant.p
            if sp.kind == "mu_step":
                new = dataclasses.replace(plant.p, mu_s=(sp.param("mu_s"),) * 4,
                                          mu_k=(sp.param("mu_k"),) * 4)
            else:
                new = dataclasses.replace(plant.p, patches=(*plant.p.patches,
                                                            act.state["_patch"]))
            plant.set_constants(new)
            act.mark(t)
        elif on:
            act.mark(t)
        elif applied and t >= sp.end - 1e-9:
            plant.set_constants(act.state.pop("_saved"))


def _patch(spec: FaultSpec) -> GroundPatch:
    """The ground patch a terrain_patch fault lays down (checked as [[ground.patches]] are)."""
    from skidbench.bench.scenario import _build_patches

    table: dict[str, Any] = {k: spec.param(k) for k in ("x_min", "x_max", "y_min", "y_max")}
    for key in ("surface", "mu_s", "mu_k"):
        if spec.param(key) is not None:
            table[key] = spec.param(key)
    table["name"] = spec.label
    return _build_patches([table])[0]


def check_faults(specs: Sequence[FaultSpec], scenario: Scenario,
                 codec: dbc.Codec | None = None, bitrate: int | None = None) -> None:
    """Resolve every fault's target and parameters now (FaultError naming the fault);
    an injecting fault within what the wire carries at ``bitrate`` (default the DBC's)."""
    from skidbench.bench.faults.spec import FaultError
    from skidbench.bench.scenario import ScenarioError

    for i, spec in enumerate(specs):
        try:
            FaultRun([spec], scenario, codec, bitrate)
        except (ValueError, ScenarioError) as exc:
            raise FaultError(f"fault {i} ({spec.label}): {exc}") from None


def _planned_end(scenario: Scenario) -> float:
    """When the scenario's run ends (s): its manoeuvre and settle time, whole periods."""
    from skidbench.bench.simulate import run_steps
    from skidbench.controllers.trajectory import desired_trajectory

    Ts = scenario.control.Ts
    try:
        return run_steps(desired_trajectory(scenario.motion.spec), Ts) * Ts
    except ValueError:  # no feasible manoeuvre (a node alone on the bus): no known end
        return math.inf


class FaultRun:
    """Every configured fault of one run, installed through ``run_on_bus(setup=...)``."""

    def __init__(self, specs: Sequence[FaultSpec], scenario: Scenario,
                 codec: dbc.Codec | None = None, bitrate: int | None = None) -> None:
        """``bitrate``: the bus's (default the DBC's); ValueError for an injecting fault
        that asks more frames than the wire carries
        (:func:`skidbench.canbus.faults.check_capacity`)."""
        from skidbench.canbus.busload import database_bitrate

        self.specs = tuple(specs)
        self.codec = codec or dbc.default_codec()
        self.Ts = scenario.control.Ts
        self.bitrate = bitrate or database_bitrate(self.codec.db)
        run_end = _planned_end(scenario)
        self.frame: dict[str, list[FrameFault]] = {"controller": [], "robot": []}
        robot_specs = []
        self._where: list[FrameFault | int | None] = []  # per spec: its fault, or robot index
        for i, spec in enumerate(self.specs):
            if spec.family == "frame":
                side, direction, ids = frame_target(spec, self.codec)
                fault = _frame_fault(spec, direction, ids, scenario.seed + i)
                if fault.kind == "random_frames" and math.isinf(fault.end):
                    fault.spread_end = run_end
                window = min(fault.end, run_end) - fault.start
                check_capacity(fault.kind, self.bitrate, frame_rate=fault.frame_rate,
                               dlc=len(fault.data), count=fault.count, window=window)
                self.frame[side].append(fault)
                self._where.append(fault)
            elif spec.family == "robot":
                self._where.append(len(robot_specs))
                robot_specs.append(spec)
            else:
                self._where.append(None)
        self.robot_faults = RobotFaultSet(robot_specs, scenario)
        self.sent: list[tuple[float, int, bytes]] = []  # what the controller put on the wire
        self._cycle_time: Any = time.monotonic
        self.buses: dict[str, FaultBus] = {}
        self._watch = {self.codec.frame_id(dbc.drive_frame_name("RPDO1", n))
                       for n in dbc.DRIVE_NODES} | {self.codec.frame_id(dbc.NMT)}

    def _observe(self, msg: can.Message) -> None:
        if msg.arbitration_id in self._watch:  # at the SYNC cycle's time (floods move wire time)
            self.sent.append((self._cycle_time(), msg.arbitration_id, bytes(msg.data)))

    def setup(self, robot_node: Any, node: Any) -> None:
        """Wrap both nodes' buses in the fault layer; hook the robot's faults in."""
        self.setup_controller(node)
        self.setup_robot(robot_node)

    def setup_controller(self, node: Any) -> None:
        """The controller's side alone (``skidbench controller``)."""
        self._cycle_time = self._wrap("controller", node.port, self._observe)

    def setup_robot(self, robot_node: Any) -> None:
        """The emulated robot's side alone (``skidbench plant``)."""
        self._wrap("robot", robot_node.port, None)
        robot_node.robot.faults = self.robot_faults

    def sides(self) -> set[str]:
        """Where the configured faults act: 'controller' and/or 'robot'."""
        out = {side for side, faults in self.frame.items() if faults}
        if self.robot_faults.acts or any(s.family == "scenario" for s in self.specs):
            out.add("robot")
        return out

    def _wrap(self, side: str, port: Any, observer: Any) -> Any:
        if port.simulated:
            clock = port.cycle_time
        else:  # real time: seconds since the node started
            t0 = time.monotonic()

            def clock() -> float:
                return time.monotonic() - t0
        fb = FaultBus(port.bus, self.frame[side], clock=clock, observer=observer)
        port.use_bus(fb)
        if port.simulated and channel_idle_check(fb.bus) is not None:
            port.idle = fb.idle  # a lost frame is not waited for (lockstep, one process)
        self.buses[side] = fb
        return clock

    def records(self) -> list[dict[str, Any]]:
        """What was injected, when, how many frames or samples (metrics.json's ``faults``)."""
        out: list[dict[str, Any]] = []
        for i, spec in enumerate(self.specs):
            where = self._where[i]
            if isinstance(where, FrameFault):
                rec = where.record()
                rec["node"] = spec.node or frame_target(spec, self.codec)[0]
            elif where is not None:
                rec = self.robot_faults.acts[where].record()
            else:
                rec = {"kind": spec.kind, "label": spec.label,
                       "window": [spec.start, None if math.isinf(spec.end) else spec.end],
                       "params": dict(spec.params),
                       "applied_as": "scenario gnss dropouts/outliers"}
            rec["kind"] = spec.alias or spec.kind
            rec["onset"] = self.onset(spec, i)
            out.append(rec)
        return out

    # measuring ------------------------------------------------------------------------------
    def onset(self, spec: FaultSpec, index: int | None = None) -> float | None:
        """When the fault first acted (heartbeat loss: when a drive's consumer declared it;
        over-temperature: when the winding passed its limit)."""
        where = self._where[self.specs.index(spec) if index is None else index]
        if spec.alias == "heartbeat_loss":
            lost = [t for t, _, hb in self.robot_faults.log if hb]
            return lost[0] if lost else None
        if isinstance(where, FrameFault):
            return None if where.first != where.first else where.first
        if where is not None:
            act = self.robot_faults.acts[where]
            if spec.kind == "overtemp":
                return act.state.get("tripped_at")
            return None if act.first != act.first else act.first
        return spec.start

    def reaction(self, onset: float | None) -> tuple[int | None, int | None]:
        """(detect, stop) SYNC periods after ``onset``, from the wire and the drives.

        detect: the controller's first cycle from which it only commanded 0 V (or
        disabled the drives, or left NMT Operational) to the end; stop: the first
        SYNC from which every drive applies 0 V to the end. None: never (or no onset).
        """
        if onset is None:
            return None, None
        Ts = self.Ts
        k_on = round(onset / Ts)
        cycles: dict[int, bool] = {}
        nmt = self.codec.frame_id(dbc.NMT)
        for ts, fid, data in self.sent:
            c = math.floor(ts / Ts + 1e-6)
            if fid == nmt:
                stopping = data[:1] != b"\x01"
            else:
                cw = int.from_bytes(data[0:2], "little")
                volts = int.from_bytes(data[2:4], "little", signed=True)
                stopping = volts == 0 or cw != 0x0F
            cycles[c] = cycles.get(c, True) and stopping
        detect = None
        for c in sorted(cycles, reverse=True):
            if c < k_on or not cycles[c]:
                break
            detect = c
        stop = None
        for t, zero, _ in reversed(self.robot_faults.log):
            k = round(t / Ts)
            if k < k_on or not zero:
                break
            stop = k
        return (None if detect is None else detect - k_on), (None if stop is None else stop - k_on)
