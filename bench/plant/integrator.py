"""Linearly implicit ROS2 integrator with a structured stiffness matrix (compiled).

Why: the motor current (L_a/R_a ~ 0.25 ms) and the tyre forces near standstill
(slip stiffness C_s/v_eps) are stiff next to the 5 ms control period, while the
platform moves on a scale of seconds. ROS2 (Verwer et al., 1999) is L-stable and
second order for *any* matrix W = I - gamma h A, so A only has to capture the
stiff couplings: tyre slip slopes, rolling and spin friction slopes, and the
electrical equations. Its structure (each wheel couples to its current and to
the three platform velocities) lets W k = b be solved by eliminating the
currents and wheel speeds per wheel and a 3x3 solve for the platform.

:func:`advance` is the plant's whole step of one held command: ``n`` sub-steps,
each taking the normal forces from the previous sub-step's CoM acceleration
(docs/MODEL.md breaks the load-transfer loop so), one compiled call.
"""

from __future__ import annotations

import math

import numpy as np
from skidbench.bench.plant.constants import (
    P_DX,
    P_DY,
    P_IW,
    P_IZ,
    P_KE,
    P_LA,
    P_M,
    P_N,
    P_R,
    P_RA,
    P_UMAX,
    PlantConstants,
)
from skidbench.bench.plant.dynamics import (
    CT_CX,
    CT_CY,
    CT_DM_DI,
    CT_FR,
    CT_GEAR_DAMP,
    CT_LIMITED,
    I0,
    N_CONTACT,
    N_STATE,
    OMEGA,
    VCX,
    VCY,
    W0,
    WheelContact,
    rhs_into,
    rolling_slope_at,
    spin_torque_slope_at,
)
from skidbench.bench.plant.jit import kernel
from skidbench.bench.plant.loads import loads_into

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


@kernel
def w_solve_into(P: np.ndarray, contact: np.ndarray, Fz: np.ndarray, w: np.ndarray,
                 spin_slope: float, g: float, b: np.ndarray, k: np.ndarray) -> None:
    """Solve (I - g A) k = b for the plant's stiff Jacobian approximation A; k != b.

    ``contact``: the rows CT_CX, CT_CY, CT_LIMITED, CT_FR, CT_DM_DI, CT_GEAR_DAMP of an RHS
    evaluation; ``w``:
    wheel speeds at which A is taken; ``spin_slope``: d(sum M_z)/dOmega. Rows of
    the pose and the energy quadratures are identity rows.
    """
    for i in range(N_STATE):
        k[i] = b[i]
    r = P[P_R]
    Iw = P[P_IW]
    d_i = 1.0 + g * P[P_RA] / P[P_LA]
    beta0 = g * (P[P_KE] * P[P_N] / P[P_LA]) / d_i
    Pw = np.empty(4)
    Q = np.empty(4)
    alpha = np.empty(4)
    beta = np.empty(4)
    Sc = Scy = Scyy = T = Ty = Tyy = Pp = Ppy = Sd = Sdx = Sdxx = 0.0
    for j in range(4):
        cx = contact[CT_CX, j]
        a_j = (r * r * cx + rolling_slope_at(P, contact[CT_FR, j], Fz[j], w[j])
               + contact[CT_GEAR_DAMP, j]) / Iw
        G_t = contact[CT_DM_DI, j]  # the gear's torque per ampere here (directional)
        alpha[j] = b[I0 + j] / d_i
        # while the current limiter sets the voltage, di/dt no longer depends on omega
        beta[j] = 0.0 if contact[CT_LIMITED, j] != 0.0 else beta0
        Dw = 1.0 + g * a_j + g * G_t * beta[j] / Iw
        Pw[j] = (b[W0 + j] + g * G_t * alpha[j] / Iw) / Dw
        Q[j] = g * r * cx / (Iw * Dw)
        yj, xj = P[P_DY + j], P[P_DX + j]
        Sc += cx
        Scy += cx * yj
        Scyy += cx * yj * yj
        crq = cx * r * Q[j]
        T += crq
        Ty += crq * yj
        Tyy += crq * yj * yj
        crp = cx * r * Pw[j]
        Pp += crp
        Ppy += crp * yj
        d = contact[CT_CY, j]
        Sd += d
        Sdx += d * xj
        Sdxx += d * xj * xj
    gm, gI = g / P[P_M], g / P[P_IZ]
    a11 = 1.0 + gm * (Sc - T)
    a13 = gm * (Ty - Scy)
    a22 = 1.0 + gm * Sd
    a23 = gm * Sdx
    a31 = gI * (Ty - Scy)
    a32 = gI * Sdx
    a33 = 1.0 + gI * (Sdxx + Scyy + spin_slope - Tyy)
    r1 = b[VCX] + gm * Pp
    r2 = b[VCY]
    r3 = b[OMEGA] - gI * Ppy
    # 3x3 system [[a11, 0, a13], [0, a22, a23], [a31, a32, a33]]: eliminate kx, ky
    kO = ((r3 - a31 * r1 / a11 - a32 * r2 / a22)
          / (a33 - a31 * a13 / a11 - a32 * a23 / a22))
    kx = (r1 - a13 * kO) / a11
    ky = (r2 - a23 * kO) / a22
    k[VCX], k[VCY], k[OMEGA] = kx, ky, kO
    for j in range(4):
        kw = Pw[j] + Q[j] * (kx - P[P_DY + j] * kO)
        k[W0 + j] = kw
        k[I0 + j] = alpha[j] - beta[j] * kw


