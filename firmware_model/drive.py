"""Maxon EPOS-style CANopen drive firmware (one wheel), as pure logic.

No bus, no clock: an adapter feeds decoded frames and the plant's samples with
the time ``t`` (s) and sends the frames returned: :class:`canbus.Frame`
``(DBC message name, {signal: physical value})`` or :class:`canbus.RawFrame`
``(DBC message name, data)`` for what the drive packs itself (PDOs, SDO), timed
by the port that sends them.

Per SYNC the adapter advances the plant to t_k (with the ``voltage_demand`` in
force since SYNC k-1), then calls ``on_sync(t_k, ...)`` and ``tick(t_k)`` and
sends what they return, in order. RPDOs and NMT frames go to ``on_frame`` as
they arrive, SDO requests to ``on_sdo``; what they return (boot-up after a
reset, error-reset EMCY, SDO answers) is sent at once.

Behaviour, as a synchronous EPOS with these choices:
- RPDO1 is processed only in NMT Operational (CANopen: no PDOs otherwise); its
  controlword acts on the CiA 402 state machine at once, its voltage command is
  held pending and latched at the next SYNC (synchronous RPDO): the command
  received before SYNC k acts from SYNC k. Between SYNCs ``voltage_demand`` only
  ever drops to 0 (fault, disable, NMT leaving Operational); entering Operation
  enabled applies 0 V until the next SYNC latches the command.
- Leaving NMT Operational (stop, pre-op, reset) with the power stage on puts
  CiA 402 in Switch on disabled (abort connection, "disable voltage"); with the
  power stage off (Ready to switch on, Fault, ...) the state is kept.
- Errors: overcurrent 0x2310 (sampled |current| > overcurrent_trip, at SYNC),
  controller heartbeat lost 0x8130 (in ``tick``, after a first heartbeat was
  seen; re-armed by the next heartbeat; or ``controller_lost``, the bench's
  stand-in when its time stands still without SYNC), RPDO timeout 0x8250 (at a
  SYNC in Operation enabled, no new RPDO for the RPDO deadline 0x1400:5 or
  longer). Each puts CiA 402
  in Fault, zeroes the voltage at once and sends EMCY once per newly active
  error code (if NMT allows EMCY: not in Stopped). Fault reset clears the active
  errors and sends EMCY 0x0000 (error reset), register 0.
- ``boot`` is a power-on: everything resets (the diagnostic counters excepted).

Object dictionary (``eds/drive.eds``, canopen's LocalNode and SDO server, see
:mod:`skidbench.firmware_model.dictionary`): what it says is what the drive does.
- TPDO1/TPDO2 carry what 0x1A00/0x1A01 map and RPDO1 is unpacked as 0x1600 maps
  it; each mapping is compiled into a packer when it changes (:mod:`skidbench.firmware_model.pdo`),
  a TPDO is sent at every n-th SYNC (transmission type n), a PDO whose COB-ID has
  bit 31 set is neither sent nor received. TPDOs leave as :class:`canbus.RawFrame`
  (packed here), RPDOs and SDO requests come as their data bytes.
- 0x1017 (heartbeat period), 0x1016:1 (consumer time of node 127) and 0x1400:5
  (RPDO deadline, ms, checked at SYNC) take effect when written; ``DriveConfig``
  gives their power-on values, restored by a reset (communication: 0x1000-0x1FFF,
  node: everything).
- 0x6041 is the live statusword, 0x1001 and 0x603F the live error register and
  fault code; the sampled values (0x6064, 0x606C, 0x6078, 0x30D1, 0x2F01) are those
  of the last SYNC. 0x6040 written by SDO acts like the RPDO's controlword, 0x2F00
  like its voltage command (latched at the next SYNC).
- SDO answers in Pre-operational and Operational only (CiA 301).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

from canopen.sdo.constants import ABORT_INVALID_VALUE
from canopen.sdo.exceptions import SdoAbortedError
from cantools.database import DecodeError
from skidbench.canbus.frame import Frame, RawFrame
from skidbench.dbc import Codec
from skidbench.firmware_model import pdo
from skidbench.firmware_model.cia402 import Cia402, Cia402State
from skidbench.firmware_model.dictionary import DRIVE_EDS, DeviceDictionary
from skidbench.firmware_model.nmt import NmtSlave, NmtState

from skidbench import dbc

__all__ = ["DriveConfig", "DriveDevice", "Frame", "RawFrame", "error_register"]

# Objects the drive reads or writes itself (index, sub-index); see eds/drive.eds.
ERROR_REGISTER = (0x1001, 0)
CONSUMER_HEARTBEAT = (0x1016, 1)
PRODUCER_HEARTBEAT = (0x1017, 0)
RPDO1_DEADLINE = (0x1400, 5)
VOLTAGE_COMMAND = (0x2F00, 0)
VOLTAGE_APPLIED = (0x2F01, 0)
CURRENT_AVERAGED = (0x30D1, 1)
CURRENT_32 = (0x30D1, 2)
ERROR_CODE = (0x603F, 0)
CONTROLWORD = (0x6040, 0)
STATUSWORD = (0x6041, 0)
MODES_OF_OPERATION = (0x6060, 0)
MODES_DISPLAY = (0x6061, 0)
POSITION_ACTUAL = (0x6064, 0)
VELOCITY_ACTUAL = (0x606C, 0)
CURRENT_ACTUAL = (0x6078, 0)
SOURCES: dict[tuple[int, int], str] = {
    # sampled at SYNC: the values of the last SYNC
    POSITION_ACTUAL: "position_actual", VELOCITY_ACTUAL: "velocity_actual",
    CURRENT_ACTUAL: "current_actual", CURRENT_32: "current_actual",
    CURRENT_AVERAGED: "current_averaged", VOLTAGE_APPLIED: "voltage_applied",
    # live: the drive's state when asked
    STATUSWORD: "_statusword", CONTROLWORD: "_controlword", ERROR_CODE: "error_code",
    ERROR_REGISTER: "error_register_value", MODES_DISPLAY: "mode_of_operation",
}
"""The drive attribute each readable process object is (SDO reads, TPDO packing)."""
CURRENT_AVERAGE_SAMPLES = 4
"""0x30D1:1 averages the last 4 SYNC samples of the current."""
COMMUNICATION_AREA = (0x1000, 0x1FFF)
PDO_LAYOUT_SUBINDICES = (1, 2)
"""Of a PDO's communication object, what its compiled packer depends on (COB-ID: the valid
bit; transmission type); with every sub-index of its mapping object."""

_new_raw_frame = tuple.__new__  # RawFrame(...) without the NamedTuple's Python-level __new__
_VOLTAGE_COMMAND_KEY = pdo.object_key(*VOLTAGE_COMMAND)
_CONTROLWORD_KEY = pdo.object_key(*CONTROLWORD)

_TWO_PI = 2.0 * math.pi
_T_EPS = 1e-9  # s: tolerance on periodic deadlines (sums of float periods)

# CANopen error register (0x1001) bits.
ERR_REG_GENERIC = 0x01
ERR_REG_CURRENT = 0x02
ERR_REG_VOLTAGE = 0x04
ERR_REG_TEMPERATURE = 0x08
ERR_REG_COMMUNICATION = 0x10
ERR_REG_DEVICE_PROFILE = 0x20
ERR_REG_MANUFACTURER = 0x80


def error_register(codes: Iterable[int]) -> int:
    """CANopen error register for a collection of active error codes (0 if none)."""
    reg = 0
    for code in codes:
        c = int(code)
        if c == 0:
            continue
        reg |= ERR_REG_GENERIC
        top = c >> 12
        if c >> 8 == 0xFF:
            reg |= ERR_REG_MANUFACTURER
        elif top == 0x2:
            reg |= ERR_REG_CURRENT
        elif top == 0x3:
            reg |= ERR_REG_VOLTAGE
        elif top == 0x4:
            reg |= ERR_REG_TEMPERATURE
        elif top == 0x8:
            reg |= ERR_REG_COMMUNICATION
    return reg


@dataclass(frozen=True)
class DriveConfig:
    """Parameters of one drive (defaults: docs/DESIGN.md's Maxon RE 40 + GP 52 C class)."""

    node_id: int
    gear_ratio: float = 81.4
    """n: motor revolutions per wheel revolution."""
    encoder_increments: int = 4096
    """Encoder increments per motor revolution (4 × 1024 lines)."""
    U_max: float = 24.0
    """Supply voltage (V): the voltage demand saturates to ±U_max."""
    heartbeat_period: float = 0.1
    """Power-on heartbeat producer time (s, object 0x1017, whole ms); 0 disables."""
    controller_heartbeat_timeout: float = 0.5
    """Power-on consumer heartbeat time for node 127 (s, object 0x1016:1, whole ms); 0 disables."""
    rpdo_timeout: float = 0.05
    """Power-on RPDO deadline (s, object 0x1400:5, whole ms): this long in Operation enabled
    without an RPDO (checked at SYNC) is EMCY 0x8250; 0 disables."""
    overcurrent_trip: float = 18.0
    """|current| (A) above which a SYNC sample trips EMCY 0x2310 (1.5 × I_max 12 A)."""

    def __post_init__(self) -> None:
        """Reject values the firmware cannot run with."""
        if self.node_id not in dbc.DRIVE_NODES:
            raise ValueError(f"drive node id must be one of {dbc.DRIVE_NODES}, got {self.node_id}")
        if not self.gear_ratio > 0:
            raise ValueError(f"gear_ratio must be positive, got {self.gear_ratio!r}")
        if not self.encoder_increments > 0:
            raise ValueError(f"encoder_increments must be positive, got {self.encoder_increments}")
        if not self.U_max > 0:
            raise ValueError(f"U_max must be positive, got {self.U_max!r}")
        for name in ("heartbeat_period", "controller_heartbeat_timeout", "rpdo_timeout"):
            value = getattr(self, name)
            if not 0 <= value <= 65.535:  # UNSIGNED16 ms in the dictionary
                raise ValueError(f"{name} must be in 0..65.535 s (0 disables), got {value!r}")
        if not self.overcurrent_trip > 0:
            raise ValueError(f"overcurrent_trip must be positive, got {self.overcurrent_trip!r}")


class DriveDevice:
    """The firmware of one drive node: NMT slave, CiA 402, PDOs, EMCY, heartbeat."""

    def __init__(self, cfg: DriveConfig, codec: Codec | None = None) -> None:
        """Build the node; it stays silent (Initialising) until ``boot(t)``."""
        self.cfg = cfg
        self._codec = codec if codec is not None else dbc.default_codec()
        n = cfg.node_id
        self._tpdo1 = dbc.drive_frame_name("TPDO1", n)
        self._tpdo2 = dbc.drive_frame_name("TPDO2", n)
        self._rpdo1 = dbc.drive_frame_name("RPDO1", n)
        self._emcy = dbc.emcy_frame_name(n)
        self._heartbeat = dbc.heartbeat_frame_name(n)
        self._controller_heartbeat = dbc.heartbeat_frame_name(dbc.CONTROLLER_NODE)
        for name in (self._tpdo1, self._tpdo2, self._rpdo1, self._emcy, self._heartbeat):
            self._codec.message(name)  # fail early if the DBC lacks a frame
        choice = self._codec.choice
        self.ERROR_RESET = choice(self._emcy, "ErrorCode", "No_Error")
        self.OVERCURRENT = choice(self._emcy, "ErrorCode", "Overcurrent")
        self.HEARTBEAT_LOST = choice(self._emcy, "ErrorCode", "Heartbeat_Lost")
        self.RPDO_TIMEOUT = choice(self._emcy, "ErrorCode", "RPDO_Timeout")
        self.OVERTEMPERATURE = choice(self._emcy, "ErrorCode", "Excess_Temperature")
        self._inc_per_rad = cfg.gear_ratio * cfg.encoder_increments / _TWO_PI
        self._increments = cfg.encoder_increments
        self._U_max = cfg.U_max
        self._trip = cfg.overcurrent_trip

        self._nmt = NmtSlave(n)
        self._cia = Cia402()
        self.rpdo_received = 0
        self.rpdo_ignored = 0
        self.rpdo_short = 0  # RPDOs shorter than the mapping: not processed
        self._emcy_sent: list[int] = []
        self.dictionary = DeviceDictionary(n, DRIVE_EDS)
        self._sdo_request = dbc.sdo_request_name(n)
        codec = self._codec
        self._channels = (
            pdo.PdoChannel(self._rpdo1, codec.frame_id(self._rpdo1), 0x1400, 0x1600, False),
            pdo.PdoChannel(self._tpdo1, codec.frame_id(self._tpdo1), 0x1800, 0x1A00, True),
            pdo.PdoChannel(self._tpdo2, codec.frame_id(self._tpdo2), 0x1801, 0x1A01, True))
        self.dictionary.add_reader(SOURCES, self._read_object)
        self.dictionary.add_writer(self._on_write)
        self._written: set[int] = set()  # indexes of the times and PDO parameters written
        self._layout_written = False  # ... among them what the compiled PDOs depend on
        self._mappings = frozenset(ch.mapping for ch in self._channels)
        self._side_frames: list[Frame] = []
        self._syncs = 0
        self._tpdos: tuple[tuple[str, Any, int, Any], ...] = ()
        self._rpdo_decode: Any = None
        self._reset_application()
        self._reset_communication(0.0, pdos=False)  # Initialising: no PDOs until boot

    # ------------------------------------------------------------------ state

    def _reset_application(self) -> None:
        """Power-on values of the application (CiA 402, command, samples, errors)."""
        self._cia.reset()
        self._pending = 0.0
        self._latched = 0.0
        self._new_rpdo = False
        self._rpdo_ok_t: float | None = None  # last SYNC in Operation enabled with an RPDO
        self._active_errors: dict[int, None] = {}  # insertion-ordered set
        self._controlword = 0
        self._prev_sample: tuple[float, int] | None = None  # (t, position)
        self.position_actual = 0
        self.velocity_actual = 0.0
        self.current_actual = 0
        self.voltage_applied = 0.0
        self._currents: deque[int] = deque(maxlen=CURRENT_AVERAGE_SAMPLES)
        self.dictionary.reset(COMMUNICATION_AREA[1] + 1, 0xFFFF)
        self._mode = self.dictionary.get(*MODES_OF_OPERATION)
        self._state_changed()

    def _state_changed(self) -> None:
        """Cache what every frame and SYNC asks of the NMT and CiA 402 states.

        Called after each change of either state machine (boot, NMT, controlword,
        fault, reset), so the per-cycle checks read plain attributes;
        ``tests/test_drive_device.py`` holds the cache equal to the states.
        """
        nmt = self._nmt.state
        self._running = nmt is not NmtState.INITIALISING
        self._operational = nmt is NmtState.OPERATIONAL
        self._enabled = self._operational and self._cia.operation_enabled
        self._statusword = self._cia.statusword

    def _reset_communication(self, t: float, pdos: bool = True) -> None:
        """Power-on values of the communication objects, heartbeat producer and consumer.

        ``pdos``: compile the PDOs too (not for a drive built but not booted: it sends and
        takes none until ``boot`` compiles them).
        """
        d, cfg = self.dictionary, self.cfg
        d.reset(*COMMUNICATION_AREA)
        d.set(*PRODUCER_HEARTBEAT, round(cfg.heartbeat_period * 1000))
        d.set(*CONSUMER_HEARTBEAT,
              dbc.CONTROLLER_NODE << 16 | round(cfg.controller_heartbeat_timeout * 1000))
        d.set(*RPDO1_DEADLINE, round(cfg.rpdo_timeout * 1000))
        self._apply_times()
        if pdos:
            self._compile_pdos()
        self._next_heartbeat = t + self._hb_period
        self._hb_seen = False
        self._hb_last = 0.0
        self._hb_lost = False

    def _apply_times(self) -> None:
        """Read the heartbeat producer and consumer times and the RPDO deadline in force."""
        d = self.dictionary
        self._hb_period = d.get(*PRODUCER_HEARTBEAT) / 1000.0
        consumer = d.get(*CONSUMER_HEARTBEAT)
        ms = consumer & 0xFFFF
        self._hb_timeout = ms / 1000.0 if consumer >> 16 == dbc.CONTROLLER_NODE else 0.0
        self._rpdo_timeout = d.get(*RPDO1_DEADLINE) / 1000.0

    def _compile_pdos(self) -> None:
        """Compile the PDOs from what they depend on: the mappings, the COB-IDs' valid bit and
        the transmission types (PDO_LAYOUT_SUBINDICES)."""
        d = self.dictionary
        tpdos = []
        self._rpdo_decode = None
        for ch in self._channels:
            mapping = pdo.read_mapping(d, ch.mapping)
            if d.get(ch.communication, 1) & pdo.COB_ID_INVALID or not mapping:
                continue
            if ch.transmit:  # packer, and one C call fetching what it maps from the drive
                every = d.get(ch.communication, 2)
                fetch = attrgetter(*(SOURCES[(obj.index, obj.subindex)] for obj in mapping))
                if len(mapping) == 1:
                    fetch = (lambda one: lambda dev: (one(dev),))(fetch)
                tpdos.append((ch.name, pdo.compile_encoder(d.od, mapping, ch.name,
                                                           positional=True), every, fetch))
            else:
                self._rpdo_decode = pdo.compile_decoder(d.od, mapping)
        self._tpdos = tuple(tpdos)

    @property
    def node_id(self) -> int:
        """CANopen node id."""
        return self.cfg.node_id

    @property
    def nmt_state(self) -> NmtState:
        """NMT state."""
        return self._nmt.state

    @property
    def cia402_state(self) -> Cia402State:
        """CiA 402 state."""
        return self._cia.state

    @property
    def statusword(self) -> int:
        """CiA 402 statusword as sent in TPDO1."""
        return self._cia.statusword

    @property
    def controlword(self) -> int:
        """Last controlword received in an accepted RPDO."""
        return self._controlword

    @property
    def invalid_controlwords(self) -> int:
        """Controlwords ignored as not valid in the state they arrived in."""
        return self._cia.invalid_controlwords

    @property
    def emcy_sent(self) -> list[int]:
        """Error codes of every EMCY sent so far, in order (0 = error reset)."""
        return list(self._emcy_sent)

    @property
    def active_errors(self) -> tuple[int, ...]:
        """Error codes active now (cleared by fault reset or reset node)."""
        return tuple(self._active_errors)

    @property
    def pending_voltage(self) -> float:
        """Voltage command of the last RPDO, latched at the next SYNC."""
        return self._pending

    @property
    def enabled(self) -> bool:
        """NMT Operational and CiA 402 Operation enabled: voltage may be applied."""
        return self._enabled

    @property
    def voltage_demand(self) -> float:
        """Voltage the power stage applies now (V), clamped to ±U_max; 0 unless enabled."""
        if not self._enabled:
            return 0.0
        u, v = self._U_max, self._latched  # min(max(v, -u), u), NaN kept, without two calls
        return -u if v < -u else u if v > u else v

    # ---------------------------------------------------------------- frames

    def _heartbeat_frame(self) -> Frame:
        return Frame(self._heartbeat, {"NMT_State": int(self._nmt.state)})

    def _emcy_frame(self, code: int) -> Frame:
        reg = error_register(self._active_errors)
        return Frame(self._emcy, {"ErrorCode": code, "ErrorRegister": reg, "VendorData": 0})

    def _send_emcy(self, code: int) -> list[Frame]:
        if not self._nmt.emcy_allowed:
            return []
        self._emcy_sent.append(code)
        return [self._emcy_frame(code)]

    def _raise_error(self, code: int) -> list[Frame]:
        """A new error: Fault, zero voltage at once, EMCY (once per active code)."""
        if code in self._active_errors:
            return []
        self._active_errors[code] = None
        if self._cia.fault(code):
            self._state_changed()
        self._pending = 0.0
        self._latched = 0.0
        return self._send_emcy(code)

    def _settle(self) -> None:
        """Keep the invariant: no latched command unless enabled."""
        if not self._enabled:
            self._latched = 0.0
            self._rpdo_ok_t = None

    # -------------------------------------------------------- object dictionary

    def _read_object(self, index: int, subindex: int) -> int:
        """Raw value of a live or sampled object for an SDO read."""
        value = attrgetter(SOURCES[(index, subindex)])(self)
        return pdo.to_raw(self.dictionary.variable(index, subindex), value)

    @property
    def error_code(self) -> int:
        """0x603F: the code of the fault the drive is in (0: none)."""
        return self._cia.fault_code or 0

    @property
    def error_register_value(self) -> int:
        """0x1001: the error register of the active errors."""
        return error_register(self._active_errors) if self._active_errors else 0

    @property
    def current_averaged(self) -> int:
        """0x30D1:1: the mean of the last 4 SYNC samples of the current (mA)."""
        currents = self._currents
        return round(sum(currents) / len(currents)) if currents else 0

    @property
    def mode_of_operation(self) -> int:
        """0x6061: the mode of operation in force (the voltage mode, -16)."""
        return self._mode

    def _on_write(self, index: int, subindex: int, value: Any) -> None:
        """An SDO write about to be stored: check it, act on commands (SdoAbortedError)."""
        if pdo.check_write(self.dictionary, self._channels, index, subindex, value):
            self._written.add(index)
            if index in self._mappings or subindex in PDO_LAYOUT_SUBINDICES:
                self._layout_written = True
        elif (index, subindex) == CONSUMER_HEARTBEAT:
            if value >> 24 or (value >> 16) not in (0, dbc.CONTROLLER_NODE):
                raise SdoAbortedError(ABORT_INVALID_VALUE)  # only node 127 is watched
            self._written.add(index)
        elif index == PRODUCER_HEARTBEAT[0]:
            self._written.add(index)
        elif (index, subindex) == CONTROLWORD:
            self._side_frames += self._apply_controlword(int(value))
        elif (index, subindex) == VOLTAGE_COMMAND:
            self._pending = value * self.dictionary.variable(*VOLTAGE_COMMAND).factor
        elif (index, subindex) == MODES_OF_OPERATION:
            self._mode = value  # the EDS's range admits only the voltage mode

    def on_sdo(self, data: bytes, t: float) -> list[Frame | RawFrame]:
        """An SDO request (8 data bytes): the SDO answer, then any EMCY a command caused."""
        if not self._nmt.sdo_allowed:
            return []
        self._written.clear()
        self._layout_written = False
        self._side_frames = []
        out: list[Frame | RawFrame] = list(self.dictionary.on_request(data, t))
        if self._written:  # a time or PDO parameter: in force from now on
            self._apply_times()
            if self._layout_written:
                self._compile_pdos()
            if PRODUCER_HEARTBEAT[0] in self._written:
                self._next_heartbeat = t + self._hb_period
            self._written.clear()
        self._settle()
        out += self._side_frames
        self._side_frames = []
        return out

    @property
    def sdo_request_name(self) -> str:
        """DBC name of this drive's SDO request frame."""
        return self._sdo_request

    @property
    def raw_messages(self) -> tuple[str, ...]:
        """Messages this drive unpacks itself (data bytes in): its RPDO and SDO request."""
        return (self._rpdo1, self._sdo_request)

    @property
    def heartbeat_period(self) -> float:
        """Heartbeat producer time in force (s, 0x1017)."""
        return self._hb_period

    @property
    def controller_heartbeat_timeout(self) -> float:
        """Consumer heartbeat time of node 127 in force (s, 0x1016:1; 0: not watched)."""
        return self._hb_timeout

    @property
    def rpdo_timeout(self) -> float:
        """RPDO deadline in force (s, 0x1400:5; 0: off)."""
        return self._rpdo_timeout

    # -------------------------------------------------------------- inputs

    def boot(self, t: float) -> list[Frame]:
        """Power-on: reset everything, send the boot-up message, enter Pre-operational."""
        self._reset_application()
        self._reset_communication(t)
        self._nmt.boot()
        self._state_changed()
        return [Frame(self._heartbeat, {"NMT_State": int(NmtState.INITIALISING)})]

    def on_frame(self, name: str, signals: Any, t: float) -> list[Frame]:
        """Handle a received frame (NMT, own RPDO1, controller heartbeat); others ignored.

        ``signals``: the DBC-decoded values, for RPDO1 its data bytes (the drive
        unpacks it with its own mapping). SDO requests go to ``on_sdo``; SYNC is not
        handled here: the adapter calls ``on_sync`` with the plant's samples.
        """
        if not self._running:
            return []
        if name == self._rpdo1:  # the frame of every cycle first
            return self.on_rpdo(signals)
        if name == dbc.NMT:
            return self._on_nmt(int(signals["NMT_Command"]), int(signals["NMT_Node"]), t)
        if name == self._controller_heartbeat:
            self._hb_seen = True
            self._hb_last = t
            self._hb_lost = False
        return []

    def _on_nmt(self, command: int, node: int, t: float) -> list[Frame]:
        res = self._nmt.handle(command, node)
        if not res.accepted:
            return []
        if res.left_operational:
            self._cia.abort_connection()
            self._pending = 0.0
        if res.reset_application:
            self._reset_application()
        self._state_changed()
        if res.boot_up:
            self._reset_communication(t)
            self._new_rpdo = False
            self._settle()
            return [Frame(self._heartbeat, {"NMT_State": int(NmtState.INITIALISING)})]
        self._settle()
        return []

    def on_rpdo(self, data: bytes) -> list[Frame]:
        """Own RPDO1's data bytes (what ``on_frame`` does with it; an adapter may call this
        directly): unpacked by the mapping in force, its controlword applied at once,
        its voltage command held for the next SYNC."""
        decode = self._rpdo_decode
        if not self._operational or decode is None:  # not Operational, or RPDO invalid
            if self._running:  # before boot a drive does not even count it
                self.rpdo_ignored += 1
            return []
        try:
            values = decode(data)
        except DecodeError:  # shorter than the mapping (CiA 301: not processed)
            self.rpdo_short += 1
            return []
        self.rpdo_received += 1
        self._new_rpdo = True
        voltage = values.get(_VOLTAGE_COMMAND_KEY)
        if voltage is not None:
            self._pending = voltage
        cw = values.get(_CONTROLWORD_KEY)
        out = self._apply_controlword(int(cw)) if cw is not None else []
        if not self._enabled:
            self._settle()
        return out

    def _apply_controlword(self, cw: int) -> list[Frame]:
        """A controlword (RPDO or SDO) on the CiA 402 state machine; EMCY on a fault reset."""
        self._controlword = cw
        res = self._cia.apply_controlword(cw)
        if res.state is not res.previous:
            self._state_changed()
        if res.fault_reset:
            self._active_errors.clear()
            return self._send_emcy(self.ERROR_RESET)
        return []

    def on_sync(
        self, t: float, wheel_angle: float, current: float, applied_voltage: float
    ) -> list[Frame | RawFrame]:
        """SYNC k at time t: latch the command, sample, check errors, send TPDOs.

        wheel_angle: wheel angle (rad) at t; current: motor current (A) at t;
        applied_voltage: what the power stage applied (V), reported as VoltageApplied.
        Returns EMCY (if an error trips) before TPDO1 and TPDO2 (if Operational),
        which report the state after the checks.
        """
        out: list[Frame | RawFrame] = []
        self.on_sync_into(out, t, wheel_angle, current, applied_voltage)
        return out

    def on_sync_into(self, out: list[Frame | RawFrame], t: float, wheel_angle: float,
                     current: float, applied_voltage: float) -> None:
        """``on_sync``, appending its frames to ``out`` (an adapter collecting a SYNC's burst)."""
        if not self._running:
            return
        # Synchronous RPDO: the command received before this SYNC acts from now on.
        enabled = self._enabled
        self._latched = self._pending if enabled else 0.0

        # Encoder (motor shaft increments), velocity from the position difference.
        pos = math.floor(wheel_angle * self._inc_per_rad)
        prev = self._prev_sample
        if prev is None:
            vel = 0.0
        elif t > prev[0]:
            vel = (pos - prev[1]) / self._increments * 60.0 / (t - prev[0])
        else:
            vel = self.velocity_actual
        self._prev_sample = (t, pos)
        self.position_actual = pos
        self.velocity_actual = vel
        ma = round(current * 1000.0)
        self.current_actual = ma
        self.voltage_applied = float(applied_voltage)
        self._currents.append(ma)

        if abs(current) > self._trip:
            out += self._raise_error(self.OVERCURRENT)
            enabled = self._enabled
        if enabled:
            limit = self._rpdo_timeout
            if self._new_rpdo or self._rpdo_ok_t is None:
                self._rpdo_ok_t = t
            elif limit and t - self._rpdo_ok_t >= limit - _T_EPS:
                out += self._raise_error(self.RPDO_TIMEOUT)
                enabled = self._enabled
        self._new_rpdo = False
        if not enabled:  # enabled: nothing to settle
            self._settle()

        self._syncs += 1
        if self._operational and self._tpdos:  # packed from the mapping, as it is now
            syncs = self._syncs
            for name, encode, every, fetch in self._tpdos:
                if every == 1 or syncs % every == 0:  # values in mapping order
                    out.append(_new_raw_frame(RawFrame, (name, encode(fetch(self)))))

    def raise_error(self, code: int) -> list[Frame]:
        """An error found outside the drive's own checks (its thermal protection, a fault
        injected on the bench): Fault, zero voltage at once, EMCY once per active code."""
        if not self._running:
            return []
        return self._raise_error(code)

    def controller_lost(self) -> list[Frame]:
        """The controller is gone although no heartbeat time has passed: as a lost heartbeat.

        In lockstep the drive's time is SYNC time, which stands still when the
        controller dies; the emulated robot's wall-clock watchdog calls this
        instead (EMCY 0x8130, zero voltage, Fault), once until the next heartbeat.
        """
        if not self._running or self._hb_lost:
            return []
        self._hb_lost = True
        return self._raise_error(self.HEARTBEAT_LOST)

    def tick(self, t: float) -> list[Frame | RawFrame]:
        """Time-driven duties at t: consumer heartbeat check, heartbeat producer, SDO timeout."""
        out: list[Frame | RawFrame] = []
        self.tick_into(out, t)
        return out

    def tick_into(self, out: list[Frame | RawFrame], t: float) -> None:
        """``tick``, appending its frames to ``out``."""
        if not self._running:
            return
        timeout = self._hb_timeout
        if timeout and self._hb_seen and not self._hb_lost and t - self._hb_last > timeout:
            self._hb_lost = True
            out += self._raise_error(self.HEARTBEAT_LOST)
        if self.dictionary.transfer_open:  # an SDO transfer may time out
            out += self.dictionary.tick(t)
        period = self._hb_period  # the heartbeat: in every state but Initialising
        if t >= self._next_heartbeat - _T_EPS and period:
            out.append(self._heartbeat_frame())
            self._next_heartbeat += period
            if self._next_heartbeat <= t + _T_EPS:  # fell behind: resynchronise
                self._next_heartbeat = t + period
