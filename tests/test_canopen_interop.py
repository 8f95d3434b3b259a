"""Interoperability with the stock ``canopen`` library (2.4) as the master.

The emulated robot runs in real time in a thread of its own (its own event loop
and python-can ``virtual`` bus object); canopen's Network is a second bus object
on the same channel, in this process, with its Notifier thread: what a user of
canopen sees on a real bus. The master is set up from the drive's EDS, as a user
would (``network.add_node(node, eds)``).
"""

from __future__ import annotations

import asyncio
import itertools
import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError
from skidbench.bench.can_run import bus_settings, make_port
from skidbench.bench.robot import EmulatedRobot, RobotNode
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.interfaces import open_bus
from skidbench.firmware_model.cia402 import Cia402State
from skidbench.firmware_model.dictionary import DRIVE_EDS, SENSOR_EDS

from skidbench import dbc

pytestmark = pytest.mark.wallclock

CODEC = dbc.default_codec()
NODES = (*dbc.DRIVE_NODES, dbc.IMU_NODE, dbc.GNSS_NODE, dbc.REFPOSE_NODE)
_channels = itertools.count()


@contextmanager
def emulated_robot(channel: str) -> Iterator[EmulatedRobot]:
    """The emulated robot in real time on ``channel``, in a thread, until the block ends."""
    scenario = load_scenario()
    settings = bus_settings("virtual", channel)
    box: dict = {}
    ready = threading.Event()

    async def serve() -> None:
        bus = open_bus(settings)
        try:
            t0 = time.monotonic()
            robot = EmulatedRobot(scenario, clock=lambda: time.monotonic() - t0)
            port = make_port(bus, CODEC, settings, "realtime", scenario.control.Ts)
            node = RobotNode(robot, port)
            box.update(robot=robot, node=node, port=port, loop=asyncio.get_running_loop())
            ready.set()
            await node.run()
        finally:
            bus.shutdown()

    thread = threading.Thread(target=lambda: asyncio.run(serve()), daemon=True)
    thread.start()
    assert ready.wait(5.0), "the emulated robot did not start"
    try:
        yield box["robot"]
    finally:
        box["loop"].call_soon_threadsafe(box["node"].stop)
        thread.join(5.0)
    assert box["port"].stats.short == {}  # nothing the master sent was too short


@pytest.fixture()
def bench():
    """(canopen Network, emulated robot) on a channel of their own."""
    channel = f"canopen-interop-{next(_channels)}"
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.1  # its thread's recv timeout: a quick disconnect
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        with emulated_robot(channel) as robot:
            robot.channel = channel
            yield network, robot
    finally:
        network.sync.stop()
        network.disconnect()


