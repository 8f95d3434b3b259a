"""Ground properties by position: patches of the ground and the named surfaces they may use.

A scenario's ``[[ground.patches]]`` (read and validated by :mod:`skidbench.bench.scenario`)
become :class:`GroundPatch` records: a polygon in the world frame (a rectangle
is a 4-vertex polygon) and the ground properties it sets, each either a value
or ``None`` (the value underneath: an earlier patch's, or the ground section's
per-wheel value). :func:`pack_patches` lays them out as the float64 numbers the
compiled kernel reads after the plant constants (:mod:`skidbench.bench.plant.patches`).

The named surfaces (``surface = "ice"``) are rubber tyre on surface figures
from published tables; see :data:`SURFACES` and docs/PARAMETERS.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

PATCH_PROPERTIES = ("mu_s", "mu_k", "rolling_resistance", "C_s", "C_alpha", "eps_r")
"""The ground properties a patch may set, in the kernel's order."""
RECTANGLE_KEYS = ("x_min", "x_max", "y_min", "y_max")
PATCH_KEYS = (*RECTANGLE_KEYS, "polygon", "surface", "name", *PATCH_PROPERTIES)
"""Every key a ``[[ground.patches]]`` table may have."""

CALIBRATION_SLIDING_SPEED = 1.11
"""m/s: the sliding speed at which F_x(lambda = 1) = mu_k F_z (docs/MODEL_NOTES.md); a named
surface's eps_r is (1 - mu_k/mu_s) / this speed, as for the shipped ground."""

REFERENCES = {
    "Wong": "J. Y. Wong, Theory of Ground Vehicles, 4th ed., Wiley 2008, ch. 1: the tables of "
            "average coefficients of road adhesion (peak and sliding values, rubber tyres) and "
            "of coefficients of rolling resistance (car and truck tyres)",
    "Noon": "R. K. Noon, Engineering Analysis of Vehicular Accidents, CRC Press 1994: the "
            "table of tyre-surface friction coefficients for accident reconstruction",
}
"""The sources the named surfaces cite by their short names."""
WONG = "Wong, road adhesion"
WONG_FR = "Wong, rolling resistance (car tyres)"
NOON = "Noon"


@dataclass(frozen=True)
class Surface:
    """A named ground surface for rubber tyres: friction, rolling resistance, their sources."""

    name: str
    mu_s: float
    mu_k: float
    rolling_resistance: float
    friction_source: str
    rolling_source: str

    @property
    def eps_r(self) -> float:
        """Friction reduction (s/m) calibrated as the shipped ground's (MODEL_NOTES.md)."""
        return (1.0 - self.mu_k / self.mu_s) / CALIBRATION_SLIDING_SPEED

    def values(self) -> dict[str, float]:
        """The patch properties this surface sets."""
        return {"mu_s": self.mu_s, "mu_k": self.mu_k,
                "rolling_resistance": self.rolling_resistance, "eps_r": self.eps_r}


SURFACES: dict[str, Surface] = {s.name: s for s in (
    Surface("dry concrete", 0.90, 0.75, 0.013,
            f"{WONG}: asphalt and concrete, dry: 0.8-0.9, 0.75", f"{WONG_FR}: concrete 0.013"),
    Surface("wet concrete", 0.80, 0.70, 0.013,
            f"{WONG}: concrete, wet: 0.8, 0.7 ({NOON}: 0.60 sliding)",
            f"{WONG_FR}: concrete 0.013 (dry figure)"),
    Surface("asphalt", 0.85, 0.75, 0.013,
            f"{WONG}: asphalt and concrete, dry: 0.8-0.9 (mid), 0.75",
            f"{WONG_FR}: asphalt 0.013"),
    Surface("wet asphalt", 0.60, 0.53, 0.013,
            f"{WONG}: asphalt, wet: 0.5-0.7, 0.45-0.6 (mid values)",
            f"{WONG_FR}: asphalt 0.013 (dry figure)"),
    Surface("gravel", 0.60, 0.55, 0.020,
            f"{WONG}: gravel: 0.6, 0.55", f"{WONG_FR}: rolled gravel 0.02"),
    Surface("grass", 0.25, 0.20, 0.10,
            f"{NOON}: wet grassy field 0.20 (sliding; dry grass grips more); peak: estimate, "
            "the peak/sliding ratio of Wong's low-friction surfaces (1.2-1.4)",
            f"estimate: {WONG_FR}: field 0.1-0.35, lower end for short turf"),
    Surface("packed snow", 0.20, 0.15, 0.025,
            f"{WONG}: snow, hard-packed: 0.2, 0.15",
            f"estimate: between {WONG_FR} for concrete, 0.013, and an unpaved road, 0.05"),
    Surface("ice", 0.10, 0.07, 0.013,
            f"{WONG}: ice: 0.1, 0.07",
            f"estimate: as on concrete (rigid and smooth), {WONG_FR}: 0.013"),
)}
"""The named surfaces a patch may use (``surface = "ice"``)."""


