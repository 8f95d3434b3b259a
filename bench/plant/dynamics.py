"""Right-hand side of the plant ODE: platform Newton-Euler, wheel spin, DC drives, energy.

State vector ``y`` (float64 array, see the index constants below):
CoM velocity in {A} (v_Cx, v_Cy), yaw rate Omega, wheel speeds omega_1..4,
motor currents i_1..4, pose of A (X, Y, psi), and quadratures that integrate the
energy ledger's flows and the wheel angles the encoders count (they never feed
back).

The normal forces ``Fz`` and patch radii ``rho`` are inputs: docs/MODEL.md breaks the
algebraic loop between load transfer and tyre forces with the previous value of
the CoM acceleration, so the integrator supplies them. The ground properties of
each wheel (friction, rolling resistance, tyre stiffnesses, friction reduction)
are those at its contact point (:mod:`skidbench.bench.plant.patches`) when the scenario
has ground patches, else the ground section's.

:func:`rhs_into` is the compiled form (arrays in, arrays out, the per-wheel
contact quantities in a ``(N_CONTACT, 4)`` array, rows ``CT_*``); it calls the
tyre functions of :mod:`skidbench.bench.plant.tyre` and the drive's :func:`limit_voltage`.
:func:`rhs` wraps it for Python callers (tests, the reference integrator).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from skidbench.bench.plant.constants import (
    P_CALPHA,
    P_CS,
    P_DX,
    P_DY,
    P_EPSR,
    P_ETA,
    P_FR,
    P_IMAX,
    P_IW,
    P_IZ,
    P_KE,
    P_KM,
    P_KROLL,
    P_KSPIN,
    P_KZ,
    P_LA,
    P_M,
    P_MUK,
    P_MUS,
    P_N,
    P_NPATCH,
    P_R,
    P_RA,
    P_SPIN_SHARED,
    P_UMAX,
    P_VEPS,
    P_WX,
    P_WY,
    P_XC,
    P_YC,
    PlantConstants,
)
from skidbench.bench.plant.jit import kernel
from skidbench.bench.plant.patches import MIN_WIDTH, ground_at
from skidbench.bench.plant.tyre import (
    contact_length,
    dugoff,
    friction,
    rolling_resistance,
    slip_angle_tan,
    slip_ratio,
    slip_speed,
    spin_share,
    spin_torque,
    spin_torque_shared,
)

VCX, VCY, OMEGA = 0, 1, 2
W0 = 3  # wheel speeds 3..6
I0 = 7  # currents 7..10
X, Y, PSI = 11, 12, 13
E_ABS0 = 14  # integral of |u_i i_i| per wheel, 14..17 (the paper's energy)
E_IN0 = 18  # integral of u_i i_i per wheel (signed electric energy in), 18..21
Q_COPPER, Q_GEAR, Q_SLIP, Q_ROLL, Q_SPIN = 22, 23, 24, 25, 26
THETA0 = 27  # wheel spin angles 27..30 (rad), what the encoders count
N_STATE = 31
N_DYN = 11  # the stiff part: v_Cx, v_Cy, Omega, omega_1..4, i_1..4


(CT_FX, CT_FY, CT_SX, CT_SY, CT_LAM, CT_TAN_A, CT_MZ, CT_MR, CT_CX, CT_CY, CT_U, CT_LIMITED,
 CT_MUK, CT_FR, CT_M, CT_DM_DI, CT_GEAR_DAMP) = range(17)
"""Rows of the contact array: forces, slip velocities, slip, torques, secant slopes of the
tyre (Jacobian estimate), applied voltage, current limiter active (1.0) or not (0.0), the
kinetic friction and rolling resistance coefficient at the wheel's contact point, the
gear's output torque M, its slope dM/di and its damping -dM/domega >= 0 (Jacobian)."""
N_CONTACT = 17

GEAR_BAND = 0.5
"""Power band (W) of the directional gear efficiency's smooth switch (:func:`gear_torque`):
the efficiency is within 4 % of its motoring or back-driven value once the motor's
shaft power |n k_m i omega| exceeds 2 GEAR_BAND (docs/MODEL_NOTES.md, "Gear efficiency")."""


