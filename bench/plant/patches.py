"""Ground properties at a wheel's contact point: the scenario's patches, blended (compiled).

The patches follow the plant constants in the packed parameter vector
(:func:`skidbench.bench.terrain.pack_patches`): at ``P[P_NPATCH]`` their count, then per
patch its vertex count, the six properties (NaN: the value underneath), its
bounding box and its vertices.

Crossing an edge: a wheel's contact patch has the length l of its contact
(from F_z, as the spin torque's); while it crosses an edge part of it lies on
either side. A property changes from the value underneath to the patch's over
the distance l across the edge, as a smooth step (C^1: 3t^2 - 2t^3) of the
signed distance d of the contact point from the edge, t = d/l + 1/2: half-way
at the edge, fully inside l/2 within it. For a wheel crossing the edge at right
angles that is the contact's fraction inside the patch with the kinks at its
ends smoothed (same width, same value at the edge, same mean); the smooth step
keeps the right-hand side continuously differentiable, which the linearly
implicit integrator's accuracy relies on.
"""

from __future__ import annotations

import math

import numpy as np
from skidbench.bench.plant.constants import P_NPATCH
from skidbench.bench.plant.jit import kernel

N_PROPERTIES = 6
HEADER = 1 + N_PROPERTIES + 4
MIN_WIDTH = 1e-3
"""m: the blend width of a wheel that carries no load (its forces are zero anyway)."""


@kernel
def smooth_step(t: float) -> float:
    """0 below 0, 1 above 1, 3t^2 - 2t^3 between (continuous slope)."""
    if t <= 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    return t * t * (3.0 - 2.0 * t)


@kernel
def signed_distance(P: np.ndarray, start: int, n: int, x: float, y: float) -> float:
    """Distance of (x, y) from the polygon's boundary, > 0 inside (even-odd rule).

    The polygon's vertices are P[start:start + 2n] as x0, y0, x1, y1, ...
    """
    inside = False
    d2 = math.inf
    for i in range(n):
        ax, ay = P[start + 2 * i], P[start + 2 * i + 1]
        k = (i + 1) % n
        bx, by = P[start + 2 * k], P[start + 2 * k + 1]
        if (ay > y) != (by > y) and x < ax + (y - ay) * (bx - ax) / (by - ay):
            inside = not inside
        ex, ey = bx - ax, by - ay
        length2 = ex * ex + ey * ey
        s = ((x - ax) * ex + (y - ay) * ey) / length2 if length2 > 0.0 else 0.0
        s = min(max(s, 0.0), 1.0)
        dx, dy = x - (ax + s * ex), y - (ay + s * ey)
        d2 = min(d2, dx * dx + dy * dy)
    d = math.sqrt(d2)
    return d if inside else -d


@kernel
def patch_weight(P: np.ndarray, offset: int, x: float, y: float, width: float) -> float:
    """How much of the patch at ``offset`` a contact of length ``width`` at (x, y) is on, 0..1."""
    half = 0.5 * width
    if (x < P[offset + 7] - half or x > P[offset + 8] + half
            or y < P[offset + 9] - half or y > P[offset + 10] + half):
        return 0.0  # outside the bounding box by more than half the contact
    n = int(P[offset])
    d = signed_distance(P, offset + HEADER, n, x, y)
    return smooth_step(d / width + 0.5)


@kernel
def blend(value: float, target: float, w: float) -> float:
    """``value`` moved the fraction ``w`` towards ``target``; kept if the target is NaN."""
    return value if math.isnan(target) else value + w * (target - value)


@kernel
def ground_at(P: np.ndarray, x: float, y: float, width: float, mu_s: float, mu_k: float,
              f_r: float, C_s: float, C_alpha: float, eps_r: float
              ) -> tuple[float, float, float, float, float, float]:
    """The ground properties at (x, y) for a contact of length ``width`` (m).

    Start from the values outside every patch (the ground section's, given) and
    blend in each patch in order (later ones over earlier ones) by its
    :func:`patch_weight`; a property a patch does not set (NaN) is kept.
    """
    offset = P_NPATCH + 1
    for _ in range(int(P[P_NPATCH])):
        w = patch_weight(P, offset, x, y, width)
        if w > 0.0:
            mu_s = blend(mu_s, P[offset + 1], w)
            mu_k = blend(mu_k, P[offset + 2], w)
            f_r = blend(f_r, P[offset + 3], w)
            C_s = blend(C_s, P[offset + 4], w)
            C_alpha = blend(C_alpha, P[offset + 5], w)
            eps_r = blend(eps_r, P[offset + 6], w)
        offset += HEADER + 2 * int(P[offset])
    return mu_s, mu_k, f_r, C_s, C_alpha, eps_r
