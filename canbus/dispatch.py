"""Codec dispatch of one port: per message sent and per ID received, what a frame needs.

Each entry is looked up once (the first frame of its message or ID) and then
read by the port's hot path: a sent message's ID, encoder, whether it is the
SYNC, and its count; a received ID's message name, decoder (None: an unknown
ID), wire time, whether it is the SYNC and one of the node's own IDs, and the
count of its frames decoded. Own IDs are those ``claim``ed and every ID sent.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

from cantools.database import DecodeError
from skidbench.canbus.busload import frame_bits
from skidbench.dbc import Codec

from skidbench import dbc

__all__ = ["CodecDispatch", "RxEntry", "TxEntry"]

RxEntry = tuple[str, Any, float, bool, bool, list[int]]  # name, decode, wire, SYNC?, own?, n
TxEntry = tuple[int, Callable[[Mapping[str, Any]], bytes], bool, list[int]]
UNKNOWN_ID: RxEntry = ("", None, 0.0, False, False, [0])


def raw_decoder(length: int) -> Callable[[bytes], bytes]:
    """The data bytes of a frame at least ``length`` bytes long (DecodeError otherwise)."""
    def raw(data: bytes) -> bytes:
        if len(data) < length:
            raise DecodeError(f"Wrong data size: {len(data)} instead of {length} bytes")
        return bytes(data)
    return raw


class CodecDispatch:
    """The DBC's encoders and decoders per message sent and ID received, with counts."""

    def __init__(self, codec: Codec, bitrate: int) -> None:
        self.codec = codec
        self.bitrate = bitrate
        self.own_ids: set[int] = set()
        self.raw: set[str] = set()  # messages handed over as their data bytes
        self.tx: dict[str, TxEntry] = {}
        self.rx: dict[int, RxEntry] = {}
        self.sync_id = codec.frame_id(dbc.SYNC) if dbc.SYNC in {
            m.name for m in codec.db.messages} else -1

    def counts(self) -> tuple[dict[str, int], int, int]:
        """Frames per message name (sent and decoded), the number sent and decoded."""
        by_name = {name: n for name, (_, _, _, (n,)) in self.tx.items() if n}
        sent = sum(by_name.values())
        decoded = 0
        for name, _, _, _, _, (n,) in self.rx.values():
            if n:
                by_name[name] = by_name.get(name, 0) + n
                decoded += n
        return by_name, sent, decoded

    def claim(self, names: Iterable[str]) -> None:
        """These messages' IDs are the node's own from now on."""
        for name in names:
            self.make_own(self.codec.frame_id(name))

    def deliver_raw(self, names: Iterable[str]) -> None:
        """Decode these messages to their data bytes (KeyError for a name the DBC lacks)."""
        names = set(names)
        for name in names:
            self.codec.message(name)
        self.raw |= names
        for fid, entry in list(self.rx.items()):
            if entry[0] in names:
                self.rx_entry(fid, entry[-1])

    def tx_entry(self, name: str) -> TxEntry:
        """The entry of a message sent for the first time (its ID becomes own)."""
        fid = self.codec.frame_id(name)
        entry = (fid, self.codec.encoder(name), fid == self.sync_id, [0])
        self.tx[name] = entry
        self.make_own(fid)
        return entry

    def make_own(self, fid: int) -> None:
        """``fid`` is one of this node's own IDs from now on (its receive entry says so).

        Claim what another thread will send before it starts (the controller claims its
        SYNC when built): an entry built by the receiving thread while that thread's
        first send claims the ID could keep the old answer.
        """
        self.own_ids.add(fid)
        entry = self.rx.get(fid)
        if entry is not None and entry is not UNKNOWN_ID:
            self.rx_entry(fid, entry[-1])

    def rx_entry(self, fid: int, counter: list[int] | None = None) -> RxEntry:
        """The entry of a received ID (``counter``: the count so far, when rebuilt after
        ``claim`` or ``deliver_raw``)."""
        found = self.codec.decoder(fid)
        if found is None:
            entry = UNKNOWN_ID
        else:
            name, decode = found
            if name in self.raw:
                decode = raw_decoder(self.codec.dlc(name))
            entry = (name, decode, frame_bits(self.codec.dlc(name)) / self.bitrate,
                     fid == self.sync_id, fid in self.own_ids,
                     [0] if counter is None else counter)
        self.rx[fid] = entry
        return entry