@kernel
def ros2_step_into(P: np.ndarray, y: np.ndarray, u: np.ndarray, Fz: np.ndarray,
                   rho: np.ndarray, h: float, f0: np.ndarray, contact0: np.ndarray,
                   spin_slope: float) -> None:
    """One ROS2 step of size ``h``, ``y`` updated in place; f0 = f(y) and its contact known.

    The second stage evaluates the right-hand side with the same inputs
    (voltages, normal forces) as f0.
    """
    g = GAMMA * h
    w = y[W0:W0 + 4].copy()
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    w_solve_into(P, contact0, Fz, w, spin_slope, g, f0, k1)
    y1 = y + h * k1
    f1 = np.empty(N_STATE)
    rhs_into(P, y1, u, Fz, rho, f1, contact0, False)
    b2 = f1 - 2.0 * k1
    w_solve_into(P, contact0, Fz, w, spin_slope, g, b2, k2)
    h1, h2 = 1.5 * h, 0.5 * h
    for i in range(N_STATE):
        y[i] = y[i] + h1 * k1[i] + h2 * k2[i]


@kernel
def substep(P: np.ndarray, y: np.ndarray, u: np.ndarray, h: float, Fz: np.ndarray,
            rho: np.ndarray, a_C: np.ndarray) -> None:
    """One sub-step with given loads: RHS, the new CoM acceleration into ``a_C``, ROS2."""
    f0 = np.empty(N_STATE)
    contact = np.empty((N_CONTACT, 4))
    sFx, sFy = rhs_into(P, y, u, Fz, rho, f0, contact, True)
    a_C[0] = sFx / P[P_M]
    a_C[1] = sFy / P[P_M]
    ros2_step_into(P, y, u, Fz, rho, h, f0, contact,
                   spin_torque_slope_at(P, contact, Fz, rho, y[OMEGA]))


@kernel
def advance(P: np.ndarray, y: np.ndarray, u: np.ndarray, h: float, n: int,
            a_C: np.ndarray) -> None:
    """``n`` sub-steps of size ``h`` with the voltages ``u`` held (clamped to +-U_max first).

    Each sub-step's normal forces come from the CoM acceleration of the one
    before (``a_C``, updated in place, as ``y``).
    """
    U_max = P[P_UMAX]
    for j in range(4):
        u[j] = min(max(u[j], -U_max), U_max)
    Fz = np.empty(4)
    rho = np.empty(4)
    for _ in range(n):
        loads_into(P, a_C, Fz, rho)
        substep(P, y, u, h, Fz, rho, a_C)


def w_solve(p: PlantConstants, contact: WheelContact, Fz, w, spin_slope: float, g: float,
            b) -> list[float]:
    """:func:`w_solve_into` for Python callers (tests): k as a list."""
    f64 = np.float64
    k = np.empty(N_STATE)
    w_solve_into(p.packed, contact.to_array(), np.asarray(Fz, dtype=f64),
                 np.asarray(w, dtype=f64), float(spin_slope), float(g),
                 np.asarray(b, dtype=f64), k)
    return k.tolist()


__all__ = ["GAMMA", "N_STATE", "advance", "ros2_step_into", "substep", "w_solve",
           "w_solve_into"]
