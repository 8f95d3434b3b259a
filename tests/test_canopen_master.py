"""The controller as a CANopen master: SDO start-up configuration of the drives.

Robot and controller share one event loop on the in-process bus (lockstep), with
a scenario about 1.5 s long; the robot can be changed after its power-on and
before the controller starts, as a drive configured differently would be.
"""

from __future__ import annotations

import asyncio
import copy
import itertools
import struct

import pytest
from canopen.sdo import SdoAbortedError
from skidbench.bench.can_run import bus_settings, make_controller, make_port
from skidbench.bench.robot import EmulatedRobot, RobotNode, RobotOptions
from skidbench.bench.scenario import load_scenario
from skidbench.canbus.interfaces import open_bus
from skidbench.controllers.canopen_master import DriveIdentity, expected_pdos
from skidbench.controllers.sdo_client import SdoClient, SdoCommunicationError
from skidbench.firmware_model.cia402 import Cia402State

from skidbench import dbc

TINY = ["motion.L1=0.3", "motion.L2=0.3", "motion.R_t=1.0", "motion.phi=0.3",
        "motion.settle_time=0.0"]
_channels = itertools.count()


@pytest.fixture(scope="module")
def tiny():
    return load_scenario(overrides=TINY)


async def _pair(scenario, prepare=None, node_config=None, options=None, body=None):
    """Run the robot and (``body`` or) the controller node; (outcome or body result, robot)."""
    codec = dbc.default_codec()
    settings = bus_settings("skidbench", f"master-{next(_channels)}")
    cbus, rbus = open_bus(settings), open_bus(settings)
    rtask = None
    try:
        robot = EmulatedRobot(scenario, options)
        Ts = scenario.control.Ts
        rnode = RobotNode(robot, make_port(rbus, codec, settings, "lockstep", Ts))
        cport = make_port(cbus, codec, settings, "lockstep", Ts)
        rtask = asyncio.create_task(rnode.run())
        for _ in range(20):
            await asyncio.sleep(0)
        if prepare is not None:  # after the power-on (which restores the EDS defaults)
            prepare(robot)
        if body is None:
            node = make_controller(scenario, "A", cport, "lockstep", None, None,
                                   node_config=node_config)
            result = await node.run()
        else:
            result = await body(cport)
        rnode.stop()
        await rtask
        return result, robot
    finally:
        if rtask is not None and not rtask.done():
            rtask.cancel()
        cbus.shutdown()
        rbus.shutdown()


def run_pair(*args, **kw):
    return asyncio.run(_pair(*args, **kw))


# ------------------------------------------------------------ what the DBC says


def test_expected_pdos_come_from_the_dbc() -> None:
    tpdo1, tpdo2, rpdo1 = expected_pdos(dbc.default_codec(), 3)
    assert (tpdo1.message, tpdo1.frame_id, tpdo1.communication, tpdo1.mapping) == (
        "TPDO1_3", 0x183, 0x1800, 0x1A00)
    assert [s.entry for s in tpdo1.signals] == [0x60410010, 0x606C0020, 0x60780010]
    assert [s.entry for s in tpdo2.signals] == [0x60640020, 0x2F010010]
    assert [s.entry for s in rpdo1.signals] == [0x60400010, 0x2F000010]
    assert not rpdo1.transmit and rpdo1.frame_id == 0x203


# ------------------------------------------------------------ configuration runs


def test_the_controller_configures_every_drive_before_nmt_start(tiny) -> None:
    cfg = {"drive_consumer_time": 0.3, "drive_rpdo_timeout_periods": 6}
    outcome, robot = run_pair(tiny, node_config=cfg)
    assert outcome.exit_code == 0, outcome.reason
    assert outcome.configured
    assert outcome.identities == {n: DriveIdentity(0, 1, 0x00010000, n) for n in (1, 2, 3, 4)}
    for drive in robot.drives:
        assert drive.controller_heartbeat_timeout == 0.3
        assert drive.rpdo_timeout == pytest.approx(6 * tiny.control.Ts)
        assert drive.dictionary.get(0x1016, 1) == 127 << 16 | 300


def test_no_configure_leaves_the_drives_as_they_are(tiny) -> None:
    outcome, robot = run_pair(tiny, node_config={"configure": False,
                                                 "drive_consumer_time": 0.3})
    assert outcome.exit_code == 0, outcome.reason
    assert not outcome.configured and outcome.identities == {}
    assert all(d.controller_heartbeat_timeout == 0.5 for d in robot.drives)
    assert all(d.dictionary.requests == 0 for d in robot.drives)


