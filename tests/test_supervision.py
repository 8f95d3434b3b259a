"""Supervision as on the robot: the plant's own clock, the drives' consumers, the watchdog,
plant loss, sessions that never continue someone else's motion."""

from __future__ import annotations

import asyncio
import math
import time

import can
import pytest
from conftest import TINY_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.plant.dynamics import X as X_STATE
from skidbench.bench.plant.plant import Plant
from skidbench.bench.robot import EmulatedRobot, RobotNode, RobotOptions
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.interfaces import open_bus
from skidbench.canbus.port import CanPort

from skidbench import dbc

TINY = list(TINY_MOTION)
"""A 0.5 s manoeuvre (benchmarks/speed.py's TINY_MOTION)."""
ENABLE = (0x06, 0x07, 0x0F)


@pytest.fixture(scope="module")
def tiny():
    return load_scenario(overrides=[*TINY, "motion.settle_time=0.3"])


def _codes(frames, name="EMCY_"):
    return [(f.name, int(f.signals["ErrorCode"])) for f in frames if f.name.startswith(name)]


# ------------------------------------------------------------------- the plant's own clock
class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _coasting(robot: EmulatedRobot, w: float = 6.0) -> None:
    robot.plant.set_wheel_speeds([w] * 4, vx=robot.scenario.robot.wheel_radius * w)


def test_realtime_plant_moves_on_its_own_clock_without_sync(scenario) -> None:
    """No SYNC for 3.8 s: the plant follows the robot's clock, as many short steps would."""
    clock = FakeClock()
    robot = EmulatedRobot(scenario, clock=clock)
    _coasting(robot)
    reference = Plant(scenario)
    reference.set_wheel_speeds([6.0] * 4, vx=scenario.robot.wheel_radius * 6.0)
    Ts = scenario.control.Ts
    while clock.t < 3.8 - 1e-9:  # the node ticks between frames: here every 50 ms
        clock.t = round(clock.t + 0.05, 9)
        robot.tick()
    for _ in range(round(3.8 / Ts)):
        reference.step([0.0] * 4, Ts)
    a, b = robot.plant.snapshot(), reference.snapshot()
    assert a.t == pytest.approx(3.8, abs=1e-9)
    x_robot, x_ref = a.X, b.X
    assert x_ref > 0.01 and x_robot == pytest.approx(x_ref, rel=1e-6)  # coasted, not 340 m
    assert math.hypot(a.vx - b.vx, a.vy - b.vy) < 1e-9


def test_realtime_sync_after_a_long_pause_samples_the_plant_where_it_is(scenario) -> None:
    clock = FakeClock()
    robot = EmulatedRobot(scenario, clock=clock)
    _coasting(robot)
    robot.on_frame("SYNC", {"SYNC_Counter": 1})
    clock.t = 3.8  # the controller paused, the robot's time went on
    robot.on_frame("SYNC", {"SYNC_Counter": 2})
    s = robot.plant.snapshot()
    assert s.t == pytest.approx(3.8)
    assert 0.01 < s.X < 3.0 and abs(s.vx) < 1.0  # 0.75 m/s and braking: never 90 m/s


def test_a_fault_between_syncs_closes_the_physics_interval_at_that_moment(scenario) -> None:
    """Voltage applied until the heartbeat consumer trips, 0 V after: integrated piecewise."""
    clock = FakeClock()
    robot = EmulatedRobot(scenario, RobotOptions(controller_heartbeat_timeout=0.05),
                          clock=clock)
    robot.boot()
    robot.on_frame("NMT", {"NMT_Command": 1, "NMT_Node": 0})
    robot.on_frame("HEARTBEAT_127", {"NMT_State": 5})
    for cw in ENABLE:
        for n in dbc.DRIVE_NODES:
            robot.on_frame(f"RPDO1_{n}", robot.codec.encode(
                f"RPDO1_{n}", {"Controlword": cw, "VoltageCommand": 12.0}))
    robot.on_frame("SYNC", {"SYNC_Counter": 1})  # latches 12 V
    assert robot.any_enabled
    clock.t = 0.052  # heartbeat lost at 0.052 s: 12 V until then
    out = robot.tick()
    assert {code for _, code in _codes(out)} == {0x8130}
    assert not robot.any_enabled and robot.plant.t == pytest.approx(0.052)
    clock.t = 0.2
    robot.tick()
    reference = Plant(scenario)
    reference.step([12.0] * 4, 0.052)
    reference.step([0.0] * 4, 0.2 - 0.052)
    x_robot, x_ref = robot.plant.snapshot().X, reference.snapshot().X
    assert x_robot == pytest.approx(x_ref, rel=1e-9)


