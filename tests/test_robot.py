"""The emulated robot's frame-level core (bench.robot): records, routes, ignored messages."""

from __future__ import annotations

import numpy as np
from skidbench.bench.robot import RECORD_LENGTH, EmulatedRobot, RobotNode
from skidbench.bench.timeseries import PLANT_COLUMNS, plant_row
from skidbench.canbus.interfaces import open_bus
from skidbench.canbus.port import CanPort

from skidbench import dbc

ENABLE = (0x06, 0x0F)


def _rpdo(codec: dbc.Codec, node: int, cw: int, volts: float) -> tuple[str, bytes]:
    name = dbc.drive_frame_name("RPDO1", node)
    return name, codec.encode(name, {"Controlword": cw, "VoltageCommand": volts})


def _started(scenario, record=None) -> EmulatedRobot:
    """A booted robot, every node Operational, every drive in Operation enabled."""
    robot = EmulatedRobot(scenario, record=record)
    robot.boot()
    robot.on_frame(dbc.NMT, {"NMT_Command": 1, "NMT_Node": 0})
    for cw in ENABLE:
        for node in dbc.DRIVE_NODES:
            robot.on_frame(*_rpdo(robot.codec, node, cw, 0.0))
    return robot


def test_record_row_is_the_sync_index_and_the_plant_row(scenario) -> None:
    """Each SYNC records [k, *plant_row(snapshot at SYNC k)], a fresh array every time."""
    rows: list[np.ndarray] = []
    robot = _started(scenario, record=rows.append)
    expected = []
    for k in range(6):
        for node in dbc.DRIVE_NODES:
            robot.on_frame(*_rpdo(robot.codec, node, 0x0F, 3.0 * node))
        robot.on_frame(dbc.SYNC, {})
        expected.append([k, *plant_row(robot.plant.snapshot())])
    assert len(rows) == 6
    assert len(rows[0]) == RECORD_LENGTH == 1 + len(PLANT_COLUMNS)
    assert len({id(r) for r in rows}) == 6  # nobody's row is overwritten later
    for row, want in zip(rows, expected, strict=True):
        assert row.tolist() == want
    assert rows[-1][1 + PLANT_COLUMNS.index("u4")] > 0.0  # the drives applied the commands


def test_frames_the_robot_does_not_act_on_answer_nothing(scenario) -> None:
    robot = _started(scenario)
    assert robot.on_frame("CTRL_DESIRED", b"\x00" * 8) == []
    assert robot.on_frame("NO_SUCH_MESSAGE", {}) == []
    assert {dbc.SYNC, dbc.NMT, dbc.BENCH_RESET} <= robot.read_messages
    assert set(robot.raw_messages) <= robot.read_messages


def test_node_takes_the_ignored_controller_messages_undecoded(scenario) -> None:
    """CTRL_DESIRED/CTRL_ESTIMATE reach the robot as data bytes; what it reads stays decoded."""
    codec = dbc.default_codec()
    robot_bus = open_bus("skidbench", "robot-ignored")
    ctrl_bus = open_bus("skidbench", "robot-ignored")
    try:
        robot = EmulatedRobot(scenario, codec=codec)
        port = CanPort(robot_bus, codec, cycle_period=scenario.control.Ts)
        node = RobotNode(robot, port)
        assert node.ignored == {"CTRL_DESIRED", "CTRL_ESTIMATE"}
        sender = CanPort(ctrl_bus, codec, cycle_period=scenario.control.Ts)
        desired = {s: 0.0 for s in codec.signal_names("CTRL_DESIRED")}
        sender.send("CTRL_DESIRED", desired)
        sender.send(dbc.NMT, {"NMT_Command": 1, "NMT_Node": 0})
        first, second = port.recv_nowait(), port.recv_nowait()
        assert first.name == "CTRL_DESIRED" and first.signals == codec.encode(
            "CTRL_DESIRED", desired)
        assert second.name == dbc.NMT and second.signals["NMT_Command"] == 1
        assert port.stats.by_name == {"CTRL_DESIRED": 1, dbc.NMT: 1}
    finally:
        robot_bus.shutdown()
        ctrl_bus.shutdown()


def test_a_robot_failure_while_the_controller_waits_stops_the_robot_not_the_controller(
        scenario) -> None:
    """Lockstep in one process the controller's port has the robot answer (serve_peer): a
    fault in the robot then ends the robot's task with it, and the controller stops safely."""
    from skidbench.bench.can_run import run_on_bus
    from skidbench.bench.scenario import load_scenario

    tiny = load_scenario(overrides=["motion.L1=0.3", "motion.L2=0.3", "motion.R_t=1.0",
                                    "motion.phi=0.3", "motion.settle_time=0.0"])
    seen: dict[str, object] = {}

    def setup(robot_node, node) -> None:
        robot = robot_node.robot
        on_frame = robot.on_frame
        seen["served"] = node.port.serve_peer == robot_node.serve

        def failing(name, signals):
            if name == dbc.SYNC and robot.syncs == 60:
                raise RuntimeError("drive firmware crashed")
            return on_frame(name, signals)

        robot.on_frame = failing

    res = run_on_bus(tiny, "A", interface="skidbench", channel="robot-fails", setup=setup)
    assert seen["served"]
    assert res.outcome.exit_code == 1
    assert res.outcome.reason == "emulated robot stopped: RuntimeError: drive firmware crashed"
    assert 0 < res.outcome.cycles < 60
