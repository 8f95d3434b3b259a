"""Extended Kalman filter of the platform state from IMU, GNSS and drive encoders.

Runs once per control cycle inside the controller and sees only what the bus
carries (docs/ESTIMATOR.md has the derivation of every model and noise).

State (13), in {A} / {0} as docs/MODEL.md, ordered so that the bench's ±2σ bands
read cov[0:3, 0:3]:

    x = [v_x, v_y, Omega, X, Y, psi, Omega_dot, b_gz, b_ax, b_ay, k_ax, k_ay, k_gz]

* prediction: the accelerometer is the input. With f the measured specific
  force at the IMU point P = (imu_x, imu_y), b_a its bias and k_a its scale-factor
  error (f = (1 + k_a) f_true + b_a), f_true = (f - b_a)(1 - k_a) to first order and
  a_A = f_true - Omega_dot z x r_AP + Omega^2 r_AP,
  v_x' = a_Ax + Omega v_y, v_y' = a_Ay - Omega v_x, pose kinematics of A,
  Omega' = Omega_dot, Omega_dot a random walk (angular jerk white noise), biases
  random walks, scale factors random constants. Integrated with Heun's method over the cycle: with
  ``imu_sampling="mean"`` (an IMU that reports the mean over its sample period)
  this cycle's sample is held over the cycle, with "instant" the samples of the
  previous and of this cycle are the inputs at the two ends.
* updates: the gyro z = (1 + k_gz) Omega + b_gz every cycle (for "mean" samples
  Omega is the mean over the cycle, Omega - Omega_dot Ts/2); GNSS antenna velocity
  R(psi) (v + Omega z x l) and position (X, Y) + R(psi) l at 10 Hz, each behind a
  chi-square innovation gate; a zero-velocity update (v = 0, Omega = 0) while all
  four encoders read standstill, gated as well.
* latency: the filter keeps every cycle's posterior and inputs for the last
  ``gnss_latency`` seconds; a fix is applied to the posterior of the cycle it
  describes and the cycles after it are re-run (exact for a fixed latency).

The filter is filterpy's ExtendedKalmanFilter: it holds x, P, F, Q and its
prediction is the model's ``predict_x`` (Heun). Its predict and update run
through :meth:`_PlanarEKF.predict_lean` and :meth:`_PlanarEKF.update_lean`:
filterpy's equations (P = F P F' + Q; Joseph-form update) without the
bookkeeping copies filterpy makes for its own history, with the innovation
covariance the chi-square gate computed, constant H and R matrices made once,
and the 1x1 innovation inverted as a scalar. A test holds them to filterpy's
plain predict/update. The covariance is symmetrised and kept positive definite
after every step, and a non-finite result is rolled back, so the filter never
returns NaN.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.linalg.lapack import dpotrf
from skidbench.controllers.config import Geometry
from skidbench.controllers.estimator import PlatformEstimate, SensorSample
from skidbench.controllers.uncertainty import chi2_quantile

DEG = math.pi / 180.0
MICRO_G = 1e-6 * 9.80665

VX, VY, OM, PX, PY, PSI, OMD, BG, BAX, BAY, KAX, KAY, KG = range(13)
N_STATE = 13
STATE_NAMES = ("v_x", "v_y", "Omega", "X", "Y", "psi", "Omega_dot", "b_gz", "b_ax", "b_ay",
               "k_ax", "k_ay", "k_gz")


@dataclass(frozen=True)
class EkfConfig:
    """Sensor placement, noise model and filter settings (SI units; no robot geometry)."""

    Ts: float = 0.005  # s, control period (one IMU sample per cycle)
    # "mean": an IMU sample is the mean over the period ending at it (averaging
    # decimation filter); "instant": the value at the sample instant
    imu_sampling: str = "mean"
    imu_x: float = 0.0  # m, IMU mounting point in {A}
    imu_y: float = 0.0
    gnss_lever_x: float = 0.0  # m, GNSS antenna in {A}
    gnss_lever_y: float = 0.0
    gnss_latency: float = 0.0  # s, a fix describes the state this long before it arrives
    # IMU (defaults = firmware_model.imu.ImuConfig defaults)
    gyro_noise_density: float = 0.004 * DEG  # rad/s/sqrt(Hz)
    gyro_bias_max: float = 0.5 * DEG  # rad/s, prior: uniform in +-max
    gyro_bias_rw: float = 1e-5  # rad/s/sqrt(s)
    gyro_lsb: float = 0.0002  # rad/s
    accel_noise_density: float = 100.0 * MICRO_G  # m/s^2/sqrt(Hz)
    accel_bias_max: float = 0.02  # m/s^2, prior: uniform in +-max
    accel_bias_rw: float = 1e-4  # m/s^2/sqrt(s)
    accel_lsb: float = 0.0005  # m/s^2
    # m/s^2: a specific-force sample beyond this (the DBC's IMU_ACCEL range) is not a
    # reading (treated as missing: it would enter the scale-factor Jacobian)
    accel_range: float = 16.384
    gyro_range: float = 6.5536  # rad/s, likewise (IMU_GYRO's range; beyond: skipped)
    scale_factor_max: float = 0.002  # -, prior of the scale-factor states: uniform in +-max
    # GNSS (defaults = firmware_model.gnss.GnssConfig defaults)
    gnss_vel_sigma: float = 0.02  # m/s
    gnss_pos_sigma: float = 0.02  # m
    gnss_vel_lsb: float = 0.001  # m/s
    gnss_pos_lsb: float = 0.001  # m
    # process model (docs/ESTIMATOR.md derives each)
    # rad/s^2/sqrt(s): white angular jerk driving Omega_dot; the paper manoeuvre's yaw
    # acceleration steps (4 of eps_max = 2 rad/s^2 in 12.2 s) as a jump process, sqrt(nu) eps
    angular_jerk_psd: float = 1.15
    # m/s^2/sqrt(Hz): unmodelled acceleration; None: 0 for "mean" IMU samples (the
    # prediction's discretisation residual is 1e-9 m/s a step, 1e-4 of the noise),
    # 0.02 for "instant" ones (the plant's stiff contact forces alias between samples)
    accel_model_psd: float | None = None
    position_psd: float = 0.0  # m/sqrt(s): unmodelled position motion (none: exact kinematics)
    # innovation gate and stationarity
    gate_probability: float = 0.9999  # chi-square gate of GNSS and ZUPT innovations (1: off)
    gate_reset_after: int = 10  # this many rejections in a row: re-open the gate
    zupt_wheel_speed: float = 0.01  # rad/s; all |omega_i| below: standstill (0: off)
    zupt_sigma_v: float = 0.002  # m/s
    zupt_sigma_omega: float = 0.0005  # rad/s
    # initial state: robot at rest at the origin, heading along X. The ground frame {0}
    # is the start pose of A, so the pose is known; its sigmas are floors that keep P
    # positive definite, far below what the sensors resolve.
    init_vel_sigma: float = 0.01  # m/s
    init_omega_sigma: float = 0.005  # rad/s
    init_pos_sigma: float = 0.001  # m
    init_psi_sigma: float = 0.0001  # rad
    init_omega_dot_sigma: float = 0.1  # rad/s^2

    def __post_init__(self) -> None:
        """Reject a non-positive period and an impossible gate probability."""
        if not self.Ts > 0:
            raise ValueError(f"ekf Ts must be > 0, got {self.Ts!r}")
        if not 0.0 < self.gate_probability <= 1.0:
            raise ValueError(f"ekf gate_probability must be in (0, 1], got "
                             f"{self.gate_probability!r}")
        if self.imu_sampling not in ("mean", "instant"):
            raise ValueError(f"ekf imu_sampling must be 'mean' or 'instant', got "
                             f"{self.imu_sampling!r}")
        if self.gnss_latency < 0:
            raise ValueError(f"ekf gnss_latency must be >= 0, got {self.gnss_latency!r}")

    @property
    def accel_model(self) -> float:
        """The unmodelled-acceleration density in use (m/s^2/sqrt(Hz))."""
        if self.accel_model_psd is not None:
            return self.accel_model_psd
        return 0.0 if self.imu_sampling == "mean" else 0.02

    @property
    def latency_cycles(self) -> int:
        """GNSS latency rounded to whole control cycles."""
        return int(round(self.gnss_latency / self.Ts))


@dataclass
class _Cycle:
    """One control cycle as the filter saw it (for re-running after a late fix)."""

    t: float
    dt: float  # 0 for the first cycle
    u0: np.ndarray  # specific force (x, y) at the start of the step
    u1: np.ndarray  # specific force (x, y) at the end (this cycle's sample)
    u_ok: bool  # the IMU sample was valid
    gyro: float  # gyro z, NaN if none
    zupt: bool
    x: np.ndarray | None = None  # the posterior after this cycle (set when it has run)
    P: np.ndarray | None = None


class _PlanarEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear propagation of this model as ``predict_x``.

    Every step binds new ``x`` and ``P`` arrays and never writes into the old
    ones, so the estimator keeps references to past posteriors without copies.
    """

    def __init__(self, owner: EkfEstimator) -> None:
        super().__init__(dim_x=N_STATE, dim_z=2)
        self._owner = owner

    def predict_x(self, u: Any = None) -> None:
        """Heun step of the process model; ``u`` = (f_start, f_end, dt)."""
        u0, u1, dt = u
        f = self._owner._f
        x = self.x
        k1 = f(x, u0)
        k2 = f(x + dt * k1, u1)
        self.x = x + 0.5 * dt * (k1 + k2)

    def predict_lean(self, u: Any) -> None:
        """filterpy's ``predict`` (x by ``predict_x``, P = F P F' + Q) without the prior copies."""
        self.predict_x(u)
        self.P = self.F @ self.P @ self.F.T + self.Q

    def update_lean(self, z: np.ndarray, H: np.ndarray, hx: np.ndarray, R: np.ndarray,
                    PHT: np.ndarray | None = None, S: np.ndarray | None = None) -> None:
        """filterpy's ``update`` (Joseph form) for a known H and predicted measurement ``hx``.

        ``PHT`` = P H' and ``S`` = H P H' + R may come from the gate (same P);
        a 1x1 S is inverted as a scalar.
        """
        P = self.P
        if PHT is None or S is None:
            PHT = P @ H.T
            S = H @ PHT + R
        K = PHT * (1.0 / S[0, 0]) if S.shape == (1, 1) else PHT @ np.linalg.inv(S)
        self.x = self.x + K @ (z - hx)
        I_KH = self._I - K @ H
        self.P = I_KH @ P @ I_KH.T + K @ R @ K.T


