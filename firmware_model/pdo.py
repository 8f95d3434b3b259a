"""PDOs of a device: mapping and communication parameters checked, read and compiled.

A mapping entry (CiA 301, objects 0x1600.. / 0x1A00..) is ``index << 16 |
sub-index << 8 | bit length``; entries follow each other from bit 0, little-endian.
Each mapping is compiled, when it changes, with the bus's own packer generator
(:mod:`skidbench.dbc.packers`): the object's data type gives the sign and the range, its
EDS ``Factor`` the scale, so a TPDO is packed from physical values in the
object's unit exactly as the DBC would pack the same layout (saturating, never
wrapping), and an RPDO unpacks to physical values.

Writes to the PDO parameters are checked as CiA 301 describes (:func:`check_write`):
a mapping's entries change only while it is disabled (sub-index 0 = 0), each entry
names an existing mappable object of the right direction and its full length, a
mapping fits in 64 bits, and the COB-ID keeps the DBC's identifier (only the
valid and RTR bits may change: the DBC names the frame by its ID).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from canopen.objectdictionary import SIGNED_TYPES, ObjectDictionary, ODVariable
from canopen.sdo.constants import (
    ABORT_APPLICATION_DEVICE_STATE,
    ABORT_INVALID_VALUE,
    ABORT_PARAMETER_INCOMPATIBLE,
    ABORT_PDO_CANNOT_MAP,
    ABORT_PDO_LENGTH_EXCEEDED,
)
from canopen.sdo.exceptions import SdoAbortedError
from skidbench.dbc import packers
from skidbench.firmware_model.dictionary import DeviceDictionary

__all__ = ["COB_ID_INVALID", "MAX_PDO_BITS", "MappedObject", "PdoChannel", "check_write",
           "compile_decoder", "compile_encoder", "entry_value", "object_key", "parse_entry",
           "read_mapping", "to_raw"]

MAX_PDO_BITS = 64
"""A classic CAN frame carries at most 8 bytes."""
MAX_ENTRIES = 8
COB_ID_INVALID = 0x8000_0000
"""COB-ID bit 31: the PDO does not exist (not valid)."""
COB_ID_NO_RTR = 0x4000_0000
COB_ID_EXTENDED = 0x2000_0000


@dataclass(frozen=True)
class PdoChannel:
    """One PDO of a device: its DBC message and its communication and mapping objects."""

    name: str  # DBC message name
    frame_id: int  # the DBC's COB-ID (predefined connection set)
    communication: int  # 0x1400.. (RPDO) or 0x1800.. (TPDO)
    mapping: int  # 0x1600.. or 0x1A00..
    transmit: bool  # TPDO (the device sends it)


def object_key(index: int, subindex: int) -> str:
    """The name a mapped object's value goes by in a PDO packer (the EDS section name)."""
    return f"{index:04X}sub{subindex:X}"


@dataclass(frozen=True)
class MappedObject:
    """One mapping entry at its place in the PDO."""

    index: int
    subindex: int
    length: int  # bits
    start: int  # bit offset in the PDO

    @property
    def key(self) -> str:
        """The packer's name for this object's value (see :func:`object_key`)."""
        return object_key(self.index, self.subindex)


def parse_entry(value: int) -> tuple[int, int, int]:
    """(index, sub-index, bit length) of a mapping entry."""
    return value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF


def entry_value(index: int, subindex: int, length: int) -> int:
    """The mapping entry of an object: ``index << 16 | sub-index << 8 | length``."""
    return index << 16 | subindex << 8 | length


def place(entries: list[tuple[int, int, int]]) -> tuple[MappedObject, ...]:
    """Entries (index, sub-index, length) laid out from bit 0 in order."""
    out, start = [], 0
    for index, subindex, length in entries:
        out.append(MappedObject(index, subindex, length, start))
        start += length
    return tuple(out)


def _layout(var: ODVariable, obj: MappedObject) -> packers.SignalLayout:
    signed = var.data_type in SIGNED_TYPES
    n = obj.length
    raw_lo, raw_hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signed else (0, (1 << n) - 1)
    kind, scale, offset = packers.conversion_kind(var.factor, 0)
    lo, hi = sorted((raw_lo * scale, raw_hi * scale))
    return packers.SignalLayout(obj.key, obj.start, n, signed, kind, scale, offset, lo, hi)


def _variable(od: ObjectDictionary, obj: MappedObject) -> ODVariable:
    entry = od[obj.index]
    return entry if isinstance(entry, ODVariable) else entry[obj.subindex]


def _no_labels(signal: str, label: str) -> int:
    raise KeyError(f"no value {label!r} for {signal} (mapped objects take numbers)")


