"""Linearly implicit ROS2 integrator with a structured stiffness matrix.

Why: the motor current (L_a/R_a ~ 0.25 ms) and the tyre forces near standstill
(slip stiffness C_s/v_eps) are stiff next to the 5 ms control period, while the
platform moves on a scale of seconds. ROS2 (Verwer et al., 1999) is L-stable and
second order for *any* matrix W = I - gamma h A, so A only has to capture the
stiff couplings: tyre slip slopes, rolling and spin friction slopes, and the
electrical equations. Its structure (each wheel couples to its current and to
the three platform velocities) lets W k = b be solved by eliminating the
currents and wheel speeds per wheel and a 3x3 solve for the platform, in plain
Python scalars.
"""

from __future__ import annotations

import math

from bench.plant.constants import PlantConstants
from bench.plant.dynamics import I0, N_STATE, OMEGA, VCX, VCY, W0, WheelContact, rolling_slope

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def w_solve(p: PlantConstants, contact: WheelContact, Fz: list[float], w: list[float],
            spin_slope: float, g: float, b: list[float]) -> list[float]:
    """Solve (I - g A) k = b for the plant's stiff Jacobian approximation A.

    ``w``: wheel speeds at which A is taken; ``spin_slope``: d(sum M_z)/dOmega.
    Rows of the pose and the energy quadratures are identity rows.
    """
    k = list(b)
    G_t = p.eta * p.n * p.k_m
    r = p.r
    Iw = p.I_w
    d_i = 1.0 + g * p.R_a / p.L_a
    beta0 = g * (p.k_e * p.n / p.L_a) / d_i
    cx, cy = contact.cx, contact.cy
    P = [0.0] * 4
    Q = [0.0] * 4
    alpha = [0.0] * 4
    beta = [0.0] * 4
    Sc = Scy = Scyy = T = Ty = Tyy = Pp = Ppy = Sd = Sdx = Sdxx = 0.0
    for j in range(4):
        a_j = (r * r * cx[j] + rolling_slope(p, Fz[j], w[j])) / Iw
        alpha[j] = b[I0 + j] / d_i
        # while the current limiter sets the voltage, di/dt no longer depends on omega
        beta[j] = 0.0 if contact.current_limited[j] else beta0
        Dw = 1.0 + g * a_j + g * G_t * beta[j] / Iw
        P[j] = (b[W0 + j] + g * G_t * alpha[j] / Iw) / Dw
        Q[j] = g * r * cx[j] / (Iw * Dw)
        yj, xj = p.dy[j], p.dx[j]
        c = cx[j]
        Sc += c
        Scy += c * yj
        Scyy += c * yj * yj
        crq = c * r * Q[j]
        T += crq
        Ty += crq * yj
        Tyy += crq * yj * yj
        crp = c * r * P[j]
        Pp += crp
        Ppy += crp * yj
        d = cy[j]
        Sd += d
        Sdx += d * xj
        Sdxx += d * xj * xj
    gm, gI = g / p.m, g / p.I_z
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
        kw = P[j] + Q[j] * (kx - p.dy[j] * kO)
        k[W0 + j] = kw
        k[I0 + j] = alpha[j] - beta[j] * kw
    return k


def ros2_step(p: PlantConstants, y: list[float], h: float, f0: list[float],
              contact0: WheelContact, Fz: list[float], spin_slope: float, f) -> list[float]:
    """One ROS2 step of size ``h`` from ``y`` with f0 = f(y) already known.

    ``f(y) -> dy`` evaluates the right-hand side with the same inputs (voltages,
    normal forces) as f0.
    """
    g = GAMMA * h
    w = y[W0:W0 + 4]
    k1 = w_solve(p, contact0, Fz, w, spin_slope, g, f0)
    y1 = [yi + h * ki for yi, ki in zip(y, k1, strict=False)]
    f1 = f(y1)
    b2 = [fi - 2.0 * ki for fi, ki in zip(f1, k1, strict=False)]
    k2 = w_solve(p, contact0, Fz, w, spin_slope, g, b2)
    h1, h2 = 1.5 * h, 0.5 * h
    return [yi + h1 * a + h2 * c for yi, a, c in zip(y, k1, k2, strict=False)]


__all__ = ["GAMMA", "N_STATE", "ros2_step", "w_solve"]
