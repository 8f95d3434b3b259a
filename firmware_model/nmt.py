"""CANopen NMT slave state machine (CiA 301), as pure logic.

States and their heartbeat codes: Initialising (0x00, sent once as the boot-up
message), Pre-operational (0x7F), Operational (0x05), Stopped (0x04). Commands
come from the NMT master's NMT frame (command, node; node 0 = all nodes).

A reset (node or communication) passes through Initialising and, since
initialisation takes no time in this model, ends in Pre-operational at once;
the result tells the caller to send the boot-up message again and, for reset
node, to reset the application too. Which services a state allows follows the
CiA 301 table: PDOs only in Operational; SDO, SYNC and EMCY in Pre-operational
and Operational; heartbeat in every state but Initialising.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["BROADCAST_NODE", "NmtCommand", "NmtResult", "NmtSlave", "NmtState"]

BROADCAST_NODE = 0
"""NMT_Node value that addresses every node."""


class NmtState(IntEnum):
    """NMT states, valued by their heartbeat code (NMT_State)."""

    INITIALISING = 0x00  # the boot-up message carries this code
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(IntEnum):
    """NMT command specifiers (NMT_Command)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


@dataclass(frozen=True)
class NmtResult:
    """Outcome of one NMT frame: what changed and what the caller must do."""

    accepted: bool
    """The frame addressed this node with a known command in a state that takes commands."""
    previous: NmtState
    state: NmtState
    boot_up: bool = False
    """Send the boot-up message (heartbeat code 0x00) now: a reset happened."""
    reset_application: bool = False
    """Reset node: the application (drive) must reset as at power-on."""

    @property
    def left_operational(self) -> bool:
        """The node was Operational and is no longer (or went through a reset)."""
        return self.previous is NmtState.OPERATIONAL and (
            self.state is not NmtState.OPERATIONAL or self.boot_up
        )


class NmtSlave:
    """NMT slave of one node: state, node filtering and allowed services.

    The services the state allows are plain attributes, set on every state change
    (devices ask them for every frame): ``operational`` and ``pdo_allowed`` (in
    Operational), ``sdo_allowed``, ``sync_allowed`` and ``emcy_allowed`` (in
    Pre-operational and Operational), ``heartbeat_allowed`` (all but Initialising).
    """

    def __init__(self, node_id: int) -> None:
        """Start in Initialising; ``boot()`` completes the power-on initialisation."""
        if not 1 <= node_id <= 127:
            raise ValueError(f"CANopen node id must be 1..127, got {node_id}")
        self.node_id = node_id
        self.boot_count = 0
        self._enter(NmtState.INITIALISING)

    def _enter(self, state: NmtState) -> None:
        """Change state, and with it the allowed-service attributes (see the class doc)."""
        self._state = state
        talking = state is NmtState.PRE_OPERATIONAL or state is NmtState.OPERATIONAL
        self.operational = self.pdo_allowed = state is NmtState.OPERATIONAL
        self.sdo_allowed = self.sync_allowed = self.emcy_allowed = talking
        self.heartbeat_allowed = state is not NmtState.INITIALISING

    @property
    def state(self) -> NmtState:
        """Current NMT state."""
        return self._state

    def addressed(self, node: int) -> bool:
        """Whether an NMT frame for ``node`` (0 = all) is for this node."""
        return node in (BROADCAST_NODE, self.node_id)

    def boot(self) -> None:
        """Power-on: (re-)initialise and enter Pre-operational; the caller sends boot-up."""
        self._enter(NmtState.PRE_OPERATIONAL)
        self.boot_count += 1

    def handle(self, command: int, node: int) -> NmtResult:
        """Apply one NMT frame (command specifier, node id; 0 = all).

        Frames for other nodes, unknown command specifiers and anything received
        before ``boot()`` are ignored (``accepted`` False, state unchanged).
        Start/Stop/Enter pre-operational are accepted from every running state,
        including the state itself (no change). Resets re-initialise and end in
        Pre-operational with ``boot_up`` set.
        """
        prev = self._state
        if prev is NmtState.INITIALISING or not self.addressed(node):
            return NmtResult(False, prev, prev)
        try:
            cmd = NmtCommand(command)
        except ValueError:
            return NmtResult(False, prev, prev)
        if cmd is NmtCommand.START:
            self._enter(NmtState.OPERATIONAL)
        elif cmd is NmtCommand.STOP:
            self._enter(NmtState.STOPPED)
        elif cmd is NmtCommand.ENTER_PRE_OPERATIONAL:
            self._enter(NmtState.PRE_OPERATIONAL)
        else:
            self.boot()
            return NmtResult(
                True,
                prev,
                self._state,
                boot_up=True,
                reset_application=cmd is NmtCommand.RESET_NODE,
            )
        return NmtResult(True, prev, self._state)
