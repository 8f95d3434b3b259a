"""The CAN bench end to end: lockstep runs on the virtual bus, traces, faults, equivalence."""

from __future__ import annotations

import asyncio
import math
import shutil
import subprocess
import sys

import can
import numpy as np
import pytest
from conftest import SHORT_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.robot import RobotOptions
from skidbench.bench.scenario import load_scenario
from skidbench.bench.simulate import run_direct
from skidbench.canbus.interfaces import BusError, open_bus, socketcan_available
from skidbench.canbus.trace import SIM_EPOCH

from skidbench import dbc

SHORT = list(SHORT_MOTION)

# Quantisation steps of what the controller sees on the bus (DBC LSBs / encoder)
ENCODER_SPEED_STEP = 2 * math.pi / (4096 * 81.4) / 0.005  # one increment per period, rad/s
QUANT = {"e_omega_max": ENCODER_SPEED_STEP, "e_v_max": 0.0005, "e_Omega_max": 0.0002,
         "e_p_max": 0.0005}


def allowance(key: str, ref: float, T: float) -> float:
    """3 % plus two quantisation steps (times T for the integral indexes)."""
    base = {"eps_omega": "e_omega_max", "eps_v": "e_v_max", "eps_Omega": "e_Omega_max",
            "eps_p": "e_p_max"}.get(key, key)
    q = 2 * QUANT.get(base, 0.0) * (T if key != base else 1.0)
    return 0.03 * abs(ref) + q


@pytest.fixture(scope="module")
def short_scenario():
    return load_scenario(overrides=SHORT)


@pytest.mark.slow
@pytest.mark.parametrize("letter", ["A", "B", "C", "D"])
def test_lockstep_bus_run_equals_direct_loop_within_quantisation(letter, scenario) -> None:
    direct = run_direct(scenario, letter)
    bus = run_on_bus(scenario, letter)
    assert bus.outcome.exit_code == 0, bus.outcome.reason
    T = direct.metrics["T"]
    for key in INDEX_KEYS:
        a, b = bus.metrics[key], direct.metrics[key]
        assert abs(a - b) <= allowance(key, b, T), f"{key}: bus {a:.6g} direct {b:.6g}"


def test_trace_is_complete_readable_and_decodes(short_scenario, tmp_path) -> None:
    path = tmp_path / "trace.log"
    res = run_on_bus(short_scenario, "B", trace_path=path)
    assert res.outcome.exit_code == 0
    msgs = list(can.LogReader(str(path)))
    assert len(msgs) == res.bus_stats["frames_sent"] + res.bus_stats["frames_received"]
    codec = dbc.default_codec()
    names = set()
    for m in msgs:
        decoded = codec.decode(m.arbitration_id, bytes(m.data))
        assert decoded is not None, hex(m.arbitration_id)
        names.add(decoded[0])
    for required in ("NMT", "SYNC", "TPDO1_1", "TPDO2_4", "RPDO1_3", "IMU_ACCEL", "IMU_GYRO",
                     "GNSS_VELOCITY", "GNSS_POSITION", "REF_POSE", "REF_VELOCITY",
                     "HEARTBEAT_1", "HEARTBEAT_127", "CTRL_DESIRED", "CTRL_ESTIMATE"):
        assert required in names
    stamps = [m.timestamp for m in msgs]
    assert stamps == sorted(stamps)  # simulated time, monotonic
    assert stamps[0] == pytest.approx(SIM_EPOCH)  # simulated time from a fixed epoch
    assert stamps[-1] - SIM_EPOCH == pytest.approx(res.outcome.cycles * 0.005, abs=0.2)
    # the safe stop is on the trace: zero voltage, disable, NMT pre-operational
    tail = [codec.decode(m.arbitration_id, bytes(m.data)) for m in msgs[-30:]]
    assert ("NMT", {"NMT_Command": 0x80, "NMT_Node": 0}) in tail
    assert any(n == "RPDO1_1" and s["Controlword"] == 0 for n, s in tail)


@pytest.mark.slow
def test_two_lockstep_runs_give_byte_identical_traces(short_scenario, tmp_path) -> None:
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    run_on_bus(short_scenario, "D", trace_path=a)
    run_on_bus(short_scenario, "D", trace_path=b)
    assert a.read_bytes() == b.read_bytes()
    assert len(a.read_bytes()) > 100_000


