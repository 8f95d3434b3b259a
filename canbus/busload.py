"""Bus load computed from the DBC, with worst-case bit stuffing.

Bits of a standard (11-bit) CAN data frame with ``n`` data bytes:

- fixed fields: SOF 1 + ID 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + CRC 15 +
  CRC delimiter 1 + ACK slot and delimiter 2 + EOF 7 + intermission 3 = 47 bits,
  plus 8·n data bits: ``47 + 8n``;
- stuffing applies from SOF to the end of the CRC, ``34 + 8n`` bits. The worst
  case is one stuff bit after the first 5 equal bits and then one per 4 bits
  (stuff bits themselves start the next run), i.e. ``floor((34 + 8n - 1) / 4)``
  stuff bits (Davis/Tindell et al., "CAN schedulability analysis: refuted,
  revisited and revised", 2007).

For n = 0..8 the sum ``47 + 8n + floor((33 + 8n) / 4)`` equals ``55 + 10n``
exactly (135 bits at DLC 8), the standard approximation used here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from cantools.database import Database
from skidbench.dbc import load_database

FIXED_BITS = 47
"""Frame bits that do not depend on the DLC (incl. 3-bit intermission)."""
STUFFABLE_FIXED_BITS = 34
"""Bits from SOF through CRC that are subject to stuffing, DLC-independent part."""
DEFAULT_BITRATE = 1_000_000
DEFAULT_CONTROL_PERIOD_MS = 5


def frame_bits_exact(dlc: int) -> int:
    """Worst-case bits of a standard data frame, field by field (see module doc)."""
    stuffable = STUFFABLE_FIXED_BITS + 8 * dlc
    return FIXED_BITS + 8 * dlc + (stuffable - 1) // 4


def frame_bits(dlc: int) -> int:
    """Worst-case bits of a standard data frame: ``55 + 10·DLC``."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc}")
    return 55 + 10 * dlc


@dataclass(frozen=True)
class FrameLoad:
    """One frame's share of the bus."""

    name: str
    frame_id: int
    dlc: int
    bits: int
    rate_hz: float
    bits_per_s: float


@dataclass(frozen=True)
class BusLoad:
    """Per-frame rows and the totals."""

    rows: tuple[FrameLoad, ...]
    total_bits_per_s: float
    bitrate: int

    @property
    def load(self) -> float:
        """Fraction of the bit rate in use (0..1, may exceed 1 when overloaded)."""
        return self.total_bits_per_s / self.bitrate

    @property
    def frames_per_s(self) -> float:
        """Total frame rate."""
        return sum(r.rate_hz for r in self.rows)

    def row(self, name: str) -> FrameLoad:
        """The row of one frame."""
        for r in self.rows:
            if r.name == name:
                return r
        raise KeyError(name)


def database_bitrate(db: Database) -> int:
    """The DBC's "Baudrate" attribute, or 1 Mbit/s."""
    attrs = getattr(db.dbc, "attributes", None) or {}
    attr = attrs.get("Baudrate")
    return int(attr.value) if attr is not None else DEFAULT_BITRATE


def compute_busload(
    db: Database | None = None,
    *,
    bitrate: int | None = None,
    rates: Mapping[str, float] | None = None,
    control_rate: float | None = None,
    control_period_ms: float = DEFAULT_CONTROL_PERIOD_MS,
) -> BusLoad:
    """Bus load of every frame of the DBC.

    A frame's rate is ``rates[name]`` (Hz) if given, else ``1000 / GenMsgCycleTime``;
    frames cycling at ``control_period_ms`` run at ``control_rate`` Hz instead when
    it is given; frames without a cycle time (NMT, EMCY: event frames) count 0 Hz.
    The bit rate defaults to the DBC's "Baudrate" attribute (1 Mbit/s).
    """
    if db is None:
        db = load_database()
    rates = dict(rates or {})
    names = {m.name for m in db.messages}
    unknown = sorted(set(rates) - names)
    if unknown:
        raise ValueError(f"rates given for frames not in the DBC: {unknown}")
    if control_rate is not None and control_rate < 0:
        raise ValueError(f"control_rate must be >= 0, got {control_rate}")
    rows = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        cycle = msg.cycle_time
        if msg.name in rates:
            rate = float(rates[msg.name])
        elif cycle:
            if control_rate is not None and cycle == control_period_ms:
                rate = float(control_rate)
            else:
                rate = 1000.0 / cycle
        else:
            rate = 0.0
        if rate < 0:
            raise ValueError(f"negative rate for {msg.name}: {rate}")
        bits = frame_bits(msg.length)
        rows.append(FrameLoad(msg.name, msg.frame_id, msg.length, bits, rate, bits * rate))
    total = sum(r.bits_per_s for r in rows)
    return BusLoad(tuple(rows), total, bitrate if bitrate is not None else database_bitrate(db))


def format_table(result: BusLoad) -> str:
    """A plain-text table of a bus-load result."""
    head = f"{'frame':<15} {'id':>5} {'dlc':>3} {'bits':>4} {'rate/Hz':>8} {'bit/s':>9} {'load':>7}"
    lines = [head, "-" * len(head)]
    for r in result.rows:
        lines.append(
            f"{r.name:<15} 0x{r.frame_id:03X} {r.dlc:>3} {r.bits:>4} {r.rate_hz:>8.1f} "
            f"{r.bits_per_s:>9.0f} {r.bits_per_s / result.bitrate:>7.2%}"
        )
    lines.append("-" * len(head))
    lines.append(
        f"{'total':<15} {'':>5} {'':>3} {'':>4} {result.frames_per_s:>8.1f} "
        f"{result.total_bits_per_s:>9.0f} {result.load:>7.2%}"
    )
    lines.append(f"bit rate {result.bitrate} bit/s, worst-case stuffing (55 + 10·DLC bits/frame)")
    return "\n".join(lines)
