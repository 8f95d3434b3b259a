"""CiA 402 power-drive state machine (firmware_model.cia402)."""

from __future__ import annotations

import re

import pytest
from skidbench.dbc import default_codec, drive_frame_name
from skidbench.firmware_model.cia402 import (
    CONTROLWORD_COMMANDS,
    STATUSWORD_STATES,
    SW_QUICK_STOP,
    SW_REMOTE,
    SW_VOLTAGE_ENABLED,
    SW_WARNING,
    Cia402,
    Cia402Command,
    Cia402State,
    command_from_controlword,
    state_from_statusword,
)

S = Cia402State
CMD = Cia402Command
SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP, FAULT_RESET = (
    0x06,
    0x07,
    0x0F,
    0x00,
    0x02,
    0x80,
)

# Controlword sequences from Switch on disabled to each state.
PATH: dict[Cia402State, tuple[int, ...]] = {
    S.SWITCH_ON_DISABLED: (),
    S.READY_TO_SWITCH_ON: (SHUTDOWN,),
    S.SWITCHED_ON: (SHUTDOWN, SWITCH_ON),
    S.OPERATION_ENABLED: (SHUTDOWN, SWITCH_ON, ENABLE),
    S.QUICK_STOP_ACTIVE: (SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP),
}


def drive_in(state: Cia402State) -> Cia402:
    """A powered-up state machine brought to ``state``."""
    sm = Cia402()
    sm.power_up()
    if state is S.FAULT:
        sm.fault(0x2310)
    else:
        for cw in PATH[state]:
            assert sm.apply_controlword(cw).valid
    assert sm.state is state
    assert sm.invalid_controlwords == 0
    return sm


def test_power_up_goes_not_ready_to_switch_on_disabled() -> None:
    sm = Cia402()
    assert sm.state is S.NOT_READY_TO_SWITCH_ON
    assert state_from_statusword(sm.statusword) is S.NOT_READY_TO_SWITCH_ON
    sm.power_up()
    assert sm.state is S.SWITCH_ON_DISABLED
    assert state_from_statusword(sm.statusword) is S.SWITCH_ON_DISABLED


def test_not_ready_ignores_and_counts_controlwords() -> None:
    sm = Cia402()
    res = sm.apply_controlword(SHUTDOWN)
    assert not res.valid and sm.state is S.NOT_READY_TO_SWITCH_ON
    assert sm.invalid_controlwords == 1