def test_drive_emcy_stops_the_run_safely(short_scenario, tmp_path) -> None:
    res = run_on_bus(short_scenario, "A", trace_path=tmp_path / "t.log",
                     options=RobotOptions(overcurrent_trip=2.0))
    assert res.outcome.exit_code == 1
    assert "EMCY 0x2310" in res.outcome.reason and "overcurrent" in res.outcome.reason
    msgs = list(can.LogReader(str(tmp_path / "t.log")))
    codec = dbc.default_codec()
    decoded = [codec.decode(m.arbitration_id, bytes(m.data)) for m in msgs]
    first_emcy = next(i for i, (n, s) in enumerate(decoded)
                      if n.startswith("EMCY_") and s["ErrorCode"] == 0x2310)
    after = decoded[first_emcy:]
    assert ("NMT", {"NMT_Command": 0x80, "NMT_Node": 0}) in after  # pre-operational
    for n in range(1, 5):  # each drive's last command after the fault: disable, 0 V
        last = [s for name, s in after if name == f"RPDO1_{n}"][-1]
        assert last == {"Controlword": 0, "VoltageCommand": 0.0}


def test_controller_heartbeat_loss_faults_the_drives(short_scenario) -> None:
    res = run_on_bus(short_scenario, "A", node_config={"heartbeat_period": 100.0})
    assert res.outcome.exit_code == 1
    assert "0x8130" in res.outcome.reason


def test_missing_drive_heartbeat_stops_the_run(short_scenario) -> None:
    res = run_on_bus(short_scenario, "C", options=RobotOptions(drive_heartbeat_period=0.0))
    assert res.outcome.exit_code == 1
    assert "heartbeat lost" in res.outcome.reason


def test_command_loss_is_detected_by_the_drive() -> None:
    """RPDO timeout: a controller that stops sending commands faults the drives (0x8250)."""
    from skidbench.firmware_model.drive import DriveConfig, DriveDevice

    dev = DriveDevice(DriveConfig(node_id=1, rpdo_timeout=3 * 0.005))
    dev.boot(0.0)
    dev.on_frame("NMT", {"NMT_Command": 1, "NMT_Node": 0}, 0.0)
    codec = dbc.default_codec()
    for cw in (0x06, 0x07, 0x0F):
        rpdo = codec.encode("RPDO1_1", {"Controlword": cw, "VoltageCommand": 3.0})
        dev.on_frame("RPDO1_1", rpdo, 0.0)
    out = []
    for k in range(1, 5):
        out += dev.on_sync(k * 0.005, 0.0, 0.0, 0.0)
    assert any(f.name == "EMCY_1" and f.signals["ErrorCode"] == 0x8250 for f in out)
    assert dev.voltage_demand == 0.0


def test_a_silent_drive_is_named_by_the_configuration(short_scenario) -> None:
    res = run_on_bus(short_scenario, "A", options=RobotOptions(silent_drives=(3,)))
    assert res.outcome.exit_code == 1
    assert res.outcome.reason.startswith("drive 3: SDO upload of 0x1018:01 (identity): no SDO "
                                         "response within 0.5 s")
    assert "0x05040000" in res.outcome.reason and "\n" not in res.outcome.reason
    assert res.outcome.identities.keys() == {1, 2}  # drives 1 and 2 answered first


def test_enable_timeout_names_the_drive(short_scenario) -> None:
    res = run_on_bus(short_scenario, "A", options=RobotOptions(silent_drives=(3,)),
                     node_config={"configure": False})
    assert res.outcome.exit_code == 1
    assert "drive 3" in res.outcome.reason and "Operation enabled" in res.outcome.reason
    assert "drive 1" not in res.outcome.reason
    assert not res.outcome.configured and res.outcome.identities == {}


