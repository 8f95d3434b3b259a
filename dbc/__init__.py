"""The bus: ``granite.dbc`` and a tiny loader and codec around it.

``granite.dbc`` is the one place a frame layout is written down. Code elsewhere
refers to frames by message name (the constants and ``*_frame_name`` helpers
below) and asks this module for IDs, lengths and encodings.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Final

import cantools
from cantools.database import Database, Message
from skidbench.dbc import packers

__all__ = [
    "ALL_NODES",
    "BENCH_RESET",
    "CANOPEN_OBJECT",
    "CONTROLLER_NODE",
    "CTRL_DESIRED",
    "CTRL_ESTIMATE",
    "DBC_PATH",
    "DRIVE_NODES",
    "EMCY_NODES",
    "GNSS_NODE",
    "GNSS_POSITION",
    "GNSS_VELOCITY",
    "IMU_ACCEL",
    "IMU_GYRO",
    "IMU_NODE",
    "NMT",
    "NODE_NAMES",
    "OPTIONAL_DATA",
    "REFPOSE_NODE",
    "REF_POSE",
    "REF_VELOCITY",
    "SYNC",
    "Codec",
    "DbcError",
    "check_database",
    "default_codec",
    "default_database",
    "drive_frame_name",
    "emcy_frame_name",
    "frame_id",
    "heartbeat_frame_name",
    "load_database",
    "node_frame_name",
    "parse_object",
    "required_messages",
    "sdo_request_name",
    "sdo_response_name",
]

DBC_PATH: Final[Path] = Path(str(resources.files(__name__).joinpath("granite.dbc")))
"""The packaged bus definition."""

# CANopen node ids (the DBC's BU_ "NodeId" attributes; tests check they agree).
DRIVE_NODES: Final[tuple[int, ...]] = (1, 2, 3, 4)
IMU_NODE: Final = 10
GNSS_NODE: Final = 11
REFPOSE_NODE: Final = 12
CONTROLLER_NODE: Final = 127
EMCY_NODES: Final[tuple[int, ...]] = (*DRIVE_NODES, IMU_NODE, GNSS_NODE, REFPOSE_NODE)
ALL_NODES: Final[tuple[int, ...]] = (*EMCY_NODES, CONTROLLER_NODE)
NODE_NAMES: Final[dict[int, str]] = {
    **{n: f"DRIVE{n}" for n in DRIVE_NODES},
    IMU_NODE: "IMU",
    GNSS_NODE: "GNSS",
    REFPOSE_NODE: "REFPOSE",
    CONTROLLER_NODE: "CONTROLLER",
}

# Message names of the frames that exist once.
NMT: Final = "NMT"
SYNC: Final = "SYNC"
IMU_ACCEL: Final = "IMU_ACCEL"
IMU_GYRO: Final = "IMU_GYRO"
GNSS_VELOCITY: Final = "GNSS_VELOCITY"
GNSS_POSITION: Final = "GNSS_POSITION"
REF_POSE: Final = "REF_POSE"
REF_VELOCITY: Final = "REF_VELOCITY"
CTRL_DESIRED: Final = "CTRL_DESIRED"
CTRL_ESTIMATE: Final = "CTRL_ESTIMATE"
BENCH_RESET: Final = "BENCH_RESET"
"""Bench only: resets the emulated world (not required of a DBC, not on the robot)."""

# Node-indexed frame kinds and the nodes that have them (name = f"{kind}_{node}").
NODE_FRAME_KINDS: Final[dict[str, tuple[int, ...]]] = {
    "TPDO1": DRIVE_NODES,
    "TPDO2": DRIVE_NODES,
    "RPDO1": DRIVE_NODES,
    "EMCY": EMCY_NODES,
    "HEARTBEAT": ALL_NODES,
    "SDO_REQ": EMCY_NODES,  # client -> server, COB-ID 0x600 + node
    "SDO_RESP": EMCY_NODES,  # server -> client, COB-ID 0x580 + node
}

OPTIONAL_DATA: Final = frozenset({SYNC})
"""Messages that may come without data: CiA 301 makes the SYNC counter optional (DLC 0
or 1; canopen's ``network.sync.start()`` sends DLC 0). Empty, they decode to no signals."""

CANOPEN_OBJECT: Final = "CANopenObject"
"""Signal attribute naming the object dictionary entry a PDO signal carries ("0x6041:00")."""


class DbcError(Exception):
    """The DBC file is missing or cannot be parsed."""


MAX_DBC_BYTES = 16 << 20
"""Largest DBC file read (16 MiB; granite.dbc is a few kB, large vehicle DBCs ~1 MB)."""


def load_database(path: str | Path | None = None, strict: bool = True) -> Database:
    """Load a DBC file (default: the packaged ``granite.dbc``); raise DbcError on failure."""
    p = Path(path) if path is not None else DBC_PATH
    if not p.is_file():  # a device or a FIFO would be read until memory runs out
        raise DbcError(f"DBC file not found: {p}" if not p.exists()
                       else f"DBC file {p} is not a regular file")
    if p.stat().st_size > MAX_DBC_BYTES:
        raise DbcError(f"DBC file {p} is {p.stat().st_size} bytes, more than the "
                       f"{MAX_DBC_BYTES} a DBC file may have")
    try:
        db = cantools.database.load_file(p, database_format="dbc", strict=strict)
    except Exception as exc:  # cantools raises several unrelated types on bad input
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DbcError(f"cannot parse DBC file {p}: {first}") from exc
    if not isinstance(db, Database):  # pragma: no cover - dbc format always gives a Database
        raise DbcError(f"cannot parse DBC file {p}: not a CAN database")
    return db


@lru_cache(maxsize=1)
def default_database() -> Database:
    """The packaged database, loaded once (treat it as read-only)."""
    return load_database()


@lru_cache(maxsize=1)
def default_codec() -> Codec:
    """A shared Codec over the packaged database."""
    return Codec(default_database())


def node_frame_name(kind: str, node: int) -> str:
    """Name of a node-indexed frame, e.g. ``("EMCY", 10)`` → ``"EMCY_10"``."""
    try:
        nodes = NODE_FRAME_KINDS[kind]
    except KeyError:
        raise ValueError(
            f"unknown frame kind {kind!r}; expected one of {sorted(NODE_FRAME_KINDS)}"
        ) from None
    if node not in nodes:
        raise ValueError(f"{kind} frames exist for nodes {nodes}, not for node {node}")
    return f"{kind}_{node}"


def drive_frame_name(kind: str, node: int) -> str:
    """Name of a drive frame, e.g. ``("TPDO1", 1)`` → ``"TPDO1_1"`` (drives 1–4 only)."""
    if node not in DRIVE_NODES:
        raise ValueError(f"drive nodes are {DRIVE_NODES}, not {node}")
    return node_frame_name(kind, node)


def emcy_frame_name(node: int) -> str:
    """Name of a node's EMCY frame."""
    return node_frame_name("EMCY", node)


def heartbeat_frame_name(node: int) -> str:
    """Name of a node's heartbeat (and boot-up) frame."""
    return node_frame_name("HEARTBEAT", node)


def sdo_request_name(node: int) -> str:
    """Name of the SDO request frame (client to server) of a node, e.g. ``SDO_REQ_1``."""
    return node_frame_name("SDO_REQ", node)


def sdo_response_name(node: int) -> str:
    """Name of the SDO response frame (server to client) of a node, e.g. ``SDO_RESP_1``."""
    return node_frame_name("SDO_RESP", node)


def parse_object(text: str) -> tuple[int, int]:
    """``"0x6041:00"`` -> ``(0x6041, 0)``, an object address; ValueError if malformed."""
    index, sep, sub = str(text).partition(":")
    try:
        address = int(index, 16), int(sub or "0", 16)
    except ValueError:
        raise ValueError(f"not an object address (0xIIII:SS): {text!r}") from None
    if not (0 <= address[0] <= 0xFFFF and 0 <= address[1] <= 0xFF) or (sep and not sub):
        raise ValueError(f"not an object address (0xIIII:SS): {text!r}")
    return address


def frame_id(name: str, db: Database | None = None) -> int:
    """The 11-bit CAN ID of a message (from the packaged DBC unless ``db`` is given)."""
    if db is None:
        return default_codec().frame_id(name)
    return db.get_message_by_name(name).frame_id


def _raw_limits(signal: cantools.database.Signal) -> tuple[float, float]:
    """Physical values of the smallest and largest raw integers of a signal."""
    if signal.is_signed:
        raw_lo, raw_hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << signal.length) - 1
    a = raw_lo * signal.scale + signal.offset
    b = raw_hi * signal.scale + signal.offset
    return (a, b) if a <= b else (b, a)