@pytest.mark.parametrize(
    ("start", "cw", "end"),
    [
        (S.SWITCH_ON_DISABLED, SHUTDOWN, S.READY_TO_SWITCH_ON),  # 2
        (S.READY_TO_SWITCH_ON, SWITCH_ON, S.SWITCHED_ON),  # 3
        (S.READY_TO_SWITCH_ON, ENABLE, S.OPERATION_ENABLED),  # 3+4 (EPOS)
        (S.SWITCHED_ON, ENABLE, S.OPERATION_ENABLED),  # 4
        (S.OPERATION_ENABLED, SWITCH_ON, S.SWITCHED_ON),  # 5 disable operation
        (S.SWITCHED_ON, SHUTDOWN, S.READY_TO_SWITCH_ON),  # 6
        (S.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 7
        (S.READY_TO_SWITCH_ON, QUICK_STOP, S.SWITCH_ON_DISABLED),  # 7
        (S.OPERATION_ENABLED, SHUTDOWN, S.READY_TO_SWITCH_ON),  # 8
        (S.OPERATION_ENABLED, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 9
        (S.SWITCHED_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 10
        (S.SWITCHED_ON, QUICK_STOP, S.SWITCH_ON_DISABLED),  # 10
        (S.OPERATION_ENABLED, QUICK_STOP, S.QUICK_STOP_ACTIVE),  # 11
        (S.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 12
        (S.QUICK_STOP_ACTIVE, ENABLE, S.OPERATION_ENABLED),  # 16
        (S.FAULT, FAULT_RESET, S.SWITCH_ON_DISABLED),  # 15
    ],
)
def test_standard_transitions(start: Cia402State, cw: int, end: Cia402State) -> None:
    sm = drive_in(start)
    res = sm.apply_controlword(cw)
    assert res.valid
    assert (res.previous, res.state, sm.state) == (start, end, end)
    assert state_from_statusword(sm.statusword) is end
    assert sm.invalid_controlwords == 0


@pytest.mark.parametrize(
    ("start", "cw", "end"),
    [
        # Don't-care bits (4-6, 8-15) do not change the command.
        (S.SWITCH_ON_DISABLED, 0x0E, S.READY_TO_SWITCH_ON),  # bit 3 is x in Shutdown
        (S.SWITCH_ON_DISABLED, 0xFF76, S.READY_TO_SWITCH_ON),
        (S.READY_TO_SWITCH_ON, 0x0077, S.SWITCHED_ON),
        (S.SWITCHED_ON, 0x7F1F, S.OPERATION_ENABLED),
        (S.OPERATION_ENABLED, 0x0D, S.SWITCH_ON_DISABLED),  # bit 1 low: disable voltage
        (S.OPERATION_ENABLED, 0x0B, S.QUICK_STOP_ACTIVE),  # bit 2 low: quick stop
    ],
)
def test_masks_ignore_dont_care_bits(start: Cia402State, cw: int, end: Cia402State) -> None:
    sm = drive_in(start)
    assert sm.apply_controlword(cw).valid
    assert sm.state is end


@pytest.mark.parametrize(
    ("start", "cw"),
    [
        (S.SWITCH_ON_DISABLED, SWITCH_ON),
        (S.SWITCH_ON_DISABLED, ENABLE),
        (S.QUICK_STOP_ACTIVE, SHUTDOWN),
        (S.QUICK_STOP_ACTIVE, SWITCH_ON),
        (S.FAULT, SHUTDOWN),
        (S.FAULT, SWITCH_ON),
        (S.FAULT, ENABLE),
        (S.FAULT, QUICK_STOP),
    ],
)
def test_invalid_controlword_ignored_and_counted(start: Cia402State, cw: int) -> None:
    sm = drive_in(start)
    sw = sm.statusword
    res = sm.apply_controlword(cw)
    assert not res.valid
    assert sm.state is start and sm.statusword == sw
    assert sm.invalid_controlwords == 1
    sm.apply_controlword(cw)
    assert sm.invalid_controlwords == 2


@pytest.mark.parametrize(
    ("state", "cw"),
    [
        (S.SWITCH_ON_DISABLED, DISABLE_VOLTAGE),
        (S.SWITCH_ON_DISABLED, QUICK_STOP),
        (S.READY_TO_SWITCH_ON, SHUTDOWN),
        (S.SWITCHED_ON, SWITCH_ON),
        (S.OPERATION_ENABLED, ENABLE),
        (S.OPERATION_ENABLED, FAULT_RESET | ENABLE),  # fault reset outside Fault: no effect
        (S.QUICK_STOP_ACTIVE, QUICK_STOP),
        (S.FAULT, DISABLE_VOLTAGE),  # first half of the fault-reset sequence
    ],
)
def test_repeated_controlword_holds_without_counting(state: Cia402State, cw: int) -> None:
    sm = drive_in(state)
    for _ in range(5):
        res = sm.apply_controlword(cw)
        assert res.valid and sm.state is state
    assert sm.invalid_controlwords == 0


def test_statusword_values_and_bits() -> None:
    expected = {
        S.SWITCH_ON_DISABLED: 0x0240,
        S.READY_TO_SWITCH_ON: 0x0221,
        S.SWITCHED_ON: 0x0233,
        S.OPERATION_ENABLED: 0x0237,
        S.QUICK_STOP_ACTIVE: 0x0217,
        S.FAULT: 0x0208,
    }
    for state, sw in expected.items():
        sm = drive_in(state)
        assert sm.statusword == sw, state
        assert state_from_statusword(sm.statusword) is state
        assert sm.statusword & SW_REMOTE
        assert not sm.statusword & SW_WARNING
        assert bool(sm.statusword & SW_VOLTAGE_ENABLED) is sm.power_stage_on
        quick_stop_inactive = state in (
            S.READY_TO_SWITCH_ON,
            S.SWITCHED_ON,
            S.OPERATION_ENABLED,
        )
        assert bool(sm.statusword & SW_QUICK_STOP) is quick_stop_inactive
        assert sm.operation_enabled is (state is S.OPERATION_ENABLED)
    assert Cia402().statusword == 0x0200


@pytest.mark.parametrize(("name", "mask", "value"), STATUSWORD_STATES)
def test_state_from_statusword_table(name: str, mask: int, value: int) -> None:
    assert state_from_statusword(value) is Cia402State(name)
    # Bits outside the mask do not matter.
    assert state_from_statusword(value | (~mask & 0xFFFF)) is Cia402State(name)


@pytest.mark.parametrize("sw", [0x0001, 0x0003, 0x0025, 0x0048])
def test_state_from_statusword_rejects_undefined_patterns(sw: int) -> None:
    assert state_from_statusword(sw) is None


def test_statusword_masks_match_dbc_comment() -> None:
    sig = default_codec().message(drive_frame_name("TPDO1", 1)).get_signal_by_name("Statusword")
    found = re.findall(r"(\w+) (0x[0-9A-Fa-f]{4}) (0x[0-9A-Fa-f]{4})", sig.comment)
    from_dbc = tuple((name, int(m, 16), int(v, 16)) for name, m, v in found)
    assert from_dbc == STATUSWORD_STATES


def test_controlword_value_table_matches_commands() -> None:
    codec = default_codec()
    rpdo = drive_frame_name("RPDO1", 1)
    for label in ("Disable_Voltage", "Shutdown", "Switch_On", "Enable_Operation", "Fault_Reset"):
        cw = codec.choice(rpdo, "Controlword", label)
        assert command_from_controlword(cw) is Cia402Command(label)


def test_controlword_masks_partition_all_words() -> None:
    for cw in range(0x10000):
        hits = [n for n, m, v in CONTROLWORD_COMMANDS if cw & m == v]
        if cw & 0x80:
            assert hits == ["Fault_Reset"], hex(cw)
        else:
            assert len(hits) == 1, hex(cw)


def test_fault_is_immediate_from_any_state() -> None:
    for state in PATH:
        sm = drive_in(state)
        assert sm.fault(0x8250)
        assert sm.state is S.FAULT and sm.fault_code == 0x8250
        assert not sm.power_stage_on
        assert not sm.fault(0x2310)  # already in Fault
        assert sm.fault_code == 0x8250


def test_fault_reset_needs_rising_edge_of_bit7() -> None:
    sm = drive_in(S.OPERATION_ENABLED)
    sm.fault(0x2310)
    sm.apply_controlword(DISABLE_VOLTAGE)
    res = sm.apply_controlword(FAULT_RESET)
    assert res.fault_reset and sm.state is S.SWITCH_ON_DISABLED and sm.fault_code is None
    # Bit 7 still high when the next fault comes: holding it does not reset again.
    sm.fault(0x2310)
    for _ in range(3):
        res = sm.apply_controlword(FAULT_RESET)
        assert not res.fault_reset and sm.state is S.FAULT
    sm.apply_controlword(DISABLE_VOLTAGE)
    assert sm.state is S.FAULT
    assert sm.apply_controlword(FAULT_RESET | SHUTDOWN).fault_reset
    assert sm.state is S.SWITCH_ON_DISABLED
    assert sm.invalid_controlwords == 0


def test_bit7_high_before_fault_does_not_reset() -> None:
    sm = drive_in(S.SWITCH_ON_DISABLED)
    sm.apply_controlword(FAULT_RESET)  # no-op outside Fault
    sm.fault(0x2310)
    sm.apply_controlword(FAULT_RESET)
    assert sm.state is S.FAULT


def test_after_fault_reset_the_enable_sequence_works_again() -> None:
    sm = drive_in(S.FAULT)
    sm.apply_controlword(FAULT_RESET)
    for cw in (SHUTDOWN, SWITCH_ON, ENABLE):
        assert sm.apply_controlword(cw).valid
    assert sm.operation_enabled


@pytest.mark.parametrize(
    ("state", "end"),
    [
        (S.SWITCH_ON_DISABLED, S.SWITCH_ON_DISABLED),
        (S.READY_TO_SWITCH_ON, S.READY_TO_SWITCH_ON),  # power stage already off
        (S.SWITCHED_ON, S.SWITCH_ON_DISABLED),
        (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED),
        (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED),
        (S.FAULT, S.FAULT),
    ],
)
def test_abort_connection(state: Cia402State, end: Cia402State) -> None:
    sm = drive_in(state)
    assert sm.abort_connection() is (state is not end)
    assert sm.state is end


def test_reset_returns_to_switch_on_disabled_and_forgets_bit7() -> None:
    sm = drive_in(S.FAULT)
    sm.apply_controlword(SHUTDOWN)  # invalid in Fault: counted
    sm.apply_controlword(FAULT_RESET)
    sm.apply_controlword(FAULT_RESET)
    sm.reset()
    assert sm.state is S.SWITCH_ON_DISABLED and sm.fault_code is None
    assert sm.invalid_controlwords == 1  # the counter survives an application reset
    # The controlword object restarts at 0, so bit 7 high is a new rising edge.
    sm.fault(0x2310)
    assert sm.apply_controlword(FAULT_RESET).fault_reset
