"""A device's object dictionary and SDO server: canopen's, driven frames in, frames out.

The dictionary comes from the device's EDS (``firmware_model/eds/``, loaded with
``canopen.objectdictionary.import_od``); values live in a :class:`canopen.LocalNode`
and SDO requests go to that node's :class:`canopen.sdo.SdoServer`. No Network,
no Notifier, no I/O: the device hands each request's bytes to :meth:`on_request`
and gets the server's answers back as :class:`canbus.RawFrame` to send. The SDO
protocol (expedited and segmented upload and download, toggle bit, abort codes
for unknown objects and sub-indices, read-only, write-only and length mismatch)
is canopen's; this module adds what canopen's server leaves to the device:

- the value range of a write (the EDS's LowLimit/HighLimit, then the device's own
  checks): abort 0x06090030;
- the SDO timeout: a segmented transfer the client leaves open for longer than
  ``sdo_timeout`` is aborted with 0x05040000 at the next ``tick``;
- a segment request without an open transfer is aborted with 0x05040001 (canopen's
  server would answer it from a stale buffer).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterable
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import canopen
from canopen.objectdictionary import NUMBER_TYPES, ObjectDictionary, ODVariable, import_od
from canopen.sdo.constants import (
    ABORT_INVALID_COMMAND_SPECIFIER,
    ABORT_INVALID_VALUE,
    ABORT_NO_SUBINDEX,
    ABORT_TIMED_OUT,
    EXPEDITED,
    NO_MORE_DATA,
    REQUEST_ABORTED,
    REQUEST_BLOCK_UPLOAD,
    REQUEST_DOWNLOAD,
    REQUEST_SEGMENT_DOWNLOAD,
    REQUEST_SEGMENT_UPLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_SEGMENT_DOWNLOAD,
    RESPONSE_SEGMENT_UPLOAD,
    RESPONSE_UPLOAD,
)
from canopen.sdo.exceptions import SdoAbortedError
from skidbench.canbus.frame import RawFrame

from skidbench import dbc

__all__ = ["DRIVE_EDS", "SDO_TIMEOUT", "SENSOR_EDS", "DeviceDictionary", "SdoAbortedError",
           "load_dictionary"]

EDS_DIR: Path = Path(str(resources.files("skidbench.firmware_model").joinpath("eds")))
DRIVE_EDS: Path = EDS_DIR / "drive.eds"
"""Object dictionary of the emulated wheel drives (nodes 1-4)."""
SENSOR_EDS: Path = EDS_DIR / "sensor.eds"
"""Minimal object dictionary of the IMU, GNSS and reference pose nodes."""
SDO_TIMEOUT = 1.0
"""s a segmented transfer may wait for the client's next segment before the server aborts it."""

_ABORT = struct.Struct("<BHBL")
_CCS_MASK = 0xE0

WriteCallback = Callable[[int, int, Any], None]
"""(index, sub-index, new value) of a write the SDO server is about to store."""


def load_dictionary(eds: Path, node_id: int) -> ObjectDictionary:
    """The object dictionary of an EDS for one node id, parsed once per version of the file.

    Shared by every device of that node id in the process, run after run, so it is
    read-only: a device's values live in its own :class:`canopen.LocalNode` (``data_store``),
    never in the dictionary (``tests/test_object_dictionary.py`` holds a run to that). The
    cache is keyed on the file's path, size and modification time: an edited EDS is parsed
    again.
    """
    path = os.path.realpath(eds)  # the same file whatever the working directory
    st = os.stat(path)
    return _parse(path, st.st_size, st.st_mtime_ns, node_id)


@lru_cache(maxsize=32)
def _parse(path: str, size: int, mtime_ns: int, node_id: int) -> ObjectDictionary:
    """canopen's EDS import (about 5 ms for the drive's): once per file version and node id."""
    return import_od(path, node_id)


class _DeviceNode(canopen.LocalNode):
    """A LocalNode whose heartbeat is the device's own (not canopen's periodic task).

    canopen's LocalNode starts a python-can periodic heartbeat when 0x1017 is
    written; the emulated devices produce theirs on their own clock (lockstep or
    real time), so that write callback is taken out again.
    """

    def __init__(self, node_id: int, od: ObjectDictionary) -> None:
        super().__init__(node_id, od)
        self._write_callbacks.remove(self.nmt.on_write)

    def _find_object(self, index: int, subindex: int) -> ODVariable:
        """As LocalNode's, but a plain variable has only sub-index 0 (else abort 0x06090011)."""
        if isinstance(self.object_dictionary.get(index), ODVariable) and subindex != 0:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)
        return super()._find_object(index, subindex)


