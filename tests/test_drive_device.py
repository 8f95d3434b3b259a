"""Drive firmware (firmware_model.drive): NMT, synchronous PDOs, encoder, EMCY, heartbeat."""

from __future__ import annotations

import math

import pytest
from skidbench.canbus import Frame, RawFrame
from skidbench.dbc import Codec, default_codec
from skidbench.firmware_model.cia402 import Cia402State, state_from_statusword
from skidbench.firmware_model.drive import DriveConfig, DriveDevice, error_register
from skidbench.firmware_model.nmt import NmtState

from skidbench import dbc

TS = 0.005
NODE = 2
N_GEAR = 81.4
INC = 4096
CODEC = default_codec()
EMCY = dbc.emcy_frame_name(NODE)
TPDO1 = dbc.drive_frame_name("TPDO1", NODE)
TPDO2 = dbc.drive_frame_name("TPDO2", NODE)
RPDO1 = dbc.drive_frame_name("RPDO1", NODE)
HB = dbc.heartbeat_frame_name(NODE)
HB_CTRL = dbc.heartbeat_frame_name(dbc.CONTROLLER_NODE)
OVERCURRENT = CODEC.choice(EMCY, "ErrorCode", "Overcurrent")
HEARTBEAT_LOST = CODEC.choice(EMCY, "ErrorCode", "Heartbeat_Lost")
RPDO_TIMEOUT = CODEC.choice(EMCY, "ErrorCode", "RPDO_Timeout")
START = CODEC.choice(dbc.NMT, "NMT_Command", "Start")
STOP = CODEC.choice(dbc.NMT, "NMT_Command", "Stop")
PRE_OP = CODEC.choice(dbc.NMT, "NMT_Command", "Enter_PreOperational")
RESET_NODE = CODEC.choice(dbc.NMT, "NMT_Command", "Reset_Node")
RESET_COMM = CODEC.choice(dbc.NMT, "NMT_Command", "Reset_Communication")
CW = {
    label: CODEC.choice(RPDO1, "Controlword", label)
    for label in ("Disable_Voltage", "Shutdown", "Switch_On", "Enable_Operation", "Fault_Reset")
}


def decoded(frames: list) -> list[Frame]:
    """The frames as the DBC decodes them: a drive packs its PDOs itself (RawFrame)."""
    out = []
    for f in frames:
        if isinstance(f, RawFrame):
            assert len(f.data) == CODEC.dlc(f.name), f.name
            name, signals = CODEC.decode(CODEC.frame_id(f.name), f.data)
            assert name == f.name
            f = Frame(name, signals)
        out.append(f)
    return out


def make(**kw: float) -> DriveDevice:
    """A drive of node NODE with the bench defaults, overridden by ``kw``."""
    return DriveDevice(DriveConfig(node_id=NODE, gear_ratio=N_GEAR, encoder_increments=INC, **kw))


def nmt(d: DriveDevice, command: int, node: int = 0, t: float = 0.0) -> list[Frame]:
    return d.on_frame(dbc.NMT, {"NMT_Command": command, "NMT_Node": node}, t)


def rpdo(d: DriveDevice, cw: int, volts: float = 0.0, t: float = 0.0) -> list[Frame]:
    data = CODEC.encode(RPDO1, {"Controlword": cw, "VoltageCommand": volts})
    return d.on_frame(RPDO1, data, t)


def names(frames: list[Frame]) -> list[str]:
    return [f.name for f in frames]


def emcys(frames: list[Frame]) -> list[tuple[int, int]]:
    return [(int(f.signals["ErrorCode"]), int(f.signals["ErrorRegister"]))
            for f in frames if f.name == EMCY]


def sync(d: DriveDevice, t: float, angle: float = 0.0, current: float = 0.0) -> list[Frame]:
    return decoded(d.on_sync(t, angle, current, d.voltage_demand))