def wait_until(condition, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def abort_code(call, *args) -> int:
    with pytest.raises(SdoAbortedError) as info:
        call(*args)
    return info.value.code


def test_scanner_sees_every_node_and_each_answers_sdo(bench) -> None:
    network, _ = bench
    answered: set[int] = set()
    for n in NODES:
        network.subscribe(0x580 + n, lambda cob, data, ts: answered.add(cob - 0x580))
    network.scanner.search()  # SDO upload of 0x1000 to nodes 1..127
    assert wait_until(lambda: answered == set(NODES))
    assert set(NODES) <= set(network.scanner.nodes)
    assert set(network.scanner.nodes) <= set(NODES)


def test_sdo_uploads_segmented_transfer_and_aborts(bench) -> None:
    network, robot = bench
    drive = network.add_node(1, str(DRIVE_EDS))
    assert drive.sdo[0x1000].raw == 0x00020192
    assert [drive.sdo[0x1018][s].raw for s in (1, 2, 3, 4)] == [0, 1, 0x00010000, 1]
    assert drive.sdo[0x6041].raw == robot.drives[0].statusword == 0x0240
    assert drive.sdo["Manufacturer device name"].raw == (
        "skidbench EPOS-style voltage-mode wheel drive")  # segmented upload
    drive.sdo.download(0x1017, 0, (80).to_bytes(2, "little"), force_segment=True)
    assert drive.sdo[0x1017].raw == 80  # segmented download
    imu = network.add_node(dbc.IMU_NODE, str(SENSOR_EDS))
    assert imu.sdo[0x1008].raw == "skidbench IMU"
    assert imu.sdo[0x1018][4].raw == dbc.IMU_NODE
    assert abort_code(drive.sdo.upload, 0x6099, 0) == 0x06020000
    assert abort_code(drive.sdo.upload, 0x1018, 7) == 0x06090011
    assert abort_code(drive.sdo.upload, 0x2F00, 0) == 0x06010001
    assert abort_code(drive.sdo.download, 0x1000, 0, b"\0\0\0\0") == 0x06010002
    assert abort_code(drive.sdo.download, 0x1017, 0, b"\0\0\0\0") == 0x06070010
    assert abort_code(drive.sdo.download, 0x6060, 0, b"\x01") == 0x06090030


def test_writing_the_heartbeat_time_changes_the_period_on_the_bus(bench) -> None:
    network, _ = bench
    drive = network.add_node(2, str(DRIVE_EDS))
    beats: list[float] = []
    network.subscribe(0x702, lambda cob, data, ts: beats.append(ts))

    def period(n: int) -> float:
        beats.clear()
        assert wait_until(lambda: len(beats) > n, timeout=3.0)
        return statistics.median(b - a for a, b in itertools.pairwise(beats))

    assert period(3) == pytest.approx(0.100, abs=0.012)
    drive.sdo[0x1017].raw = 40
    assert period(6) == pytest.approx(0.040, abs=0.012)


def test_pdo_configuration_read_by_canopen_is_the_dbc_layout(bench) -> None:
    network, _ = bench
    drive = network.add_node(3, str(DRIVE_EDS))
    drive.tpdo.read()
    drive.rpdo.read()
    assert sorted(drive.tpdo.map) == [1, 2] and sorted(drive.rpdo.map) == [1]
    for kind, pdo_map in (("TPDO1", drive.tpdo[1]), ("TPDO2", drive.tpdo[2]),
                          ("RPDO1", drive.rpdo[1])):
        name = dbc.drive_frame_name(kind, 3)
        msg = CODEC.message(name)
        assert pdo_map.enabled and pdo_map.cob_id == msg.frame_id and pdo_map.trans_type == 1
        got = [(v.index, v.subindex, v.offset, v.length, v.od.factor) for v in pdo_map.map]
        want = [(*CODEC.canopen_object(name, s.name), s.start, s.length, s.scale)
                for s in sorted(msg.signals, key=lambda s: s.start)]
        assert got == want, name


def test_base_node_402_enables_a_drive_and_a_voltage_rpdo_turns_the_wheel(bench) -> None:
    network, robot = bench
    drive = BaseNode402(4, str(DRIVE_EDS))
    network.add_node(drive)
    drive.nmt.wait_for_heartbeat(1.0)
    drive.setup_402_state_machine()  # reads the PDO configuration over SDO
    drive.nmt.state = "OPERATIONAL"
    network.sync.start(0.01)  # zero-byte SYNC: the TPDOs follow it
    rpdo = drive.rpdo[1]
    rpdo.start(0.01)  # a synchronous RPDO, sent every 10 ms (the drive's deadline is 50 ms)
    try:
        drive.state = "OPERATION ENABLED"
        assert robot.drives[3].cia402_state is Cia402State.OPERATION_ENABLED
        tpdo = drive.tpdo[1]
        rpdo["Motor voltage command"].phys = 6.0
        # 6 V on one wheel of the robot at rest: about 970 motor rpm after a second. Below
        # about 700 rpm the drive's current limit holds the applied voltage at
        # k_e omega + R_a I_max (< 6 V), so wait past that knee before reading it back
        assert wait_until(lambda: tpdo["Velocity actual value"].phys > 800.0, timeout=5.0)
        assert robot.drives[3].voltage_demand == pytest.approx(6.0)
        assert drive.tpdo[2]["Motor voltage applied"].phys == pytest.approx(6.0, abs=0.01)
        assert drive.tpdo[2]["Position actual value"].raw > 1000
        rpdo["Motor voltage command"].phys = 0.0
        drive.state = "SWITCH ON DISABLED"
    finally:
        rpdo.stop()
        network.sync.stop()


def test_emcy_0x8130_after_the_masters_heartbeat_stops(bench) -> None:
    network, robot = bench
    drive = network.add_node(2, str(DRIVE_EDS))
    drive.sdo[0x1016][1].raw = dbc.CONTROLLER_NODE << 16 | 150  # watch node 127, 150 ms
    beat = network.send_periodic(0x700 + dbc.CONTROLLER_NODE, [0x05], 0.03)
    time.sleep(0.2)
    beat.stop()
    assert wait_until(lambda: any(e.code == 0x8130 for e in drive.emcy.log), timeout=2.0)
    emcy = next(e for e in drive.emcy.log if e.code == 0x8130)
    assert emcy.register == 0x11  # generic + communication
    assert robot.drives[1].cia402_state is Cia402State.FAULT
    assert [e.code for e in drive.emcy.active] == [0x8130]


def test_zero_byte_sync_drives_the_tpdos(bench) -> None:
    network, robot = bench
    drive = network.add_node(1, str(DRIVE_EDS))
    drive.tpdo.read()
    received = {1: 0, 2: 0}
    drive.tpdo[1].add_callback(lambda m: received.__setitem__(1, received[1] + 1))
    drive.tpdo[2].add_callback(lambda m: received.__setitem__(2, received[2] + 1))
    drive.nmt.state = "OPERATIONAL"
    time.sleep(0.05)
    assert received == {1: 0, 2: 0}  # synchronous TPDOs: nothing without SYNC
    spy = can.Bus(interface="virtual", channel=robot.channel)  # a third node, listening
    syncs0 = robot.syncs
    network.sync.start(0.01)
    assert wait_until(lambda: min(received.values()) >= 15, timeout=3.0)
    network.sync.stop()
    assert robot.syncs - syncs0 >= 15
    seen = []
    while (msg := spy.recv(0)) is not None:
        seen.append(msg)
    spy.shutdown()
    syncs = [m for m in seen if m.arbitration_id == 0x080]
    assert len(syncs) >= 15 and {m.dlc for m in syncs} == {0}
    assert drive.tpdo[1]["Statusword"].raw == robot.drives[0].statusword