class DeviceDictionary:
    """Object dictionary + SDO server of one node: SDO request bytes in, RawFrames out."""

    def __init__(self, node_id: int, eds: Path | ObjectDictionary, *,
                 sdo_timeout: float = SDO_TIMEOUT) -> None:
        od = eds if isinstance(eds, ObjectDictionary) else load_dictionary(Path(eds), node_id)
        self.node_id = node_id
        self.od = od
        self.local = _DeviceNode(node_id, od)
        self.local.sdo.network = self  # the server's answers come to send_message below
        self._response = dbc.sdo_response_name(node_id)
        self._rx_cobid = self.local.sdo.rx_cobid
        self._answers: list[bytes] = []
        self._writers: list[WriteCallback] = []
        self.sdo_timeout = sdo_timeout
        self.transfer_open = False  # a segmented transfer is in progress
        self._address = (0, 0)  # index, sub-index of the last initiated transfer
        self._last_t = 0.0
        self.requests = 0
        self.aborts_sent = 0
        self.local.add_write_callback(self._on_write)

    # values ------------------------------------------------------------------------
    def variable(self, index: int, subindex: int = 0) -> ODVariable:
        """The dictionary entry (KeyError if the object or sub-index does not exist)."""
        obj = self.od[index]
        if isinstance(obj, ODVariable):
            if subindex:
                raise KeyError(f"0x{index:04X} has no sub-index {subindex}")
            return obj
        if subindex not in obj:
            raise KeyError(f"0x{index:04X} has no sub-index {subindex}")
        return obj[subindex]

    def get(self, index: int, subindex: int = 0) -> Any:
        """The value of an object as the SDO server would read it (read callbacks first)."""
        var = self.variable(index, subindex)
        return var.decode_raw(self.local.get_data(index, subindex))

    def set(self, index: int, subindex: int, value: Any) -> None:
        """Store a value as the device's own (no access check, no write callbacks)."""
        var = self.variable(index, subindex)
        self.local.data_store.setdefault(index, {})[subindex] = bytes(var.encode_raw(value))

    def reset(self, first: int = 0x0000, last: int = 0xFFFF) -> None:
        """Back to the EDS defaults for the objects first..last (power-on, NMT resets)."""
        for index in [i for i in self.local.data_store if first <= i <= last]:
            del self.local.data_store[index]
        self.transfer_open = False

    def add_reader(self, addresses: Iterable[tuple[int, int]],
                   read: Callable[[int, int], Any]) -> None:
        """Serve these objects from the device's live state: ``read(index, sub)`` -> raw value."""
        wanted = frozenset(addresses)

        def callback(index: int, subindex: int, od: ODVariable) -> Any:
            return read(index, subindex) if (index, subindex) in wanted else None

        self.local.add_read_callback(callback)

    def add_writer(self, write: WriteCallback) -> None:
        """Called with each write's decoded value before it is stored; may raise SdoAbortedError."""
        self._writers.append(write)

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        value = od.decode_raw(data)
        if od.data_type in NUMBER_TYPES and (
                (od.min is not None and value < od.min) or (od.max is not None and value > od.max)):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        for write in self._writers:
            write(index, subindex, value)

    # SDO ------------------------------------------------------------------------------
    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """What canopen's SdoServer calls to answer (in place of a Network's)."""
        self._answers.append(bytes(data))

    def _abort_frame(self, code: int) -> RawFrame:
        self.aborts_sent += 1
        index, subindex = self._address
        return RawFrame(self._response, _ABORT.pack(RESPONSE_ABORTED, index, subindex, code))

    def on_request(self, data: bytes, t: float) -> list[RawFrame]:
        """One SDO request (the 8 data bytes of COB-ID 0x600 + node): the server's answers."""
        if len(data) < 8:
            return []  # CiA 301: an SDO frame has 8 bytes (the port counts shorter ones)
        self.requests += 1
        command = data[0]
        ccs = command & _CCS_MASK
        self._last_t = t
        if ccs in (REQUEST_SEGMENT_UPLOAD, REQUEST_SEGMENT_DOWNLOAD) and not self.transfer_open:
            return [self._abort_frame(ABORT_INVALID_COMMAND_SPECIFIER)]
        if ccs == REQUEST_ABORTED:
            self.transfer_open = False
        elif ccs not in (REQUEST_SEGMENT_UPLOAD, REQUEST_SEGMENT_DOWNLOAD):
            self._address = struct.unpack_from("<HB", data, 1)
        self._answers = []
        self.local.sdo.on_request(self._rx_cobid, bytearray(data), t)
        answers, self._answers = self._answers, []
        for answer in answers:
            self._track(ccs, command, answer[0])
        self.aborts_sent += sum(1 for a in answers if a[0] == RESPONSE_ABORTED)
        return [RawFrame(self._response, a) for a in answers]

    def _track(self, ccs: int, command: int, answer: int) -> None:
        """Whether a segmented transfer is open after this request and answer."""
        scs = answer & _CCS_MASK
        if answer == RESPONSE_ABORTED:
            self.transfer_open = False
        elif ccs in (REQUEST_UPLOAD, REQUEST_BLOCK_UPLOAD):  # canopen answers a block upload
            # request with a plain upload
            self.transfer_open = scs == RESPONSE_UPLOAD and not answer & EXPEDITED
        elif ccs == REQUEST_DOWNLOAD:
            self.transfer_open = scs == RESPONSE_DOWNLOAD and not command & EXPEDITED
        elif ccs == REQUEST_SEGMENT_UPLOAD:
            self.transfer_open = scs == RESPONSE_SEGMENT_UPLOAD and not answer & NO_MORE_DATA
        elif ccs == REQUEST_SEGMENT_DOWNLOAD:
            self.transfer_open = scs == RESPONSE_SEGMENT_DOWNLOAD and not command & NO_MORE_DATA

    def tick(self, t: float) -> list[RawFrame]:
        """SDO timeout: abort a segmented transfer the client left waiting too long."""
        if self.transfer_open and t - self._last_t > self.sdo_timeout:
            self.transfer_open = False
            return [self._abort_frame(ABORT_TIMED_OUT)]
        return []