# ------------------------------------------------------- the drives supervise the controller
class FakeController:
    """Just enough of a controller to enable the drives, then misbehave on purpose."""

    def __init__(self, channel: str, simulated: bool) -> None:
        self.bus = open_bus("skidbench", channel)
        self.port = CanPort(self.bus, dbc.default_codec(), simulated=simulated,
                            cycle_period=0.005 if simulated else None)
        self.frames: list = []

    async def settle(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            await asyncio.sleep(0.001 if seconds else 0)
            while (f := self.port.recv_nowait()) is not None:
                self.frames.append(f)
            if time.monotonic() >= end:
                return

    async def enable(self, volts: float = 6.0) -> None:
        self.port.send("NMT", {"NMT_Command": 1, "NMT_Node": 0})
        for cw in ENABLE:
            self.port.send("SYNC", {"SYNC_Counter": 1})
            self.port.send("HEARTBEAT_127", {"NMT_State": 5})
            await self.settle()
            for n in dbc.DRIVE_NODES:
                self.port.send(f"RPDO1_{n}", {"Controlword": cw, "VoltageCommand": volts})
            await self.settle()
        self.port.send("SYNC", {"SYNC_Counter": 1})
        await self.settle()

    def close(self) -> None:
        self.bus.shutdown()


async def _robot_with(channel: str, scenario, options: RobotOptions, realtime: bool):
    clock = None
    if realtime:
        t0 = time.monotonic()
        clock = lambda: time.monotonic() - t0  # noqa: E731
    bus = open_bus("skidbench", channel)
    port = CanPort(bus, dbc.default_codec(), simulated=not realtime,
                   cycle_period=None if realtime else scenario.control.Ts,
                   poll_interval=0.0 if not realtime else 0.0002)
    node = RobotNode(EmulatedRobot(scenario, options, clock=clock), port)
    task = asyncio.create_task(node.run())
    await asyncio.sleep(0)
    return node, task, bus


async def _stop(node, task, bus) -> None:
    node.stop()
    await asyncio.wait_for(task, 2.0)
    bus.shutdown()


@pytest.mark.wallclock
async def test_lockstep_watchdog_faults_the_drives_of_a_dead_controller(scenario) -> None:
    """No SYNC for the watchdog's wall seconds while enabled: EMCY 0x8130 from every drive,
    0 V, Fault; simulated time stood still, so only the wall clock could tell."""
    node, task, bus = await _robot_with("sv-watchdog", scenario, RobotOptions(watchdog=0.2),
                                        realtime=False)
    ctrl = FakeController("sv-watchdog", simulated=True)
    try:
        await ctrl.enable()
        assert node.robot.any_enabled
        assert max(d.voltage_demand for d in node.robot.drives) == pytest.approx(6.0)
        await ctrl.settle(0.5)  # the controller is dead: no SYNC, no heartbeat
        assert sorted(_codes(ctrl.frames)) == [(f"EMCY_{n}", 0x8130) for n in dbc.DRIVE_NODES]
        assert not node.robot.any_enabled and node.watchdog_trips == 1
        assert [d.voltage_demand for d in node.robot.drives] == [0.0] * 4
        assert all(d.cia402_state.name == "FAULT" for d in node.robot.drives)
    finally:
        ctrl.close()
        await _stop(node, task, bus)


@pytest.mark.wallclock
async def test_lockstep_watchdog_stays_quiet_while_sync_comes(scenario) -> None:
    node, task, bus = await _robot_with("sv-watchdog-ok", scenario, RobotOptions(watchdog=0.2),
                                        realtime=False)
    ctrl = FakeController("sv-watchdog-ok", simulated=True)
    try:
        await ctrl.enable()
        for k in range(40):  # 0.4 s of wall time, SYNC every 10 ms, commands and heartbeat
            ctrl.port.send("SYNC", {"SYNC_Counter": k % 240 + 1})
            if k % 10 == 0:
                ctrl.port.send("HEARTBEAT_127", {"NMT_State": 5})
            for n in dbc.DRIVE_NODES:
                ctrl.port.send(f"RPDO1_{n}", {"Controlword": 0x0F, "VoltageCommand": 6.0})
            await ctrl.settle(0.01)
        assert _codes(ctrl.frames) == [] and node.robot.any_enabled
    finally:
        ctrl.close()
        await _stop(node, task, bus)


@pytest.mark.wallclock
@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
async def test_rpdo_timeout_in_both_time_models(realtime, scenario) -> None:
    """SYNC and heartbeat go on but no command comes: EMCY 0x8250 after 10 SYNCs, 0 V."""
    node, task, bus = await _robot_with(f"sv-rpdo-{realtime}", scenario, RobotOptions(),
                                        realtime)
    ctrl = FakeController(f"sv-rpdo-{realtime}", simulated=not realtime)
    try:
        await ctrl.enable()
        for k in range(12):
            ctrl.port.send("SYNC", {"SYNC_Counter": k + 2})
            ctrl.port.send("HEARTBEAT_127", {"NMT_State": 5})
            await ctrl.settle(0.005 if realtime else 0.0)
        await ctrl.settle(0.02)
        assert {code for _, code in _codes(ctrl.frames)} == {0x8250}
        assert not node.robot.any_enabled
    finally:
        ctrl.close()
        await _stop(node, task, bus)


@pytest.mark.wallclock
async def test_realtime_heartbeat_consumer_faults_the_drives_and_the_plant_runs_on(
        scenario) -> None:
    node, task, bus = await _robot_with("sv-hb-rt", scenario, RobotOptions(), realtime=True)
    ctrl = FakeController("sv-hb-rt", simulated=False)
    try:
        await ctrl.enable(volts=8.0)
        t_dead = node.robot.now()
        await ctrl.settle(0.75)  # the controller is dead: no SYNC, no heartbeat for 0.75 s
        assert sorted(_codes(ctrl.frames)) == [(f"EMCY_{n}", 0x8130) for n in dbc.DRIVE_NODES]
        assert not node.robot.any_enabled
        # the physics kept running on the robot's clock without a single SYNC
        assert node.robot.plant.t > t_dead + 0.6
        assert node.robot.plant.snapshot().X > 0.0
    finally:
        ctrl.close()
        await _stop(node, task, bus)


# ------------------------------------------------------------------------ plant loss
def _mute_robot_after(cycle: int):
    """A setup hook: the emulated robot's frames stop reaching the bus after ``cycle``."""
    state: dict = {}

    def setup(robot_node, node) -> None:
        port = robot_node.port

        def muted(send):  # DBC-encoded frames (send) and PDOs packed by a drive (send_data)
            def maybe(name, values):
                if not state.get("lost"):
                    return send(name, values)
                return 0.0
            return maybe

        port.send, port.send_data = muted(port.send), muted(port.send_data)
        progress = node.on_cycle

        def on_cycle(k, n):
            if k == cycle:
                state["lost"] = True
                state["syncs"] = node.syncs_sent
            if progress is not None:
                progress(k, n)

        node.on_cycle = on_cycle

    return setup, state


@pytest.mark.wallclock
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_plant_loss_stops_commanding_motion_within_three_sync_periods(mode, tiny,
                                                                      tmp_path) -> None:
    setup, state = _mute_robot_after(60)
    trace = tmp_path / "t.log"
    res = run_on_bus(tiny, "A", mode=mode, channel=f"sv-loss-{mode}", trace_path=trace,
                     setup=setup, node_config={"frame_timeout": 0.2})
    assert res.outcome.exit_code == 1
    assert res.outcome.reason.startswith("plant lost: no drive answered SYNC for 3 cycles")
    codec = dbc.default_codec()
    decoded = [codec.decode(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(trace))]
    syncs = [i for i, (name, _) in enumerate(decoded) if name == "SYNC"]
    lost_at = syncs[state["syncs"]]  # the first SYNC no drive answered
    after = [(name, s) for name, s in decoded[lost_at:] if name.startswith("RPDO1_")]
    assert after, "the controller commanded nothing at all after the loss"
    assert all(s["VoltageCommand"] == 0.0 for _, s in after)  # 0 V from the first missing
    syncs_after = sum(1 for name, _ in decoded[lost_at:] if name == "SYNC")
    assert syncs_after <= 4  # 3 missing cycles, then the safe stop's SYNC
    assert res.metrics["timing"]["zeroed_commands"] >= 8


# ----------------------------------------------------------- sessions and others' motion
def test_a_robot_found_moving_is_held_until_it_stands_still(tiny) -> None:
    def setup(robot_node, node) -> None:
        robot = robot_node.robot
        w = 30.0  # an earlier session left it at 3.75 m/s
        robot.plant.set_wheel_speeds([w] * 4, vx=robot.scenario.robot.wheel_radius * w)

    res = run_on_bus(tiny, "B", setup=setup)
    assert res.outcome.exit_code == 0, res.outcome.reason
    assert any("moving at start" in note for note in res.outcome.notes)
    first = res.control_log.arrays()
    assert abs(first["vx_ref"][0]) < 0.01 and abs(first["omega_m1"][0]) < 0.05


def test_a_robot_that_never_comes_to_rest_refuses_the_start(tiny) -> None:
    def setup(robot_node, node) -> None:
        robot = robot_node.robot
        robot.plant.set_wheel_speeds([30.0] * 4, vx=3.75)

    res = run_on_bus(tiny, "B", setup=setup, node_config={"rest_timeout": 0.05})
    assert res.outcome.exit_code == 1 and res.outcome.cycles == 0
    assert res.outcome.reason.startswith("refusing to start: the robot is moving")


def test_another_sync_producer_refuses_the_start(tiny) -> None:
    """A controller session is already running (its SYNC on the bus): refuse, say why."""
    others = []

    def setup(robot_node, node) -> None:
        other = open_bus("virtual", "sv-taken")
        others.append(other)
        port = CanPort(other, dbc.default_codec(), simulated=True, cycle_period=0.005)
        port.send("SYNC", {"SYNC_Counter": 7})

    try:
        res = run_on_bus(tiny, "A", channel="sv-taken", setup=setup)
    finally:
        for bus in others:
            bus.shutdown()
    assert res.outcome.exit_code == 1 and res.outcome.cycles == 0
    assert "refusing to start" in res.outcome.reason
    assert "another controller is producing SYNC" in res.outcome.reason


def test_reset_world_gives_a_fresh_robot_and_the_same_indexes(tiny) -> None:
    first = run_on_bus(tiny, "B")
    box = {}

    def setup(robot_node, node) -> None:
        robot = robot_node.robot  # someone else's motion, then the reset puts it back
        robot.plant.set_wheel_speeds([30.0] * 4, vx=3.75)
        robot.plant.y[X_STATE] = 5.0  # 5 m away
        box["robot"] = robot

    again = run_on_bus(tiny, "B", setup=setup, node_config={"reset_world": True})
    assert again.outcome.exit_code == 0 and box["robot"].resets == 1
    assert again.outcome.notes == []
    for key in ("e_p_max", "eps_p", "E", "e_omega_max"):
        assert again.metrics[key] == first.metrics[key], key
