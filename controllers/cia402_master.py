"""Controller-side view of CiA 402: statusword decoding and the enable sequence.

Re-implemented here from the standard (not imported from the drive model):
this package runs on the robot against real drives.
"""

from __future__ import annotations

import functools

# (mask, value, name) by CiA 402's statusword table
STATUS_TABLE: tuple[tuple[int, int, str], ...] = (
    (0x4F, 0x00, "Not ready to switch on"),
    (0x4F, 0x40, "Switch on disabled"),
    (0x6F, 0x21, "Ready to switch on"),
    (0x6F, 0x23, "Switched on"),
    (0x6F, 0x27, "Operation enabled"),
    (0x6F, 0x07, "Quick stop active"),
    (0x4F, 0x0F, "Fault reaction active"),
    (0x4F, 0x08, "Fault"),
)

CW_DISABLE_VOLTAGE = 0x0000
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

NMT_START = 0x01
NMT_PRE_OPERATIONAL = 0x80


@functools.lru_cache(maxsize=1024)  # a drive reports a handful of statuswords, 4 a cycle
def drive_state(statusword: int) -> str:
    """Name of the CiA 402 state a statusword reports ('unknown' if none matches)."""
    for mask, value, name in STATUS_TABLE:
        if statusword & mask == value:
            return name
    return "unknown"


def next_controlword(state: str) -> int | None:
    """The controlword that moves a drive one step towards Operation enabled.

    None when the drive is there; a fault needs a fault reset first.
    """
    return {
        "Switch on disabled": CW_SHUTDOWN,
        "Ready to switch on": CW_SWITCH_ON,
        "Switched on": CW_ENABLE_OPERATION,
        "Fault": CW_FAULT_RESET,
        "Quick stop active": CW_DISABLE_VOLTAGE,
        "Not ready to switch on": CW_DISABLE_VOLTAGE,
        "unknown": CW_DISABLE_VOLTAGE,
    }.get(state)