def enabled(**kw: float) -> DriveDevice:
    """A booted, started drive in Operation enabled after SYNC 0 (t = 0) with 0 V."""
    d = make(**kw)
    d.boot(-0.01)
    nmt(d, START, t=-0.009)
    rpdo(d, CW["Shutdown"], t=-0.008)
    rpdo(d, CW["Enable_Operation"], t=-0.007)
    sync(d, 0.0)
    assert d.cia402_state is Cia402State.OPERATION_ENABLED
    assert d.nmt_state is NmtState.OPERATIONAL
    return d


def assert_encodes(frames: list[Frame], codec: Codec = CODEC) -> None:
    """Every frame is a DBC message with exactly its signals, and survives a round trip."""
    for name, signals, *_ in frames:
        assert isinstance(signals, dict), name
        assert set(signals) == set(codec.signal_names(name)), name
        data = codec.encode(name, signals)
        assert len(data) == codec.dlc(name)
        decoded = codec.decode(codec.frame_id(name), data)
        assert decoded is not None and decoded[0] == name
        for sig, value in signals.items():
            lo, hi = codec.limits(name)[sig]
            assert decoded[1][sig] == pytest.approx(min(max(value, lo), hi), abs=1e-3), sig


# ----------------------------------------------------------------- config


@pytest.mark.parametrize(
    "kw",
    [
        {"node_id": 5},
        {"node_id": 1, "gear_ratio": 0.0},
        {"node_id": 1, "encoder_increments": 0},
        {"node_id": 1, "U_max": -1.0},
        {"node_id": 1, "heartbeat_period": -0.1},
        {"node_id": 1, "rpdo_timeout": -0.01},
        {"node_id": 1, "controller_heartbeat_timeout": 70.0},
        {"node_id": 1, "overcurrent_trip": 0.0},
    ],
)
def test_config_rejects_bad_values(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        DriveConfig(**kw)  # type: ignore[arg-type]


def test_error_register_bits() -> None:
    assert error_register([]) == 0
    assert error_register([0]) == 0
    assert error_register([OVERCURRENT]) == 0x03
    assert error_register([HEARTBEAT_LOST]) == 0x11
    assert error_register([RPDO_TIMEOUT]) == 0x11
    assert error_register([OVERCURRENT, RPDO_TIMEOUT]) == 0x13
    assert error_register([0xFF00]) == 0x81


# ------------------------------------------------------------ NMT and boot


def test_silent_before_boot() -> None:
    d = make()
    assert d.nmt_state is NmtState.INITIALISING
    assert nmt(d, START) == []
    assert d.nmt_state is NmtState.INITIALISING
    assert sync(d, 0.0) == [] and d.tick(1.0) == []


def test_boot_sends_boot_up_and_enters_pre_operational() -> None:
    d = make()
    out = d.boot(0.0)
    assert out == [Frame(HB, {"NMT_State": CODEC.choice(HB, "NMT_State", "Boot_Up")})]
    assert d.nmt_state is NmtState.PRE_OPERATIONAL
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert_encodes(out)


@pytest.mark.parametrize("node", [0, NODE])
def test_nmt_start_stop_preop_for_own_id_or_all(node: int) -> None:
    d = make()
    d.boot(0.0)
    assert nmt(d, START, node) == [] and d.nmt_state is NmtState.OPERATIONAL
    assert nmt(d, STOP, node) == [] and d.nmt_state is NmtState.STOPPED
    assert nmt(d, START, node) == [] and d.nmt_state is NmtState.OPERATIONAL
    assert nmt(d, PRE_OP, node) == [] and d.nmt_state is NmtState.PRE_OPERATIONAL


@pytest.mark.parametrize("node", [1, 3, 4, 127])
def test_nmt_for_other_nodes_ignored(node: int) -> None:
    d = enabled()
    for cmd in (STOP, PRE_OP, RESET_NODE, RESET_COMM):
        assert nmt(d, cmd, node) == []
    assert d.nmt_state is NmtState.OPERATIONAL
    assert d.cia402_state is Cia402State.OPERATION_ENABLED


def test_frames_for_other_drives_ignored() -> None:
    d = enabled()
    other = dbc.drive_frame_name("RPDO1", 1)
    off = CODEC.encode(other, {"Controlword": CW["Disable_Voltage"], "VoltageCommand": 9.0})
    assert d.on_frame(other, off, 0.001) == []
    assert d.on_frame(dbc.heartbeat_frame_name(1), {"NMT_State": 5}, 0.001) == []
    assert d.on_frame(dbc.SYNC, {"SYNC_Counter": 1}, 0.001) == []
    assert d.rpdo_received == 2
    assert d.cia402_state is Cia402State.OPERATION_ENABLED
    assert d.pending_voltage == 0.0


@pytest.mark.parametrize(("command", "resets_node"), [(RESET_NODE, True), (RESET_COMM, False)])
def test_resets_send_boot_up_and_return_to_pre_op(command: int, resets_node: bool) -> None:
    d = enabled(overcurrent_trip=10.0)
    rpdo(d, CW["Enable_Operation"], 6.0, t=0.001)
    sync(d, TS)
    assert d.voltage_demand == 6.0
    out = nmt(d, command, NODE, t=0.007)
    assert out == [Frame(HB, {"NMT_State": 0})]
    assert d.nmt_state is NmtState.PRE_OPERATIONAL
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert d.voltage_demand == 0.0
    # Reset node also resets the application (its errors); reset comm keeps them.
    nmt(d, START, t=0.008)
    sync(d, 2 * TS, current=11.0)
    assert d.cia402_state is Cia402State.FAULT
    nmt(d, command, NODE, t=0.011)
    assert (d.cia402_state is Cia402State.SWITCH_ON_DISABLED) is resets_node
    assert (d.active_errors == ()) is resets_node


def test_reset_communication_restarts_heartbeat_timer() -> None:
    d = make()
    d.boot(0.0)
    assert d.tick(0.05) == []
    nmt(d, RESET_COMM, t=0.06)
    assert d.tick(0.1) == []  # the old deadline is gone
    assert names(d.tick(0.16)) == [HB]


# ---------------------------------------------------------------- PDOs


def test_no_pdos_unless_operational() -> None:
    d = make()
    d.boot(0.0)
    assert sync(d, TS) == []  # pre-operational
    nmt(d, START)
    assert names(sync(d, 2 * TS)) == [TPDO1, TPDO2]
    nmt(d, STOP)
    assert sync(d, 3 * TS) == []
    nmt(d, PRE_OP)
    assert sync(d, 4 * TS) == []


def test_rpdo_in_pre_operational_is_ignored() -> None:
    d = make()
    d.boot(0.0)
    assert rpdo(d, CW["Shutdown"], 5.0) == []
    rpdo(d, CW["Enable_Operation"], 5.0)
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert d.rpdo_received == 0 and d.rpdo_ignored == 2
    assert d.pending_voltage == 0.0
    nmt(d, START)
    sync(d, TS)
    assert d.voltage_demand == 0.0
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED


def test_synchronous_rpdo_acts_exactly_at_next_sync() -> None:
    d = enabled()
    assert d.voltage_demand == 0.0
    # Command received between SYNC 0 and SYNC 1.
    rpdo(d, CW["Enable_Operation"], 3.0, t=0.001)
    assert d.voltage_demand == 0.0
    d.tick(0.002)
    assert d.voltage_demand == 0.0
    sync(d, TS)
    assert d.voltage_demand == 3.0
    # Two commands before SYNC 2: the last one acts at SYNC 2, neither before.
    rpdo(d, CW["Enable_Operation"], -4.0, t=TS + 0.001)
    rpdo(d, CW["Enable_Operation"], -5.0, t=TS + 0.002)
    assert d.voltage_demand == 3.0
    sync(d, 2 * TS)
    assert d.voltage_demand == -5.0
    # No new RPDO: the last command stays in force.
    sync(d, 3 * TS)
    assert d.voltage_demand == -5.0
    assert d.rpdo_received == 5


def test_voltage_demand_saturates_to_supply() -> None:
    d = enabled()
    rpdo(d, CW["Enable_Operation"], 30.0, t=0.001)
    sync(d, TS)
    assert d.voltage_demand == 24.0
    rpdo(d, CW["Enable_Operation"], -32.0, t=TS + 0.001)
    sync(d, 2 * TS)
    assert d.voltage_demand == -24.0


def test_voltage_only_in_operation_enabled() -> None:
    d = make()
    d.boot(0.0)
    nmt(d, START)
    for i, label in enumerate(("Shutdown", "Switch_On"), start=1):
        rpdo(d, CW[label], 5.0)
        sync(d, i * TS)
        assert d.voltage_demand == 0.0
    # Entering Operation enabled applies 0 V until the SYNC latches the command.
    rpdo(d, CW["Enable_Operation"], 5.0, t=0.011)
    assert d.cia402_state is Cia402State.OPERATION_ENABLED
    assert d.voltage_demand == 0.0
    sync(d, 3 * TS)
    assert d.voltage_demand == 5.0
    # Disable operation drops the voltage at once and re-enabling does not reapply it early.
    rpdo(d, CW["Switch_On"], 5.0, t=0.016)
    assert d.voltage_demand == 0.0
    rpdo(d, CW["Enable_Operation"], 5.0, t=0.017)
    assert d.voltage_demand == 0.0
    sync(d, 4 * TS)
    assert d.voltage_demand == 5.0


@pytest.mark.parametrize("command", [STOP, PRE_OP])
def test_leaving_operational_disables_power_stage(command: int) -> None:
    d = enabled()
    rpdo(d, CW["Enable_Operation"], 8.0, t=0.001)
    sync(d, TS)
    assert d.voltage_demand == 8.0
    nmt(d, command, t=0.006)
    assert d.voltage_demand == 0.0
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    nmt(d, START, t=0.007)
    sync(d, 2 * TS)
    assert d.voltage_demand == 0.0  # needs the enable sequence again
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED


def test_tpdo_contents_and_statusword() -> None:
    d = enabled()
    rpdo(d, CW["Enable_Operation"], 2.5, t=0.001)
    raw = d.on_sync(TS, 0.3, -1.2344, 2.5)
    assert [type(f) for f in raw] == [RawFrame, RawFrame]  # packed from the drive's mapping
    out = decoded(raw)
    (n1, s1, *_), (n2, s2, *_) = out
    assert (n1, n2) == (TPDO1, TPDO2)
    assert state_from_statusword(int(s1["Statusword"])) is Cia402State.OPERATION_ENABLED
    assert s1["Statusword"] == d.statusword == 0x0237
    assert s1["CurrentActual"] == -1234 == d.current_actual
    assert s1["VelocityActual"] == pytest.approx((s2["PositionActual"] - 0) / INC * 60 / TS)
    assert s2["VoltageApplied"] == 2.5
    assert s2["PositionActual"] == math.floor(0.3 * N_GEAR * INC / (2 * math.pi))
    assert_encodes(out)


def test_invalid_controlwords_counted() -> None:
    d = make()
    d.boot(0.0)
    nmt(d, START)
    rpdo(d, CW["Enable_Operation"])  # not valid from Switch on disabled
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert d.invalid_controlwords == 1
    rpdo(d, CW["Disable_Voltage"])  # a hold, not counted
    assert d.invalid_controlwords == 1
    assert d.controlword == CW["Disable_Voltage"]


# -------------------------------------------------------------- encoder


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.5, 1.0, -1e-6, -0.5, 123.456, -77.7])
def test_position_is_floor_of_motor_increments(angle: float) -> None:
    d = enabled()
    out = decoded(d.on_sync(TS, angle, 0.0, 0.0))
    expected = math.floor(angle * N_GEAR * INC / (2 * math.pi))
    assert out[1][1]["PositionActual"] == expected == d.position_actual
    assert isinstance(d.position_actual, int)