def required_messages() -> tuple[str, ...]:
    """Every message the bench's nodes send or read."""
    names = [NMT, SYNC, IMU_ACCEL, IMU_GYRO, GNSS_VELOCITY, GNSS_POSITION, REF_POSE,
             REF_VELOCITY, CTRL_DESIRED, CTRL_ESTIMATE]
    for n in DRIVE_NODES:
        names += [drive_frame_name(k, n) for k in ("TPDO1", "TPDO2", "RPDO1")]
    names += [emcy_frame_name(n) for n in EMCY_NODES]
    names += [heartbeat_frame_name(n) for n in ALL_NODES]
    names += [f(n) for n in EMCY_NODES for f in (sdo_request_name, sdo_response_name)]
    return tuple(names)


def check_database(db: Database, path: str | Path = "the DBC") -> None:
    """Raise DbcError naming the first message the bench needs that ``db`` lacks."""
    have = {m.name for m in db.messages}
    for name in required_messages():
        if name not in have:
            raise DbcError(f"{path}: message {name} is missing (the bench needs it)")


def _optional_data(decode: packers.Decoder) -> packers.Decoder:
    """A decoder that takes an empty frame as a frame without signals."""
    def decode_optional(data: bytes) -> dict:
        return decode(data) if data else {}
    return decode_optional


