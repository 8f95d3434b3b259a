"""Start-up configuration of the drives over SDO, as a CANopen master does before NMT start.

For each drive, in Pre-operational:
1. read its identity (0x1018:1-4: vendor-ID, product code, revision, serial number);
2. read the communication and mapping parameters of every PDO the controller uses
   (TPDO1 0x1800/0x1A00, TPDO2 0x1801/0x1A01, RPDO1 0x1400/0x1600) and check them
   against the DBC: the COB-ID is the DBC's and valid, TPDOs are sent at every SYNC
   (transmission type 1), RPDOs are synchronous (0-240), and every mapping entry is
   the object the DBC signal at that place names (its ``CANopenObject`` attribute),
   at the signal's start bit and length;
3. write the heartbeat consumer time the drive watches the controller (node 127)
   with (0x1016:1) and the RPDO deadline (0x1400:5, CiA 301 deadline monitoring).

Only the DBC and CiA 301 objects are used, nothing of the emulated drive's EDS,
so the same code configures real drives whose PDOs the DBC describes. A drive
that aborts a transfer, does not answer or does not match stops the start-up
with one line naming the drive, the object and the abort code.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from skidbench.canbus import CanPort, Frame
from skidbench.controllers.sdo_client import (
    SdoAbortedError,
    SdoClient,
    SdoCommunicationError,
    abort_text,
)
from skidbench.dbc import CONTROLLER_NODE, Codec, drive_frame_name

__all__ = ["ConfigurationError", "DriveIdentity", "MappedSignal", "PdoExpectation",
           "configure_drives", "expected_pdos"]

COB_ID_INVALID = 0x8000_0000
COB_ID_ID_MASK = 0x1FFF_FFFF
TPDO_EVERY_SYNC = 1
RPDO_SYNCHRONOUS = range(0, 241)
PDOS: tuple[tuple[str, int, int, bool], ...] = (
    ("TPDO1", 0x1800, 0x1A00, True), ("TPDO2", 0x1801, 0x1A01, True),
    ("RPDO1", 0x1400, 0x1600, False))
"""(DBC frame kind, communication object, mapping object, transmit) of each drive PDO used."""
IDENTITY = 0x1018
CONSUMER_HEARTBEAT = (0x1016, 1)
RPDO_DEADLINE = (0x1400, 5)
OBJECT_NAMES = {0x1016: "consumer heartbeat time", 0x1018: "identity",
                0x1400: "RPDO1 communication", 0x1600: "RPDO1 mapping",
                0x1800: "TPDO1 communication", 0x1801: "TPDO2 communication",
                0x1A00: "TPDO1 mapping", 0x1A01: "TPDO2 mapping"}


class ConfigurationError(Exception):
    """A drive cannot be configured as the controller needs it (one line, names the drive)."""


@dataclass(frozen=True)
class DriveIdentity:
    """Object 0x1018 of a drive."""

    vendor_id: int
    product_code: int
    revision: int
    serial: int

    def as_dict(self) -> dict[str, str]:
        """Hex strings, for metrics.json."""
        return {"vendor_id": f"0x{self.vendor_id:08X}",
                "product_code": f"0x{self.product_code:08X}",
                "revision": f"0x{self.revision:08X}", "serial": f"0x{self.serial:08X}"}


@dataclass(frozen=True)
class MappedSignal:
    """A DBC signal as a PDO mapping entry: the object it carries, where and how long."""

    signal: str
    index: int
    subindex: int
    start: int
    length: int

    @property
    def entry(self) -> int:
        """The mapping entry value (CiA 301): index << 16 | sub-index << 8 | length."""
        return self.index << 16 | self.subindex << 8 | self.length


@dataclass(frozen=True)
class PdoExpectation:
    """What the DBC says one PDO of a drive is."""

    message: str
    frame_id: int
    communication: int
    mapping: int
    transmit: bool
    signals: tuple[MappedSignal, ...]


def expected_pdos(codec: Codec, node: int) -> tuple[PdoExpectation, ...]:
    """The drive's PDOs as the DBC lays them out (ConfigurationError if it cannot say)."""
    out = []
    for kind, communication, mapping, transmit in PDOS:
        name = drive_frame_name(kind, node)
        msg = codec.message(name)
        signals, start = [], 0
        for sig in sorted(msg.signals, key=lambda s: s.start):
            address = codec.canopen_object(name, sig.name)
            if address is None:
                raise ConfigurationError(f"the DBC names no CANopenObject for {name}.{sig.name}")
            if sig.start != start or sig.byte_order != "little_endian":
                raise ConfigurationError(f"{name}.{sig.name} is not a PDO mapping entry "
                                         f"(bit {sig.start}, the next entry starts at {start})")
            signals.append(MappedSignal(sig.name, *address, sig.start, sig.length))
            start += sig.length
        out.append(PdoExpectation(name, msg.frame_id, communication, mapping, transmit,
                                  tuple(signals)))
    return tuple(out)


