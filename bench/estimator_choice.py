"""Choosing the estimator (ideal or EKF) for a scenario.

The EKF is built from the scenario's sensor sections, so its noise model is the
one the emulated sensors have; the ideal estimator reads the true platform
velocity (the direct loop's truth, or the reference velocity frame on the bus).
The EKF module is imported when an EKF is asked for: filterpy and scipy.stats
take most of a second to import, which a plant-only or ideal run need not pay.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

from skidbench.bench.scenario import Scenario
from skidbench.controllers.estimator import Estimator, IdealEstimator
from skidbench.firmware_model.gnss import GnssConfig
from skidbench.firmware_model.imu import ImuConfig

if TYPE_CHECKING:
    from skidbench.controllers.ekf import EkfConfig

ESTIMATORS = ("ekf", "ideal")
DEFAULT_ESTIMATOR = "ekf"


def make_estimator(scenario: Scenario, kind: str = DEFAULT_ESTIMATOR) -> Estimator:
    """A fresh estimator of ``kind`` ('ekf' or 'ideal') for the scenario."""
    if kind == "ideal":
        return IdealEstimator()
    if kind == "ekf":
        from skidbench.controllers.ekf import (
            EkfEstimator,  # filterpy and scipy.stats: 0.7 s to import
        )

        Ts = scenario.control.Ts
        return EkfEstimator(ekf_config_for(scenario.imu.config(Ts), scenario.gnss.config(), Ts))
    raise ValueError(f"unknown estimator {kind!r} (choose {' or '.join(ESTIMATORS)})")


def ekf_config_for(i: ImuConfig, g: GnssConfig, Ts: float, imu_sampling: str = "mean",
                   **changes: Any) -> EkfConfig:
    """An EkfConfig whose placement and noise model match these sensor configurations."""
    from skidbench.controllers.ekf import EkfConfig

    cfg = EkfConfig(
        Ts=Ts, imu_x=i.mount_x, imu_y=i.mount_y, gnss_lever_x=g.lever_x,
        gnss_lever_y=g.lever_y, gnss_latency=g.latency,
        gyro_noise_density=i.gyro_noise_density, gyro_bias_max=i.gyro_bias_max,
        gyro_bias_rw=i.gyro_bias_rw, gyro_lsb=i.gyro_lsb,
        accel_noise_density=i.accel_noise_density, accel_bias_max=i.accel_bias_max,
        accel_bias_rw=i.accel_bias_rw, accel_lsb=i.accel_lsb,
        scale_factor_max=i.scale_factor_max, gnss_vel_sigma=g.vel_sigma,
        gnss_pos_sigma=g.pos_sigma, gnss_vel_lsb=g.vel_lsb, gnss_pos_lsb=g.pos_lsb,
        imu_sampling=imu_sampling)
    return replace(cfg, **changes)