class EkfEstimator:
    """The platform EKF behind the Estimator protocol (update / reset)."""

    filter_class: type[_PlanarEKF] = _PlanarEKF
    """The filterpy filter the estimator runs (a test swaps in filterpy's plain steps)."""

    def __init__(self, cfg: EkfConfig | None = None) -> None:
        """Build the filter at rest at the origin."""
        self.cfg = cfg if cfg is not None else EkfConfig()
        c = self.cfg
        self._gate2 = chi2_quantile(c.gate_probability, 2)
        self._gate3 = chi2_quantile(c.gate_probability, 3)
        self._R_vel = np.eye(2) * (c.gnss_vel_sigma ** 2 + c.gnss_vel_lsb ** 2 / 12.0)
        self._R_pos = np.eye(2) * (c.gnss_pos_sigma ** 2 + c.gnss_pos_lsb ** 2 / 12.0)
        self._R_gyro = np.array([[c.gyro_noise_density ** 2 / c.Ts + c.gyro_lsb ** 2 / 12.0]])
        self._R_zupt = np.diag([c.zupt_sigma_v ** 2, c.zupt_sigma_v ** 2,
                                c.zupt_sigma_omega ** 2])
        self._H_zupt = np.zeros((3, N_STATE))
        self._H_zupt[0, VX] = self._H_zupt[1, VY] = self._H_zupt[2, OM] = 1.0
        self._z_zupt = np.zeros((3, 1))
        self._eye = np.eye(N_STATE)
        self._Q_base: dict[float, np.ndarray] = {}  # the parts of Q that depend on dt only
        self._q_a = (c.accel_noise_density ** 2 + c.accel_model ** 2
                     + c.accel_lsb ** 2 / 12.0 * c.Ts)
        self._gyro_lever = 0.5 if c.imu_sampling == "mean" else 0.0  # of dt: mean-rate model
        self.reset()

    # ------------------------------------------------------------------ protocol
    def reset(self, x0: Sequence[float] | None = None, P0: np.ndarray | None = None) -> None:
        """Robot at rest at the origin, biases unknown within their priors; counters zeroed.

        ``x0`` / ``P0`` (optional) start the filter elsewhere (tests, a restart).
        """
        c = self.cfg
        self.kf = self.filter_class(self)
        self.kf.x = np.zeros((N_STATE, 1))
        sd = np.zeros(N_STATE)
        sd[[VX, VY]] = c.init_vel_sigma
        sd[OM] = c.init_omega_sigma
        sd[[PX, PY]] = c.init_pos_sigma
        sd[PSI] = c.init_psi_sigma
        sd[OMD] = c.init_omega_dot_sigma
        sd[BG] = c.gyro_bias_max / math.sqrt(3.0)
        sd[[BAX, BAY]] = c.accel_bias_max / math.sqrt(3.0)
        sd[[KAX, KAY, KG]] = c.scale_factor_max / math.sqrt(3.0)
        self.kf.P = np.diag(np.maximum(sd, 1e-9) ** 2)
        if x0 is not None:
            self.kf.x = np.asarray(x0, dtype=float).reshape(N_STATE, 1).copy()
        if P0 is not None:
            self.kf.P = 0.5 * (np.asarray(P0, dtype=float) + np.asarray(P0, dtype=float).T)
        self._replaying = False
        self._hist: deque[_Cycle] = deque(maxlen=c.latency_cycles + 2)
        self._last_u = np.zeros(2)
        self._t: float | None = None
        self._good = (self.kf.x.copy(), self.kf.P.copy())
        self._consec = {"vel": 0, "pos": 0}
        self.rejected_by = {"vel": 0, "pos": 0}  # GNSS rejections per measurement
        self.predictions = 0
        self.gyro_updates = 0
        self.zupt_updates = 0
        self.zupt_rejected = 0
        self.gnss_updates = 0
        self.gnss_rejected = 0
        self.gnss_forced = 0
        self.gnss_nofix = 0
        self.replays = 0
        self.imu_missing = 0
        self.resets = 0
        self.last_nis: dict[str, float] = {}

    def update(self, sample: SensorSample) -> PlatformEstimate:
        """Fold in one control cycle: predict with the IMU, update with gyro, ZUPT, GNSS."""
        c = self.cfg
        t = float(sample.t)
        u1, u_ok = self._accel(sample.imu_accel)
        gyro = _finite_component(sample.imu_gyro, 2)
        if not abs(gyro) <= c.gyro_range:
            gyro = math.nan
        if self._t is None:
            dt = 0.0
        else:
            dt = t - self._t
            if not (math.isfinite(dt) and 0.0 < dt <= 20.0 * c.Ts):
                dt = c.Ts
        self._t = t
        u0 = self._last_u.copy() if c.imu_sampling == "instant" else u1.copy()
        cyc = _Cycle(t=t, dt=dt, u0=u0, u1=u1, u_ok=u_ok, gyro=gyro,
                     zupt=self._standstill(sample.omega))
        self._last_u = u1
        self._run_cycle(cyc)
        if dt > 0:
            self.predictions += 1
        self._hist.append(cyc)
        if sample.gnss_fix is not None:
            self._gnss(sample)
        return self.estimate()

    # ------------------------------------------------------------------ outputs
    @property
    def x(self) -> np.ndarray:
        """Current state vector (copy, shape (N_STATE,))."""
        return self.kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """Current state covariance (copy, N_STATE x N_STATE)."""
        return self.kf.P.copy()

    def estimate(self) -> PlatformEstimate:
        """The current estimate with the full covariance (ordered as STATE_NAMES)."""
        x = self.kf.x[:, 0]
        return PlatformEstimate(v_x=float(x[VX]), v_y=float(x[VY]), Omega=float(x[OM]),
                                X=float(x[PX]), Y=float(x[PY]), psi=float(x[PSI]),
                                cov=self.kf.P.copy())

    def slip(self, omega: Sequence[float], geometry: Geometry
             ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Longitudinal slip velocities s_ix = v_ix - r omega_i (m/s) and their 1-sigma.

        The encoder speeds are taken as exact: only v_x and Omega carry uncertainty.
        """
        x, P = self.kf.x[:, 0], self.kf.P
        s, sd = [], []
        for yi, wi in zip(geometry.wheel_y, omega, strict=True):
            s.append(float(x[VX] - x[OM] * yi - geometry.r * wi))
            var = P[VX, VX] - 2.0 * yi * P[VX, OM] + yi * yi * P[OM, OM]
            sd.append(math.sqrt(max(float(var), 0.0)))
        return tuple(s), tuple(sd)

    def nees(self, truth_state: Sequence[float | None], indices: Sequence[int] | None = None
             ) -> float:
        """Normalised estimation error squared against the true state.

        ``truth_state`` is in state order starting at v_x (it may be shorter than
        the state); entries that are None or NaN are left out. With ``indices``,
        ``truth_state[k]`` is the truth of state ``indices[k]``. The heading error is
        wrapped to (-pi, pi].
        """
        idx = list(range(len(truth_state))) if indices is None else list(indices)
        sel, err = [], []
        x = self.kf.x[:, 0]
        for i, tv in zip(idx, truth_state, strict=True):
            if tv is None or not math.isfinite(float(tv)):
                continue
            e = float(x[i]) - float(tv)
            if i == PSI:
                e = _wrap(e)
            sel.append(i)
            err.append(e)
        if not sel:
            return math.nan
        e = np.asarray(err)
        Ps = self.kf.P[np.ix_(sel, sel)]
        return float(e @ np.linalg.solve(Ps, e))

    @staticmethod
    def nees_bound(dof: int, probability: float = 0.95) -> float:
        """Upper chi-square bound of a single-run NEES with ``dof`` degrees of freedom."""
        return chi2_quantile(probability, dof)

    def counters(self) -> dict[str, int]:
        """All event counters."""
        return {k: getattr(self, k) for k in (
            "predictions", "gyro_updates", "zupt_updates", "zupt_rejected", "gnss_updates",
            "gnss_rejected", "gnss_forced", "gnss_nofix", "replays",
            "imu_missing", "resets")}

    # ------------------------------------------------------------------ process model
    def _f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time state derivative for the specific force ``u`` = (f_x, f_y)."""
        c = self.cfg
        vx, vy, om, _, _, psi, omd, _, bax, bay, kax, kay, _ = x[:, 0].tolist()  # state order
        fx, fy = u.tolist()
        px, py = c.imu_x, c.imu_y
        ax = (fx - bax) * (1.0 - kax) + omd * py + om * om * px
        ay = (fy - bay) * (1.0 - kay) - omd * px + om * om * py
        cs, sn = math.cos(psi), math.sin(psi)
        d = [ax + om * vy, ay - om * vx, omd, vx * cs - vy * sn, vx * sn + vy * cs, om,
             0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # in state order
        return np.array(d).reshape(N_STATE, 1)

    def _A(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Jacobian of ``_f`` with respect to the state, for the specific force ``u``."""
        c = self.cfg
        vx, vy, om, _, _, psi, _, _, bax, bay, kax, kay, _ = x[:, 0].tolist()  # state order
        fx, fy = u.tolist()
        px, py = c.imu_x, c.imu_y
        cs, sn = math.cos(psi), math.sin(psi)
        A = np.zeros((N_STATE, N_STATE))
        A[VX, VY] = om
        A[VX, OM] = vy + 2.0 * om * px
        A[VX, OMD] = py
        A[VX, BAX] = -(1.0 - kax)
        A[VX, KAX] = -(fx - bax)
        A[VY, VX] = -om
        A[VY, OM] = -vx + 2.0 * om * py
        A[VY, OMD] = -px
        A[VY, BAY] = -(1.0 - kay)
        A[VY, KAY] = -(fy - bay)
        A[OM, OMD] = 1.0
        A[PX, VX], A[PX, VY], A[PX, PSI] = cs, -sn, -vx * sn - vy * cs
        A[PY, VX], A[PY, VY], A[PY, PSI] = sn, cs, vx * cs - vy * sn
        A[PSI, OM] = 1.0
        return A

    def _Q(self, dt: float, u_ok: bool) -> np.ndarray:
        """Discrete process noise of one step of length ``dt``."""
        base = self._Q_base.get(dt)
        if base is None:
            base = self._Q_base[dt] = self._Q_of_dt(dt)
        if u_ok:
            return base
        Q = base.copy()  # no IMU sample: the held input may be off by a few m/s^2
        Q[VX, VX] += 1.0 * dt * dt
        Q[VY, VY] += 1.0 * dt * dt
        return Q

    def _Q_of_dt(self, dt: float) -> np.ndarray:
        """Q of a step with a valid IMU sample: it depends on the step length only.

        White specific-force noise (the sensor's density, its quantisation as white noise
        of variance LSB^2/12 a sample, the model's residual), angular jerk, position
        floor and bias random walks; the scale factors are constants (no noise).
        """
        c = self.cfg
        Q = np.zeros((N_STATE, N_STATE))
        qj = c.angular_jerk_psd ** 2
        Q[OM, OM] = qj * dt ** 3 / 3.0
        Q[OM, OMD] = Q[OMD, OM] = qj * dt ** 2 / 2.0
        Q[OMD, OMD] = qj * dt
        Q[VX, VX] = Q[VY, VY] = self._q_a * dt
        Q[PX, PX] = Q[PY, PY] = c.position_psd ** 2 * dt
        Q[BG, BG] = c.gyro_bias_rw ** 2 * dt
        Q[BAX, BAX] = Q[BAY, BAY] = c.accel_bias_rw ** 2 * dt
        if len(self._Q_base) > 64:  # irregular steps: do not grow without bound
            self._Q_base.clear()
        return Q

    def _predict(self, cyc: _Cycle) -> None:
        dt = cyc.dt
        kf = self.kf
        u_mid = 0.5 * (cyc.u0 + cyc.u1)
        Adt = self._A(kf.x, u_mid) * dt
        kf.F = self._eye + Adt + 0.5 * Adt @ Adt
        kf.Q = self._Q(dt, cyc.u_ok)
        kf.predict_lean((cyc.u0, cyc.u1, dt))

    # ------------------------------------------------------------------ one cycle
    def _run_cycle(self, cyc: _Cycle) -> None:
        """Predict (if dt > 0), gyro and ZUPT updates; store the posterior in ``cyc``."""
        if cyc.dt > 0:
            self._predict(cyc)
            self._condition()
        if math.isfinite(cyc.gyro):
            self._update_gyro(cyc.gyro, cyc.dt)
        if cyc.zupt:
            self._update_zupt()
        self._condition()
        cyc.x, cyc.P = self.kf.x, self.kf.P  # never changed in place: references suffice

    def _update_gyro(self, z: float, dt: float) -> None:
        """Gyro z = (1 + k_gz) Omega_s + b_gz, Omega_s the rate at the sample (instant) or
        its mean over the cycle, Omega - Omega_dot dt/2."""
        x = self.kf.x
        c = self._gyro_lever * dt
        gain = 1.0 + float(x[KG, 0])
        rate = float(x[OM, 0]) - c * float(x[OMD, 0])
        H = np.zeros((1, N_STATE))
        H[0, OM] = gain
        H[0, OMD] = -c * gain
        H[0, BG] = 1.0
        H[0, KG] = rate
        hx = np.array([[gain * rate + float(x[BG, 0])]])
        self.kf.update_lean(np.array([[z]]), H, hx, self._R_gyro)
        self.gyro_updates += not self._replaying

    def _update_zupt(self) -> None:
        H, z, R = self._H_zupt, self._z_zupt, self._R_zupt
        h = H @ self.kf.x
        PHT, S, ok = self._gate(z, h, H, R, self._gate3, "zupt")
        if not ok:
            self.zupt_rejected += not self._replaying
            return
        self.kf.update_lean(z, H, h, R, PHT, S)
        self.zupt_updates += not self._replaying

    def _standstill(self, omega: Sequence[float] | None) -> bool:
        lim = self.cfg.zupt_wheel_speed
        if lim <= 0 or omega is None or len(omega) != 4:
            return False
        return all(math.isfinite(w) and abs(w) < lim for w in omega)

    def _accel(self, a: Sequence[float] | None) -> tuple[np.ndarray, bool]:
        lim = self.cfg.accel_range
        if a is not None and len(a) >= 2 and abs(a[0]) <= lim and abs(a[1]) <= lim:
            return np.array([float(a[0]), float(a[1])]), True  # NaN fails the comparison
        self.imu_missing += 1
        return self._last_u.copy(), False

    # ------------------------------------------------------------------ GNSS
    def _gnss(self, sample: SensorSample) -> None:
        vel, pos = sample.gnss_velocity, sample.gnss_position
        if not sample.gnss_fix:
            self.gnss_nofix += 1
            return
        zv = _vec2(vel)
        zp = _vec2(pos)
        if zv is None and zp is None:
            self.gnss_nofix += 1
            return
        d = self.cfg.latency_cycles
        hist = self._hist
        j = max(len(hist) - 1 - d, 0)  # before the first cycle: apply at the first
        saved = (self.kf.x, self.kf.P)
        cyc = hist[j]
        if j != len(hist) - 1:
            self.kf.x, self.kf.P = cyc.x, cyc.P
        changed = False
        if zv is not None:
            changed |= self._update_gnss_vel(zv)
        if zp is not None:
            changed |= self._update_gnss_pos(zp)
        self._condition()
        if not changed:
            self.kf.x, self.kf.P = saved
            return
        cyc.x, cyc.P = self.kf.x, self.kf.P
        self._replaying = True
        try:
            for m in range(j + 1, len(hist)):
                self._run_cycle(hist[m])
                self.replays += 1
        finally:
            self._replaying = False

    def _update_gnss_vel(self, z: np.ndarray) -> bool:
        c = self.cfg
        lx, ly = c.gnss_lever_x, c.gnss_lever_y

        def hx(x: np.ndarray) -> np.ndarray:
            vx, vy, om, psi = x[VX, 0], x[VY, 0], x[OM, 0], x[PSI, 0]
            ux, uy = vx - om * ly, vy + om * lx
            cs, sn = math.cos(psi), math.sin(psi)
            return np.array([[cs * ux - sn * uy], [sn * ux + cs * uy]])

        def jac(x: np.ndarray) -> np.ndarray:
            vx, vy, om, psi = x[VX, 0], x[VY, 0], x[OM, 0], x[PSI, 0]
            ux, uy = vx - om * ly, vy + om * lx
            cs, sn = math.cos(psi), math.sin(psi)
            H = np.zeros((2, N_STATE))
            H[0, VX], H[0, VY], H[0, OM] = cs, -sn, -cs * ly - sn * lx
            H[0, PSI] = -sn * ux - cs * uy
            H[1, VX], H[1, VY], H[1, OM] = sn, cs, -sn * ly + cs * lx
            H[1, PSI] = cs * ux - sn * uy
            return H

        return self._gated_update("vel", z, hx, jac, self._R_vel, (VX, VY))

    def _update_gnss_pos(self, z: np.ndarray) -> bool:
        c = self.cfg
        lx, ly = c.gnss_lever_x, c.gnss_lever_y

        def hx(x: np.ndarray) -> np.ndarray:
            cs, sn = math.cos(x[PSI, 0]), math.sin(x[PSI, 0])
            return np.array([[x[PX, 0] + cs * lx - sn * ly], [x[PY, 0] + sn * lx + cs * ly]])

        def jac(x: np.ndarray) -> np.ndarray:
            cs, sn = math.cos(x[PSI, 0]), math.sin(x[PSI, 0])
            H = np.zeros((2, N_STATE))
            H[0, PX] = H[1, PY] = 1.0
            H[0, PSI] = -sn * lx - cs * ly
            H[1, PSI] = cs * lx - sn * ly
            return H

        return self._gated_update("pos", z, hx, jac, self._R_pos, (PX, PY))

    def _gated_update(self, kind: str, z: np.ndarray, hx, jac, R: np.ndarray,
                      inflate: tuple[int, int]) -> bool:
        """Chi-square gate, then filterpy's update; re-open after many rejections."""
        H = jac(self.kf.x)
        h = hx(self.kf.x)
        PHT, S, ok = self._gate(z, h, H, R, self._gate2, kind)
        if not ok:
            self._consec[kind] += 1
            if self._consec[kind] < self.cfg.gate_reset_after:
                self.gnss_rejected += 1
                self.rejected_by[kind] += 1
                return False
            # the filter, not the receiver, is probably wrong: widen and accept
            y = (z - h)[:, 0]
            P = self.kf.P.copy()
            for i, yi in zip(inflate, y, strict=True):
                P[i, i] += float(yi * yi)
            self.kf.P = P
            PHT = S = None  # P changed: the update recomputes them
            self.gnss_forced += 1
        self._consec[kind] = 0
        self.kf.update_lean(z, H, h, R, PHT, S)
        self.gnss_updates += 1
        return True

    def _gate(self, z: np.ndarray, h: np.ndarray, H: np.ndarray, R: np.ndarray,
              threshold: float, kind: str) -> tuple[np.ndarray, np.ndarray, bool]:
        """Chi-square test of the innovation; returns P H', S = H P H' + R and the verdict."""
        y = z - h
        PHT = self.kf.P @ H.T
        S = H @ PHT + R
        try:
            d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
        except np.linalg.LinAlgError:
            return PHT, S, False
        self.last_nis[kind] = d2
        return PHT, S, math.isfinite(d2) and d2 <= threshold

    # ------------------------------------------------------------------ numerics
    def _condition(self) -> None:
        """Symmetrise P, keep it positive definite; roll back a non-finite state.

        A rollback returns to the last good state with its P inflated, and that good
        state stays the one to return to: rollbacks in a row do not compound the
        inflation (which would overflow P).
        """
        kf = self.kf
        if not (np.isfinite(kf.x).all() and np.isfinite(kf.P).all()):
            x, P = self._good
            kf.x, kf.P = x.copy(), P * 4.0 + np.eye(N_STATE) * 1e-6
            self.resets += 1
            self.kf.P = 0.5 * (kf.P + kf.P.T)
            return
        P = 0.5 * (kf.P + kf.P.T)
        if dpotrf(P, lower=1, clean=0)[1] != 0:  # not positive definite (Cholesky fails)
            w, V = np.linalg.eigh(P)
            floor = max(1e-12, 1e-12 * float(np.max(np.abs(w))))
            P = (V * np.maximum(w, floor)) @ V.T
            P = 0.5 * (P + P.T)
        kf.P = P
        self._good = (kf.x, P)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _finite_component(v: Sequence[float] | None, i: int) -> float:
    if v is None or len(v) <= i:
        return math.nan
    x = float(v[i])
    return x if math.isfinite(x) else math.nan


def _vec2(v: Sequence[float] | None) -> np.ndarray | None:
    if v is None or len(v) < 2:
        return None
    a, b = float(v[0]), float(v[1])
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    return np.array([[a], [b]])