def _object(index: int, subindex: int) -> str:
    name = OBJECT_NAMES.get(index)
    return f"0x{index:04X}:{subindex:02X}" + (f" ({name})" if name else "")


class _Drive:
    """One drive's configuration session (errors name the drive and the object)."""

    def __init__(self, client: SdoClient) -> None:
        self.client = client
        self.node = client.node

    def error(self, text: str) -> ConfigurationError:
        return ConfigurationError(f"drive {self.node}: {text}")

    async def read(self, index: int, subindex: int) -> int:
        try:
            return await self.client.read_unsigned(index, subindex)
        except SdoAbortedError as exc:
            raise self.error(f"SDO upload of {_object(index, subindex)} aborted with "
                             f"{abort_text(exc.code)}") from None
        except SdoCommunicationError as exc:
            raise self.error(f"SDO upload of {_object(index, subindex)}: {exc}") from None

    async def write(self, index: int, subindex: int, value: int, size: int) -> None:
        try:
            await self.client.write_unsigned(index, subindex, value, size)
        except SdoAbortedError as exc:
            raise self.error(f"SDO download of {value} to {_object(index, subindex)} aborted "
                             f"with {abort_text(exc.code)}") from None
        except SdoCommunicationError as exc:
            raise self.error(f"SDO download to {_object(index, subindex)}: {exc}") from None

    async def identity(self) -> DriveIdentity:
        return DriveIdentity(*[await self.read(IDENTITY, sub) for sub in (1, 2, 3, 4)])

    async def check_pdo(self, pdo: PdoExpectation) -> None:
        kind = pdo.message.rsplit("_", 1)[0]
        cob_id = await self.read(pdo.communication, 1)
        if cob_id & COB_ID_INVALID:
            raise self.error(f"{kind} is not valid (COB-ID 0x{cob_id:08X} has bit 31 set)")
        if cob_id & COB_ID_ID_MASK != pdo.frame_id:
            raise self.error(f"{kind} COB-ID is 0x{cob_id & COB_ID_ID_MASK:03X}, the DBC's "
                             f"{pdo.message} is 0x{pdo.frame_id:03X}")
        ttype = await self.read(pdo.communication, 2)
        if pdo.transmit and ttype != TPDO_EVERY_SYNC:
            raise self.error(f"{kind} transmission type is {ttype}, the controller needs "
                             f"{TPDO_EVERY_SYNC} (sent at every SYNC)")
        if not pdo.transmit and ttype not in RPDO_SYNCHRONOUS:
            raise self.error(f"{kind} transmission type is {ttype}, the controller needs "
                             "0-240 (applied at the next SYNC)")
        count = await self.read(pdo.mapping, 0)
        if count != len(pdo.signals):
            raise self.error(f"{kind} ({_object(pdo.mapping, 0)}) maps {count} objects, the "
                             f"DBC's {pdo.message} has {len(pdo.signals)} signals")
        for k, sig in enumerate(pdo.signals, 1):
            entry = await self.read(pdo.mapping, k)
            if entry != sig.entry:
                got = (f"0x{entry >> 16:04X}:{entry >> 8 & 0xFF:02X} ({entry & 0xFF} bits)")
                raise self.error(
                    f"{kind} entry {k} ({_object(pdo.mapping, k)}) maps {got} at bit "
                    f"{sig.start}, the DBC's {pdo.message}.{sig.signal} is "
                    f"0x{sig.index:04X}:{sig.subindex:02X} ({sig.length} bits)")


async def configure_drives(port: CanPort, nodes: Iterable[int], *, consumer_time: float,
                           rpdo_timeout: float, timeout: float = 0.5,
                           on_frame: Callable[[Frame], None] | None = None,
                           identities: dict[int, DriveIdentity] | None = None
                           ) -> dict[int, DriveIdentity]:
    """Configure each drive in turn (see the module docstring); their identities.

    ``consumer_time``: s the drives may go without the controller's heartbeat;
    ``rpdo_timeout``: s they may go without an RPDO in Operation enabled (0 disables
    either). Raises ConfigurationError naming the first drive that fails; the
    identities read until then are in ``identities`` (filled as they are read).
    """
    codec = port.codec
    consumer_ms, rpdo_ms = round(consumer_time * 1000), round(rpdo_timeout * 1000)
    for name, ms in (("consumer time", consumer_ms), ("RPDO timeout", rpdo_ms)):
        if not 0 <= ms <= 0xFFFF:
            raise ConfigurationError(f"{name} {ms} ms does not fit the 16-bit object")
    identities = {} if identities is None else identities
    for node in nodes:
        drive = _Drive(SdoClient(port, node, timeout=timeout, on_frame=on_frame))
        identities[node] = await drive.identity()
        for pdo in expected_pdos(codec, node):
            await drive.check_pdo(pdo)
        await drive.write(*CONSUMER_HEARTBEAT, CONTROLLER_NODE << 16 | consumer_ms, 4)
        await drive.write(*RPDO_DEADLINE, rpdo_ms, 2)
    return identities
