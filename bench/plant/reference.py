"""Reference plant: the same equations integrated by scipy's Radau at tight tolerances.

It differs from :class:`skidbench.bench.plant.plant.Plant` only where the fast plant makes a
numerical choice: the load-transfer loop is solved exactly at every evaluation
(fixed point, instead of the previous step's acceleration) and the current
limit follows the wheel speed continuously. It exists to measure the fast
plant's integration error.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.integrate import solve_ivp
from skidbench.bench.plant.constants import P_M, P_UMAX
from skidbench.bench.plant.dynamics import N_CONTACT, N_STATE, rhs_into
from skidbench.bench.plant.jit import kernel
from skidbench.bench.plant.loads import loads_into
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import Scenario


@kernel
def consistent_rhs_into(P: np.ndarray, y: np.ndarray, u: np.ndarray, a_C: np.ndarray,
                        dy: np.ndarray) -> None:
    """dy/dt with normal forces consistent with the accelerations they produce.

    Fixed-point iteration on the CoM acceleration ``a_C`` (start value in, the
    converged value out), at most 50 rounds, 1e-12 m/s^2.
    """
    Fz = np.empty(4)
    rho = np.empty(4)
    contact = np.empty((N_CONTACT, 4))
    a_x, a_y = a_C[0], a_C[1]
    for _ in range(50):
        a_C[0], a_C[1] = a_x, a_y
        loads_into(P, a_C, Fz, rho)
        sFx, sFy = rhs_into(P, y, u, Fz, rho, dy, contact, True)
        nx, ny = sFx / P[P_M], sFy / P[P_M]
        if abs(nx - a_x) + abs(ny - a_y) < 1e-12:
            a_x, a_y = nx, ny
            break
        a_x, a_y = nx, ny
    a_C[0], a_C[1] = a_x, a_y


class ReferencePlant(Plant):
    """Drop-in replacement for Plant, integrated with Radau (rtol, atol given)."""

    def __init__(self, scenario: Scenario, rtol: float = 1e-9, atol: float = 1e-10) -> None:
        super().__init__(scenario)
        self.rtol = rtol
        self.atol = atol
        self.evaluations = 0

    def _fun(self, _t: float, yy: np.ndarray, u: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        dy = np.empty(N_STATE)
        consistent_rhs_into(self._P, np.ascontiguousarray(yy, dtype=np.float64), u, self.a_C,
                            dy)
        return dy

    def step(self, u_cmd: Sequence[float], dt: float) -> None:
        if dt <= 0.0:
            return
        U_max = self._P[P_UMAX]
        self.u_cmd[:] = np.clip(np.asarray(u_cmd, dtype=np.float64), -U_max, U_max)
        sol = solve_ivp(self._fun, (self.t, self.t + dt), self.y, method="Radau",
                        rtol=self.rtol, atol=self.atol, args=(self.u_cmd.copy(),))
        if not sol.success:
            raise RuntimeError(f"reference integrator failed at t={self.t:.4f}: {sol.message}")
        self.y = sol.y[:, -1]
        self.t += dt
