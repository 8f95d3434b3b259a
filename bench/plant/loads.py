"""Normal forces with load transfer and the contact patch (MODEL.md 'Normal forces')."""

from __future__ import annotations

from bench.plant.constants import G, PlantConstants
from bench.plant.tyre import contact_length, mean_patch_radius


def normal_forces(p: PlantConstants, a_x: float, a_y: float) -> list[float]:
    """Fz_i of a rigid platform on four equal springs, clamped >= 0 (a lifted wheel carries 0).

    ``a_x``, ``a_y``: acceleration of the centre of mass in {A} (m/s^2).
    """
    mg = p.m * G
    pitch = (mg * p.x_C - p.m * a_x * p.h) / (p.L * p.L)
    roll = (mg * p.y_C - p.m * a_y * p.h) / (p.W * p.W)
    base = 0.25 * mg
    return [max(base + x * pitch + y * roll, 0.0)
            for x, y in zip(p.wheel_x, p.wheel_y, strict=True)]


def patch_radii(p: PlantConstants, Fz: list[float]) -> list[float]:
    """Mean contact-patch radius rho_i of each wheel (m), from its deflection Fz/k_z."""
    return [mean_patch_radius(contact_length(f, p.k_z, p.r), p.b) for f in Fz]
