"""IMU firmware model: specific force and angular rate at the sensor's mounting point.

The plant gives the inertial acceleration of the centre of mass C (in {A} axes),
the yaw rate and the yaw acceleration; the IMU sits at a point P of the rigid
platform (default: point A). Horizontal ground, no roll or pitch (docs/MODEL.md), so
the true angular rate is (0, 0, Omega) and the true specific force is the
horizontal acceleration of P plus +g along z (an accelerometer at rest reads +g
up).

Error model, per axis and per sample (one sample per ``measure`` call, at
``rate_hz``):

    y = (1 + k) * y_true + b + w,  then quantised to the LSB

* k: constant scale-factor error, uniform in +-scale_factor_max (drawn once);
* b: bias, uniform in +-bias_max at power-up, then a random walk
  b += bias_rw * sqrt(1/rate) * N(0, 1) every sample;
* w: white noise, sigma = noise_density * sqrt(rate) (a white noise of
  one-sided density N sampled at rate f has variance N^2 f);
* quantisation: rounding to gyro_lsb / accel_lsb (defaults: the DBC's LSBs).

``measure`` takes the motion the sensor is to report: the instantaneous values
or, as a MEMS IMU with an averaging decimation filter
reports, the mean over its sample period (``interval_mean_motion``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEG = math.pi / 180.0
G_STANDARD = 9.80665  # m/s^2, for ug -> m/s^2
MICRO_G = 1e-6 * G_STANDARD

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ImuConfig:
    """IMU mounting point in {A} and error parameters (SI units)."""

    mount_x: float = 0.0  # m, sensor position in {A} (default: point A)
    mount_y: float = 0.0
    mount_z: float = 0.0  # m; no effect without roll/pitch, kept for the record
    rate_hz: float = 200.0  # samples per second (= the control rate by default)
    gyro_noise_density: float = 0.004 * DEG  # rad/s/sqrt(Hz)  (0.004 deg/s/sqrt(Hz))
    gyro_bias_max: float = 0.5 * DEG  # rad/s, power-up bias drawn in +-max
    # rad/s/sqrt(s): rate random walk ~ 120 deg/h/sqrt(h), a consumer/industrial MEMS
    # figure; conservative next to the bias instability of a 0.004 deg/s/sqrt(Hz) part.
    gyro_bias_rw: float = 1e-5
    accel_noise_density: float = 100.0 * MICRO_G  # m/s^2/sqrt(Hz)  (100 ug/sqrt(Hz))
    accel_bias_max: float = 0.02  # m/s^2, power-up bias drawn in +-max
    # m/s^2/sqrt(s): acceleration random walk, ~0.006 m/s^2 drift per hour, MEMS class.
    accel_bias_rw: float = 1e-4
    scale_factor_max: float = 0.002  # -, |k| <= 0.2 % per axis
    gyro_lsb: float = 0.0002  # rad/s, DBC IMU_GYRO scaling
    accel_lsb: float = 0.0005  # m/s^2, DBC IMU_ACCEL scaling

    def __post_init__(self) -> None:
        """Reject non-positive rates and negative error magnitudes."""
        if not self.rate_hz > 0:
            raise ValueError(f"imu rate_hz must be > 0, got {self.rate_hz!r}")
        for name in ("gyro_noise_density", "gyro_bias_max", "gyro_bias_rw",
                     "accel_noise_density", "accel_bias_max", "accel_bias_rw",
                     "scale_factor_max", "gyro_lsb", "accel_lsb"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"imu {name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def gyro_sigma(self) -> float:
        """White-noise sigma of one gyro sample (rad/s)."""
        return self.gyro_noise_density * math.sqrt(self.rate_hz)

    @property
    def accel_sigma(self) -> float:
        """White-noise sigma of one accelerometer sample (m/s^2)."""
        return self.accel_noise_density * math.sqrt(self.rate_hz)


def specific_force_at(mount_x: float, mount_y: float, com_x: float, com_y: float,
                      a_Cx: float, a_Cy: float, Omega: float, Omega_dot: float,
                      g: float = 9.81) -> Vec3:
    """Specific force at P = (mount_x, mount_y) in {A} axes, from the CoM acceleration.

    Rigid body in the plane: a_P = a_C + Omega_dot z x r_CP - Omega^2 r_CP with
    r_CP = P - C; the z component is +g (gravity seen by an accelerometer).
    """
    rx, ry = mount_x - com_x, mount_y - com_y
    w2 = Omega * Omega
    return (a_Cx - Omega_dot * ry - w2 * rx, a_Cy + Omega_dot * rx - w2 * ry, g)


def interval_mean_motion(dt: float, vx0: float, vy0: float, Omega0: float, vx1: float,
                         vy1: float, Omega1: float, com_x: float, com_y: float
                         ) -> tuple[float, float, float, float]:
    """Mean (a_Cx, a_Cy, Omega, Omega_dot) over a sample period, from the velocities at A.

    What an IMU with a boxcar averaging/decimation filter sees: the mean inertial
    acceleration of C in {A} axes, a_C = dv_C/dt + Omega z x v_C, from the
    velocity change over ``dt`` (second-order accurate), and the mean yaw rate
    and yaw acceleration. Feed the result to ``Imu.measure``. Unlike the
    instantaneous force balance of a stiff plant, it is exactly consistent with
    the integrated motion.
    """
    vcx0, vcy0 = vx0 - Omega0 * com_y, vy0 + Omega0 * com_x
    vcx1, vcy1 = vx1 - Omega1 * com_y, vy1 + Omega1 * com_x
    om = 0.5 * (Omega0 + Omega1)
    ax = (vcx1 - vcx0) / dt - om * 0.5 * (vcy0 + vcy1)
    ay = (vcy1 - vcy0) / dt + om * 0.5 * (vcx0 + vcx1)
    return ax, ay, om, (Omega1 - Omega0) / dt


NOISE_BLOCK = 256
"""Samples of white noise and bias steps drawn from the generator in one call (12 each)."""


def quantise(v: float, lsb: float) -> float:
    """``v`` rounded to a multiple of ``lsb`` (half to even, the sign of zero kept); lsb 0: v.

    Exactly numpy's ``np.round(v / lsb) * lsb`` (rint), on a plain float.
    """
    if not lsb > 0:
        return v
    q = v / lsb
    if q - q != 0:  # inf or NaN: nothing to round
        return q * lsb
    return math.copysign(round(q), q) * lsb


class Imu:
    """One IMU: call ``measure`` once per sample period (1/rate_hz).

    The generator is the IMU's own: it draws the power-up errors, then the
    noise of NOISE_BLOCK samples at a time (``standard_normal((NOISE_BLOCK, 12))``
    gives the very numbers, in the same order, that one ``standard_normal(12)``
    per sample would; ``tests/test_imu_gnss.py`` holds it). Per sample the
    arithmetic is on plain floats, the numbers numpy's float64 vector
    arithmetic gives.
    """

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator | None,
                 com_x: float = 0.0, com_y: float = 0.0, *, ideal: bool = False,
                 g: float = 9.81) -> None:
        """Draw the power-up biases and scale factors (none when ``ideal``)."""
        self.cfg = cfg
        self.ideal = ideal
        self.com_x, self.com_y, self.g = com_x, com_y, g
        if rng is None:
            if not ideal:
                raise ValueError("a non-ideal Imu needs a numpy Generator")
            rng = np.random.default_rng(0)
        self.rng = rng
        zero: Vec3 = (0.0, 0.0, 0.0)
        if ideal:
            self._accel_bias, self._gyro_bias = zero, zero
            self._accel_scale, self._gyro_scale = zero, zero
        else:
            def draw(limit: float) -> Vec3:
                x, y, z = rng.uniform(-limit, limit, 3).tolist()
                return (x, y, z)

            self._accel_bias = draw(cfg.accel_bias_max)
            self._gyro_bias = draw(cfg.gyro_bias_max)
            self._accel_scale = draw(cfg.scale_factor_max)
            self._gyro_scale = draw(cfg.scale_factor_max)
        self._accel_gain = tuple(1.0 + k for k in self._accel_scale)
        self._gyro_gain = tuple(1.0 + k for k in self._gyro_scale)
        step = math.sqrt(1.0 / cfg.rate_hz)
        self._accel_walk = cfg.accel_bias_rw * step
        self._gyro_walk = cfg.gyro_bias_rw * step
        self._accel_sigma = cfg.accel_sigma
        self._gyro_sigma = cfg.gyro_sigma
        self._noise: list[list[float]] = []  # drawn, not yet used (last = next)
        self.samples = 0

    @property
    def accel_bias(self) -> np.ndarray:
        """Accelerometer bias now, xyz (m/s^2)."""
        return np.array(self._accel_bias)

    @property
    def gyro_bias(self) -> np.ndarray:
        """Gyro bias now, xyz (rad/s)."""
        return np.array(self._gyro_bias)

    @property
    def accel_scale(self) -> np.ndarray:
        """Accelerometer scale-factor errors k, xyz."""
        return np.array(self._accel_scale)

    @property
    def gyro_scale(self) -> np.ndarray:
        """Gyro scale-factor errors k, xyz."""
        return np.array(self._gyro_scale)

    def _next_noise(self) -> list[float]:
        """The 12 standard normals of one sample: white noise (accel, gyro), bias steps."""
        if not self._noise:
            block = self.rng.standard_normal((NOISE_BLOCK, 12)).tolist()
            block.reverse()
            self._noise = block
        return self._noise.pop()

    def true_values(self, ax: float, ay: float, Omega: float, Omega_dot: float
                    ) -> tuple[Vec3, Vec3]:
        """Error-free specific force and angular rate at the mounting point."""
        c = self.cfg
        f = specific_force_at(c.mount_x, c.mount_y, self.com_x, self.com_y, ax, ay, Omega,
                              Omega_dot, self.g)
        return f, (0.0, 0.0, float(Omega))

    def measure(self, ax: float, ay: float, Omega: float, Omega_dot: float
                ) -> tuple[Vec3, Vec3]:
        """One sample: (specific force xyz in m/s^2, angular rate xyz in rad/s), sensor axes.

        ``ax, ay``: inertial acceleration of C in {A} axes; ``Omega``, ``Omega_dot``:
        yaw rate and yaw acceleration of the platform.
        """
        f_true, w_true = self.true_values(ax, ay, Omega, Omega_dot)
        self.samples += 1
        if self.ideal:
            return f_true, w_true
        n = self._next_noise()
        cfg = self.cfg
        accel = _sensed(f_true, self._accel_gain, self._accel_bias, self._accel_sigma, n, 0,
                        cfg.accel_lsb)
        gyro = _sensed(w_true, self._gyro_gain, self._gyro_bias, self._gyro_sigma, n, 3,
                       cfg.gyro_lsb)
        self._accel_bias = _walk(self._accel_bias, self._accel_walk, n, 6)
        self._gyro_bias = _walk(self._gyro_bias, self._gyro_walk, n, 9)
        return accel, gyro


def _sensed(true: Vec3, gain: tuple[float, ...], bias: Vec3, sigma: float,
            noise: list[float], i: int, lsb: float) -> Vec3:
    """(1 + k) y + b + sigma w per axis (w: ``noise[i:i + 3]``), quantised to the LSB."""
    return (quantise(gain[0] * true[0] + bias[0] + sigma * noise[i], lsb),
            quantise(gain[1] * true[1] + bias[1] + sigma * noise[i + 1], lsb),
            quantise(gain[2] * true[2] + bias[2] + sigma * noise[i + 2], lsb))


def _walk(bias: Vec3, step: float, noise: list[float], i: int) -> Vec3:
    """One random-walk step of the three biases (steps: ``noise[i:i + 3]``)."""
    return (bias[0] + step * noise[i], bias[1] + step * noise[i + 1],
            bias[2] + step * noise[i + 2])
