"""Simulated IMU and GNSS: plant snapshots in, the sensor readings a controller receives out.

``SimulatedSensors`` turns each plant snapshot into the IMU sample and (every
10 Hz) the GNSS fix the controller would receive, seeded from one seed; the
direct loop (``run_direct(..., sensors=...)``) and the emulated robot on the bus
use the same models and noise streams, built from the scenario's [imu] and
[gnss] sections by ``SimulatedSensors.from_scenario`` (``make_sensors``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from skidbench.bench.plant.observe import O_AX, O_OMEGA, O_OMEGA_DOT, O_T
from skidbench.bench.plant.plant import PlantSnapshot
from skidbench.bench.scenario import Scenario
from skidbench.controllers.estimator import SensorSample
from skidbench.firmware_model.gnss import Gnss, GnssConfig, GnssFix
from skidbench.firmware_model.imu import Imu, ImuConfig, interval_mean_motion


class SimulatedSensors:
    """IMU (one sample per control cycle) and GNSS (when due) from plant snapshots.

    The IMU and GNSS noise streams are independent children of ``seed``
    (numpy SeedSequence.spawn), so a run is reproducible for a seed.
    ``imu_sampling``: "mean" (default) reports the mean motion over the cycle
    that ends at the sample (an IMU's averaging decimation filter; computed from
    the velocity change, so it agrees with the integrated plant exactly),
    "instant" the snapshot's instantaneous values (the plant's force balance,
    which the stiff tyre model makes noisy at low speed).
    """

    def __init__(self, imu: ImuConfig | None = None, gnss: GnssConfig | None = None,
                 seed: int = 0, com_x: float = 0.0, com_y: float = 0.0, *,
                 ideal: bool = False, imu_sampling: str = "mean") -> None:
        """Build the two sensors; ``ideal``: no noise, bias, scale error or quantisation."""
        if imu_sampling not in ("mean", "instant"):
            raise ValueError(f"imu_sampling must be 'mean' or 'instant', got {imu_sampling!r}")
        self.imu_cfg = imu if imu is not None else ImuConfig()
        self.gnss_cfg = gnss if gnss is not None else GnssConfig()
        self.imu_sampling = imu_sampling
        self._prev: tuple[float, float, float, float] | None = None  # t, vx, vy, Omega
        self.com_x, self.com_y = com_x, com_y
        self.seed = seed
        imu_ss, gnss_ss = np.random.SeedSequence(seed).spawn(2)
        self.imu = Imu(self.imu_cfg, np.random.default_rng(imu_ss), com_x, com_y, ideal=ideal)
        self.gnss = Gnss(self.gnss_cfg, np.random.default_rng(gnss_ss), ideal=ideal)

    @classmethod
    def from_scenario(cls, sc: Scenario, imu: ImuConfig | None = None,
                      gnss: GnssConfig | None = None, *, seed: int | None = None,
                      ideal: bool = False, imu_sampling: str = "mean") -> SimulatedSensors:
        """The scenario's sensors: its [imu] and [gnss] sections, seed and CoM.

        ``imu`` / ``gnss`` replace a section's configuration (experiments); the
        IMU is always sampled at the control rate.
        """
        Ts = sc.control.Ts
        imu = replace(imu if imu is not None else sc.imu.config(Ts), rate_hz=1.0 / Ts)
        gnss = gnss if gnss is not None else sc.gnss.config()
        return cls(imu, gnss, sc.seed if seed is None else seed, sc.robot.com_x,
                   sc.robot.com_y, ideal=ideal, imu_sampling=imu_sampling)

    def measure(self, snap: PlantSnapshot | Sequence[float]
                ) -> tuple[Any, Any, GnssFix | None]:
        """This cycle's IMU sample (accel, gyro) and the GNSS fix if one is due, else None.

        ``snap``: a plant snapshot, or the plant's observation list (bench.plant.observe:
        the emulated robot's every SYNC, no snapshot built).
        """
        if isinstance(snap, PlantSnapshot):
            return self.measure_motion(snap.t, snap.X, snap.Y, snap.psi, snap.vx, snap.vy,
                                       snap.Omega, snap.ax, snap.ay, snap.Omega_dot)
        return self.measure_motion(*snap[O_T:O_OMEGA + 1], *snap[O_AX:O_OMEGA_DOT + 1])

    def measure_motion(self, t: float, X: float, Y: float, psi: float, vx: float, vy: float,
                       Omega: float, ax: float, ay: float, Omega_dot: float
                       ) -> tuple[Any, Any, GnssFix | None]:
        """``measure`` of the plant's true pose, velocity (at A) and CoM acceleration at t."""
        prev, self._prev = self._prev, (t, vx, vy, Omega)
        dt = t - prev[0] if prev is not None else 0.0
        if self.imu_sampling == "mean" and prev is not None and dt > 0:
            motion = interval_mean_motion(dt, prev[1], prev[2], prev[3], vx, vy, Omega,
                                          self.com_x, self.com_y)
        else:
            motion = (ax, ay, Omega, Omega_dot)
        accel, gyro = self.imu.measure(*motion)
        if self.gnss.due(t):
            return accel, gyro, self.gnss.measure(t, X, Y, psi, vx, vy, Omega)
        self.gnss.observe(t, X, Y, psi, vx, vy, Omega)
        return accel, gyro, None

    def __call__(self, snap: PlantSnapshot, sample: SensorSample) -> SensorSample:
        """The sample with this cycle's IMU reading and, when one is due, a GNSS fix.

        Built directly rather than with dataclasses.replace (twice as fast, once
        per cycle); tests hold that every other field is carried over.
        """
        accel, gyro, fix = self.measure(snap)
        if fix is None:
            vel, pos, ok = sample.gnss_velocity, sample.gnss_position, sample.gnss_fix
        else:
            vel, pos, ok = (fix.vel_x, fix.vel_y), (fix.pos_x, fix.pos_y), fix.fix
        return SensorSample(t=sample.t, omega=sample.omega,
                            reference_velocity=sample.reference_velocity,
                            reference_pose=sample.reference_pose, imu_accel=accel,
                            imu_gyro=gyro, gnss_velocity=vel, gnss_position=pos, gnss_fix=ok)


make_sensors = SimulatedSensors.from_scenario
"""The one way the bench builds a scenario's sensors (direct loop, emulated robot, CLI)."""