class WheelContact(NamedTuple):
    """What one RHS evaluation knows about the wheels (for recording and the Jacobian)."""

    Fx: list[float]
    Fy: list[float]
    s_x: list[float]  # longitudinal slip velocity v_ix - r omega_i
    s_y: list[float]  # lateral slip velocity v_iy
    lam: list[float]
    tan_alpha: list[float]
    Mz: list[float]
    Mr: list[float]
    cx: list[float]  # secant slope dFx/d(r omega - v_ix) >= 0 (N s/m)
    cy: list[float]  # secant slope -dFy/dv_iy >= 0 (N s/m)
    u: list[float]  # applied voltages
    current_limited: list[bool]  # the current limiter sets the voltage (u follows k_e n w)
    mu_k: list[float]  # kinetic friction at the contact point (ground patches)
    f_r: list[float]  # rolling resistance coefficient at the contact point
    sum_Fx: float
    sum_Fy: float
    M: list[float] = [0.0] * 4  # gear output (wheel driving) torque (N m)
    dM_di: list[float] = [0.0] * 4  # its slope in the current (N m/A)
    gear_damping: list[float] = [0.0] * 4  # -dM/domega >= 0 (N m s/rad)

    @classmethod
    def from_array(cls, contact: np.ndarray, sum_Fx: float, sum_Fy: float) -> WheelContact:
        """The record of a compiled evaluation's contact array."""
        rows = contact.tolist()
        return cls(rows[CT_FX], rows[CT_FY], rows[CT_SX], rows[CT_SY], rows[CT_LAM],
                   rows[CT_TAN_A], rows[CT_MZ], rows[CT_MR], rows[CT_CX], rows[CT_CY],
                   rows[CT_U], [v != 0.0 for v in rows[CT_LIMITED]], rows[CT_MUK],
                   rows[CT_FR], sum_Fx, sum_Fy, rows[CT_M], rows[CT_DM_DI], rows[CT_GEAR_DAMP])

    def to_array(self) -> np.ndarray:
        """The contact array this record was made from (the Jacobian's inputs)."""
        c = np.zeros((N_CONTACT, 4))
        for row, values in ((CT_FX, self.Fx), (CT_FY, self.Fy), (CT_SX, self.s_x),
                            (CT_SY, self.s_y), (CT_LAM, self.lam), (CT_TAN_A, self.tan_alpha),
                            (CT_MZ, self.Mz), (CT_MR, self.Mr), (CT_CX, self.cx),
                            (CT_CY, self.cy), (CT_U, self.u),
                            (CT_LIMITED, [float(v) for v in self.current_limited]),
                            (CT_MUK, self.mu_k), (CT_FR, self.f_r), (CT_M, self.M),
                            (CT_DM_DI, self.dM_di), (CT_GEAR_DAMP, self.gear_damping)):
            c[row] = values
        return c


@kernel
def gear_torque(eta: float, nk: float, cur: float, w: float) -> tuple[float, float, float]:
    """Gear output torque M at motor current ``cur`` and wheel speed ``w``, dM/di, dM/domega.

    Directional efficiency (docs/MODEL.md, "Drive units"): motoring (the motor drives
    the wheel, shaft power p = n k_m i omega > 0) M = eta n k_m i; back-driven (p < 0)
    M = n k_m i / eta, so the gear takes the same fraction 1 - eta of the power that
    flows through it in either direction. ``nk`` = n k_m. Between the two a smooth
    switch over |p| ~ GEAR_BAND: M = nk i (1 - (1 - eta) sigma), t = tanh(p/GEAR_BAND),
    sigma = t (1 + (1/eta - 1)(1 - t)/2), which runs from -1/eta to 1 with the sign of
    p, so the gear's loss nk i omega - M omega = nk (1 - eta) sigma p is >= 0 at every
    state (and the torque is smooth for the integrator).
    """
    p = nk * cur * w
    t = math.tanh(p / GEAR_BAND)
    c = 1.0 / eta - 1.0
    sigma = t * (1.0 + 0.5 * c * (1.0 - t))
    e = 1.0 - (1.0 - eta) * sigma
    de_dp = -(1.0 - eta) * (1.0 + 0.5 * c * (1.0 - 2.0 * t)) * (1.0 - t * t) / GEAR_BAND
    M = nk * cur * e
    return M, nk * e + nk * cur * de_dp * nk * w, nk * cur * de_dp * nk * cur


@kernel
def limit_voltage(u_cmd: float, emf: float, lim: float, U_max: float) -> tuple[float, bool]:
    """Voltage the drive applies, and whether its current limiter sets it.

    The drive limits current by limiting the voltage (docs/MODEL.md, bench): the
    steady current (u - emf)/R_a is kept inside +-I_max, i.e. u within
    emf +- ``lim`` (= R_a I_max), then within the supply +-U_max (where the
    supply, not the limiter, sets u).
    """
    u = u_cmd
    limited = False
    if u > emf + lim:
        u, limited = emf + lim, True
    elif u < emf - lim:
        u, limited = emf - lim, True
    if u > U_max:
        u, limited = U_max, False
    elif u < -U_max:
        u, limited = -U_max, False
    return u, limited


def applied_voltage(p: PlantConstants, u_cmd: float, omega: float) -> float:
    """Voltage the drive applies at wheel speed ``omega`` (:func:`limit_voltage`)."""
    return limit_voltage(float(u_cmd), p.k_e * p.n * float(omega), p.R_a * p.I_max, p.U_max)[0]