class Codec:
    """Fast, saturating encoder/decoder over a cantools database.

    ``encode`` clamps every physical value to the signal's [min, max] (never
    wraps, never raises on range); ``decode`` returns raw-scaled numbers (no
    value-table labels). Both go through packers compiled from the database
    when the codec is made (:mod:`skidbench.dbc.packers`: ``struct`` or bit fields, the
    same bytes and values as cantools); a message they cannot express is
    handled by cantools itself.
    """

    __slots__ = ("_by_id", "_by_name", "_choices", "_db", "_decoders", "_enc", "_encoders")

    def __init__(self, db: Database | None = None) -> None:
        self._db = db if db is not None else default_database()
        self._by_name: dict[str, Message] = {}
        self._by_id: dict[int, tuple[str, Message]] = {}
        self._enc: dict[str, tuple[Message, tuple[tuple[str, float, float], ...]]] = {}
        self._choices: dict[tuple[str, str], dict[str, int]] = {}
        self._encoders: dict[str, packers.Encoder] = {}
        self._decoders: dict[int, tuple[str, packers.Decoder]] = {}
        for msg in self._db.messages:
            self._by_name[msg.name] = msg
            self._by_id[msg.frame_id] = (msg.name, msg)
            limits = []
            for sig in msg.signals:
                lo, hi = _raw_limits(sig)
                if sig.minimum is not None:
                    lo = max(lo, sig.minimum)
                if sig.maximum is not None:
                    hi = min(hi, sig.maximum)
                limits.append((sig.name, lo, hi))
                if sig.choices:
                    self._choices[(msg.name, sig.name)] = {
                        str(label): int(value) for value, label in sig.choices.items()
                    }
            self._enc[msg.name] = (msg, tuple(limits))
            self._encoders[msg.name] = self._compile_encoder(msg, limits)
            decode = self._compile_decoder(msg)
            if msg.name in OPTIONAL_DATA:
                decode = _optional_data(decode)
            self._decoders[msg.frame_id] = (msg.name, decode)

    def _compile_encoder(self, msg: Message, limits: list[tuple[str, float, float]]
                         ) -> packers.Encoder:
        name = msg.name

        def choice(signal: str, label: str) -> int:
            return self.choice(name, signal, label)

        if packers.supported(msg):
            sigs = [packers.layout(sig, lo, hi)
                    for sig, (_, lo, hi) in zip(msg.signals, limits, strict=True)]
            labelled = frozenset(sig.name for sig in msg.signals if sig.choices)
            return packers.make_encoder(name, sigs, msg.length, choice, labelled)
        return lambda values: self._encode_cantools(name, values)

    @staticmethod
    def _compile_decoder(msg: Message) -> packers.Decoder:
        if packers.supported(msg):
            sigs = [packers.layout(sig, 0.0, 0.0) for sig in msg.signals]
            return packers.make_decoder(sigs, msg.length)
        return lambda data: msg.decode_simple(bytes(data), False, True)  # type: ignore[return-value]

    @property
    def db(self) -> Database:
        """The wrapped database."""
        return self._db

    def message(self, name: str) -> Message:
        """The cantools Message of that name (KeyError if unknown)."""
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"unknown message {name!r}") from None

    def frame_id(self, name: str) -> int:
        """CAN ID of a message."""
        return self.message(name).frame_id

    def dlc(self, name: str) -> int:
        """Data length of a message in bytes."""
        return self.message(name).length

    def name_of(self, frame_id: int) -> str | None:
        """Message name for a CAN ID, or None if the ID is not on this bus."""
        entry = self._by_id.get(frame_id)
        return entry[0] if entry is not None else None

    def canopen_object(self, name: str, signal: str) -> tuple[int, int] | None:
        """(index, sub-index) of the object a signal carries (its CANopenObject attribute)."""
        sig = self.message(name).get_signal_by_name(signal)
        attr = sig.dbc.attributes.get(CANOPEN_OBJECT) if sig.dbc is not None else None
        return parse_object(attr.value) if attr is not None and attr.value else None

    def signal_names(self, name: str) -> tuple[str, ...]:
        """Signal names of a message, in layout order."""
        self.message(name)
        return tuple(s for s, _, _ in self._enc[name][1])

    def limits(self, name: str) -> dict[str, tuple[float, float]]:
        """Saturation limits (physical min, max) per signal of a message."""
        self.message(name)
        return {s: (lo, hi) for s, lo, hi in self._enc[name][1]}

    def choice(self, name: str, signal: str, label: str) -> int:
        """Numeric value of a value-table label, e.g. ``("NMT", "NMT_Command", "Start")`` → 1."""
        try:
            return self._choices[(name, signal)][label]
        except KeyError:
            raise KeyError(f"no value {label!r} for {name}.{signal}") from None

    def label(self, name: str, signal: str, value: int) -> str | None:
        """Value-table label of a numeric value, or None."""
        for lbl, v in self._choices.get((name, signal), {}).items():
            if v == value:
                return lbl
        return None

    def encoder(self, name: str) -> packers.Encoder:
        """The compiled encoder of one message (what ``encode`` calls): values -> bytes."""
        try:
            return self._encoders[name]
        except KeyError:
            raise KeyError(f"unknown message {name!r}") from None

    def encode(self, name: str, values: Mapping[str, float | int | str]) -> bytes:
        """Encode physical values, saturating each to its signal's [min, max].

        Every signal of the message must be given (KeyError otherwise); extra keys
        are ignored; a string is looked up in the signal's value table; NaN raises
        ValueError.
        """
        return self.encoder(name)(values)

    def _encode_cantools(self, name: str, values: Mapping[str, float | int | str]) -> bytes:
        """The reference path: saturate, then cantools (messages without a packer)."""
        msg, limits = self._enc[name]
        clamped: dict[str, float | int] = {}
        for sig, lo, hi in limits:
            try:
                v = values[sig]
            except KeyError:
                raise KeyError(f"{name}: missing signal {sig!r}") from None
            if isinstance(v, str):
                v = self.choice(name, sig, v)
            if v < lo:
                v = lo
            elif v > hi:
                v = hi
            elif v != v:
                raise ValueError(f"{name}.{sig}: cannot encode NaN")
            clamped[sig] = v
        return msg.encode(clamped, scaling=True, strict=False)

    def decoder(self, frame_id: int) -> tuple[str, packers.Decoder] | None:
        """(name, compiled decoder) of a CAN ID, or None for an ID not on this bus."""
        return self._decoders.get(frame_id)

    def decode(
        self, frame_id: int, data: bytes | bytearray
    ) -> tuple[str, dict[str, float | int]] | None:
        """Decode a frame to ``(name, physical values)``; None for an ID not on this bus.

        Raises cantools' DecodeError if ``data`` is shorter than the message (an empty
        frame of a message in OPTIONAL_DATA decodes to ``{}``).
        """
        entry = self._decoders.get(frame_id)
        if entry is None:
            return None
        name, decode = entry
        return name, decode(data)
