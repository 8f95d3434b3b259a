"""Desired motion of paper section 5.2: straight L1, arc of radius R_t, straight L2.

The linear velocity is a trapezoid (accelerate at a_max, cruise at v_d, brake at
a_max) whose path length is L1 + |R_t|*phi + L2. The turning rate ramps at eps_max
to Omega_t = v_d/R_t, holds and ramps back so that the heading changes by phi; the
turn is centred on the nominal arc, i.e. each ramp is symmetric about the time the
path length crosses an arc end. v, Omega, their derivatives, the heading and the
path length are piecewise analytic (exact at any t); X, Y are integrated once on a
fine grid that contains every phase boundary, with Gauss-Legendre quadrature, and
completed exactly from the nearest grid node for any query time.
"""

from __future__ import annotations

import bisect
import functools
import itertools
import math
from typing import NamedTuple

import numpy as np
from skidbench.controllers.config import MotionSpec

_GRID_STEP = 1e-3  # s, pose precomputation grid (upper bound of a grid interval)
MAX_DURATION = 600.0
"""Longest desired motion (s): its 1 ms pose grid then stays under about 50 MB."""
_REL_TOL = 1e-12  # tolerance of the feasibility comparisons (float rounding)
SAMPLE_MEMO_SIZE = 50_000
"""Samples a trajectory keeps (about 20 MB at most): every cycle of a 250 s run at 5 ms."""

# 5-point Gauss-Legendre rule on [0, 1]: exact for polynomials of degree 9.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


class TrajectoryError(ValueError):
    """The motion spec cannot be realised with the given limits."""


class DesiredSample(NamedTuple):
    """Desired motion of point A at time t (body velocities, ground-frame pose)."""

    t: float
    v_x: float  # m/s
    Omega: float  # rad/s
    a_x: float  # dv_x/dt, m/s^2
    eps: float  # dOmega/dt, rad/s^2
    X: float  # m
    Y: float  # m
    psi: float  # rad

    @property
    def v_y(self) -> float:
        """Desired lateral velocity: always 0 (no commanded side slip)."""
        return 0.0


_new_sample = tuple.__new__  # DesiredSample(...) without the NamedTuple's Python-level __new__