@kernel
def rhs_into(P: np.ndarray, y: np.ndarray, u_cmd: np.ndarray, Fz: np.ndarray, rho: np.ndarray,
             dy: np.ndarray, contact: np.ndarray, full: bool) -> tuple[float, float]:
    """dy/dt into ``dy`` for commanded voltages ``u_cmd`` and normal forces ``Fz``.

    Returns (sum F_x, sum F_y); with ``full`` also fills ``contact`` (rows CT_*).
    The drive's current limiter acts continuously: the applied voltage follows
    the wheel speed inside the step (:func:`limit_voltage`).
    """
    vcx, vcy, Om = y[VCX], y[VCY], y[OMEGA]
    r, v_eps, R_a = P[P_R], P[P_VEPS], P[P_RA]
    k_roll, k_spin = P[P_KROLL], P[P_KSPIN]
    patches = P[P_NPATCH] > 0.0
    shared_spin = P[P_SPIN_SHARED] != 0.0
    cos_psi, sin_psi = math.cos(y[PSI]), math.sin(y[PSI])
    eta, nk = P[P_ETA], P[P_N] * P[P_KM]
    K_emf = P[P_KE] * P[P_N]
    inv_Iw = 1.0 / P[P_IW]
    inv_La = 1.0 / P[P_LA]
    lim = R_a * P[P_IMAX]
    U_max = P[P_UMAX]
    sFx = sFy = moment = 0.0
    p_copper = p_gear = p_slip = p_roll = p_spin = 0.0
    for j in range(4):
        w = y[W0 + j]
        cur = y[I0 + j]
        fz = Fz[j]
        arm_x, arm_y = P[P_DX + j], P[P_DY + j]
        mu_s, mu_k, f_r = P[P_MUS + j], P[P_MUK + j], P[P_FR]
        C_s, C_alpha, eps_r = P[P_CS], P[P_CALPHA], P[P_EPSR]
        if patches:  # the ground at the wheel's contact point (centre projected, world frame)
            wx, wy = P[P_WX + j], P[P_WY + j]
            mu_s, mu_k, f_r, C_s, C_alpha, eps_r = ground_at(
                P, y[X] + cos_psi * wx - sin_psi * wy, y[Y] + sin_psi * wx + cos_psi * wy,
                max(contact_length(fz, P[P_KZ], r), MIN_WIDTH),
                mu_s, mu_k, f_r, C_s, C_alpha, eps_r)
        vjx = vcx - Om * arm_y
        vjy = vcy + Om * arm_x
        rw = r * w
        s_x = vjx - rw
        lam = slip_ratio(vjx, rw, v_eps)
        tan_a = slip_angle_tan(vjx, vjy, rw, v_eps)
        mu = friction(mu_s, mu_k, eps_r, math.hypot(s_x, vjy))
        Fx, Fy = dugoff(lam, tan_a, mu, fz, C_s, C_alpha)
        if shared_spin:
            Mz = spin_torque_shared(mu_k, fz, rho[j], Om, k_spin, math.hypot(s_x, vjy))
        else:
            Mz = spin_torque(mu_k, fz, rho[j], Om, k_spin)
        Mr = rolling_resistance(f_r, r, fz, w, k_roll)
        M, dM_di, dM_dw = gear_torque(eta, nk, cur, w)
        dy[W0 + j] = (M - r * Fx - Mr) * inv_Iw
        dy[THETA0 + j] = w
        emf = K_emf * w
        uj, limited = limit_voltage(u_cmd[j], emf, lim, U_max)
        dy[I0 + j] = (uj - R_a * cur - emf) * inv_La
        sFx += Fx
        sFy += Fy
        moment += arm_x * Fy - arm_y * Fx - Mz
        power = uj * cur
        dy[E_ABS0 + j] = abs(power)
        dy[E_IN0 + j] = power
        p_copper += R_a * cur * cur
        p_gear += K_emf * cur * w - M * w
        p_slip -= Fx * s_x + Fy * vjy
        p_roll += Mr * w
        p_spin += Mz * Om
        if not full:
            continue
        # secant slopes of the tyre characteristic: a safe stiffness estimate for the
        # linearly implicit integrator, equal to the tangent in the linear range (both
        # slip components are divided by the same reference speed)
        den = slip_speed(vjx, rw, v_eps)
        if fz > 0.0:
            cx = Fx / -s_x if abs(s_x) > 1e-9 else C_s / den
            cy = Fy / -vjy if abs(vjy) > 1e-9 else C_alpha / den
        else:
            cx = cy = 0.0
        contact[CT_FX, j] = Fx
        contact[CT_FY, j] = Fy
        contact[CT_SX, j] = s_x
        contact[CT_SY, j] = vjy
        contact[CT_LAM, j] = lam
        contact[CT_TAN_A, j] = tan_a
        contact[CT_MZ, j] = Mz
        contact[CT_MR, j] = Mr
        contact[CT_CX, j] = max(cx, 0.0)
        contact[CT_CY, j] = max(cy, 0.0)
        contact[CT_U, j] = uj
        contact[CT_LIMITED, j] = 1.0 if limited else 0.0
        contact[CT_MUK, j] = mu_k
        contact[CT_FR, j] = f_r
        contact[CT_M, j] = M
        contact[CT_DM_DI, j] = dM_di
        contact[CT_GEAR_DAMP, j] = max(-dM_dw, 0.0)
    m = P[P_M]
    dy[VCX] = sFx / m + Om * vcy
    dy[VCY] = sFy / m - Om * vcx
    dy[OMEGA] = moment / P[P_IZ]
    # pose of A: v_x = v_Cx + Omega y_C, v_y = v_Cy - Omega x_C
    vx = vcx + Om * P[P_YC]
    vy = vcy - Om * P[P_XC]
    dy[X] = vx * cos_psi - vy * sin_psi
    dy[Y] = vx * sin_psi + vy * cos_psi
    dy[PSI] = Om
    dy[Q_COPPER] = p_copper
    dy[Q_GEAR] = p_gear
    dy[Q_SLIP] = p_slip
    dy[Q_ROLL] = p_roll
    dy[Q_SPIN] = p_spin
    return sFx, sFy


