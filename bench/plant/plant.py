"""The emulated robot's physics as one stateful object: voltages in, motion out."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from bench.plant.constants import PlantConstants
from bench.plant.dynamics import (
    E_ABS0,
    E_IN0,
    I0,
    N_STATE,
    OMEGA,
    PSI,
    Q_COPPER,
    Q_GEAR,
    Q_ROLL,
    Q_SLIP,
    Q_SPIN,
    THETA0,
    VCX,
    VCY,
    W0,
    X,
    Y,
    rhs,
    spin_torque_slope,
)
from bench.plant.integrator import ros2_step
from bench.plant.loads import normal_forces, patch_radii
from bench.scenario import Scenario


@dataclass(slots=True)
class PlantSnapshot:
    """The plant's true state at one instant, with the contact quantities (SI units)."""

    t: float
    X: float
    Y: float
    psi: float
    vx: float  # velocity of A in {A}
    vy: float
    Omega: float
    omega: tuple[float, ...]
    current: tuple[float, ...]
    u: tuple[float, ...]  # applied voltages
    Fz: tuple[float, ...]
    Fx: tuple[float, ...]
    Fy: tuple[float, ...]
    sx: tuple[float, ...]
    lam: tuple[float, ...]
    alpha: tuple[float, ...]
    torque: tuple[float, ...]  # driving torque eta n k_m i
    power: tuple[float, ...]  # |u i|
    energy: tuple[float, ...]  # integral of |u i| per wheel
    ax: float  # inertial acceleration of the centre of mass, in {A} axes (m/s^2)
    ay: float
    Omega_dot: float  # yaw acceleration (rad/s^2)
    theta: tuple[float, ...]  # wheel spin angles (rad), what the encoders count


def initial_state() -> list[float]:
    """The robot at rest at the origin, heading along X."""
    return [0.0] * N_STATE


class Plant:
    """Four-wheel skid-steered robot with DC drives (MODEL.md), stepped with voltages held.

    ``step(u, dt)`` holds the commanded voltages for ``dt`` (zero-order hold, as a
    drive applies a PDO value) and integrates with ``substeps`` ROS2 steps.
    """

    def __init__(self, scenario: Scenario, y0: Sequence[float] | None = None) -> None:
        self.scenario = scenario
        self.p = PlantConstants.from_scenario(scenario)
        self.substeps = scenario.sim.substeps
        self.t = 0.0
        self.y = list(y0) if y0 is not None else initial_state()
        if len(self.y) != N_STATE:
            raise ValueError(f"plant state needs {N_STATE} values, got {len(self.y)}")
        self.y0 = list(self.y)
        self.a_C = (0.0, 0.0)
        self.u_cmd = [0.0] * 4

    def set_wheel_speeds(self, omegas: Sequence[float], vx: float = 0.0) -> None:
        """Start rolling (tests): wheel speeds and platform speed without slip."""
        for j, w in enumerate(omegas):
            self.y[W0 + j] = w
        self.y[VCX] = vx
        self.y0 = list(self.y)

    def _loads(self) -> tuple[list[float], list[float]]:
        """Normal forces from the last CoM acceleration (MODEL.md breaks the loop so)."""
        Fz = normal_forces(self.p, *self.a_C)
        return Fz, patch_radii(self.p, Fz)

    def step(self, u_cmd: Sequence[float], dt: float) -> None:
        """Advance by ``dt`` with the commanded voltages held (supply and current limited)."""
        if dt <= 0.0:
            return
        p = self.p
        h = dt / self.substeps
        u = self.u_cmd = [min(max(v, -p.U_max), p.U_max) for v in u_cmd]
        for _ in range(self.substeps):
            Fz, rho = self._loads()
            f0, contact = rhs(p, self.y, u, Fz, rho)
            self.a_C = (contact.sum_Fx / p.m, contact.sum_Fy / p.m)

            def f(yy: list[float], u=u, Fz=Fz, rho=rho) -> list[float]:
                return rhs(p, yy, u, Fz, rho, False)[0]

            self.y = ros2_step(p, self.y, h, f0, contact, Fz,
                               spin_torque_slope(p, Fz, rho, self.y[OMEGA]), f)
        self.t += dt

    def snapshot(self) -> PlantSnapshot:
        """The full true state now (one extra RHS evaluation for the contact forces)."""
        p, y = self.p, self.y
        Fz, rho = self._loads()
        dy, c = rhs(p, y, self.u_cmd, Fz, rho)
        u = c.u
        cur = tuple(y[I0:I0 + 4])
        Om = y[OMEGA]
        return PlantSnapshot(
            t=self.t, X=y[X], Y=y[Y], psi=y[PSI],
            vx=y[VCX] + Om * p.y_C, vy=y[VCY] - Om * p.x_C, Omega=Om,
            omega=tuple(y[W0:W0 + 4]), current=cur, u=tuple(u), Fz=tuple(Fz),
            Fx=tuple(c.Fx), Fy=tuple(c.Fy), sx=tuple(c.s_x), lam=tuple(c.lam),
            alpha=tuple(math.atan(t) for t in c.tan_alpha),
            torque=tuple(p.torque_per_amp * i for i in cur),
            power=tuple(abs(a * b) for a, b in zip(u, cur, strict=True)),
            energy=tuple(y[E_ABS0:E_ABS0 + 4]),
            ax=c.sum_Fx / p.m, ay=c.sum_Fy / p.m, Omega_dot=dy[OMEGA],
            theta=tuple(y[THETA0:THETA0 + 4]),
        )

    # energy bookkeeping -------------------------------------------------------------
    def _stored(self, y: list[float]) -> dict[str, float]:
        p = self.p
        return {
            "kinetic_platform": 0.5 * p.m * (y[VCX] ** 2 + y[VCY] ** 2)
            + 0.5 * p.I_z * y[OMEGA] ** 2,
            "kinetic_wheels": 0.5 * p.I_w * sum(w * w for w in y[W0:W0 + 4]),
            "magnetic": 0.5 * p.L_a * sum(i * i for i in y[I0:I0 + 4]),
        }

    def energy_ledger(self) -> dict[str, float]:
        """Electric energy in against where it went since the start (J).

        ``residual`` = electric_in minus every other term; it measures how well the
        integrator conserves energy (MODEL.md's bookkeeping).
        """
        y = self.y
        now, start = self._stored(y), self._stored(self.y0)
        ledger = {"electric_in": sum(y[E_IN0:E_IN0 + 4]) - sum(self.y0[E_IN0:E_IN0 + 4])}
        for key in now:
            ledger[key] = now[key] - start[key]
        for key, idx in (("copper_loss", Q_COPPER), ("gear_loss", Q_GEAR),
                         ("tyre_slip", Q_SLIP), ("rolling_resistance", Q_ROLL),
                         ("spin_friction", Q_SPIN)):
            ledger[key] = y[idx] - self.y0[idx]
        ledger["residual"] = ledger["electric_in"] - sum(
            v for k, v in ledger.items() if k != "electric_in")
        ledger["electric_abs"] = sum(y[E_ABS0:E_ABS0 + 4]) - sum(self.y0[E_ABS0:E_ABS0 + 4])
        return ledger