def test_one_increment_resolution() -> None:
    d = enabled()
    one_inc = 2 * math.pi / (N_GEAR * INC)  # wheel rad per increment
    d.on_sync(TS, 0.999 * one_inc, 0.0, 0.0)
    assert d.position_actual == 0
    d.on_sync(2 * TS, 1.001 * one_inc, 0.0, 0.0)
    assert d.position_actual == 1
    d.on_sync(3 * TS, -0.001 * one_inc, 0.0, 0.0)
    assert d.position_actual == -1


@pytest.mark.parametrize("omega", [0.0, 0.05, 1.0, 4.8, -3.3])
def test_velocity_from_position_at_constant_speed(omega: float) -> None:
    d = make()
    d.boot(0.0)
    theta0 = 0.123
    d.on_sync(0.0, theta0, 0.0, 0.0)
    assert d.velocity_actual == 0.0  # first sample
    true_rpm = omega * N_GEAR * 60 / (2 * math.pi)
    one_inc_rpm = 60.0 / INC / TS
    vels = []
    for k in range(1, 400):
        t = k * TS
        d.on_sync(t, theta0 + omega * t, 0.0, 0.0)
        assert abs(d.velocity_actual - true_rpm) <= one_inc_rpm + 1e-9
        vels.append(d.velocity_actual)
    # Quantisation errors cancel over time: the mean is much closer.
    assert abs(sum(vels) / len(vels) - true_rpm) < one_inc_rpm / 50


