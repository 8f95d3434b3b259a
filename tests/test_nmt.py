"""CANopen NMT slave state machine (firmware_model.nmt)."""

from __future__ import annotations

import pytest
from skidbench.dbc import default_codec, heartbeat_frame_name
from skidbench.firmware_model.nmt import NmtCommand, NmtSlave, NmtState

S = NmtState
C = NmtCommand
NODE = 3


def booted() -> NmtSlave:
    """A slave of node NODE after power-on (Pre-operational)."""
    s = NmtSlave(NODE)
    s.boot()
    return s


def in_state(state: NmtState) -> NmtSlave:
    """A booted slave brought to ``state`` by NMT commands."""
    s = booted()
    if state is S.OPERATIONAL:
        s.handle(C.START, NODE)
    elif state is S.STOPPED:
        s.handle(C.STOP, NODE)
    assert s.state is state
    return s


def test_values_match_dbc_value_tables() -> None:
    codec = default_codec()
    hb = heartbeat_frame_name(NODE)
    assert codec.choice(hb, "NMT_State", "Boot_Up") == S.INITIALISING
    assert codec.choice(hb, "NMT_State", "Pre_Operational") == S.PRE_OPERATIONAL
    assert codec.choice(hb, "NMT_State", "Operational") == S.OPERATIONAL
    assert codec.choice(hb, "NMT_State", "Stopped") == S.STOPPED
    assert codec.choice("NMT", "NMT_Command", "Start") == C.START
    assert codec.choice("NMT", "NMT_Command", "Stop") == C.STOP
    assert codec.choice("NMT", "NMT_Command", "Enter_PreOperational") == C.ENTER_PRE_OPERATIONAL
    assert codec.choice("NMT", "NMT_Command", "Reset_Node") == C.RESET_NODE
    assert codec.choice("NMT", "NMT_Command", "Reset_Communication") == C.RESET_COMMUNICATION


def test_initialising_until_boot_and_deaf_to_commands() -> None:
    s = NmtSlave(NODE)
    assert s.state is S.INITIALISING
    assert not s.heartbeat_allowed and not s.pdo_allowed and not s.emcy_allowed
    res = s.handle(C.START, NODE)
    assert not res.accepted and s.state is S.INITIALISING
    s.boot()
    assert s.state is S.PRE_OPERATIONAL
    assert s.boot_count == 1


@pytest.mark.parametrize("node_id", [0, 128, -1])
def test_rejects_invalid_node_id(node_id: int) -> None:
    with pytest.raises(ValueError):
        NmtSlave(node_id)


@pytest.mark.parametrize(
    ("state", "pdo", "sdo", "emcy", "sync", "heartbeat"),
    [
        (S.PRE_OPERATIONAL, False, True, True, True, True),
        (S.OPERATIONAL, True, True, True, True, True),
        (S.STOPPED, False, False, False, False, True),
    ],
)
def test_allowed_services(
    state: NmtState, pdo: bool, sdo: bool, emcy: bool, sync: bool, heartbeat: bool
) -> None:
    s = in_state(state)
    assert s.pdo_allowed is pdo
    assert s.sdo_allowed is sdo
    assert s.emcy_allowed is emcy
    assert s.sync_allowed is sync
    assert s.heartbeat_allowed is heartbeat
    assert s.operational is (state is S.OPERATIONAL)


@pytest.mark.parametrize(
    ("start", "command", "end"),
    [
        (S.PRE_OPERATIONAL, C.START, S.OPERATIONAL),
        (S.PRE_OPERATIONAL, C.STOP, S.STOPPED),
        (S.PRE_OPERATIONAL, C.ENTER_PRE_OPERATIONAL, S.PRE_OPERATIONAL),
        (S.OPERATIONAL, C.STOP, S.STOPPED),
        (S.OPERATIONAL, C.ENTER_PRE_OPERATIONAL, S.PRE_OPERATIONAL),
        (S.OPERATIONAL, C.START, S.OPERATIONAL),
        (S.STOPPED, C.START, S.OPERATIONAL),
        (S.STOPPED, C.ENTER_PRE_OPERATIONAL, S.PRE_OPERATIONAL),
        (S.STOPPED, C.STOP, S.STOPPED),
    ],
)
def test_state_commands(start: NmtState, command: NmtCommand, end: NmtState) -> None:
    s = in_state(start)
    res = s.handle(int(command), NODE)
    assert res.accepted
    assert (res.previous, res.state, s.state) == (start, end, end)
    assert not res.boot_up and not res.reset_application
    assert res.left_operational is (start is S.OPERATIONAL and end is not S.OPERATIONAL)


@pytest.mark.parametrize("start", [S.PRE_OPERATIONAL, S.OPERATIONAL, S.STOPPED])
@pytest.mark.parametrize("command", [C.RESET_NODE, C.RESET_COMMUNICATION])
def test_resets_reinitialise_to_pre_operational(start: NmtState, command: NmtCommand) -> None:
    s = in_state(start)
    boots = s.boot_count
    res = s.handle(int(command), NODE)
    assert res.accepted and res.boot_up
    assert s.state is S.PRE_OPERATIONAL
    assert s.boot_count == boots + 1
    assert res.reset_application is (command is C.RESET_NODE)
    assert res.left_operational is (start is S.OPERATIONAL)


@pytest.mark.parametrize("node", [0, NODE])
def test_addressed_to_all_or_own_id(node: int) -> None:
    s = booted()
    assert s.handle(C.START, node).accepted
    assert s.state is S.OPERATIONAL


@pytest.mark.parametrize("node", [1, 2, 4, 127])
@pytest.mark.parametrize("command", list(C))
def test_other_nodes_ignored(node: int, command: NmtCommand) -> None:
    s = in_state(S.OPERATIONAL)
    boots = s.boot_count
    res = s.handle(int(command), node)
    assert not res.accepted and not res.boot_up
    assert s.state is S.OPERATIONAL and s.boot_count == boots


@pytest.mark.parametrize("command", [0x00, 0x03, 0x7F, 0x83, 0xFF])
def test_unknown_command_ignored(command: int) -> None:
    s = in_state(S.OPERATIONAL)
    assert not s.handle(command, 0).accepted
    assert s.state is S.OPERATIONAL