class DesiredTrajectory:
    """Straight-arc-straight desired motion built from a MotionSpec."""

    def __init__(self, spec: MotionSpec) -> None:
        """Check feasibility and precompute phase times and the pose grid."""
        self.spec = spec
        for name in ("L1", "L2", "R_t", "phi", "v_d", "a_max", "eps_max"):
            value = getattr(spec, name)
            if not math.isfinite(value):
                raise TrajectoryError(f"{name} must be finite, got {value!r}")
        for name in ("v_d", "a_max", "eps_max", "phi"):
            value = getattr(spec, name)
            if not value > 0:
                raise TrajectoryError(f"{name} must be positive, got {value!r}")
        if spec.R_t == 0:
            raise TrajectoryError("R_t must be non-zero (> 0 left turn, < 0 right turn)")

        v, a = spec.v_d, spec.a_max
        self._v_d, self._a = v, a
        self._sign = 1.0 if spec.R_t > 0 else -1.0
        self._w = v / abs(spec.R_t)  # |Omega_t|
        self._eps = spec.eps_max
        t_acc = v / a
        d_acc = v * v / (2 * a)
        t_ramp = self._w / self._eps
        half_ramp_dist = v * t_ramp / 2
        arc = abs(spec.R_t) * spec.phi
        length = spec.L1 + arc + spec.L2

        def short(x: float, limit: float) -> bool:
            return x < limit - _REL_TOL * max(1.0, abs(limit))

        if short(spec.L1, d_acc):
            raise TrajectoryError(
                f"L1 = {spec.L1:g} m is shorter than the acceleration distance "
                f"v_d^2/(2 a_max) = {d_acc:g} m"
            )
        if short(spec.L2, d_acc):
            raise TrajectoryError(
                f"L2 = {spec.L2:g} m is shorter than the braking distance "
                f"v_d^2/(2 a_max) = {d_acc:g} m"
            )
        if short(spec.phi, self._w * t_ramp):
            raise TrajectoryError(
                f"phi = {spec.phi:g} rad is too small for the two turn ramps: needs "
                f"phi >= |Omega_t| * t_ramp = {self._w * t_ramp:g} rad "
                f"(Omega_t = v_d/R_t, t_ramp = |Omega_t|/eps_max)"
            )
        if short(spec.L1, d_acc + half_ramp_dist):
            raise TrajectoryError(
                f"turn ramp-up does not fit inside the cruise phase: L1 = {spec.L1:g} m "
                f"must be >= acceleration distance + half the ramp distance = "
                f"{d_acc + half_ramp_dist:g} m (raise L1 or eps_max)"
            )
        if short(spec.L2, d_acc + half_ramp_dist):
            raise TrajectoryError(
                f"turn ramp-down does not fit inside the cruise phase: L2 = {spec.L2:g} m "
                f"must be >= braking distance + half the ramp distance = "
                f"{d_acc + half_ramp_dist:g} m (raise L2 or eps_max)"
            )

        self._t_acc = t_acc
        self._d_acc = d_acc
        self._length = length
        self._t_brake = t_acc + (length - 2 * d_acc) / v  # start of braking
        self._T = self._t_brake + t_acc
        self._t_ramp = t_ramp
        t_l1 = t_acc + (spec.L1 - d_acc) / v  # path length reaches L1
        # Turn: ramp up [t0, t1], hold [t1, t2], ramp down [t2, t3].
        self._t0 = max(t_l1 - t_ramp / 2, t_acc)
        self._t1 = self._t0 + t_ramp
        self._t3 = min(self._t0 + spec.phi / self._w + t_ramp, self._t_brake)
        self._t2 = max(self._t3 - t_ramp, self._t1)
        if not self._T <= MAX_DURATION:
            raise TrajectoryError(f"the desired motion would last {self._T:.6g} s; at most "
                                  f"{MAX_DURATION:g} s (shorten L1, L2 or the arc, or raise "
                                  "v_d)")
        self._build_grid()
        self._samples: dict[float, DesiredSample] = {}  # ``sample`` memo, see there

    # ----------------------------------------------------------------- timing
    @property
    def duration(self) -> float:
        """End of braking (s): the desired motion is at rest from then on."""
        return self._T

    @property
    def length(self) -> float:
        """Total path length L1 + |R_t|*phi + L2 (m)."""
        return self._length

    @property
    def turn_rate(self) -> float:
        """Signed turning rate of the arc, Omega_t = v_d/R_t (rad/s)."""
        return self._sign * self._w

    @property
    def ramp_time(self) -> float:
        """Duration of each turn ramp, |Omega_t|/eps_max (s)."""
        return self._t_ramp

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, t_start, t_end) for accelerate, cruise, turn, brake; turn overlaps cruise."""
        return [
            ("accelerate", 0.0, self._t_acc),
            ("cruise", self._t_acc, self._t_brake),
            ("turn", self._t0, self._t3),
            ("brake", self._t_brake, self._T),
        ]

    # ------------------------------------------------- analytic (vectorised)
    def _breakpoints(self) -> np.ndarray:
        pts = [0.0, self._t_acc, self._t0, self._t1, self._t2, self._t3, self._t_brake, self._T]
        return np.unique(np.asarray(pts))

    def _speed(self, t: np.ndarray) -> np.ndarray:
        """Linear velocity; rest before 0 and after T (the first of ``_lin``)."""
        a, v, T = self._a, self._v_d, self._T
        tc = np.clip(t, 0.0, T)
        return np.select([tc < self._t_acc, tc < self._t_brake], [a * tc, np.full_like(tc, v)],
                         a * (T - tc))

    def _lin(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear velocity, acceleration and path length; rest before 0 and after T."""
        a, v, T = self._a, self._v_d, self._T
        tc = np.clip(t, 0.0, T)
        c_acc = tc < self._t_acc
        c_cru = tc < self._t_brake
        vel = self._speed(t)
        acc = np.select([(t < 0) | (t >= T), c_acc, c_cru], [0.0, a, 0.0], -a) * np.ones_like(tc)
        s = np.select(
            [c_acc, c_cru],
            [0.5 * a * tc**2, self._d_acc + v * (tc - self._t_acc)],
            self._length - 0.5 * a * (T - tc) ** 2,
        )
        return vel, acc, s

    def _ang(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Turning rate, its derivative and the heading (signed)."""
        sg, w, eps = self._sign, self._w, self._eps
        t0, t1, t2, t3 = self._t0, self._t1, self._t2, self._t3
        conds = [t < t0, t < t1, t < t2, t < t3]
        omega = np.select(conds, [0.0 * t, eps * (t - t0), w + 0.0 * t, eps * (t3 - t)], 0.0)
        deps = np.select(conds, [0.0, eps, 0.0, -eps], 0.0) * np.ones_like(t)
        return sg * omega, sg * deps, self._heading(t)

    def _heading(self, t: np.ndarray) -> np.ndarray:
        """The heading (signed; the last of ``_ang``)."""
        sg, w, eps = self._sign, self._w, self._eps
        t0, t1, t2, t3 = self._t0, self._t1, self._t2, self._t3
        phi = self.spec.phi
        psi_up_end = 0.5 * eps * (t1 - t0) ** 2
        psi = np.select(
            [t < t0, t < t1, t < t2, t < t3],
            [
                0.0 * t,
                0.5 * eps * (t - t0) ** 2,
                psi_up_end + w * (t - t1),
                phi - 0.5 * eps * (t3 - t) ** 2,
            ],
            phi,
        )
        return sg * psi

    # ------------------------------------------------------------------ pose
    def _xy_rate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vel = self._speed(t)
        psi = self._heading(t)
        return vel * np.cos(psi), vel * np.sin(psi)

    def _quad(self, ta: np.ndarray, tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integral of (Xdot, Ydot) over [ta, tb], both inside one smooth piece."""
        h = tb - ta
        dx = np.zeros_like(h)
        dy = np.zeros_like(h)
        for x, w in zip(_GL_X, _GL_W, strict=True):
            rx, ry = self._xy_rate(ta + x * h)
            dx += w * rx
            dy += w * ry
        return dx * h, dy * h

    def _build_grid(self) -> None:
        bps = self._breakpoints()
        nodes = [np.array([0.0])]
        for lo, hi in itertools.pairwise(bps):
            n = max(1, math.ceil((hi - lo) / _GRID_STEP - 1e-9))
            nodes.append(np.linspace(lo, hi, n + 1)[1:])
        tn = np.concatenate(nodes)
        dx, dy = self._quad(tn[:-1], tn[1:])
        self._tn = tn
        self._Xn = np.concatenate(([0.0], np.cumsum(dx)))
        self._Yn = np.concatenate(([0.0], np.cumsum(dy)))
        self._tn_list = tn.tolist()
        self._Xn_list = self._Xn.tolist()
        self._Yn_list = self._Yn.tolist()
        self._gl = list(zip(_GL_X.tolist(), _GL_W.tolist(), strict=True))

    def path(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired pose (X, Y, psi) of A at the times ts (vectorised, clamped to [0, T])."""
        t = np.clip(np.asarray(ts, dtype=float), 0.0, self._T)
        k = np.clip(np.searchsorted(self._tn, t, side="right") - 1, 0, len(self._tn) - 2)
        tk = self._tn[k]
        dx, dy = self._quad(tk, t)
        return self._Xn[k] + dx, self._Yn[k] + dy, self._heading(t)

    def velocity(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired (v_x, Omega) at the times ts (vectorised)."""
        t = np.asarray(ts, dtype=float)
        return self._lin(t)[0], self._ang(t)[0]

    def distance(self, ts: np.ndarray) -> np.ndarray:
        """Desired path length travelled by A at the times ts (m, vectorised)."""
        return self._lin(np.asarray(ts, dtype=float))[2]

    # ------------------------------------------------------- scalar fast path
    def _lin_s(self, t: float) -> tuple[float, float]:
        """Scalar linear velocity and acceleration (same law as _lin)."""
        a, T = self._a, self._T
        if t < 0 or t >= T:
            return 0.0, 0.0
        if t < self._t_acc:
            return a * t, a
        if t < self._t_brake:
            return self._v_d, 0.0
        return a * (T - t), -a

    def _ang_s(self, t: float) -> tuple[float, float, float]:
        """Scalar turning rate, its derivative and heading (same law as _ang)."""
        sg, w, eps = self._sign, self._w, self._eps
        t0, t1, t2, t3 = self._t0, self._t1, self._t2, self._t3
        if t < t0:
            return 0.0, 0.0, 0.0
        if t < t1:
            return sg * eps * (t - t0), sg * eps, sg * 0.5 * eps * (t - t0) ** 2
        if t < t2:
            return sg * w, 0.0, sg * (0.5 * eps * (t1 - t0) ** 2 + w * (t - t1))
        if t < t3:
            return sg * eps * (t3 - t), -sg * eps, sg * (self.spec.phi - 0.5 * eps * (t3 - t) ** 2)
        return 0.0, 0.0, sg * self.spec.phi

    def _pose_s(self, t: float, psi: float) -> tuple[float, float, float]:
        """Scalar pose: grid node below t plus the exact quadrature to t.

        ``psi``: the heading at t (``_ang_s(t)[2]``, the same clamped or not).
        """
        t = min(max(t, 0.0), self._T)
        tn = self._tn_list
        k = min(max(bisect.bisect_right(tn, t) - 1, 0), len(tn) - 2)
        tk = tn[k]
        h = t - tk
        dx = dy = 0.0
        lin, ang, cos, sin = self._lin_s, self._ang_s, math.cos, math.sin
        for x, w in self._gl:
            tau = tk + x * h
            v = lin(tau)[0]
            heading = ang(tau)[2]
            dx += w * v * cos(heading)
            dy += w * v * sin(heading)
        return self._Xn_list[k] + dx * h, self._Yn_list[k] + dy * h, psi

    def sample(self, t: float) -> DesiredSample:
        """Desired motion at time t; at rest at the start before 0 and at the end after T.

        Memoised per time: the runs of one manoeuvre (controllers A-D, repetitions,
        campaign threads) sample the shared trajectory at the same cycle times k Ts.
        A sample is an immutable tuple of the floats ``evaluate`` gives; up to
        SAMPLE_MEMO_SIZE times are kept (positive ones: -0.0 and NaN are never keys).
        Under the GIL a lookup and an insertion are atomic; two threads that miss the
        same time both evaluate it, to the same floats.
        """
        t = float(t)
        memo = self._samples
        sample = memo.get(t)
        if sample is None:
            sample = self.evaluate(t)
            if t > 0.0 and len(memo) < SAMPLE_MEMO_SIZE:
                memo[t] = sample
        return sample

    def evaluate(self, t: float) -> DesiredSample:
        """``sample`` computed afresh (no memo)."""
        t = float(t)
        vel, acc = self._lin_s(t)
        omega, deps, psi = self._ang_s(t)
        X, Y, psi = self._pose_s(t, psi)
        return _new_sample(DesiredSample, (t, vel, omega, acc, deps, X, Y, psi))


@functools.lru_cache(maxsize=2)
def desired_trajectory(spec: MotionSpec) -> DesiredTrajectory:
    """The DesiredTrajectory of ``spec``, built once for repeated runs of one manoeuvre.

    The object is immutable once built (its pose grid takes milliseconds): runs of
    controllers A-D and the repetitions of a benchmark share it. Two are kept (a long
    motion's grid is tens of MB).
    """
    return DesiredTrajectory(spec)