def test_velocity_uses_elapsed_time() -> None:
    d = make()
    d.boot(0.0)
    d.on_sync(0.0, 0.0, 0.0, 0.0)
    inc = 100 * 2 * math.pi / (N_GEAR * INC) + 1e-12
    d.on_sync(0.01, inc, 0.0, 0.0)  # 100 increments in 10 ms
    assert d.position_actual == 100
    assert d.velocity_actual == pytest.approx(100 / INC * 60 / 0.01)


# ---------------------------------------------------------------- EMCY


def recover(d: DriveDevice, t: float) -> list[Frame]:
    """Fault reset by the standard sequence (0x00, then bit 7 rising)."""
    out = rpdo(d, CW["Disable_Voltage"], t=t)
    out += rpdo(d, CW["Fault_Reset"], t=t + 0.0001)
    return out


def test_overcurrent_emcy_fault_and_reset() -> None:
    d = enabled(overcurrent_trip=12.0)
    rpdo(d, CW["Enable_Operation"], 10.0, t=0.001)
    sync(d, TS, current=5.0)
    assert d.voltage_demand == 10.0
    rpdo(d, CW["Enable_Operation"], 10.0, t=0.006)
    assert sync(d, 2 * TS, current=12.0)[0][0] == TPDO1  # at the limit: no trip
    rpdo(d, CW["Enable_Operation"], 10.0, t=0.011)
    out = sync(d, 3 * TS, current=-12.5)
    assert names(out) == [EMCY, TPDO1, TPDO2]
    assert emcys(out) == [(OVERCURRENT, 0x03)]
    assert out[0][1]["VendorData"] == 0
    assert d.voltage_demand == 0.0 and d.pending_voltage == 0.0
    assert d.cia402_state is Cia402State.FAULT
    assert state_from_statusword(int(out[1][1]["Statusword"])) is Cia402State.FAULT
    assert_encodes(out)
    # Still over the limit: the same error is not reported again.
    rpdo(d, CW["Enable_Operation"], 10.0, t=0.016)
    assert emcys(sync(d, 4 * TS, current=13.0)) == []
    assert d.voltage_demand == 0.0
    # Fault reset: error-reset EMCY, Switch on disabled.
    out = recover(d, 0.021)
    assert emcys(out) == [(0, 0)]
    assert_encodes(out)
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert d.emcy_sent == [OVERCURRENT, 0]
    assert d.active_errors == ()


