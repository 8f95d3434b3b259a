"""An asyncio SDO client (CiA 301 expedited and segmented transfers) over the node's port.

canopen 2.4's own client (``canopen.sdo.SdoClient``) blocks its caller on a
``queue.Queue`` with a wall-clock timeout and is fed by a canopen ``Network``
with its ``can.Notifier`` thread. In the controller's event loop that call
would stall the loop (in lockstep the emulated robot answers in that same loop,
so it never would), and in a worker thread every request would cross threads
and reach the port, which is not thread-safe. canopen 2.4 has no coroutine
version. So this client speaks the same protocol as coroutines over
:class:`canbus.CanPort`, with canopen's command specifiers, abort codes, abort
texts and exceptions (``SdoAbortedError`` for an abort from the server,
``SdoCommunicationError`` for no or a wrong answer).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

from canopen.sdo.constants import (
    ABORT_INVALID_COMMAND_SPECIFIER,
    ABORT_LENGTH_NOT_MATCHED,
    ABORT_TIMED_OUT,
    ABORT_TOGGLE_NOT_ALTERNATED,
    EXPEDITED,
    NO_MORE_DATA,
    REQUEST_ABORTED,
    REQUEST_DOWNLOAD,
    REQUEST_SEGMENT_DOWNLOAD,
    REQUEST_SEGMENT_UPLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_SEGMENT_DOWNLOAD,
    RESPONSE_SEGMENT_UPLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
    TOGGLE_BIT,
)
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from skidbench.canbus import CanPort, Frame
from skidbench.dbc import sdo_request_name, sdo_response_name

__all__ = ["SdoAbortedError", "SdoClient", "SdoCommunicationError", "abort_text"]

_CS_MASK = 0xE0
_ABORT = struct.Struct("<BHBL")
_SEGMENT_DATA = 7


def abort_text(code: int) -> str:
    """``0x06020000 (Object does not exist)``: an abort code with canopen's description."""
    text = SdoAbortedError.CODES.get(code)
    return f"0x{code:08X}" + (f" ({text})" if text else "")