@dataclass(frozen=True)
class GroundPatch:
    """One ground patch: its polygon (world frame, m) and the properties it sets."""

    vertices: tuple[tuple[float, float], ...]
    values: tuple[float | None, ...]
    """PATCH_PROPERTIES order; None: the value underneath."""
    surface: str | None = None
    name: str | None = None
    rectangle: tuple[float, float, float, float] | None = None
    """(x_min, x_max, y_min, y_max) if the patch was given as a rectangle."""

    @property
    def label(self) -> str:
        """What the patch is called on figures: its name, else its surface."""
        return self.name or self.surface or "patch"

    def value(self, key: str) -> float | None:
        return self.values[PATCH_PROPERTIES.index(key)]

    def to_dict(self) -> dict[str, Any]:
        """The patch as a scenario table (what :mod:`skidbench.bench.scenario` reads back)."""
        out: dict[str, Any] = {}
        if self.rectangle is not None:
            out.update(zip(RECTANGLE_KEYS, self.rectangle, strict=True))
        else:
            out["polygon"] = [list(v) for v in self.vertices]
        if self.surface is not None:
            out["surface"] = self.surface
        if self.name is not None:
            out["name"] = self.name
        surface = SURFACES[self.surface].values() if self.surface else {}
        for key, v in zip(PATCH_PROPERTIES, self.values, strict=True):
            if v is not None and surface.get(key) != v:
                out[key] = v
        return out


def rectangle_vertices(x_min: float, x_max: float, y_min: float, y_max: float
                       ) -> tuple[tuple[float, float], ...]:
    """The rectangle as a counter-clockwise polygon."""
    return ((x_min, y_min), (x_max, y_min), (x_max, y_max), (x_min, y_max))


def polygon_area(vertices: Sequence[Sequence[float]]) -> float:
    """Signed area (shoelace; > 0 counter-clockwise)."""
    n = len(vertices)
    return 0.5 * sum(vertices[i][0] * vertices[(i + 1) % n][1]
                     - vertices[(i + 1) % n][0] * vertices[i][1] for i in range(n))


PATCH_HEADER = 1 + len(PATCH_PROPERTIES) + 4
"""Numbers before a packed patch's vertices: vertex count, properties, bounding box."""


def pack_patches(patches: Sequence[GroundPatch]) -> list[float]:
    """The patches as the kernel reads them: count, then per patch
    [n, mu_s, mu_k, f_r, C_s, C_alpha, eps_r (NaN: underneath), x_min, x_max, y_min, y_max,
    x_0, y_0, ..., x_n-1, y_n-1]."""
    out = [float(len(patches))]
    for p in patches:
        xs = [v[0] for v in p.vertices]
        ys = [v[1] for v in p.vertices]
        out.append(float(len(p.vertices)))
        out += [math.nan if v is None else float(v) for v in p.values]
        out += [min(xs), max(xs), min(ys), max(ys)]
        for x, y in p.vertices:
            out += [float(x), float(y)]
    return out


@dataclass(frozen=True)
class Outline:
    """What a figure draws of a patch: its polygon ((n, 2) array, m), label and surface."""

    vertices: np.ndarray
    label: str
    surface: str | None


def outlines(patches: Sequence[GroundPatch] | Sequence[Mapping[str, Any]]) -> list[Outline]:
    """The outline of each patch, for figures.

    Takes patch records or the patch tables of a scenario dict (``params`` of a run).
    """
    out = []
    for p in patches:
        if isinstance(p, GroundPatch):
            out.append(Outline(np.array(p.vertices, dtype=float), p.label, p.surface))
            continue
        if "polygon" in p:
            vertices = np.array(p["polygon"], dtype=float)
        else:
            vertices = np.array(rectangle_vertices(*(float(p[k]) for k in RECTANGLE_KEYS)))
        surface = p.get("surface")
        out.append(Outline(vertices, str(p.get("name") or surface or "patch"), surface))
    return out


def scenario_outlines(params: Mapping[str, Any] | None) -> list[Outline]:
    """The patch outlines of a scenario dict (``Scenario.to_dict()``; none if it has none)."""
    ground = (params or {}).get("ground")
    patches = ground.get("patches") if isinstance(ground, Mapping) else None
    return outlines(patches) if isinstance(patches, list) else []


def surface_table() -> str:
    """Markdown table of the named surfaces with their sources, then the references."""
    lines = ["| surface | mu_s | mu_k | f_r | eps_r (s/m) | source (friction) | "
             "source (rolling resistance) |", "|---|---|---|---|---|---|---|"]
    for s in SURFACES.values():
        lines.append(f"| {s.name} | {s.mu_s:g} | {s.mu_k:g} | {s.rolling_resistance:g} | "
                     f"{s.eps_r:.3f} | {s.friction_source} | {s.rolling_source} |")
    lines.append("")
    lines += [f"- {short}: {full}." for short, full in REFERENCES.items()]
    return "\n".join(lines) + "\n"