def test_cancel_mid_run_stops_safely_and_keeps_the_trace(short_scenario, tmp_path) -> None:
    """Ctrl-C (a cancelled task): zero voltage, disable, pre-operational; trace complete."""
    from skidbench.bench.can_run import make_controller
    from skidbench.bench.robot import EmulatedRobot, RobotNode
    from skidbench.canbus.port import CanPort
    from skidbench.canbus.trace import TraceWriter

    path = tmp_path / "t.log"

    async def scenario_run() -> list[float]:
        codec = dbc.default_codec()
        b1, b2 = open_bus("virtual", "cancel-test"), open_bus("virtual", "cancel-test")
        trace = TraceWriter(path)
        robot = EmulatedRobot(short_scenario)
        rnode = RobotNode(robot, CanPort(b2, codec))
        cnode = make_controller(short_scenario, "A", CanPort(b1, codec, trace=trace),
                                "lockstep", None, None)
        rtask = asyncio.create_task(rnode.run())
        ctask = asyncio.create_task(cnode.run())
        while cnode.outcome.cycles < 100:
            await asyncio.sleep(0)
        ctask.cancel()
        with pytest.raises(asyncio.CancelledError):
            await ctask
        for _ in range(50):
            await asyncio.sleep(0)
        volts = [d.voltage_demand for d in robot.drives]
        states = [d.cia402_state.value for d in robot.drives]
        rnode.stop()
        await rtask
        trace.close()
        b1.shutdown()
        b2.shutdown()
        assert cnode.outcome.exit_code == 130
        assert all(s == "Switch_On_Disabled" for s in states), states
        return volts

    volts = asyncio.run(scenario_run())
    assert volts == [0.0] * 4
    lines = path.read_text().splitlines()
    assert all(line.startswith("(") and "#" in line for line in lines)
    assert any(li.endswith("000#8000") for li in lines)  # NMT pre-operational, all nodes
    for n in range(1, 5):  # each drive's last command: disable voltage, 0 V
        last = [li for li in lines if f" 20{n}#" in li][-1]
        assert last.endswith(f"20{n}#00000000"), last


def test_bad_interface_is_a_clear_error() -> None:
    with pytest.raises(BusError, match=r"unknown interface 'carrier-pigeon'; python-can offers: "
                                       r".*pcan.*skidbench.*virtual"):
        open_bus("carrier-pigeon")


def test_socketcan_on_a_real_device() -> None:
    ok, why = socketcan_available("can0")
    if not ok:
        pytest.skip(f"socketcan: {why}")
    res = run_on_bus(load_scenario(overrides=SHORT), "A", interface="socketcan", channel="can0")
    assert res.outcome.exit_code == 0


@pytest.mark.subprocess
@pytest.mark.skipif(shutil.which("log2asc") is None,
                    reason="can-utils not installed (apt-get install can-utils)")
