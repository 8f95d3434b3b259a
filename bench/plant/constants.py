"""Flattened plant constants: the scenario's values in the form the physics uses.

:class:`PlantConstants` names every number; :attr:`PlantConstants.packed` is the
same numbers as one float64 array, the form the compiled kernel reads (indices
``P_*`` below; per-wheel values are four consecutive entries from ``P_*``),
followed by the ground patches (their count at ``P_NPATCH``, then
:func:`skidbench.bench.terrain.pack_patches`'s layout).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from skidbench.bench.scenario import Scenario
from skidbench.bench.terrain import GroundPatch, pack_patches

G = 9.81
"""Gravitational acceleration (m/s^2)."""

SCALARS = ("m", "I_z", "I_w", "r", "b", "h", "x_C", "y_C", "k_z", "L", "W", "f_r", "C_s",
           "C_alpha", "eps_r", "v_eps", "k_spin", "k_roll", "R_a", "L_a", "k_m", "k_e", "n",
           "eta", "U_max", "I_max", "spin_shared")
"""The scalar fields, in the order of the packed array."""
WHEEL_VALUES = ("wheel_x", "wheel_y", "dx", "dy", "mu_s", "mu_k")
"""The per-wheel fields (four values each), after the scalars."""

(P_M, P_IZ, P_IW, P_R, P_B, P_H, P_XC, P_YC, P_KZ, P_L, P_W, P_FR, P_CS, P_CALPHA, P_EPSR,
 P_VEPS, P_KSPIN, P_KROLL, P_RA, P_LA, P_KM, P_KE, P_N, P_ETA, P_UMAX, P_IMAX,
 P_SPIN_SHARED) = range(27)
P_WX, P_WY, P_DX, P_DY, P_MUS, P_MUK = range(27, 51, 4)
P_NPATCH = 51
"""The number of ground patches; their data follows (bench.plant.patches)."""
N_PARAM = 52
"""Length of the packed constants without patches (a scenario's array may be longer)."""


@dataclass(frozen=True)
class PlantConstants:
    """Every number the plant equations need, precomputed once (SI units)."""

    m: float
    I_z: float
    I_w: float
    r: float
    b: float
    h: float
    x_C: float
    y_C: float
    k_z: float
    wheel_x: tuple[float, ...]
    wheel_y: tuple[float, ...]
    dx: tuple[float, ...]  # x_i - x_C
    dy: tuple[float, ...]  # y_i - y_C
    L: float
    W: float
    mu_s: tuple[float, ...]
    mu_k: tuple[float, ...]
    f_r: float
    C_s: float
    C_alpha: float
    eps_r: float
    v_eps: float
    k_spin: float
    k_roll: float
    R_a: float
    L_a: float
    k_m: float
    k_e: float
    n: float
    eta: float
    U_max: float
    I_max: float
    patches: tuple[GroundPatch, ...] = ()
    spin_shared: float = 0.0  # 1.0: ground.spin_model = "shared" (tyre.spin_torque_shared)

    @cached_property
    def packed(self) -> np.ndarray:
        """Every constant in one float64 array (the compiled kernel's parameter vector)."""
        values = [float(getattr(self, k)) for k in SCALARS]
        for k in WHEEL_VALUES:
            values += [float(v) for v in getattr(self, k)]
        values += pack_patches(self.patches)
        return np.array(values, dtype=np.float64)

    @property
    def torque_per_amp(self) -> float:
        """Wheel torque per motor ampere while motoring, eta n k_m (N m/A; back-driven:
        n k_m/eta)."""
        return self.eta * self.n * self.k_m

    @property
    def emf_per_wheel_speed(self) -> float:
        """Back-EMF per wheel speed k_e n (V s/rad)."""
        return self.k_e * self.n

    @classmethod
    def from_scenario(cls, sc: Scenario) -> PlantConstants:
        rb, gr, dr = sc.robot, sc.ground, sc.drives
        geo = rb.geometry
        wx, wy = geo.wheel_x, geo.wheel_y
        return cls(
            m=rb.mass, I_z=rb.inertia_z, I_w=sc.wheel_spin_inertia, r=rb.wheel_radius,
            b=rb.tread_width, h=rb.com_height, x_C=rb.com_x, y_C=rb.com_y,
            k_z=rb.tyre_radial_stiffness, wheel_x=wx, wheel_y=wy,
            dx=tuple(x - rb.com_x for x in wx), dy=tuple(y - rb.com_y for y in wy),
            L=rb.axle_distance, W=rb.track, mu_s=gr.mu_s, mu_k=gr.mu_k,
            f_r=gr.rolling_resistance, C_s=gr.C_s, C_alpha=gr.C_alpha, eps_r=gr.eps_r,
            v_eps=gr.v_eps, k_spin=gr.sign_k_spin, k_roll=gr.sign_k_roll,
            R_a=dr.R_a, L_a=dr.L_a, k_m=dr.k_m, k_e=dr.k_e, n=dr.n, eta=dr.eta,
            U_max=dr.U_max, I_max=dr.I_max, patches=gr.patches,
            spin_shared=1.0 if gr.spin_model == "shared" else 0.0,
        )
