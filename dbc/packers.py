"""Precompiled packers: each message's layout as ``struct`` or bit-field code.

Built from the cantools database when a :class:`dbc.Codec` is made, so the DBC
stays the only place a layout is written down. They compute exactly what
cantools computes (``Message.encode(..., strict=False)`` of the saturated
values, ``Message.decode_simple(data, decode_choices=False)``), only faster:
cantools goes through bitstruct and generic conversion objects on every
frame. ``tests/test_dbc.py`` checks both directions against cantools for
every message on random values.

Messages a packer cannot express (big-endian or IEEE float signals,
multiplexing, containers) get none; the codec then calls cantools.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from cantools.database import DecodeError, Message, Signal

Encoder = Callable[[Mapping[str, Any]], bytes]
Decoder = Callable[[bytes], dict[str, Any]]

_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
                 (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}

IDENTITY, INTEGER, LINEAR = 0, 1, 2
"""How a raw value maps to the physical one, as cantools' conversion factory decides:
identity (scale 1, offset 0), integer (integral scale and offset), linear (floats)."""


@dataclass(frozen=True)
class SignalLayout:
    """One signal as the packers need it (from the cantools Signal)."""

    name: str
    start: int
    length: int
    signed: bool
    kind: int
    scale: float
    offset: float
    low: float  # saturation limits (physical)
    high: float

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


def conversion_kind(scale: float, offset: float) -> tuple[int, float, float]:
    """Kind, scale and offset, typed as cantools' ``BaseConversion.factory`` types them."""
    if scale == 1 and offset == 0:
        return IDENTITY, 1, 0
    if float(scale).is_integer() and float(offset).is_integer():
        return INTEGER, int(scale), int(offset)
    return LINEAR, scale, offset


def supported(msg: Message) -> bool:
    """Whether a packer can express this message's layout."""
    if msg.is_container or msg.is_multiplexed():
        return False
    return all(s.byte_order == "little_endian" and not s.is_float and s.length <= 64
               for s in msg.signals)


def layout(sig: Signal, low: float, high: float) -> SignalLayout:
    """The packer's view of one cantools signal with its saturation limits."""
    kind, scale, offset = conversion_kind(sig.scale, sig.offset)
    return SignalLayout(sig.name, sig.start, sig.length, sig.is_signed, kind, scale, offset,
                        low, high)


def _raw_expr(sig: SignalLayout, v: str) -> str:
    """Source of physical -> raw integer, rounding as cantools does (Python's round).

    A zero offset is left out: ``v - 0.0`` is ``v`` (as a float) for every value.
    """
    if sig.kind == IDENTITY:
        return f"_round({v})"
    if sig.kind == INTEGER:  # cantools: the exact quotient when the scale divides
        return f"_integer_raw({v}, {sig.scale!r}, {sig.offset!r})"
    if sig.offset == 0:
        return f"_round({v} / {sig.scale!r})"
    return f"_round(({v} - {sig.offset!r}) / {sig.scale!r})"


def _saturate(value: float, low: float, high: float, signal: str) -> float:
    """A value outside [low, high]: the limit it passed; NaN (neither): ValueError."""
    if value < low:
        return low
    if value > high:
        return high
    raise ValueError(f"{signal}: cannot encode NaN")


def _integer_raw(value: float, scale: int, offset: int) -> int:
    quotient, remainder = divmod(value - offset, scale)
    return round(quotient if remainder == 0 else (value - offset) / scale)


def _physical_expr(sig: SignalLayout, r: str) -> str:
    """Source of raw -> physical value (cantools' raw_to_scaled without choices).

    A zero offset with a positive scale is left out: an integer times a positive
    scale is never -0.0, so adding 0 changes nothing.
    """
    if sig.kind == IDENTITY:
        return r
    if sig.offset == 0 and sig.scale > 0:
        return f"{r} * {sig.scale!r}"
    return f"{r} * {sig.scale!r} + {sig.offset!r}"