def _remap_tpdo1_current(robot: EmulatedRobot) -> None:
    """Drive 2 maps the 32-bit current 0x30D1:02 where the DBC has 0x6078 (16 bits)."""
    d = robot.drives[1].dictionary
    d.set(0x1A00, 0, 3)
    d.set(0x1A00, 3, 0x30D10220)


def test_a_mapping_that_differs_from_the_dbc_stops_the_start_up(tiny) -> None:
    outcome, robot = run_pair(tiny, prepare=_remap_tpdo1_current)
    assert outcome.exit_code == 1 and outcome.cycles == 0
    assert outcome.reason == (
        "drive 2: TPDO1 entry 3 (0x1A00:03 (TPDO1 mapping)) maps 0x30D1:02 (32 bits) at bit "
        "48, the DBC's TPDO1_2.CurrentActual is 0x6078:00 (16 bits)")
    assert robot.drives[1].nmt_state.name == "PRE_OPERATIONAL"  # never started
    assert set(outcome.identities) == {1, 2}


def test_an_invalid_or_event_driven_pdo_stops_the_start_up(tiny) -> None:
    def invalid(robot):
        robot.drives[3].dictionary.set(0x1801, 1, 0x80000284)

    outcome, _ = run_pair(tiny, prepare=invalid)
    assert outcome.reason == "drive 4: TPDO2 is not valid (COB-ID 0x80000284 has bit 31 set)"

    def every_second_sync(robot):
        robot.drives[0].dictionary.set(0x1800, 2, 2)

    outcome, _ = run_pair(tiny, prepare=every_second_sync)
    assert outcome.reason == ("drive 1: TPDO1 transmission type is 2, the controller needs 1 "
                              "(sent at every SYNC)")


def test_a_drive_that_aborts_is_named_with_the_object_and_the_code(tiny) -> None:
    def read_only_consumer(robot):
        """Drive 3 has 0x1016:1 read-only (a copy of the entry: the parsed EDS is shared)."""
        local = robot.drives[2].dictionary.local
        var = copy.copy(local.object_dictionary[0x1016][1])
        var.access_type = "ro"
        find = local._find_object
        local._find_object = lambda index, sub: var if (index, sub) == (0x1016, 1) else find(
            index, sub)

    outcome, robot = run_pair(tiny, prepare=read_only_consumer)
    assert outcome.exit_code == 1
    assert outcome.reason == ("drive 3: SDO download of 8323572 to 0x1016:01 (consumer "
                              "heartbeat time) aborted with 0x06010002 (Attempt to write a "
                              "read only object)")
    assert robot.drives[2].cia402_state is Cia402State.SWITCH_ON_DISABLED


def test_a_drive_that_does_not_answer_is_named(tiny) -> None:
    outcome, _ = run_pair(tiny, options=RobotOptions(silent_drives=(4,)),
                          node_config={"sdo_timeout": 0.05})
    assert outcome.exit_code == 1
    assert outcome.reason == (
        "drive 4: SDO upload of 0x1018:01 (identity): no SDO response within 0.05 s (the "
        "client aborted with 0x05040000 (Timeout of transfer communication detected))")


# ----------------------------------------------------------------- the SDO client


def test_sdo_client_expedited_and_segmented_against_the_drive(tiny) -> None:
    async def body(port):
        client = SdoClient(port, 2)
        name = await client.upload(0x1008, 0)
        await client.download(0x1017, 0, struct.pack("<H", 80), force_segment=True)
        period = await client.read_unsigned(0x1017, 0)
        await client.write_unsigned(0x1017, 0, 120, 2)
        with pytest.raises(SdoAbortedError) as info:
            await client.upload(0x1018, 9)
        return name, period, await client.read_unsigned(0x1017, 0), info.value.code

    (name, period, after, code), robot = run_pair(tiny, body=body)
    assert name == b"skidbench EPOS-style voltage-mode wheel drive"
    assert (period, after, code) == (80, 120, 0x06090011)
    assert robot.drives[1].heartbeat_period == 0.12


class _BadServer:
    """Answers SDO requests to node 12 on a bus with whatever ``answer`` returns."""

    def __init__(self, bus, answer) -> None:
        self.bus, self.answer = bus, answer
        self.requests: list[bytes] = []

    async def run(self) -> None:
        import can

        while True:
            msg = self.bus.recv(0)
            if msg is None:
                await asyncio.sleep(0)
                continue
            if msg.arbitration_id == 0x60C:
                self.requests.append(bytes(msg.data))
                reply = self.answer(bytes(msg.data), len(self.requests))
                if reply is not None:
                    self.bus.send(can.Message(arbitration_id=0x58C, data=reply,
                                              is_extended_id=False))


