"""Right-hand side of the plant ODE: platform Newton-Euler, wheel spin, DC drives, energy.

State vector ``y`` (plain list of floats, see the index constants below):
CoM velocity in {A} (v_Cx, v_Cy), yaw rate Omega, wheel speeds omega_1..4,
motor currents i_1..4, pose of A (X, Y, psi), and quadratures that integrate the
energy ledger's flows and the wheel angles the encoders count (they never feed
back).

The normal forces ``Fz`` and patch radii ``rho`` are inputs: MODEL.md breaks the
algebraic loop between load transfer and tyre forces with the previous value of
the CoM acceleration, so the integrator supplies them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from bench.plant.constants import PlantConstants
from bench.plant.tyre import dugoff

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
    sum_Fx: float
    sum_Fy: float


def applied_voltage(p: PlantConstants, u_cmd: float, omega: float) -> float:
    """Voltage the drive applies: limited so the current stays within +-I_max, then to the supply.

    The drive limits current by limiting the voltage (MODEL.md, bench): the
    steady current (u - k_e n omega)/R_a is kept inside +-I_max.
    """
    emf = p.k_e * p.n * omega
    lim = p.R_a * p.I_max
    u = min(max(u_cmd, emf - lim), emf + lim)
    return min(max(u, -p.U_max), p.U_max)


def rhs(p: PlantConstants, y: list[float], u_cmd: list[float], Fz: list[float],
        rho: list[float], full: bool = True) -> tuple[list[float], WheelContact | None]:
    """dy/dt for commanded voltages ``u_cmd`` and normal forces ``Fz``; also the contact state.

    The drive's current limiter acts continuously: the applied voltage follows
    the wheel speed inside the step (:func:`applied_voltage`). ``full=False``
    skips building the contact record (the integrator's second stage needs only
    dy/dt); the physics is the same.
    """
    vcx, vcy, Om = y[VCX], y[VCY], y[OMEGA]
    r, v_eps, R_a, eps_r = p.r, p.v_eps, p.R_a, p.eps_r
    C_s, C_alpha, f_r, k_roll = p.C_s, p.C_alpha, p.f_r, p.k_roll
    arm_x, arm_y, mu_s, mu_k = p.dx, p.dy, p.mu_s, p.mu_k
    G_t = p.eta * p.n * p.k_m
    K_emf = p.k_e * p.n
    inv_Iw = 1.0 / p.I_w
    inv_La = 1.0 / p.L_a
    tanh_spin = math.tanh(p.k_spin * Om)
    dy = [0.0] * N_STATE
    if full:
        Fx_l, Fy_l, sx_l, sy_l, lam_l, ta_l, Mz_l, Mr_l, cx_l, cy_l, u_l, lim_l = (
            [], [], [], [], [], [], [], [], [], [], [], [])
    lim = R_a * p.I_max
    U_max = p.U_max
    tanh, hypot = math.tanh, math.hypot
    sFx = sFy = moment = 0.0
    p_copper = p_gear = p_slip = p_roll = p_spin = 0.0
    for j in range(4):
        w = y[W0 + j]
        cur = y[I0 + j]
        fz = Fz[j]
        vjx = vcx - Om * arm_y[j]
        vjy = vcy + Om * arm_x[j]
        rw = r * w
        s_x = vjx - rw
        den_x = abs(vjx)
        if den_x < v_eps:
            den_x = v_eps
        arw = abs(rw)
        lam = -s_x / (arw if arw > den_x else den_x)
        lam = 1.0 if lam > 1.0 else (-1.0 if lam < -1.0 else lam)  # as tyre.slip_ratio
        tan_a = -vjy / den_x
        mu = mu_s[j] * (1.0 - eps_r * hypot(s_x, vjy))
        if mu < mu_k[j]:
            mu = mu_k[j]
        Fx, Fy = dugoff(lam, tan_a, mu, fz, C_s, C_alpha)
        Mz = mu_k[j] * fz * rho[j] * tanh_spin
        Mr = f_r * r * fz * tanh(k_roll * w)
        dy[W0 + j] = (G_t * cur - r * Fx - Mr) * inv_Iw
        dy[THETA0 + j] = w
        emf = K_emf * w
        uj = u_cmd[j]
        limited = False
        if uj > emf + lim:
            uj, limited = emf + lim, True
        elif uj < emf - lim:
            uj, limited = emf - lim, True
        if uj > U_max:
            uj, limited = U_max, False
        elif uj < -U_max:
            uj, limited = -U_max, False
        dy[I0 + j] = (uj - R_a * cur - emf) * inv_La
        sFx += Fx
        sFy += Fy
        moment += arm_x[j] * Fy - arm_y[j] * Fx - Mz
        power = uj * cur
        dy[E_ABS0 + j] = power if power >= 0.0 else -power
        dy[E_IN0 + j] = power
        p_copper += R_a * cur * cur
        p_gear += (K_emf - G_t) * cur * w
        p_slip -= Fx * s_x + Fy * vjy
        p_roll += Mr * w
        p_spin += Mz * Om
        if not full:
            continue
        # secant slopes of the tyre characteristic: a safe stiffness estimate for the
        # linearly implicit integrator, equal to the tangent in the linear range
        if fz > 0.0:
            cx = Fx / -s_x if abs(s_x) > 1e-9 else C_s / (arw if arw > den_x else den_x)
            cy = Fy / -vjy if abs(vjy) > 1e-9 else C_alpha / den_x
        else:
            cx = cy = 0.0
        u_l.append(uj)
        lim_l.append(limited)
        Fx_l.append(Fx)
        Fy_l.append(Fy)
        sx_l.append(s_x)
        sy_l.append(vjy)
        lam_l.append(lam)
        ta_l.append(tan_a)
        Mz_l.append(Mz)
        Mr_l.append(Mr)
        cx_l.append(cx if cx > 0.0 else 0.0)
        cy_l.append(cy if cy > 0.0 else 0.0)
    dy[VCX] = sFx / p.m + Om * vcy
    dy[VCY] = sFy / p.m - Om * vcx
    dy[OMEGA] = moment / p.I_z
    # pose of A: v_x = v_Cx + Omega y_C, v_y = v_Cy - Omega x_C
    vx = vcx + Om * p.y_C
    vy = vcy - Om * p.x_C
    c, s = math.cos(y[PSI]), math.sin(y[PSI])
    dy[X] = vx * c - vy * s
    dy[Y] = vx * s + vy * c
    dy[PSI] = Om
    dy[Q_COPPER] = p_copper
    dy[Q_GEAR] = p_gear
    dy[Q_SLIP] = p_slip
    dy[Q_ROLL] = p_roll
    dy[Q_SPIN] = p_spin
    if not full:
        return dy, None
    return dy, WheelContact(Fx_l, Fy_l, sx_l, sy_l, lam_l, ta_l, Mz_l, Mr_l, cx_l, cy_l,
                            u_l, lim_l, sFx, sFy)


def spin_torque_slope(p: PlantConstants, Fz: list[float], rho: list[float],
                      Omega: float) -> float:
    """d(sum M_z)/dOmega of the smooth-sign spin torque (N m s/rad)."""
    t = math.tanh(p.k_spin * Omega)
    k = p.k_spin * (1.0 - t * t)
    return sum(p.mu_k[j] * Fz[j] * rho[j] * k for j in range(4))


def rolling_slope(p: PlantConstants, fz: float, omega: float) -> float:
    """d(M_r)/domega of the smooth-sign rolling resistance of one wheel (N m s/rad)."""
    t = math.tanh(p.k_roll * omega)
    return p.f_r * p.r * fz * p.k_roll * (1.0 - t * t)
