"""What the plant shows at one instant, as one flat vector (compiled).

The observation vector holds, in this order, the columns the bench records
every control period (``timeseries.csv``'s plant columns, SI units, wheel
order 1 FL, 2 FR, 3 RL, 4 RR), then the yaw acceleration and the wheel angles
(which the encoders count). :func:`observe_into` fills it from the state with
one RHS evaluation, so a recorder can copy it without building Python objects.
"""

from __future__ import annotations

import math

import numpy as np
from skidbench.bench.plant.constants import P_M, P_XC, P_YC
from skidbench.bench.plant.dynamics import (
    CT_FX,
    CT_FY,
    CT_LAM,
    CT_M,
    CT_SX,
    CT_TAN_A,
    CT_U,
    E_ABS0,
    I0,
    N_CONTACT,
    N_STATE,
    OMEGA,
    PSI,
    THETA0,
    VCX,
    VCY,
    W0,
    X,
    Y,
    rhs_into,
)
from skidbench.bench.plant.jit import kernel
from skidbench.bench.plant.loads import loads_into


def _wheels(prefix: str) -> list[str]:
    return [f"{prefix}{j}" for j in range(1, 5)]


OBSERVATION = (["t", "X", "Y", "psi", "vx", "vy", "Omega"] + _wheels("omega") + _wheels("i")
               + _wheels("u") + _wheels("Fz") + _wheels("Fx") + _wheels("Fy") + _wheels("sx")
               + _wheels("lam") + _wheels("alpha") + _wheels("M") + _wheels("P")
               + _wheels("E") + ["ax", "ay", "Omega_dot"] + _wheels("theta"))
"""Names of the observation vector's entries. M = driving torque (the gear's output,
directional efficiency: bench.plant.dynamics.gear_torque), P = |u i|,
E = its exact time integral since the start (J), ax, ay = CoM acceleration in {A} axes."""
N_OBSERVATION = len(OBSERVATION)
N_RECORDED = OBSERVATION.index("Omega_dot")
"""The first N_RECORDED entries are the recorded plant columns."""
(O_T, O_X, O_Y, O_PSI, O_VX, O_VY, O_OMEGA) = range(7)
O_W, O_I, O_U, O_FZ, O_FX, O_FY, O_SX, O_LAM, O_ALPHA, O_M, O_P, O_E = range(7, 55, 4)
O_AX, O_AY, O_OMEGA_DOT = 55, 56, 57
O_THETA = 58


@kernel
def observe_into(P: np.ndarray, y: np.ndarray, u: np.ndarray, Fz: np.ndarray, rho: np.ndarray,
                 t: float, out: np.ndarray, a_C: np.ndarray, own_loads: bool) -> None:
    """Fill ``out`` (N_OBSERVATION) from the state ``y`` with the held voltages ``u``.

    With ``own_loads`` the normal forces and patch radii are first computed into
    ``Fz``, ``rho`` from the CoM acceleration ``a_C`` (as the step takes them);
    otherwise ``Fz``, ``rho`` are given.
    """
    if own_loads:
        loads_into(P, a_C, Fz, rho)
    dy = np.empty(N_STATE)
    c = np.empty((N_CONTACT, 4))
    sFx, sFy = rhs_into(P, y, u, Fz, rho, dy, c, True)
    Om = y[OMEGA]
    out[O_T] = t
    out[O_X] = y[X]
    out[O_Y] = y[Y]
    out[O_PSI] = y[PSI]
    out[O_VX] = y[VCX] + Om * P[P_YC]
    out[O_VY] = y[VCY] - Om * P[P_XC]
    out[O_OMEGA] = Om
    for j in range(4):
        cur = y[I0 + j]
        uj = c[CT_U, j]
        out[O_W + j] = y[W0 + j]
        out[O_I + j] = cur
        out[O_U + j] = uj
        out[O_FZ + j] = Fz[j]
        out[O_FX + j] = c[CT_FX, j]
        out[O_FY + j] = c[CT_FY, j]
        out[O_SX + j] = c[CT_SX, j]
        out[O_LAM + j] = c[CT_LAM, j]
        out[O_ALPHA + j] = math.atan(c[CT_TAN_A, j])
        out[O_M + j] = c[CT_M, j]
        out[O_P + j] = abs(uj * cur)
        out[O_E + j] = y[E_ABS0 + j]
        out[O_THETA + j] = y[THETA0 + j]
    out[O_AX] = sFx / P[P_M]
    out[O_AY] = sFy / P[P_M]
    out[O_OMEGA_DOT] = dy[OMEGA]


assert OBSERVATION.index("ax") == O_AX and OBSERVATION.index("theta1") == O_THETA
assert OBSERVATION.index("E1") == O_E and N_OBSERVATION == O_THETA + 4