def _with_server(answer, call):
    async def main():
        settings = bus_settings("skidbench", f"master-{next(_channels)}")
        cbus, sbus = open_bus(settings), open_bus(settings)
        server = _BadServer(sbus, answer)
        task = asyncio.create_task(server.run())
        try:
            port = make_port(cbus, dbc.default_codec(), settings, "lockstep", 0.005)
            client = SdoClient(port, 12, timeout=0.05)
            with pytest.raises(SdoCommunicationError) as info:
                await call(client)
            for _ in range(10):  # the server reads the client's abort
                await asyncio.sleep(0)
            return str(info.value), server.requests
        finally:
            task.cancel()
            cbus.shutdown()
            sbus.shutdown()

    return asyncio.run(main())


def test_sdo_client_aborts_a_segment_with_the_wrong_toggle_bit() -> None:
    def answer(request: bytes, n: int) -> bytes:
        if n == 1:
            return struct.pack("<BHBL", 0x41, 0x1008, 0, 14)  # segmented, 14 bytes
        return bytes([0x00]) + b"abcdefg"  # toggle 0 every time

    text, requests = _with_server(answer, lambda c: c.upload(0x1008, 0))
    assert "wrong toggle bit" in text and "0x05030000" in text
    assert [r[0] for r in requests] == [0x40, 0x60, 0x70, 0x80]
    assert struct.unpack_from("<HBL", requests[-1], 1) == (0x1008, 0, 0x05030000)


def test_sdo_client_times_out_and_aborts() -> None:
    text, requests = _with_server(lambda request, n: None, lambda c: c.upload(0x1000, 0))
    assert text.startswith("no SDO response within 0.05 s") and "0x05040000" in text
    assert [r[0] for r in requests] == [0x40, 0x80]


def test_sdo_client_rejects_an_answer_for_another_object() -> None:
    def answer(request: bytes, n: int) -> bytes:
        return struct.pack("<BHBL", 0x43, 0x1001, 0, 7)

    text, _ = _with_server(answer, lambda c: c.upload(0x1000, 0))
    assert text.startswith("SDO answer for 0x1001:00") and "0x05040001" in text


# ------------------------------------------------------------------ command line


def test_cli_run_reports_the_configuration_and_no_configure_skips_it(tmp_path, tiny) -> None:
    import json

    from skidbench.bench.cli import main

    common = ["run", "--controller", "A", "--quiet", "--interface", "skidbench",
              *[a for kv in TINY for a in ("--set", kv)]]
    assert main([*common, "--out", str(tmp_path / "on")]) == 0
    on = json.loads((tmp_path / "on" / "metrics.json").read_text())
    assert on["canopen"]["configured"] is True
    assert on["canopen"]["drives"]["3"] == {"vendor_id": "0x00000000",
                                            "product_code": "0x00000001",
                                            "revision": "0x00010000", "serial": "0x00000003"}
    assert on["bus_stats"]["frames"]["SDO_REQ_1"] == on["bus_stats"]["frames"]["SDO_RESP_1"]
    assert on["bus_stats"]["short_frames"] == {} == on["bus_stats"]["robot_short_frames"]
    assert main([*common, "--no-configure", "--out", str(tmp_path / "off")]) == 0
    off = json.loads((tmp_path / "off" / "metrics.json").read_text())
    assert off["canopen"] == {"configured": False, "drives": {}}
    assert "SDO_REQ_1" not in off["bus_stats"]["frames"]
    assert off["e_p_max"] == pytest.approx(on["e_p_max"])  # the same drives either way


def test_cli_no_configure_with_direct_is_bad_input(tmp_path, capsys) -> None:
    from skidbench.bench.cli import main

    assert main(["run", "--controller", "A", "--direct", "--no-configure",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["skidbench: error: --direct runs without a bus: --no-configure would do "
                   "nothing"]


def test_compare_and_controller_take_no_configure() -> None:
    from skidbench.bench.cli import build_parser

    parser = build_parser()
    for argv in (["compare", "--out", "x"], ["controller", "--controller", "A"],
                 ["run", "--controller", "A", "--out", "x"]):
        assert parser.parse_args([*argv, "--no-configure"]).no_configure is True
        assert parser.parse_args(argv).no_configure is False