def test_overcurrent_checked_in_every_cia402_state() -> None:
    d = make(overcurrent_trip=12.0)
    d.boot(0.0)
    out = sync(d, TS, current=20.0)  # pre-operational: EMCY allowed, no PDOs
    assert names(out) == [EMCY]
    assert d.cia402_state is Cia402State.FAULT


def test_no_emcy_when_stopped_but_still_fault() -> None:
    d = make(overcurrent_trip=12.0)
    d.boot(0.0)
    nmt(d, STOP)
    assert sync(d, TS, current=20.0) == []
    assert d.cia402_state is Cia402State.FAULT
    assert d.emcy_sent == []
    assert d.active_errors == (OVERCURRENT,)


def test_controller_heartbeat_lost() -> None:
    d = enabled(controller_heartbeat_timeout=0.5, heartbeat_period=0.0)
    d.on_frame(HB_CTRL, {"NMT_State": 5}, 0.0)
    t = 0.0
    for k in range(1, 100):  # 0.5 s with heartbeats every 0.1 s: no error
        t = k * TS
        rpdo(d, CW["Enable_Operation"], 4.0, t=t - 0.001)
        sync(d, t)
        if k % 20 == 0:
            d.on_frame(HB_CTRL, {"NMT_State": 5}, t)
        assert d.tick(t) == []
    assert d.voltage_demand == 4.0
    last_hb = 80 * TS
    frames: list[Frame] = []
    k = 100
    while not frames:
        t = k * TS
        rpdo(d, CW["Enable_Operation"], 4.0, t=t - 0.001)
        sync(d, t)
        frames = d.tick(t)
        k += 1
    assert t - last_hb > 0.5 and t - last_hb <= 0.5 + TS + 1e-9
    assert emcys(frames) == [(HEARTBEAT_LOST, 0x11)]
    assert_encodes(frames)
    assert d.voltage_demand == 0.0
    assert d.cia402_state is Cia402State.FAULT
    # Reported once, not on every tick while lost.
    assert d.tick(t + 1.0) == []
    # A heartbeat again, then fault reset recovers.
    d.on_frame(HB_CTRL, {"NMT_State": 5}, t + 1.0)
    out = recover(d, t + 1.001)
    assert emcys(out) == [(0, 0)]
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert d.emcy_sent == [HEARTBEAT_LOST, 0]


