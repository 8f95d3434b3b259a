"""CiA 402 power-drive state machine (device control), as pure logic.

The controlword (0x6040) is decoded with the standard masks into one command
and drives the standard transitions; the statusword (0x6041) reports the state
with the standard masks. ``CONTROLWORD_COMMANDS`` and ``STATUSWORD_STATES`` are
plain (name, mask, value) tables so the controller side can re-implement them
without importing this package.

Choices made where CiA 402 leaves options (documented for the controller):
- Enable operation (0x0F) from Ready to switch on goes straight to Operation
  enabled (transitions 3+4), as Maxon EPOS does.
- Quick stop (transition 11) holds the power stage on with zero voltage in
  Quick stop active (quick stop option codes 5–8); from there Enable operation
  returns to Operation enabled (16) and Disable voltage to Switch on
  disabled (12). Nothing leaves it on its own.
- ``fault()`` is immediate: Fault reaction active takes no time in a voltage
  mode drive (the reaction is "power stage off"), so the state is Fault at once;
  Fault reaction active is only ever reported by ``state_from_statusword``.
- Fault reset acts on the rising edge of bit 7 only, and only in Fault
  (transition 15); bit 7 held high does nothing more. Any controlword with bit 7
  set is a fault-reset command (the other masks all require bit 7 low), which is
  a no-op outside Fault.
- A controlword with no transition from the current state is ignored and
  counted in ``invalid_controlwords``, except the command that keeps the current
  state (e.g. 0x0F held in Operation enabled, 0x06 in Ready to switch on, 0x00 or
  0x02 in Switch on disabled, 0x00 in Fault as the first half of a fault reset,
  fault reset outside Fault): a controller repeats its controlword every cycle.
- Statusword: bit 4 (voltage enabled) is set while the power stage is on
  (Switched on, Operation enabled, Quick stop active, Fault reaction active),
  bit 5 (quick stop, active low) in Ready to switch on, Switched on and
  Operation enabled, bit 9 (remote) always; bit 7 (warning) is never set.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import Enum
from typing import Final

__all__ = [
    "CONTROLWORD_COMMANDS",
    "FAULT_RESET_BIT",
    "STATUSWORD_STATES",
    "SW_QUICK_STOP",
    "SW_REMOTE",
    "SW_VOLTAGE_ENABLED",
    "SW_WARNING",
    "Cia402",
    "Cia402Command",
    "Cia402State",
    "ControlwordResult",
    "command_from_controlword",
    "state_from_statusword",
]

STATUSWORD_STATES: Final[tuple[tuple[str, int, int], ...]] = (
    ("Not_Ready_To_Switch_On", 0x004F, 0x0000),
    ("Switch_On_Disabled", 0x004F, 0x0040),
    ("Ready_To_Switch_On", 0x006F, 0x0021),
    ("Switched_On", 0x006F, 0x0023),
    ("Operation_Enabled", 0x006F, 0x0027),
    ("Quick_Stop_Active", 0x006F, 0x0007),
    ("Fault_Reaction_Active", 0x004F, 0x000F),
    ("Fault", 0x004F, 0x0008),
)
"""(state, mask, value): the state is the row with ``statusword & mask == value``."""

CONTROLWORD_COMMANDS: Final[tuple[tuple[str, int, int], ...]] = (
    ("Fault_Reset", 0x0080, 0x0080),  # acts on the rising edge of bit 7
    ("Disable_Voltage", 0x0082, 0x0000),
    ("Quick_Stop", 0x0086, 0x0002),
    ("Shutdown", 0x0087, 0x0006),
    ("Switch_On", 0x008F, 0x0007),  # "Disable operation" when in Operation enabled
    ("Enable_Operation", 0x008F, 0x000F),
)
"""(command, mask, value), first match wins; the rows partition all controlwords."""

FAULT_RESET_BIT: Final = 0x0080
SW_VOLTAGE_ENABLED: Final = 0x0010
SW_QUICK_STOP: Final = 0x0020
SW_WARNING: Final = 0x0080
SW_REMOTE: Final = 0x0200


class Cia402State(Enum):
    """CiA 402 device-control states, valued by their STATUSWORD_STATES names."""

    __hash__ = object.__hash__  # members are singletons; Enum's own hash is a Python call

    NOT_READY_TO_SWITCH_ON = "Not_Ready_To_Switch_On"
    SWITCH_ON_DISABLED = "Switch_On_Disabled"
    READY_TO_SWITCH_ON = "Ready_To_Switch_On"
    SWITCHED_ON = "Switched_On"
    OPERATION_ENABLED = "Operation_Enabled"
    QUICK_STOP_ACTIVE = "Quick_Stop_Active"
    FAULT_REACTION_ACTIVE = "Fault_Reaction_Active"
    FAULT = "Fault"


class Cia402Command(Enum):
    """Controlword commands, valued by their CONTROLWORD_COMMANDS names."""

    __hash__ = object.__hash__

    FAULT_RESET = "Fault_Reset"
    DISABLE_VOLTAGE = "Disable_Voltage"
    QUICK_STOP = "Quick_Stop"
    SHUTDOWN = "Shutdown"
    SWITCH_ON = "Switch_On"
    ENABLE_OPERATION = "Enable_Operation"


_S = Cia402State
_C = Cia402Command

_STATE_VALUE: Final[dict[Cia402State, int]] = {_S(n): v for n, _, v in STATUSWORD_STATES}

_POWER_STAGE_ON: Final = frozenset(
    {_S.SWITCHED_ON, _S.OPERATION_ENABLED, _S.QUICK_STOP_ACTIVE, _S.FAULT_REACTION_ACTIVE}
)
_QUICK_STOP_BIT_SET: Final = frozenset(
    {_S.READY_TO_SWITCH_ON, _S.SWITCHED_ON, _S.OPERATION_ENABLED}
)

# (state, command) → next state; numbers are the CiA 402 transition numbers.
_TRANSITIONS: Final[dict[tuple[Cia402State, Cia402Command], Cia402State]] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3+4
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.OPERATION_ENABLED, _C.SWITCH_ON): _S.SWITCHED_ON,  # 5 disable operation
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 16
}

# Commands that keep the state without being an error (a repeated controlword).
_HOLDS: Final[dict[Cia402State, frozenset[Cia402Command]]] = {
    _S.NOT_READY_TO_SWITCH_ON: frozenset(),
    _S.SWITCH_ON_DISABLED: frozenset({_C.DISABLE_VOLTAGE, _C.QUICK_STOP, _C.FAULT_RESET}),
    _S.READY_TO_SWITCH_ON: frozenset({_C.SHUTDOWN, _C.FAULT_RESET}),
    _S.SWITCHED_ON: frozenset({_C.SWITCH_ON, _C.FAULT_RESET}),
    _S.OPERATION_ENABLED: frozenset({_C.ENABLE_OPERATION, _C.FAULT_RESET}),
    _S.QUICK_STOP_ACTIVE: frozenset({_C.QUICK_STOP, _C.FAULT_RESET}),
    _S.FAULT_REACTION_ACTIVE: frozenset({_C.DISABLE_VOLTAGE, _C.FAULT_RESET}),
    _S.FAULT: frozenset({_C.DISABLE_VOLTAGE, _C.FAULT_RESET}),  # reset handled on its edge
}


def _statusword(state: Cia402State) -> int:
    """Statusword of a state (see module docstring for the extra bits)."""
    sw = _STATE_VALUE[state] | SW_REMOTE
    if state in _POWER_STAGE_ON:
        sw |= SW_VOLTAGE_ENABLED
    if state in _QUICK_STOP_BIT_SET:
        sw |= SW_QUICK_STOP
    return sw


_STATUSWORD: Final[dict[Cia402State, int]] = {st: _statusword(st) for st in Cia402State}


@functools.lru_cache(maxsize=1024)
def command_from_controlword(cw: int) -> Cia402Command:
    """The command a controlword encodes (standard masks, first match wins)."""
    for name, mask, value in CONTROLWORD_COMMANDS:
        if cw & mask == value:
            return Cia402Command(name)
    raise AssertionError(f"controlword {cw:#06x} matches no command")  # pragma: no cover


def state_from_statusword(sw: int) -> Cia402State | None:
    """The state a statusword reports (standard masks), or None if it matches none."""
    for name, mask, value in STATUSWORD_STATES:
        if sw & mask == value:
            return Cia402State(name)
    return None


@dataclass(frozen=True)
class ControlwordResult:
    """Outcome of one controlword."""

    command: Cia402Command
    previous: Cia402State
    state: Cia402State
    valid: bool
    """False: no transition from ``previous`` and not a hold; ignored and counted."""
    fault_reset: bool = False
    """A fault reset happened (Fault → Switch on disabled): clear the errors."""


@functools.lru_cache(maxsize=4096)
def _outcome(prev: Cia402State, cw: int, last_bit7: int) -> ControlwordResult:
    """What controlword ``cw`` does in state ``prev`` after one with bit 7 ``last_bit7``.

    Pure, so computed once per case (a controller repeats its controlword every cycle);
    the results are immutable and shared.
    """
    cmd = command_from_controlword(cw)
    rising = bool(cw & FAULT_RESET_BIT) and not last_bit7
    if cmd is Cia402Command.FAULT_RESET and prev is Cia402State.FAULT and rising:
        return ControlwordResult(cmd, prev, Cia402State.SWITCH_ON_DISABLED, True,  # 15
                                 fault_reset=True)
    nxt = _TRANSITIONS.get((prev, cmd))
    if nxt is not None:
        return ControlwordResult(cmd, prev, nxt, True)
    return ControlwordResult(cmd, prev, prev, cmd in _HOLDS[prev])


class Cia402:
    """One drive's device-control state machine."""

    def __init__(self) -> None:
        """Start in Not ready to switch on; ``power_up()`` runs transition 1."""
        self._state = Cia402State.NOT_READY_TO_SWITCH_ON
        self._last_cw = 0
        self.invalid_controlwords = 0
        self.fault_code: int | None = None
        """Error code of the fault that put the drive in Fault (None when not in Fault)."""

    @property
    def state(self) -> Cia402State:
        """Current state."""
        return self._state

    @property
    def operation_enabled(self) -> bool:
        """In Operation enabled: the only state in which the demanded voltage is applied."""
        return self._state is Cia402State.OPERATION_ENABLED

    @property
    def power_stage_on(self) -> bool:
        """The power stage is switched on (statusword bit 4)."""
        return self._state in _POWER_STAGE_ON

    @property
    def in_fault(self) -> bool:
        """In Fault or Fault reaction active."""
        return self._state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE)

    @property
    def statusword(self) -> int:
        """Statusword for the current state (see module docstring for the extra bits)."""
        return _STATUSWORD[self._state]

    def power_up(self) -> None:
        """Transition 1: Not ready to switch on → Switch on disabled (self-test done)."""
        if self._state is Cia402State.NOT_READY_TO_SWITCH_ON:
            self._state = Cia402State.SWITCH_ON_DISABLED

    def reset(self) -> None:
        """Application reset: back to power-on (transitions 0 and 1); keeps the counter."""
        self._state = Cia402State.NOT_READY_TO_SWITCH_ON
        self._last_cw = 0
        self.fault_code = None
        self.power_up()

    def fault(self, code: int) -> bool:
        """A device fault: (Fault reaction active →) Fault at once; True if newly entered."""
        if self.in_fault:
            return False
        self._state = Cia402State.FAULT_REACTION_ACTIVE  # the reaction is immediate
        self.fault_code = code
        self._state = Cia402State.FAULT  # transition 14
        return True

    def abort_connection(self) -> bool:
        """Communication lost (NMT left Operational): power stage on → Switch on disabled.

        Like abort connection option code 2 (Disable voltage), applied only while
        the power stage is on; True if the state changed.
        """
        if self.power_stage_on and not self.in_fault:
            self._state = Cia402State.SWITCH_ON_DISABLED
            return True
        return False

    def apply_controlword(self, cw: int) -> ControlwordResult:
        """Decode a controlword and run its transition (see module docstring)."""
        cw = int(cw) & 0xFFFF
        res = _outcome(self._state, cw, self._last_cw & FAULT_RESET_BIT)
        self._last_cw = cw
        self._state = res.state
        if res.fault_reset:
            self.fault_code = None
        elif not res.valid:
            self.invalid_controlwords += 1
        return res