def rhs(p: PlantConstants, y, u_cmd, Fz, rho, full: bool = True
        ) -> tuple[list[float], WheelContact | None]:
    """dy/dt and the contact record for Python callers (:func:`rhs_into` does the work)."""
    dy = np.zeros(N_STATE)
    contact = np.zeros((N_CONTACT, 4))
    f64 = np.float64
    sFx, sFy = rhs_into(p.packed, np.asarray(y, dtype=f64), np.asarray(u_cmd, dtype=f64),
                        np.asarray(Fz, dtype=f64), np.asarray(rho, dtype=f64), dy, contact,
                        full)
    return dy.tolist(), (WheelContact.from_array(contact, sFx, sFy) if full else None)


@kernel
def spin_torque_slope_at(P: np.ndarray, contact: np.ndarray, Fz: np.ndarray, rho: np.ndarray,
                         Omega: float) -> float:
    """d(sum M_z)/dOmega of the smooth-sign spin torque (N m s/rad), with each wheel's
    kinetic friction from ``contact`` (row CT_MUK of an RHS evaluation); for the shared
    spin model also the share's slope at the wheel's sliding speed (rows CT_SX, CT_SY)."""
    k_spin = P[P_KSPIN]
    t = math.tanh(k_spin * Omega)
    k = k_spin * (1.0 - t * t)
    shared_spin = P[P_SPIN_SHARED] != 0.0
    total = 0.0
    for j in range(4):
        if shared_spin:
            v_s = math.hypot(contact[CT_SX, j], contact[CT_SY, j])
            g = spin_share(Omega, rho[j], v_s)
            w = abs(Omega) * rho[j]
            q = w * w + v_s * v_s + 1e-12
            dg = rho[j] * (v_s * v_s + 1e-12) / (q * math.sqrt(q))  # d g / d|Omega|
            total += contact[CT_MUK, j] * Fz[j] * rho[j] * (k * g + abs(t) * dg)
        else:
            total += contact[CT_MUK, j] * Fz[j] * rho[j] * k
    return total


@kernel
def rolling_slope_at(P: np.ndarray, f_r: float, fz: float, omega: float) -> float:
    """d(M_r)/domega of the smooth-sign rolling resistance of one wheel (N m s/rad)."""
    k_roll = P[P_KROLL]
    t = math.tanh(k_roll * omega)
    return f_r * P[P_R] * fz * k_roll * (1.0 - t * t)


def spin_torque_slope(p: PlantConstants, Fz, rho, Omega: float, mu_k=None) -> float:
    """d(sum M_z)/dOmega (N m s/rad) for Python callers (``mu_k``: the ground's by default)."""
    contact = np.zeros((N_CONTACT, 4))
    contact[CT_MUK] = p.mu_k if mu_k is None else mu_k
    return spin_torque_slope_at(p.packed, contact, np.asarray(Fz, dtype=np.float64),
                                np.asarray(rho, dtype=np.float64), float(Omega))


def rolling_slope(p: PlantConstants, fz: float, omega: float, f_r: float | None = None
                  ) -> float:
    """d(M_r)/domega of one wheel (N m s/rad) for Python callers (``f_r``: the ground's)."""
    return rolling_slope_at(p.packed, p.f_r if f_r is None else float(f_r), float(fz),
                            float(omega))