def test_heartbeat_consumer_needs_a_first_heartbeat_and_can_be_disabled() -> None:
    d = enabled(heartbeat_period=0.0)
    assert d.tick(10.0) == []  # never seen: not armed
    d2 = enabled(heartbeat_period=0.0, controller_heartbeat_timeout=0.0)
    d2.on_frame(HB_CTRL, {"NMT_State": 5}, 0.0)
    assert d2.tick(10.0) == []
    assert d.cia402_state is d2.cia402_state is Cia402State.OPERATION_ENABLED


@pytest.mark.parametrize("limit", [1, 3, 10])
def test_rpdo_timeout_after_n_periods(limit: int) -> None:
    d = enabled(rpdo_timeout=limit * TS)
    rpdo(d, CW["Enable_Operation"], 7.0, t=0.001)
    sync(d, TS)
    assert d.voltage_demand == 7.0
    for k in range(2, limit + 1):  # limit - 1 SYNCs without an RPDO: still fine
        assert emcys(sync(d, k * TS)) == []
        assert d.voltage_demand == 7.0
    out = sync(d, (limit + 1) * TS)
    assert emcys(out) == [(RPDO_TIMEOUT, 0x11)]
    assert d.voltage_demand == 0.0
    assert d.cia402_state is Cia402State.FAULT
    assert_encodes(out)
    out = recover(d, (limit + 1) * TS + 0.001)
    assert emcys(out) == [(0, 0)]
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED
    assert d.emcy_sent == [RPDO_TIMEOUT, 0]


