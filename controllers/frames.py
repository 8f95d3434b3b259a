"""What received frames tell the node: drive views, sensor values, one dispatch table.

Every frame passes :class:`FrameDispatch` (one dict lookup, one call): it counts
the frames (``seq`` orders an EMCY against a statusword) and hands the frame's
signals to the handler of its message name. The drives' TPDOs update their
:class:`DriveView`; the IMU, GNSS and reference frames update :class:`SensorBuffer`,
which a cycle turns into one :class:`SensorSample`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import Protocol

from skidbench.canbus import Frame
from skidbench.controllers.cia402_master import drive_state
from skidbench.controllers.estimator import SensorSample
from skidbench.dbc import GNSS_POSITION, GNSS_VELOCITY, IMU_ACCEL, IMU_GYRO, REF_POSE, REF_VELOCITY

Handler = Callable[[Mapping[str, float]], None]
"""What a received frame's signals update."""

_OMEGA = attrgetter("omega")
"""A drive view's measured wheel speed."""


@dataclass
class DriveView:
    """What the controller knows of one drive, from its frames."""

    node: int
    statusword: int = 0
    state: str = "unknown"
    omega: float = 0.0
    current: float = 0.0
    voltage: float = 0.0
    position: float = 0.0
    nmt: int | None = None
    last_heartbeat: float = -math.inf
    seen_pdo: bool = False
    status_seq: int = 0  # frame sequence number of the last TPDO1
    status_cycle: int = -1  # SYNC index of the cycle it came in
    running: bool = False  # a boot-up or heartbeat heard (since the last expected boot-up)
    boot_expected: bool = False  # BENCH_RESET sent: one boot-up is due, old heartbeats are not
    boot_seq: int = -1  # frame sequence number of its last boot-up


class FrameDispatch:
    """Per message name, the handler of a received frame (frames of no interest are counted)."""

    def __init__(self) -> None:
        self.seq = 0  # frames handled so far
        self.handlers: dict[str, Handler] = {}

    def handle(self, f: Frame) -> None:
        """Take in what a frame tells."""
        self.seq += 1
        on_frame = self.handlers.get(f.name)
        if on_frame is not None:
            on_frame(f.signals)


class _SyncIndex(Protocol):
    index: int


class _FaultFlag(Protocol):
    fault_seen: bool


def drive_pdo_handlers(d: DriveView, dispatch: FrameDispatch, sync: _SyncIndex,
                       supervisor: _FaultFlag, gear_ratio: float) -> tuple[Handler, Handler]:
    """TPDO1 (statusword, wheel speed, current) and TPDO2 (position, applied voltage) of
    drive ``d`` (closures: the handlers of eight frames a cycle, one call each)."""
    pi = math.pi

    def on_tpdo1(s: Mapping[str, float]) -> None:
        d.statusword = statusword = int(s["Statusword"])
        d.state = state = drive_state(statusword)
        if state == "Fault":
            supervisor.fault_seen = True
        d.omega = s["VelocityActual"] * 2 * pi / 60.0 / gear_ratio
        d.current = s["CurrentActual"] / 1000.0
        d.seen_pdo = True
        d.status_seq = dispatch.seq
        d.status_cycle = sync.index

    def on_tpdo2(s: Mapping[str, float]) -> None:
        d.position = s["PositionActual"]
        d.voltage = s["VoltageApplied"]

    return on_tpdo1, on_tpdo2


class SensorBuffer:
    """The latest IMU, GNSS and reference values; IMU and GNSS are used once each."""

    def __init__(self, drives: Sequence[DriveView], use_reference_velocity: bool) -> None:
        self.drives = drives  # in the order of the sample's wheel speeds
        self.use_reference_velocity = use_reference_velocity
        self.ref_pose: tuple[float, float, float] | None = None
        self.ref_vel: tuple[float, float, float] | None = None
        self.accel: tuple[float, float, float] | None = None
        self.gyro: tuple[float, float, float] | None = None
        self.gnss_vel: tuple[float, ...] | None = None
        self.gnss_pos: tuple[float, ...] | None = None
        self.gnss_fix: bool | None = None

    def handlers(self) -> dict[str, Handler]:
        """The sensor frames' handlers, per message name."""
        return {IMU_ACCEL: self._on_accel, IMU_GYRO: self._on_gyro,
                GNSS_VELOCITY: self._on_gnss_velocity, GNSS_POSITION: self._on_gnss_position,
                REF_POSE: self._on_ref_pose, REF_VELOCITY: self._on_ref_velocity}

    def _on_accel(self, s: Mapping[str, float]) -> None:
        self.accel = (s["AccelX"], s["AccelY"], s["AccelZ"])

    def _on_gyro(self, s: Mapping[str, float]) -> None:
        self.gyro = (s["GyroX"], s["GyroY"], s["GyroZ"])

    def _on_gnss_velocity(self, s: Mapping[str, float]) -> None:
        self.gnss_vel = (s["VelX"], s["VelY"])
        self.gnss_fix = int(s["FixStatus"]) != 0

    def _on_gnss_position(self, s: Mapping[str, float]) -> None:
        self.gnss_pos = (s["PosX"], s["PosY"])
        self.gnss_fix = int(s["FixStatus"]) != 0

    def _on_ref_pose(self, s: Mapping[str, float]) -> None:
        self.ref_pose = (s["RefX"], s["RefY"], s["RefPsi"])

    def _on_ref_velocity(self, s: Mapping[str, float]) -> None:
        self.ref_vel = (s["RefVx"], s["RefVy"], s["RefOmega"])

    def sample(self, t: float) -> SensorSample:
        """This cycle's measurements; the sensor frames are used once (None until new ones)."""
        sample = SensorSample(  # positional, in field order: t, omega, reference velocity, ...
            t, tuple(map(_OMEGA, self.drives)),  # type: ignore[arg-type]
            self.ref_vel if self.use_reference_velocity else None,
            self.ref_pose, self.accel, self.gyro, self.gnss_vel, self.gnss_pos,
            self.gnss_fix)
        self.accel = self.gyro = None
        self.gnss_vel = self.gnss_pos = None
        self.gnss_fix = None
        return sample
