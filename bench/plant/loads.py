"""Normal forces with load transfer and the contact patch (docs/MODEL.md 'Normal forces').

The compiled ``*_into`` functions write into arrays (the kernel's form, over
the packed constants of :class:`PlantConstants`); ``normal_forces`` and
``patch_radii`` are the same for Python callers.
"""

from __future__ import annotations

import numpy as np
from skidbench.bench.plant.constants import (
    P_B,
    P_H,
    P_KZ,
    P_L,
    P_M,
    P_R,
    P_W,
    P_WX,
    P_WY,
    P_XC,
    P_YC,
    G,
    PlantConstants,
)
from skidbench.bench.plant.jit import kernel
from skidbench.bench.plant.tyre import contact_length, mean_patch_radius


@kernel
def normal_forces_into(P: np.ndarray, a_x: float, a_y: float, Fz: np.ndarray) -> None:
    """Fz_i of a rigid platform on four equal springs, clamped >= 0 (a lifted wheel carries 0).

    ``a_x``, ``a_y``: acceleration of the centre of mass in {A} (m/s^2).
    """
    m = P[P_M]
    mg = m * G
    pitch = (mg * P[P_XC] - m * a_x * P[P_H]) / (P[P_L] * P[P_L])
    roll = (mg * P[P_YC] - m * a_y * P[P_H]) / (P[P_W] * P[P_W])
    base = 0.25 * mg
    for j in range(4):
        Fz[j] = max(base + P[P_WX + j] * pitch + P[P_WY + j] * roll, 0.0)


@kernel
def patch_radii_into(P: np.ndarray, Fz: np.ndarray, rho: np.ndarray) -> None:
    """Mean contact-patch radius rho_i of each wheel (m), from its deflection Fz/k_z."""
    for j in range(4):
        rho[j] = mean_patch_radius(contact_length(Fz[j], P[P_KZ], P[P_R]), P[P_B])


@kernel
def loads_into(P: np.ndarray, a_C: np.ndarray, Fz: np.ndarray, rho: np.ndarray) -> None:
    """Normal forces and patch radii for the CoM acceleration ``a_C`` = (a_x, a_y)."""
    normal_forces_into(P, a_C[0], a_C[1], Fz)
    patch_radii_into(P, Fz, rho)


def normal_forces(p: PlantConstants, a_x: float, a_y: float) -> list[float]:
    """Fz_i (N) for the CoM acceleration (a_x, a_y) in {A}; see :func:`normal_forces_into`."""
    Fz = np.empty(4)
    normal_forces_into(p.packed, float(a_x), float(a_y), Fz)
    return Fz.tolist()


def patch_radii(p: PlantConstants, Fz) -> list[float]:
    """Mean contact-patch radius rho_i of each wheel (m) for the normal forces ``Fz``."""
    rho = np.empty(4)
    patch_radii_into(p.packed, np.asarray(Fz, dtype=np.float64), rho)
    return rho.tolist()