def test_rpdo_timeout_only_counts_in_operation_enabled_and_can_be_disabled() -> None:
    d = make(rpdo_timeout=2 * TS)
    d.boot(0.0)
    nmt(d, START)
    for k in range(1, 20):  # Switch on disabled, no RPDOs
        assert emcys(sync(d, k * TS)) == []
    d2 = enabled(rpdo_timeout=0.0)
    for k in range(1, 50):
        assert emcys(sync(d2, k * TS)) == []
    assert d2.cia402_state is Cia402State.OPERATION_ENABLED


def test_fault_reset_needs_rising_edge() -> None:
    d = enabled(rpdo_timeout=TS)
    rpdo(d, CW["Fault_Reset"], t=0.001)  # fault reset outside Fault: state kept
    assert d.cia402_state is Cia402State.OPERATION_ENABLED
    sync(d, TS)  # new RPDO: fine
    sync(d, 2 * TS)  # timeout
    assert d.cia402_state is Cia402State.FAULT
    out = rpdo(d, CW["Fault_Reset"], t=0.011)  # held high: no rising edge
    assert emcys(out) == [] and d.cia402_state is Cia402State.FAULT
    out = recover(d, 0.012)
    assert emcys(out) == [(0, 0)]
    assert d.cia402_state is Cia402State.SWITCH_ON_DISABLED


# ----------------------------------------------------------- heartbeat


def test_heartbeat_period_and_state() -> None:
    d = make(heartbeat_period=0.1)
    d.boot(0.0)
    times: list[float] = []
    states: list[int] = []
    for k in range(1, 401):  # 2 s at 200 Hz, t accumulated like a float clock
        t = k * TS
        if k == 100:
            nmt(d, START, t=t)
        if k == 300:
            nmt(d, STOP, t=t)
        for name, sig, *_ in d.tick(t):
            assert name == HB
            times.append(t)
            states.append(int(sig["NMT_State"]))
    assert len(times) == 20
    assert times == pytest.approx([0.1 * i for i in range(1, 21)])
    labels = ("Pre_Operational", "Operational", "Stopped")
    pre_op, operational, stopped = (CODEC.choice(HB, "NMT_State", lbl) for lbl in labels)
    assert states == [pre_op] * 4 + [operational] * 10 + [stopped] * 6
    assert_encodes([Frame(HB, {"NMT_State": s}) for s in set(states)])


def test_heartbeat_resynchronises_after_a_gap() -> None:
    d = make(heartbeat_period=0.1)
    d.boot(0.0)
    assert names(d.tick(0.75)) == [HB]  # one heartbeat, not seven
    assert d.tick(0.8) == []
    assert names(d.tick(0.85)) == [HB]


# ------------------------------------------------------ whole session


def test_every_frame_of_a_session_encodes_with_the_dbc() -> None:
    d = make(overcurrent_trip=12.0)
    frames = d.boot(0.0)
    frames += nmt(d, START, t=0.001)
    frames += d.on_frame(HB_CTRL, {"NMT_State": 5}, 0.001)
    for label in ("Shutdown", "Switch_On", "Enable_Operation"):
        frames += rpdo(d, CW[label], 1.0, t=0.002)
    for k in range(1, 200):
        t = k * TS
        frames += rpdo(d, CW["Enable_Operation"], 30.0 * math.sin(k / 10), t=t - 0.001)
        current = 15.0 if k == 150 else 3.0
        frames += decoded(d.on_sync(t, 0.2 * t, current, d.voltage_demand))
        frames += d.tick(t)
        if k % 20 == 0:
            frames += d.on_frame(HB_CTRL, {"NMT_State": 5}, t)
    frames += recover(d, 1.0)
    kinds = set(names(frames))
    assert kinds == {HB, TPDO1, TPDO2, EMCY}
    assert_encodes(frames)
    # cantools' own strict encoder accepts them too: every value is within its signal's range.
    for f in frames:
        assert isinstance(f, Frame) and f.timestamp is None  # the port gives the time
        CODEC.db.get_message_by_name(f.name).encode(f.signals, strict=True)


# ------------------------------------------------------ cached state