@lru_cache(maxsize=256)
def _encoder(name: str, sigs: tuple[packers.SignalLayout, ...], length: int,
             positional: bool) -> Callable[[Any], bytes]:
    return packers.make_encoder(name, list(sigs), length, _no_labels, positional=positional)


@lru_cache(maxsize=256)
def _decoder(sigs: tuple[packers.SignalLayout, ...], length: int) -> Callable[[bytes], dict]:
    return packers.make_decoder(list(sigs), length)


def compile_encoder(od: ObjectDictionary, mapping: tuple[MappedObject, ...],
                    name: str, positional: bool = False) -> Callable[[Any], bytes]:
    """values {object key: physical value} -> PDO data bytes, saturating each object.

    ``positional``: values as a sequence in mapping order instead (no dict per
    frame). Packers are generated once per layout and process (a reset or a
    second robot with the same mapping reuses them).
    """
    sigs = tuple(_layout(_variable(od, obj), obj) for obj in mapping)
    return _encoder(name, sigs, math.ceil(sum(o.length for o in mapping) / 8), positional)


def compile_decoder(od: ObjectDictionary, mapping: tuple[MappedObject, ...]
                    ) -> Callable[[bytes], dict]:
    """PDO data bytes -> {object key: physical value}; DecodeError if the data is too short."""
    sigs = tuple(_layout(_variable(od, obj), obj) for obj in mapping)
    return _decoder(sigs, math.ceil(sum(o.length for o in mapping) / 8))


def to_raw(var: ODVariable, value: float) -> int:
    """A physical value as the object's raw integer (its Factor), saturated to its type."""
    raw = round(value / var.factor) if var.factor != 1 else int(value)
    n = len(var)
    lo, hi = ((-(1 << (n - 1)), (1 << (n - 1)) - 1) if var.data_type in SIGNED_TYPES
              else (0, (1 << n) - 1))
    return lo if raw < lo else hi if raw > hi else raw


def read_mapping(dictionary: DeviceDictionary, mapping: int) -> tuple[MappedObject, ...]:
    """The mapping stored in the dictionary, laid out (empty when disabled)."""
    count = dictionary.get(mapping, 0)
    return place([parse_entry(dictionary.get(mapping, i)) for i in range(1, count + 1)])


def _check_entry(dictionary: DeviceDictionary, value: int, transmit: bool) -> int:
    """Bit length of a valid mapping entry; SdoAbortedError for one that cannot be mapped."""
    index, subindex, length = parse_entry(value)
    try:
        var = dictionary.variable(index, subindex)
    except KeyError:
        raise SdoAbortedError(ABORT_PDO_CANNOT_MAP) from None
    direction_ok = var.readable if transmit else var.writable
    if not var.pdo_mappable or not direction_ok:
        raise SdoAbortedError(ABORT_PDO_CANNOT_MAP)
    if length != len(var):
        raise SdoAbortedError(ABORT_PARAMETER_INCOMPATIBLE)
    return length


def check_write(dictionary: DeviceDictionary, channels: tuple[PdoChannel, ...], index: int,
                subindex: int, value: int) -> bool:
    """Check a write to a PDO parameter before it is stored; True if it was one.

    Raises SdoAbortedError: an entry written while its mapping is enabled
    (0x08000022), an entry that cannot be mapped (0x06040041) or not at its full
    length (0x06040043), an enabled mapping with an empty entry (0x06040043) or
    over 64 bits (0x06040042), a COB-ID with another identifier or a 29-bit one
    (0x06090030).
    """
    for ch in channels:
        if index == ch.mapping:
            if subindex == 0:
                if value > MAX_ENTRIES:
                    raise SdoAbortedError(ABORT_INVALID_VALUE)
                bits = 0
                for i in range(1, value + 1):
                    entry = dictionary.get(index, i)
                    if entry == 0:
                        raise SdoAbortedError(ABORT_PARAMETER_INCOMPATIBLE)
                    bits += _check_entry(dictionary, entry, ch.transmit)
                if bits > MAX_PDO_BITS:
                    raise SdoAbortedError(ABORT_PDO_LENGTH_EXCEEDED)
            else:
                if dictionary.get(index, 0) != 0:
                    raise SdoAbortedError(ABORT_APPLICATION_DEVICE_STATE)
                if value != 0:
                    _check_entry(dictionary, value, ch.transmit)
            return True
        if index == ch.communication:
            if subindex == 1 and (value & COB_ID_EXTENDED or value & 0x1FFF_FFFF != ch.frame_id):
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            return True
    return False