def test_can_utils_read_the_trace(short_scenario, tmp_path) -> None:
    path = tmp_path / "trace.log"
    run_on_bus(short_scenario, "A", trace_path=path)
    out = subprocess.run(["log2asc", "-I", str(path), "-O", str(tmp_path / "t.asc"), "can0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    asc = (tmp_path / "t.asc").read_text()
    assert asc.count("\n") > len(path.read_text().splitlines()) * 0.9
    # every TPDO1 of drive 1 is there, with its data bytes and a timestamp that advances
    rows = [line.split() for line in asc.splitlines() if " 181 " in line]
    tpdo = [line for line in path.read_text().splitlines() if " 181#" in line]
    assert len(rows) == len(tpdo) > 100
    assert "".join(rows[-1][6:]) == tpdo[-1].split("#")[1]
    stamps = [float(r[0]) for r in rows]
    assert stamps == sorted(stamps) and stamps[100] > 0.4  # 5 ms per SYNC, from zero


@pytest.mark.subprocess
def test_cantools_decode_reads_the_trace(short_scenario, tmp_path) -> None:
    path = tmp_path / "trace.log"
    run_on_bus(short_scenario, "A", trace_path=path)
    head = "\n".join(path.read_text().splitlines()[:400]) + "\n"
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(dbc.DBC_PATH)],
                         input=head, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "TPDO1_1(" in out.stdout and "Statusword:" in out.stdout
    assert "Unknown frame" not in out.stdout


@pytest.mark.wallclock
def test_real_time_counts_frames_that_come_after_the_compute_point(short_scenario) -> None:
    """A drive PDO missing at the compute point that comes before the next SYNC is late:
    counted, and its value used from then on; a frame stamped after that SYNC is the new
    cycle's."""
    from skidbench.bench.can_run import make_controller
    from skidbench.canbus.port import CanPort

    codec = dbc.default_codec()
    ctrl_bus, drive_bus = open_bus("virtual", "late-test"), open_bus("virtual", "late-test")
    try:
        node = make_controller(short_scenario, "A", CanPort(ctrl_bus, codec, simulated=False),
                               "realtime", None, None)
        node.supervisor.controlling = True
        node.collector.missing = {"TPDO1_2", "TPDO2_2"}  # what the last compute point went without
        drive = CanPort(drive_bus, codec, simulated=False)
        t_sync = drive.wall_clock()
        drive.wall_clock = lambda: t_sync - 0.001  # sent before this SYNC
        drive.send("TPDO1_2", {"Statusword": 0x237, "VelocityActual": 600.0,
                               "CurrentActual": 1500})
        drive.send("IMU_GYRO", {"GyroX": 0.0, "GyroY": 0.0, "GyroZ": 0.1})  # not a drive PDO
        drive.wall_clock = lambda: t_sync + 0.0005  # this cycle's answer
        drive.send("TPDO1_3", {"Statusword": 0x237, "VelocityActual": 60.0,
                               "CurrentActual": 100})
        node.collector.begin_cycle(t_sync, node.sync.deadline, True)
        assert node.outcome.timing.late_frames == 1
        assert node.drives[2].current == pytest.approx(1.5)  # the late value is used
        assert node.collector.seen == {"TPDO1_3"}  # this cycle's, counted for this cycle
    finally:
        ctrl_bus.shutdown()
        drive_bus.shutdown()


@pytest.mark.wallclock
def test_real_time_waits_again_for_a_drive_that_missed_a_cycle(short_scenario) -> None:
    """The lockstep rule (a drive silent last cycle is not waited for) is not real time's."""
    from skidbench.bench.can_run import make_controller
    from skidbench.canbus.port import CanPort

    bus = open_bus("virtual", "wait-again")
    try:
        for mode, waited in (("realtime", True), ("lockstep", False)):
            node = make_controller(short_scenario, "A", CanPort(bus, dbc.default_codec()),
                                   mode, None, None)
            node.collector.silent[2] = 1
            assert ({"TPDO1_2", "TPDO2_2"} <= node.collector.wanted()) is waited, mode
    finally:
        bus.shutdown()


def test_log_uncertainty_columns_are_estimate_sd_and_nees3(short_scenario) -> None:
    """The log's 1-sigma and NEES columns, with and without a covariance (the row kept
    for estimates without one is what the two functions give, twice in a row)."""
    import numpy as np
    from skidbench.bench.can_run import make_controller
    from skidbench.canbus.port import CanPort
    from skidbench.controllers.estimator import PlatformEstimate
    from skidbench.controllers.uncertainty import estimate_sd, nees3

    bus = open_bus("virtual", "log-uncertainty")
    try:
        node = make_controller(short_scenario, "D", CanPort(bus, dbc.default_codec()),
                               "lockstep", None, None)
        geometry = node.law.geometry
        ref_vel = (0.4, 0.01, 0.2)
        plain = PlatformEstimate(0.5, 0.0, 0.1)
        for _ in range(2):
            assert repr(node.log.uncertainty(plain, ref_vel)) == repr(
                [*estimate_sd(plain, geometry), nees3(plain, None)])
        cov = np.diag([0.01, 0.02, 0.03, 0.04])
        with_cov = PlatformEstimate(0.5, 0.0, 0.1, cov=cov)
        got = node.log.uncertainty(with_cov, ref_vel)
        assert got == [*estimate_sd(with_cov, geometry), nees3(with_cov, ref_vel)]
        assert all(math.isfinite(x) for x in got)
    finally:
        bus.shutdown()


def test_merge_truth_joins_each_control_row_with_the_last_plant_row_of_its_sync() -> None:
    """A SYNC the plant recorded twice joins its last row; control rows without truth drop."""
    from skidbench.bench.can_run import merge_truth
    from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder
    from skidbench.controllers.node import CONTROL_LOG_COLUMNS

    plant = Recorder(["sync", *PLANT_COLUMNS])
    for k, tag in ((0, 1.0), (1, 2.0), (1, 3.0), (3, 4.0), (2, 5.0)):  # SYNC 1 twice, out of order
        plant.add([k, *[tag] * len(PLANT_COLUMNS)])
    control = Recorder(CONTROL_LOG_COLUMNS)
    for k in (0, 1, 2, 4, 3):  # SYNC 4: no plant row
        control.add([k, 0.005 * k, *[10.0 * k] * (len(CONTROL_LOG_COLUMNS) - 2)])
    merged = merge_truth(plant, control).arrays()
    assert merged["t"].tolist() == [0.0, 0.005, 0.01, 0.015]  # trajectory time, control order
    assert merged[PLANT_COLUMNS[1]].tolist() == [1.0, 3.0, 5.0, 4.0]  # the last row of SYNC 1
    assert merged[CONTROL_COLUMNS[0]].tolist() == [0.0, 10.0, 20.0, 30.0]
    assert len(merge_truth(Recorder(["sync", *PLANT_COLUMNS]), control)) == 0


def test_merge_truth_equals_a_row_by_row_join() -> None:
    """The merge (slices where rows are consecutive, gathers elsewhere) is the plain join."""
    from skidbench.bench.can_run import merge_truth
    from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder
    from skidbench.controllers.node import CONTROL_LOG_COLUMNS

    rng = np.random.default_rng(3)
    for plant_syncs, control_syncs in (
            (range(50), range(50)),  # a whole run: every row consecutive
            (range(3, 60), range(50)),  # control rows before the plant's first
            ([0, 1, 2, 2, 3, 5, 4, 6], [0, 1, 2, 3, 4, 5, 6, 7]),  # repeats, out of order
            ([4, 5, 6], [6, 5, 4])):
        plant = Recorder(["sync", *PLANT_COLUMNS])
        for k in plant_syncs:
            plant.add([k, *rng.normal(size=len(PLANT_COLUMNS))])
        control = Recorder(CONTROL_LOG_COLUMNS)
        for k in control_syncs:
            control.add([k, *rng.normal(size=len(CONTROL_LOG_COLUMNS) - 1)])
        truth = {int(r[0]): r[1:] for r in plant.rows}  # the last row of each SYNC wins
        want = [[c[1], *truth[int(c[0])][1:],
                 *(c[CONTROL_LOG_COLUMNS.index(n)] for n in CONTROL_COLUMNS)]
                for c in control.rows if int(c[0]) in truth]
        merged = merge_truth(plant, control)
        assert merged.columns == PLANT_COLUMNS + CONTROL_COLUMNS
        assert merged.rows == want


def test_a_drained_queue_is_taken_as_frame_by_frame(short_scenario) -> None:
    """``drain`` (the lockstep path of every frame) leaves the node as ``take`` per frame."""
    from skidbench.bench.can_run import make_controller
    from skidbench.canbus.port import CanPort

    frames = [("TPDO1_1", {"Statusword": 0x237, "VelocityActual": 600.0, "CurrentActual": 1500}),
              ("TPDO2_1", {"PositionActual": 1234, "VoltageApplied": 3.5}),
              ("TPDO1_2", {"Statusword": 0x008, "VelocityActual": -60.0, "CurrentActual": 10}),
              ("HEARTBEAT_3", {"NMT_State": 5}),
              ("IMU_GYRO", {"GyroX": 0.0, "GyroY": 0.01, "GyroZ": 0.1}),
              ("IMU_ACCEL", {"AccelX": 0.2, "AccelY": 0.0, "AccelZ": 9.8}),
              ("GNSS_VELOCITY", {"VelX": 0.5, "VelY": 0.1, "VelZ": 0.0, "FixStatus": 1}),
              ("REF_POSE", {"RefX": 1.0, "RefY": 2.0, "RefPsi": 0.3}),
              ("REF_VELOCITY", {"RefVx": 0.4, "RefVy": 0.0, "RefOmega": 0.2})]
    states = []
    for by_frame in (True, False):
        ctrl_bus = open_bus("virtual", f"drain-{by_frame}")
        plant_bus = open_bus("virtual", f"drain-{by_frame}")
        try:
            node = make_controller(short_scenario, "A", CanPort(ctrl_bus, dbc.default_codec()),
                                   "lockstep", None, None)
            node.supervisor.controlling = True
            node.sync.index = 7
            plant = CanPort(plant_bus, dbc.default_codec())
            for name, values in frames:
                plant.send(name, values)
            collector, buffer = node.collector, node.sensors
            if by_frame:
                for f in collector.queued():
                    collector.take(f)
            else:
                collector.drain()
            sensors = (buffer.accel, buffer.gyro, buffer.gnss_vel, buffer.gnss_fix,
                       buffer.ref_pose, buffer.ref_vel)
            states.append((node.frames.seq, set(collector.seen), sensors,
                           node.supervisor.fault_seen,
                           [vars(d) for d in node.drives.values()]))
        finally:
            ctrl_bus.shutdown()
            plant_bus.shutdown()
    assert states[0] == states[1]
    assert states[0][0] == len(frames) and states[0][3]  # drive 2 reported Fault
    assert states[0][4][0]["status_seq"] == 1 and states[0][4][0]["status_cycle"] == 7
