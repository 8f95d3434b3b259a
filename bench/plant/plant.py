"""The emulated robot's physics as one stateful object: voltages in, motion out.

The physics runs in the compiled kernel (:mod:`skidbench.bench.plant.jit`): ``step`` is one
call of :func:`skidbench.bench.plant.integrator.advance`, ``observe`` one of
:func:`skidbench.bench.plant.observe.observe_into`. This object holds the state and the
few Python-side decisions (sub-step count, time).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from skidbench.bench.plant import jit
from skidbench.bench.plant.constants import N_PARAM, P_NPATCH, P_UMAX, PlantConstants
from skidbench.bench.plant.dynamics import (
    E_ABS0,
    E_IN0,
    I0,
    N_STATE,
    OMEGA,
    Q_COPPER,
    Q_GEAR,
    Q_ROLL,
    Q_SLIP,
    Q_SPIN,
    VCX,
    VCY,
    W0,
)
from skidbench.bench.plant.integrator import advance, substep
from skidbench.bench.plant.loads import loads_into
from skidbench.bench.plant.observe import (
    N_OBSERVATION,
    O_ALPHA,
    O_AX,
    O_AY,
    O_E,
    O_FX,
    O_FY,
    O_FZ,
    O_I,
    O_LAM,
    O_M,
    O_OMEGA,
    O_OMEGA_DOT,
    O_P,
    O_PSI,
    O_SX,
    O_T,
    O_THETA,
    O_U,
    O_VX,
    O_VY,
    O_W,
    O_X,
    O_Y,
    observe_into,
)
from skidbench.bench.scenario import Scenario

SUBSTEP_TOLERANCE = 1e-9
"""Relative slack when counting sub-steps: a period of exactly Ts keeps ``substeps``."""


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
    torque: tuple[float, ...]  # driving torque (gear output, directional efficiency)
    power: tuple[float, ...]  # |u i|
    energy: tuple[float, ...]  # integral of |u i| per wheel
    ax: float  # inertial acceleration of the centre of mass, in {A} axes (m/s^2)
    ay: float
    Omega_dot: float  # yaw acceleration (rad/s^2)
    theta: tuple[float, ...]  # wheel spin angles (rad), what the encoders count

    @classmethod
    def from_observation(cls, o: Sequence[float]) -> PlantSnapshot:
        """The snapshot of an observation vector (a list; :mod:`skidbench.bench.plant.observe`)."""
        v = tuple(o)  # its slices are the per-wheel tuples; fields in declaration order
        return cls(
            v[O_T], v[O_X], v[O_Y], v[O_PSI], v[O_VX], v[O_VY], v[O_OMEGA],
            v[O_W:O_W + 4], v[O_I:O_I + 4], v[O_U:O_U + 4], v[O_FZ:O_FZ + 4],
            v[O_FX:O_FX + 4], v[O_FY:O_FY + 4], v[O_SX:O_SX + 4], v[O_LAM:O_LAM + 4],
            v[O_ALPHA:O_ALPHA + 4], v[O_M:O_M + 4], v[O_P:O_P + 4], v[O_E:O_E + 4],
            v[O_AX], v[O_AY], v[O_OMEGA_DOT], v[O_THETA:O_THETA + 4])


def initial_state() -> np.ndarray:
    """The robot at rest at the origin, heading along X."""
    return np.zeros(N_STATE)


def substep_count(dt: float, Ts: float, substeps: int) -> int:
    """Sub-steps for a step of ``dt``: ``substeps`` per control period Ts, never longer ones.

    A long gap (a pause in SYNC, a slow host) is integrated with sub-steps no
    longer than the nominal Ts/substeps, so the step size stays bounded.
    """
    nominal = Ts / substeps
    return max(substeps, math.ceil(dt / nominal * (1.0 - SUBSTEP_TOLERANCE)))


class Plant:
    """Four-wheel skid-steered robot with DC drives (docs/MODEL.md), stepped with voltages held.

    ``step(u, dt)`` holds the commanded voltages for ``dt`` (zero-order hold, as a
    drive applies a PDO value) and integrates with ROS2 sub-steps: ``substeps``
    per control period, more for a longer ``dt`` (:func:`substep_count`).
    ``y`` is the state (float64 array, indices in :mod:`skidbench.bench.plant.dynamics`).
    A subclass may replace ``_loads`` (e.g. a robot on a stand); the sub-steps
    then take the loads from it.
    """

    def __init__(self, scenario: Scenario, y0: Sequence[float] | None = None) -> None:
        self.scenario = scenario
        self.p = PlantConstants.from_scenario(scenario)
        self._P = self.p.packed
        self.substeps = scenario.sim.substeps
        self.Ts = scenario.control.Ts
        self._nominal_up_to = self._nominal_bound()
        self.t = 0.0
        self._y = np.zeros(N_STATE)
        self.y = y0 if y0 is not None else initial_state()
        self.y0 = self._y.copy()
        self.a_C = np.zeros(2)
        self.u_cmd = np.zeros(4)
        self._obs = np.empty(N_OBSERVATION)
        self._Fz = np.empty(4)
        self._rho = np.empty(4)
        self._custom_loads = type(self)._loads is not Plant._loads
        ensure_compiled()

    @property
    def y(self) -> np.ndarray:
        """The state vector (the array itself: writes go into the plant)."""
        return self._y

    @y.setter
    def y(self, values: Sequence[float]) -> None:
        arr = np.asarray(values, dtype=np.float64)
        if arr.shape != (N_STATE,):
            raise ValueError(f"plant state needs {N_STATE} values, got {arr.size}")
        self._y = arr.copy()

    def set_wheel_speeds(self, omegas: Sequence[float], vx: float = 0.0) -> None:
        """Start rolling (tests): wheel speeds and platform speed without slip."""
        for j, w in enumerate(omegas):
            self._y[W0 + j] = w
        self._y[VCX] = vx
        self.y0 = self._y.copy()

    def set_constants(self, p: PlantConstants) -> None:
        """Use other constants from the next step on (a fault: the ground changes)."""
        self.p = p
        self._P = p.packed

    def set_supply(self, volts: float) -> None:
        """The supply voltage of the next steps (the kernel's U_max; a battery that sags)."""
        self._P[P_UMAX] = volts

    def _loads(self) -> tuple[np.ndarray, np.ndarray]:
        """Normal forces and patch radii from the last CoM acceleration.

        (docs/MODEL.md's loop break.)
        """
        loads_into(self._P, self.a_C, self._Fz, self._rho)
        return self._Fz, self._rho

    def _nominal_bound(self) -> float:
        """A step up to this long takes the nominal ``substeps`` (a period and its round-off).

        :func:`substep_count` never decreases with ``dt`` (each of its float operations is
        monotonic), so one check at the bound covers every shorter step.
        """
        bound = self.Ts * (1.0 + 0.5 * SUBSTEP_TOLERANCE)
        return bound if substep_count(bound, self.Ts, self.substeps) == self.substeps else self.Ts

    def substeps_for(self, dt: float) -> int:
        """The sub-steps ``step`` takes for ``dt`` (> 0): :func:`substep_count`, short-cut for
        the steps of about one period (every SYNC's)."""
        if dt <= self._nominal_up_to:
            return self.substeps
        return substep_count(dt, self.Ts, self.substeps)

    def step(self, u_cmd: Sequence[float], dt: float) -> None:
        """Advance by ``dt`` with the commanded voltages held (supply and current limited)."""
        if dt <= 0.0:
            return
        n = self.substeps_for(dt)
        u = self.u_cmd
        u[:] = u_cmd
        if not self._custom_loads:
            advance(self._P, self._y, u, dt / n, n, self.a_C)
        else:
            np.clip(u, -self.p.U_max, self.p.U_max, out=u)
            for _ in range(n):
                Fz, rho = self._loads()
                substep(self._P, self._y, u, dt / n, np.asarray(Fz, dtype=np.float64),
                        np.asarray(rho, dtype=np.float64), self.a_C)
        self.t += dt

    def observe(self, out: np.ndarray | None = None) -> np.ndarray:
        """The observation vector now (:data:`skidbench.bench.plant.observe.OBSERVATION`), into
        ``out``.

        One RHS evaluation at the present state with the held voltages; the loads
        from the last CoM acceleration, as the step uses them.
        """
        out = self._obs if out is None else out
        if not self._custom_loads:
            observe_into(self._P, self._y, self.u_cmd, self._Fz, self._rho, self.t, out,
                         self.a_C, True)
            return out
        Fz, rho = self._loads()
        observe_into(self._P, self._y, self.u_cmd, np.asarray(Fz, dtype=np.float64),
                     np.asarray(rho, dtype=np.float64), self.t, out, self.a_C, False)
        return out

    def snapshot(self, out: np.ndarray | None = None) -> PlantSnapshot:
        """The full true state now, as a record (``out``: the observation buffer to fill)."""
        return PlantSnapshot.from_observation(self.observe(out).tolist())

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
        integrator conserves energy (docs/MODEL.md's bookkeeping).
        """
        y, y0 = self._y.tolist(), [float(v) for v in self.y0]
        now, start = self._stored(y), self._stored(y0)
        ledger = {"electric_in": sum(y[E_IN0:E_IN0 + 4]) - sum(y0[E_IN0:E_IN0 + 4])}
        for key in now:
            ledger[key] = now[key] - start[key]
        for key, idx in (("copper_loss", Q_COPPER), ("gear_loss", Q_GEAR),
                         ("tyre_slip", Q_SLIP), ("rolling_resistance", Q_ROLL),
                         ("spin_friction", Q_SPIN)):
            ledger[key] = y[idx] - y0[idx]
        ledger["residual"] = ledger["electric_in"] - sum(
            v for k, v in ledger.items() if k != "electric_in")
        ledger["electric_abs"] = sum(y[E_ABS0:E_ABS0 + 4]) - sum(y0[E_ABS0:E_ABS0 + 4])
        return ledger


def _compiled_functions():
    """The kernel's entry points (for the compile report)."""
    from skidbench.bench.plant import dynamics, integrator, loads, observe, patches, tyre

    for mod in (tyre, patches, loads, dynamics, integrator, observe):
        for value in vars(mod).values():
            if hasattr(value, "stats") and hasattr(value, "py_func"):
                yield value


_COMPILED = False


def ensure_compiled() -> None:
    """Compile (or load from the cache) every kernel entry point once per process.

    A cold cache takes several seconds; :func:`skidbench.bench.plant.jit.compile_notice`
    says so on stderr instead of stalling silently.
    """
    global _COMPILED
    if _COMPILED:
        return
    _COMPILED = True
    with jit.compile_notice("physics kernel", _compiled_functions):
        _warm_up()


def _warm_up() -> None:
    """Call each entry point a plain Plant uses once, with the argument types it uses.

    (``substep`` and ``loads_into``, for a Plant whose ``_loads`` is replaced, load
    on first use.)
    """
    P = np.ones(N_PARAM)
    P[P_NPATCH] = 0.0
    y = np.zeros(N_STATE)
    u = np.zeros(4)
    a_C = np.zeros(2)
    Fz, rho = np.zeros(4), np.zeros(4)
    advance(P, y, u, 1e-4, 1, a_C)
    observe_into(P, y, u, Fz, rho, 0.0, np.empty(N_OBSERVATION), a_C, True)