class SdoClient:
    """SDO client of one server node (COB-IDs 0x600 + n / 0x580 + n, from the DBC).

    ``on_frame``: where the other frames that arrive while waiting for an answer
    go (heartbeats, EMCY, ...). ``timeout``: wall seconds to wait for each answer.
    """

    def __init__(self, port: CanPort, node: int, *, timeout: float = 0.5,
                 on_frame: Callable[[Frame], None] | None = None) -> None:
        if not timeout > 0:
            raise ValueError(f"SDO timeout must be > 0 s, got {timeout!r}")
        self.port = port
        self.node = node
        self.timeout = timeout
        self.on_frame = on_frame
        self._request = sdo_request_name(node)
        self._response = sdo_response_name(node)
        port.deliver_raw([self._response])
        self._address = (0, 0)
        self.stale = 0  # answers dropped because they were waiting before a transfer began

    def _discard_stale(self) -> None:
        """An answer already waiting before a request is sent is stale (a duplicated frame:
        the server answers requests only): dropped and counted, as canopen's client empties
        its queue before a request."""
        while (frame := self.port.recv_nowait()) is not None:
            if frame.name == self._response:
                self.stale += 1
            elif self.on_frame is not None:
                self.on_frame(frame)

    # exchange --------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        self.port.send_data(self._request, data)

    def _abort(self, code: int) -> None:
        index, subindex = self._address
        self._send(_ABORT.pack(REQUEST_ABORTED, index, subindex, code))

    def _fail(self, code: int, what: str) -> SdoCommunicationError:
        """Abort the transfer with ``code`` and say why (the error to raise)."""
        self._abort(code)
        return SdoCommunicationError(f"{what} (the client aborted with {abort_text(code)})")

    async def _exchange(self, request: bytes) -> bytes:
        """Send one request, wait for the server's answer; an abort raises SdoAbortedError."""
        self._discard_stale()
        self._send(request)
        deadline = time.monotonic() + self.timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self._fail(ABORT_TIMED_OUT, f"no SDO response within {self.timeout:g} s")
            frame = await self.port.recv(remaining)
            if frame is None:
                continue
            if frame.name != self._response:
                if self.on_frame is not None:
                    self.on_frame(frame)
                continue
            data = bytes(frame.signals)  # type: ignore[arg-type]  # delivered raw
            if data[0] == RESPONSE_ABORTED:
                raise SdoAbortedError(struct.unpack_from("<L", data, 4)[0])
            return data

    def _check_initiate(self, data: bytes, expected: int) -> None:
        if data[0] & _CS_MASK != expected:
            raise self._fail(ABORT_INVALID_COMMAND_SPECIFIER,
                             f"unexpected SDO answer 0x{data[0]:02X}")
        if struct.unpack_from("<HB", data, 1) != self._address:
            index, subindex = struct.unpack_from("<HB", data, 1)
            raise self._fail(ABORT_INVALID_COMMAND_SPECIFIER,
                             f"SDO answer for 0x{index:04X}:{subindex:02X}")

    # services --------------------------------------------------------------------
    async def upload(self, index: int, subindex: int) -> bytes:
        """Read an object: expedited (up to 4 bytes) or segmented, as the server answers."""
        self._address = (index, subindex)
        answer = await self._exchange(SDO_STRUCT.pack(REQUEST_UPLOAD, index, subindex)
                                      + bytes(4))
        self._check_initiate(answer, RESPONSE_UPLOAD)
        command = answer[0]
        if command & EXPEDITED:
            size = 4 - (command >> 2 & 0x3) if command & SIZE_SPECIFIED else 4
            return answer[4:4 + size]
        size = struct.unpack_from("<L", answer, 4)[0] if command & SIZE_SPECIFIED else None
        data = bytearray()
        toggle = 0
        while True:
            answer = await self._exchange(bytes([REQUEST_SEGMENT_UPLOAD | toggle]) + bytes(7))
            command = answer[0]
            if command & _CS_MASK != RESPONSE_SEGMENT_UPLOAD:
                raise self._fail(ABORT_INVALID_COMMAND_SPECIFIER,
                                 f"unexpected SDO answer 0x{command:02X} to a segment request")
            if command & TOGGLE_BIT != toggle:
                raise self._fail(ABORT_TOGGLE_NOT_ALTERNATED,
                                 "SDO segment with the wrong toggle bit")
            data += answer[1:1 + _SEGMENT_DATA - (command >> 1 & 0x7)]
            if command & NO_MORE_DATA:
                break
            toggle ^= TOGGLE_BIT
        if size is not None and len(data) != size:
            raise self._fail(ABORT_LENGTH_NOT_MATCHED,
                             f"SDO upload of {len(data)} bytes, the server announced {size}")
        return bytes(data)

    async def download(self, index: int, subindex: int, data: bytes,
                       force_segment: bool = False) -> None:
        """Write an object: expedited up to 4 bytes (unless ``force_segment``), else segmented."""
        self._address = (index, subindex)
        n = len(data)
        if n <= 4 and not force_segment:
            command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | (4 - n) << 2
            answer = await self._exchange(SDO_STRUCT.pack(command, index, subindex)
                                          + bytes(data).ljust(4, b"\0"))
            self._check_initiate(answer, RESPONSE_DOWNLOAD)
            return
        answer = await self._exchange(SDO_STRUCT.pack(REQUEST_DOWNLOAD | SIZE_SPECIFIED, index,
                                                      subindex) + struct.pack("<L", n))
        self._check_initiate(answer, RESPONSE_DOWNLOAD)
        toggle = 0
        for start in range(0, max(n, 1), _SEGMENT_DATA):
            chunk = bytes(data[start:start + _SEGMENT_DATA])
            last = start + _SEGMENT_DATA >= n
            command = (REQUEST_SEGMENT_DOWNLOAD | toggle | (_SEGMENT_DATA - len(chunk)) << 1
                       | (NO_MORE_DATA if last else 0))
            answer = await self._exchange(bytes([command]) + chunk.ljust(_SEGMENT_DATA, b"\0"))
            if answer[0] & _CS_MASK != RESPONSE_SEGMENT_DOWNLOAD:
                raise self._fail(ABORT_INVALID_COMMAND_SPECIFIER,
                                 f"unexpected SDO answer 0x{answer[0]:02X} to a segment")
            if answer[0] & TOGGLE_BIT != toggle:
                raise self._fail(ABORT_TOGGLE_NOT_ALTERNATED,
                                 "SDO answer with the wrong toggle bit")
            toggle ^= TOGGLE_BIT

    async def read_unsigned(self, index: int, subindex: int) -> int:
        """An UNSIGNEDn object as an int (little-endian, the length the server sent)."""
        return int.from_bytes(await self.upload(index, subindex), "little")

    async def write_unsigned(self, index: int, subindex: int, value: int, size: int) -> None:
        """An UNSIGNED(8·size) object."""
        await self.download(index, subindex, int(value).to_bytes(size, "little"))
