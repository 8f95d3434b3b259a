"""CANopen sensor nodes (IMU, GNSS, reference pose) as pure frame logic.

Each node is an NMT slave with a heartbeat; it publishes only while NMT
Operational. Like the drive, it gets time ``t`` and the plant's truth from the
adapter and returns ``(message name, signals)`` frames.

Each has a minimal object dictionary (``eds/sensor.eds``: device type, error
register, device name, heartbeat time, identity) behind canopen's SDO server;
0x1017 takes effect when written and is back to its power-on value after a reset.
"""

from __future__ import annotations

import math
from typing import Any

from skidbench.canbus.frame import Frame, RawFrame
from skidbench.firmware_model.dictionary import SENSOR_EDS, DeviceDictionary
from skidbench.firmware_model.gnss import GnssFix
from skidbench.firmware_model.imu import Vec3
from skidbench.firmware_model.nmt import NmtSlave, NmtState

from skidbench import dbc

DEVICE_NAMES = {dbc.IMU_NODE: "skidbench IMU", dbc.GNSS_NODE: "skidbench GNSS receiver",
                dbc.REFPOSE_NODE: "skidbench reference pose"}
"""0x1008 of each sensor node (the shared EDS names them all 'skidbench sensor node')."""
PRODUCT_CODE_BASE = 0x10
"""0x1018:2 of a sensor node: 0x10 + its node id - 10 (IMU 0x10, GNSS 0x11, pose 0x12)."""

_new_tuple = tuple.__new__
_IMU_ACCEL, _IMU_GYRO = dbc.IMU_ACCEL, dbc.IMU_GYRO
_GNSS_VELOCITY, _GNSS_POSITION = dbc.GNSS_VELOCITY, dbc.GNSS_POSITION
_REF_POSE, _REF_VELOCITY = dbc.REF_POSE, dbc.REF_VELOCITY


def _frame(name: str, signals: dict[str, float]) -> Frame:
    """``Frame(name, signals)`` without the NamedTuple's Python-level ``__new__``."""
    return _new_tuple(Frame, (name, signals, None, None))


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi) (the reference pose frame carries a wrapped heading)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class SensorNode:
    """NMT slave + heartbeat producer shared by the sensor nodes."""

    def __init__(self, node_id: int, heartbeat_period: float = 0.1) -> None:
        if not 0 <= heartbeat_period <= 65.535:
            raise ValueError(f"heartbeat_period must be in 0..65.535 s, got {heartbeat_period!r}")
        self.nmt = NmtSlave(node_id)
        self.node_id = node_id
        self.power_on_heartbeat_period = heartbeat_period
        self.heartbeat_period = heartbeat_period
        self._heartbeat = dbc.heartbeat_frame_name(node_id)
        self._next_heartbeat = 0.0
        self.dictionary = DeviceDictionary(node_id, SENSOR_EDS)
        self.dictionary.add_writer(self._on_write)
        self.sdo_request_name = dbc.sdo_request_name(node_id)
        self._reset_dictionary()

    def _reset_dictionary(self) -> None:
        d = self.dictionary
        d.reset()
        d.set(0x1008, 0, DEVICE_NAMES.get(self.node_id, "skidbench sensor node"))
        d.set(0x1018, 2, PRODUCT_CODE_BASE + self.node_id - dbc.IMU_NODE)
        d.set(0x1017, 0, round(self.power_on_heartbeat_period * 1000))
        self.heartbeat_period = self.power_on_heartbeat_period
        self._period_written = False

    def _on_write(self, index: int, subindex: int, value: Any) -> None:
        if index == 0x1017:
            self.heartbeat_period = value / 1000.0
            self._period_written = True

    def boot(self, t: float) -> list[Frame]:
        """Power-on: boot-up heartbeat, then pre-operational."""
        self.nmt.boot()
        self._reset_dictionary()
        self._next_heartbeat = t + self.heartbeat_period
        return [Frame(self._heartbeat, {"NMT_State": int(NmtState.INITIALISING)})]

    def on_sdo(self, data: bytes, t: float) -> list[RawFrame]:
        """An SDO request (8 data bytes): the server's answer (Pre-operational, Operational)."""
        if not self.nmt.sdo_allowed:
            return []
        out = self.dictionary.on_request(data, t)
        if self._period_written:
            self._period_written = False
            self._next_heartbeat = t + self.heartbeat_period
        return out

    def on_nmt(self, command: int, node: int, t: float) -> list[Frame]:
        """Apply an NMT command; a reset answers with a new boot-up."""
        res = self.nmt.handle(command, node)
        if res.boot_up:
            return self.boot(t)
        return []

    def tick(self, t: float) -> list[Frame | RawFrame]:
        """Heartbeat when due; the SDO timeout of a segmented transfer left open."""
        out: list[Frame | RawFrame] = []
        self.tick_into(out, t)
        return out

    def tick_into(self, out: list[Frame | RawFrame], t: float) -> None:
        """``tick``, appending its frames to ``out`` (an adapter collecting a SYNC's burst)."""
        if self.dictionary.transfer_open and self.nmt.sdo_allowed:
            out += self.dictionary.tick(t)
        if (t >= self._next_heartbeat - 1e-9 and self.heartbeat_period  # the rare case first
                and self.nmt.heartbeat_allowed):
            self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_period,
                                       t + 1e-9)
            out.append(Frame(self._heartbeat, {"NMT_State": int(self.nmt.state)}))


