"""Reference plant: the same equations integrated by scipy's Radau at tight tolerances.

It differs from :class:`bench.plant.plant.Plant` only where the fast plant makes a
numerical choice: the load-transfer loop is solved exactly at every evaluation
(fixed point, instead of the previous step's acceleration) and the current
limit follows the wheel speed continuously. It exists to measure the fast
plant's integration error.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.integrate import solve_ivp

from bench.plant.dynamics import rhs
from bench.plant.loads import normal_forces, patch_radii
from bench.plant.plant import Plant
from bench.scenario import Scenario


class ReferencePlant(Plant):
    """Drop-in replacement for Plant, integrated with Radau (rtol, atol given)."""

    def __init__(self, scenario: Scenario, rtol: float = 1e-9, atol: float = 1e-10) -> None:
        super().__init__(scenario)
        self.rtol = rtol
        self.atol = atol
        self.evaluations = 0

    def _solve_loads(self, y: list[float], u: Sequence[float]) -> list[float]:
        """Normal forces consistent with the accelerations they produce (fixed point)."""
        p = self.p
        a = self.a_C
        for _ in range(50):
            Fz = normal_forces(p, *a)
            rho = patch_radii(p, Fz)
            dy, c = rhs(p, y, list(u), Fz, rho)
            a_new = (c.sum_Fx / p.m, c.sum_Fy / p.m)
            if abs(a_new[0] - a[0]) + abs(a_new[1] - a[1]) < 1e-12:
                break
            a = a_new
        self.a_C = a_new
        return dy

    def _fun(self, _t: float, yy: np.ndarray, u_cmd: Sequence[float]) -> list[float]:
        self.evaluations += 1
        return self._solve_loads(yy.tolist(), u_cmd)

    def step(self, u_cmd: Sequence[float], dt: float) -> None:
        if dt <= 0.0:
            return
        self.u_cmd = [min(max(v, -self.p.U_max), self.p.U_max) for v in u_cmd]
        sol = solve_ivp(self._fun, (self.t, self.t + dt), np.asarray(self.y), method="Radau",
                        rtol=self.rtol, atol=self.atol, args=(self.u_cmd,))
        if not sol.success:
            raise RuntimeError(f"reference integrator failed at t={self.t:.4f}: {sol.message}")
        self.y = sol.y[:, -1].tolist()
        self.t += dt