def _struct_format(sigs: list[SignalLayout], length: int) -> str | None:
    """A struct format for byte-aligned standard-size signals, else None."""
    fmt, pos = "<", 0
    for sig in sorted(sigs, key=lambda s: s.start):
        code = _STRUCT_CODES.get((sig.length, sig.signed))
        if code is None or sig.start % 8 or sig.start // 8 < pos:
            return None
        fmt += "x" * (sig.start // 8 - pos) + code
        pos = sig.start // 8 + sig.length // 8
    if pos > length:
        return None
    return fmt + "x" * (length - pos)


def _compile(source: str, function: str, namespace: dict[str, Any]) -> Callable[..., Any]:
    code = compile(source, f"<dbc packer {function}>", "exec")
    exec(code, namespace)  # our own generated source, from the DBC's numbers
    return namespace[function]


def make_encoder(name: str, sigs: list[SignalLayout], length: int,
                 choice: Callable[[str, str], int],
                 labelled: frozenset[str] = frozenset(), positional: bool = False) -> Encoder:
    """values -> data bytes: every signal saturated to [low, high], then packed.

    Missing signal: KeyError; extra keys ignored; a string is a value-table
    label (``choice(signal, label)``, looked up only for the ``labelled`` signals,
    those with a value table: a string for another one is an unknown label, as
    ``choice`` would say); NaN: ValueError. The function is generated with the
    layout's numbers as constants (one per message). ``positional``: ``values``
    is a sequence in the order of ``sigs`` (a PDO's mapping), numbers only.
    """
    order = sorted(sigs, key=lambda s: s.start)
    fmt = _struct_format(order, length)
    place = {id(sig): i for i, sig in enumerate(sigs)}
    body = []
    for i, sig in enumerate(order):
        v = f"v{i}"
        key = place[id(sig)] if positional else repr(sig.name)
        body.append(f"    {v} = values[{key}]")
        if sig.name in labelled:
            body += [f"    if isinstance({v}, str):",
                     f"        {v} = choice({sig.name!r}, {v})"]
        # in range: two comparisons; out of it (NaN too): _saturate says what then
        body += [f"    if not ({v} >= {sig.low!r} and {v} <= {sig.high!r}):",
                 f"        {v} = _saturate({v}, {sig.low!r}, {sig.high!r}, "
                 f"{f'{name}.{sig.name}'!r})"]
    raws = [_raw_expr(sig, f"v{i}") for i, sig in enumerate(order)]
    if fmt is not None:
        body.append(f"    return _pack({', '.join(raws)})")
    else:
        terms = [f"(({r}) & {sig.mask}) << {sig.start}" for r, sig in zip(raws, order, strict=True)]
        body.append(f"    return ({' | '.join(terms) or '0'}).to_bytes({length}, 'little')")
    names = tuple(s.name for s in order)

    def explain_missing(values: Mapping[str, Any]) -> None:
        """Raise the KeyError naming the first missing signal (none missing: return)."""
        missing = next((n for n in names if n not in values), None)
        if missing is not None:
            raise KeyError(f"{name}: missing signal {missing!r}") from None

    def explain_label(values: Mapping[str, Any]) -> None:
        """Raise the KeyError naming a label given for a signal without a value table."""
        label = next(((n, values[n]) for n in names if isinstance(values[n], str)), None)
        if label is not None:
            choice(*label)

    # the error handling sits in the generated function: one Python call per frame
    if positional:  # a sequence has no names to explain: its errors as they come
        source = "def encode(values):\n" + "\n".join(body) + "\n"
    else:
        source = ("def encode(values):\n    try:\n"
                  + "\n".join("    " + line for line in body)
                  + "\n    except KeyError:\n        _explain_missing(values)\n        raise"
                  + "\n    except TypeError:\n        _explain_label(values)\n        raise\n")
    namespace: dict[str, Any] = {"choice": choice, "_round": round, "_integer_raw": _integer_raw,
                                 "_saturate": _saturate, "_explain_missing": explain_missing,
                                 "_explain_label": explain_label}
    if fmt is not None:
        namespace["_pack"] = struct.Struct(fmt).pack
    return _compile(source, "encode", namespace)


def make_decoder(sigs: list[SignalLayout], length: int) -> Decoder:
    """data bytes -> {signal: physical value}; DecodeError if data is shorter than the message.

    Longer data is cut to the message length (cantools' ``allow_excess``).
    """
    order = sorted(sigs, key=lambda s: s.start)
    fmt = _struct_format(order, length)
    too_short = "DecodeError(f'Wrong data size: {len(data)} instead of {LENGTH} bytes')"
    raws = [f"r{i}" for i in range(len(order))]
    if fmt is not None and order:  # struct says when the data is short: no len() per frame
        body = ["    try:",
                f"        {', '.join(raws)}, = _unpack(data)",
                "    except _struct_error:",
                f"        raise {too_short} from None"]
    else:
        body = ["    if len(data) < LENGTH:", f"        raise {too_short}"]
    if order and fmt is None:
        body.append(f"    x = _from_bytes(data, 'little') & {(1 << (8 * length)) - 1}")
        for r, sig in zip(raws, order, strict=True):
            body.append(f"    {r} = (x >> {sig.start}) & {sig.mask}")
            if sig.signed:
                body += [f"    if {r} & {1 << (sig.length - 1)}:",
                         f"        {r} -= {1 << sig.length}"]
    items = [f"{sig.name!r}: {_physical_expr(sig, r)}" for r, sig in zip(raws, order, strict=True)]
    body.append(f"    return {{{', '.join(items)}}}")
    source = "def decode(data):\n" + "\n".join(body) + "\n"
    namespace: dict[str, Any] = {"DecodeError": DecodeError, "LENGTH": length,
                                 "_from_bytes": int.from_bytes, "_struct_error": struct.error}
    if fmt is not None:
        namespace["_unpack"] = struct.Struct(fmt).unpack_from
    return _compile(source, "decode", namespace)