def assert_state_cache(d: DriveDevice) -> None:
    """The flags the per-cycle paths read equal what the two state machines say."""
    nmt_state, cia = d._nmt.state, d._cia.state
    assert d.nmt_state is nmt_state and d.cia402_state is cia
    assert d._running is (nmt_state is not NmtState.INITIALISING)
    assert d._operational is (nmt_state is NmtState.OPERATIONAL)
    assert d.enabled is (nmt_state is NmtState.OPERATIONAL
                         and cia is Cia402State.OPERATION_ENABLED)
    assert d._statusword == d._cia.statusword
    assert state_from_statusword(d.statusword) is cia
    if not d.enabled:
        assert d.voltage_demand == 0.0


def sdo_controlword(d: DriveDevice, cw: int, t: float) -> list:
    """An expedited SDO download of 0x6040 (2 bytes)."""
    return d.on_sdo(bytes([0x2B, 0x40, 0x60, 0x00, cw & 0xFF, cw >> 8, 0, 0]), t)


def test_cached_state_follows_every_change() -> None:
    """Random sessions (NMT, RPDO and SDO controlwords, faults, SYNC, tick): the cached
    NMT/CiA 402 flags never drift from the state machines."""
    import random

    rng = random.Random(7)
    d = make(overcurrent_trip=12.0, rpdo_timeout=0.02, controller_heartbeat_timeout=0.03)
    assert_state_cache(d)
    cws = [*CW.values(), 0x00, 0x02, 0x86, 0x8F, 0xFFFF]
    t = 0.0
    for _ in range(3000):
        t += 0.001
        op = rng.randrange(12)
        if op == 0:
            d.boot(t)
        elif op == 1:
            nmt(d, rng.choice([START, STOP, PRE_OP, RESET_NODE, RESET_COMM, 0x33]),
                rng.choice([0, NODE, NODE + 1]), t)
        elif op in (2, 3, 4):
            rpdo(d, rng.choice(cws), rng.uniform(-30, 30), t)
        elif op == 5:
            sdo_controlword(d, rng.choice(cws), t)
        elif op in (6, 7):
            d.on_sync(t, 0.1 * t, rng.choice([0.0, 3.0, 15.0, -13.0]), d.voltage_demand)
        elif op == 8:
            d.tick(t)
        elif op == 9:
            d.on_frame(HB_CTRL, {"NMT_State": 5}, t)
        elif op == 10:
            d.controller_lost()
        else:
            d.raise_error(d.OVERTEMPERATURE)
        assert_state_cache(d)


def test_a_drive_compiles_its_pdos_at_boot_not_when_built() -> None:
    """Built, the drive is silent (Initialising): no PDOs compiled, none sent, none taken;
    its power-on times are in force. Booted, it has TPDO1 and TPDO2 and unpacks RPDO1."""
    d = DriveDevice(DriveConfig(node_id=NODE))
    assert d._tpdos == () and d._rpdo_decode is None
    assert (d.heartbeat_period, d.rpdo_timeout) == (0.1, 0.05)
    assert d.on_sync(0.005, 0.0, 0.0, 0.0) == []
    rpdo = dbc.drive_frame_name("RPDO1", NODE)
    d.on_frame(rpdo, CODEC.encode(rpdo, {"Controlword": 6, "VoltageCommand": 0.0}), 0.0)
    assert d.rpdo_ignored == 0 and d.rpdo_received == 0
    d.boot(0.0)
    d.on_frame(dbc.NMT, {"NMT_Command": 1, "NMT_Node": 0}, 0.0)
    assert [f.name for f in d.on_sync(0.01, 0.0, 0.0, 0.0) if isinstance(f, RawFrame)] == [
        dbc.drive_frame_name("TPDO1", NODE), dbc.drive_frame_name("TPDO2", NODE)]
    d.on_frame(rpdo, CODEC.encode(rpdo, {"Controlword": 6, "VoltageCommand": 0.0}), 0.0)
    assert d.rpdo_received == 1 and d.cia402_state is Cia402State.READY_TO_SWITCH_ON