class ImuNode(SensorNode):
    """Publishes IMU_ACCEL and IMU_GYRO every SYNC: one sample of the IMU model."""

    def __init__(self, heartbeat_period: float = 0.1) -> None:
        super().__init__(dbc.IMU_NODE, heartbeat_period)

    def on_sync(self, accel: Vec3, gyro: Vec3) -> list[Frame]:
        """Frames for one sample (specific force m/s^2, rates rad/s, sensor axes)."""
        if not self.nmt.pdo_allowed:
            return []
        return [_frame(_IMU_ACCEL, {"AccelX": accel[0], "AccelY": accel[1], "AccelZ": accel[2]}),
                _frame(_IMU_GYRO, {"GyroX": gyro[0], "GyroY": gyro[1], "GyroZ": gyro[2]})]


class GnssNode(SensorNode):
    """Publishes GNSS_VELOCITY and GNSS_POSITION when the receiver has a fix to report."""

    def __init__(self, heartbeat_period: float = 0.1) -> None:
        super().__init__(dbc.GNSS_NODE, heartbeat_period)

    def on_sync(self, fix: GnssFix | None) -> list[Frame]:
        """Frames for a fix (None: nothing due this cycle); no fix is reported as status 0."""
        if fix is None or not self.nmt.pdo_allowed:
            return []
        status = 2 if fix.fix else 0
        return [_frame(_GNSS_VELOCITY, {"VelX": fix.vel_x, "VelY": fix.vel_y, "VelZ": 0.0,
                                        "FixStatus": status}),
                _frame(_GNSS_POSITION, {"PosX": fix.pos_x, "PosY": fix.pos_y,
                                        "FixStatus": status})]


class RefPoseNode(SensorNode):
    """Ground truth of A's pose and velocity (like a motion-capture system)."""

    def __init__(self, heartbeat_period: float = 0.1) -> None:
        super().__init__(dbc.REFPOSE_NODE, heartbeat_period)

    def on_sync(self, X: float, Y: float, psi: float, vx: float, vy: float,
                Omega: float) -> list[Frame]:
        if not self.nmt.pdo_allowed:
            return []
        return [_frame(_REF_POSE, {"RefX": X, "RefY": Y, "RefPsi": wrap_angle(psi)}),
                _frame(_REF_VELOCITY, {"RefVx": vx, "RefVy": vy, "RefOmega": Omega})]
