"""Scenario parameters: typed dataclasses loaded from a TOML file.

Every field carries its unit and its source or derivation in the dataclass
metadata (``unit``, ``source``); ``docs/PARAMETERS.md`` is generated from it by
``skidbench params``. Values are validated on load and a bad value names its
key (``robot.mass must be > 0, got -1``).
"""

from __future__ import annotations

import math
import os
import re
import stat
import tomllib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from skidbench.bench.faults.spec import FaultError, FaultSpec, parse_tables
from skidbench.bench.terrain import (
    PATCH_KEYS,
    PATCH_PROPERTIES,
    RECTANGLE_KEYS,
    SURFACES,
    GroundPatch,
    polygon_area,
    rectangle_vertices,
    surface_table,
)
from skidbench.controllers.config import ControlConfig, DriveModel, Gains, Geometry, MotionSpec

DEFAULT_SCENARIO = "default.toml"


class ScenarioError(ValueError):
    """A scenario file or override that cannot be used; the message names the key."""


def _p(unit: str, source: str, *, positive: bool = False, nonneg: bool = False,
       at_most: float | None = None, at_least: float | None = None) -> Any:
    return field(metadata={"unit": unit, "source": source, "positive": positive,
                           "nonneg": nonneg, "at_most": at_most, "at_least": at_least})


MIN_TS = 0.0005
"""Shortest control period (s): 2 kHz. (Over the bus, periods below ~2.3 ms exceed what
1 Mbit/s carries of this frame set: ``skidbench busload --rate``.)"""
MAX_TS = 0.1
"""Longest control period (s): 10 Hz, already slow for a wheel-speed loop."""
MAX_SETTLE_TIME = 600.0
"""Longest settle time (s); the whole run is bounded too (bench.simulate.MAX_RUN_CYCLES)."""


D = "docs/DESIGN.md bench default"


@dataclass(frozen=True)
class Robot:
    """Platform and wheel geometry and inertia (docs/MODEL.md 'Frames and geometry')."""

    mass: float = _p("kg", f"{D}; GRANITE-class lightweight robot", positive=True)
    inertia_z: float = _p("kg m^2", f"{D}; ~ m (L^2+W^2)/12 + wheels, about C",
                          positive=True)
    axle_distance: float = _p("m", f"{D} (L)", positive=True)
    track: float = _p("m", f"{D} (W)", positive=True)
    wheel_radius: float = _p("m", f"{D} (r)", positive=True)
    tread_width: float = _p("m", f"{D} (b, contact patch width)", positive=True)
    com_x: float = _p("m", f"{D}; C shifted backwards as in the paper")
    com_y: float = _p("m", D)
    com_height: float = _p("m", f"{D} (h)", nonneg=True)
    wheel_inertia: float = _p("kg m^2", f"{D}; wheel only, n^2 J_rotor added", nonneg=True)
    tyre_radial_stiffness: float = _p("N/m", f"{D} (k_z), solid rubber tyre", positive=True)

    @property
    def geometry(self) -> Geometry:
        return Geometry(L=self.axle_distance, W=self.track, r=self.wheel_radius)


@dataclass(frozen=True)
class Ground:
    """Tyre-ground interaction (Dugoff) per wheel, docs/MODEL.md 'Dugoff tyre'."""

    mu_s: tuple[float, float, float, float] = _p(
        "-", f"{D}; concrete (rubber on dry concrete 0.8-1.0)", positive=True)
    mu_k: tuple[float, float, float, float] = _p(
        "-", f"{D}; concrete, sliding", positive=True)
    rolling_resistance: float = _p("-", f"{D} (f_r), hard tyre on concrete", nonneg=True)
    C_s: float = _p("N", "calibrated: peak near mu_s Fz at lambda_m ~ 0.2 (docs/MODEL_NOTES.md)",
                    positive=True)
    C_alpha: float = _p("N/rad", "calibrated with C_s (docs/MODEL_NOTES.md)", positive=True)
    eps_r: float = _p("s/m", "calibrated: (1 - mu_k/mu_s)/1.11 m/s so that F_x(lambda=1) = "
                      "mu_k Fz at 1.11 m/s sliding", nonneg=True)
    v_eps: float = _p("m/s", "docs/MODEL.md (bench): keeps slip finite at standstill",
                      positive=True)
    sign_k_spin: float = _p("s/rad", "smooth sign tanh(k x) of the spin torque (bench)",
                            positive=True)
    sign_k_roll: float = _p("s/rad", "smooth sign tanh(k x) of the rolling resistance (bench)",
                            positive=True)
    patches: tuple[GroundPatch, ...] = _p(
        "-", "[[ground.patches]]: ground properties by position, later patches over earlier "
        "ones (docs/TERRAIN.md)")
    spin_model: str = _p("-", '"paper": mu_k Fz rho sgn(Omega) on top of the sliding forces '
                         '(the reproduction); "shared": the moment falls as the patch slides '
                         "translationally (docs/MODEL_NOTES.md)")


@dataclass(frozen=True)
class Drives:
    """Drive units, Maxon RE 40 (24 V) + GP 52 C 81:1 class (catalogue values)."""

    R_a: float = _p("ohm", "Maxon RE 40 24 V catalogue (terminal resistance)", positive=True)
    L_a: float = _p("H", "Maxon RE 40 24 V catalogue (terminal inductance)", positive=True)
    k_m: float = _p("N m/A", "Maxon RE 40 24 V catalogue (torque constant)", positive=True)
    k_e: float = _p("V s/rad", "= k_m in SI for a DC motor", positive=True)
    J_rotor: float = _p("kg m^2", "Maxon RE 40 catalogue (rotor inertia)", nonneg=True)
    n: float = _p("-", "Maxon GP 52 C, 81:1 class (81.4)", positive=True)
    eta: float = _p("-", "Maxon GP 52 C catalogue (max. efficiency 75 %)", positive=True,
                    at_most=1.0)
    U_max: float = _p("V", "supply, 24 V battery", positive=True)
    I_max: float = _p("A", "drive current limit (bench)", positive=True)
    encoder_increments: int = _p("1/rev", "1024-line encoder, quadrature (x4)", positive=True)

    @property
    def model(self) -> DriveModel:
        return DriveModel(R_a=self.R_a, L_a=self.L_a, k_m=self.k_m, k_e=self.k_e, n=self.n,
                          eta=self.eta, U_max=self.U_max, I_max=self.I_max)


@dataclass(frozen=True)
class Motion:
    """Desired manoeuvre, paper section 5.2."""

    L1: float = _p("m", "docs/DESIGN.md (paper 5.2, straight incl. acceleration)", positive=True)
    L2: float = _p("m", "docs/DESIGN.md (paper 5.2, straight incl. braking)", positive=True)
    R_t: float = _p("m", "docs/DESIGN.md (paper 5.2), > 0 left")
    phi: float = _p("rad", "docs/DESIGN.md (paper 5.2), 90 degrees", positive=True)
    v_d: float = _p("m/s", "docs/DESIGN.md (paper 5.2)", positive=True)
    a_max: float = _p("m/s^2", "docs/DESIGN.md (paper 5.2); below mu g to avoid large slip",
                      positive=True)
    eps_max: float = _p("rad/s^2", "docs/DESIGN.md (paper 5.2)", positive=True)
    settle_time: float = _p("s", f"bench: run time after the desired motion ends, at most "
                            f"{MAX_SETTLE_TIME:g} s", nonneg=True, at_most=MAX_SETTLE_TIME)

    @property
    def spec(self) -> MotionSpec:
        return MotionSpec(L1=self.L1, L2=self.L2, R_t=self.R_t, phi=self.phi, v_d=self.v_d,
                          a_max=self.a_max, eps_max=self.eps_max,
                          settle_time=self.settle_time)


@dataclass(frozen=True)
class Control:
    """Wheel controller settings, shared by A-D (docs/MODEL.md gains)."""

    Ts: float = _p("s", f"docs/DESIGN.md: 200 Hz SYNC; {MIN_TS:g} to {MAX_TS:g} s", positive=True,
                   at_least=MIN_TS, at_most=MAX_TS)
    K_P: float = _p("V s/rad", "docs/DESIGN.md; C/D use K*eta*n*k_m/R_a", nonneg=True)
    K_I: float = _p("V/rad", "docs/DESIGN.md; C/D use K*eta*n*k_m/R_a", nonneg=True)
    K_D: float = _p("V s^2/rad", "docs/DESIGN.md", nonneg=True)
    slip_filter_tau: float = _p("s", "bench: 4 control periods, below the 0.1 s slip dynamics",
                                positive=True)
    slip_bound: float = _p("m/s", "bench: near v_d, bounds a wrong estimate", positive=True)

    @property
    def config(self) -> ControlConfig:
        return ControlConfig(Ts=self.Ts, gains=Gains(self.K_P, self.K_I, self.K_D),
                             slip_filter_tau=self.slip_filter_tau,
                             slip_bound=self.slip_bound)


@dataclass(frozen=True)
class ImuSection:
    """IMU mounting and error model (firmware_model.imu; docs/ESTIMATOR.md)."""

    mount_x: float = _p("m", "bench: at point A (docs/DESIGN.md default)")
    mount_y: float = _p("m", "bench: at point A")
    gyro_noise_density: float = _p("rad/s/sqrt(Hz)", "issue spec: 0.004 deg/s/sqrt(Hz)",
                                   nonneg=True)
    gyro_bias_max: float = _p("rad/s", "issue spec: bias up to 0.5 deg/s", nonneg=True)
    gyro_bias_rw: float = _p("rad/s/sqrt(s)", "MEMS class, ~120 deg/h/sqrt(h) (pessimistic)",
                             nonneg=True)
    accel_noise_density: float = _p("m/s^2/sqrt(Hz)", "issue spec: 100 ug/sqrt(Hz)",
                                    nonneg=True)
    accel_bias_max: float = _p("m/s^2", "issue spec: bias up to 0.02 m/s^2", nonneg=True)
    accel_bias_rw: float = _p("m/s^2/sqrt(s)", "MEMS class", nonneg=True)
    scale_factor_max: float = _p("-", "MEMS datasheet class, 0.2 %", nonneg=True)

    def config(self, Ts: float):
        """The firmware model's ImuConfig, sampled at the control rate."""
        from skidbench.firmware_model.imu import ImuConfig

        return ImuConfig(mount_x=self.mount_x, mount_y=self.mount_y, rate_hz=1.0 / Ts,
                         gyro_noise_density=self.gyro_noise_density,
                         gyro_bias_max=self.gyro_bias_max, gyro_bias_rw=self.gyro_bias_rw,
                         accel_noise_density=self.accel_noise_density,
                         accel_bias_max=self.accel_bias_max, accel_bias_rw=self.accel_bias_rw,
                         scale_factor_max=self.scale_factor_max)


@dataclass(frozen=True)
class GnssSection:
    """GNSS receiver (firmware_model.gnss): 10 Hz velocity and position of the antenna."""

    rate_hz: float = _p("Hz", "issue spec: 10 Hz", positive=True)
    lever_x: float = _p("m", "bench: antenna above A")
    lever_y: float = _p("m", "bench: antenna above A")
    vel_sigma: float = _p("m/s", "issue spec: 0.02 m/s (RTK-class velocity)", nonneg=True)
    pos_sigma: float = _p("m", "issue spec: 0.02 m (RTK fix)", nonneg=True)
    latency: float = _p("s", "bench: 0; e.g. 0.1 for a typical receiver", nonneg=True)
    dropouts: tuple[tuple[float, ...], ...] = _p(
        "s", "test events: list of [t_start, t_end] without fix (robot time)")
    outliers: tuple[tuple[float, ...], ...] = _p(
        "s, m, m", "test events: list of [t, dx, dy] position jumps (robot time)")

    def config(self):
        """The firmware model's GnssConfig."""
        from skidbench.firmware_model.gnss import GnssConfig

        return GnssConfig(rate_hz=self.rate_hz, lever_x=self.lever_x, lever_y=self.lever_y,
                          vel_sigma=self.vel_sigma, pos_sigma=self.pos_sigma,
                          latency=self.latency,
                          dropouts=tuple((a, b) for a, b in self.dropouts),
                          outliers=tuple((t, x, y) for t, x, y in self.outliers))


@dataclass(frozen=True)
class Sim:
    """Numerical settings of the plant."""

    substeps: int = _p("-", "bench: Ts/3 ROS2 steps; accuracy shown against Radau (tests)",
                       positive=True)


B = "belief: the controllers' model; default the nominal [drives]/[robot] value"


@dataclass(frozen=True)
class ControllerModel:
    """What the controllers believe about the robot (docs/MODEL.md, "What the controllers
    believe"): the drive model of C/D's inverse model and A-D's gain mapping and clamps,
    and the geometry of the inverse kinematics and the slip estimate. The plant uses
    [drives]/[robot], the controllers only this; campaigns and sweeps vary the truth, this
    stays nominal unless a controller_model.* key is varied."""

    R_a: float = _p("ohm", B, positive=True)
    L_a: float = _p("H", B, positive=True)
    k_m: float = _p("N m/A", B, positive=True)
    k_e: float = _p("V s/rad", B, positive=True)
    J_rotor: float = _p("kg m^2", f"{B}; kept for completeness, no law A-D uses it",
                        nonneg=True)
    n: float = _p("-", f"{B}; also the node's motor-rpm to wheel-speed conversion",
                  positive=True)
    eta: float = _p("-", B, positive=True, at_most=1.0)
    U_max: float = _p("V", f"{B}; A/B's voltage clamp and C/D's saturation", positive=True)
    I_max: float = _p("A", f"{B}; C/D's torque and current clip", positive=True)
    wheel_radius: float = _p("m", B, positive=True)
    track: float = _p("m", B, positive=True)
    axle_distance: float = _p("m", B, positive=True)

    @property
    def drive(self) -> DriveModel:
        """The believed drive unit, as the controllers take it."""
        return DriveModel(R_a=self.R_a, L_a=self.L_a, k_m=self.k_m, k_e=self.k_e, n=self.n,
                          eta=self.eta, U_max=self.U_max, I_max=self.I_max)

    @property
    def geometry(self) -> Geometry:
        """The believed wheel layout."""
        return Geometry(L=self.axle_distance, W=self.track, r=self.wheel_radius)


BELIEF_SOURCES: dict[str, tuple[str, str]] = {
    **{k: ("drives", k) for k in ("R_a", "L_a", "k_m", "k_e", "J_rotor", "n", "eta", "U_max",
                                  "I_max")},
    **{k: ("robot", k) for k in ("wheel_radius", "track", "axle_distance")},
}
"""Each [controller_model] key and the nominal (section, key) it defaults to."""


@dataclass(frozen=True)
class Scenario:
    """One complete bench configuration."""

    seed: int
    robot: Robot
    ground: Ground
    drives: Drives
    motion: Motion
    control: Control
    imu: ImuSection
    gnss: GnssSection
    sim: Sim
    controller_model: ControllerModel
    """[controller_model]: what the controllers believe (the plant uses the truth)."""
    faults: tuple[FaultSpec, ...] = ()
    """[[faults]]: faults injected into bus runs (bench.faults; docs/FAULTS.md)."""

    @property
    def wheel_spin_inertia(self) -> float:
        """Spin inertia seen at the wheel: wheel + n^2 J_rotor (docs/MODEL.md, bench)."""
        return self.robot.wheel_inertia + self.drives.n ** 2 * self.drives.J_rotor

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict as in the scenario file (lists for per-wheel values)."""
        d = asdict(self)
        d["ground"]["mu_s"] = list(self.ground.mu_s)
        d["ground"]["mu_k"] = list(self.ground.mu_k)
        d["ground"]["patches"] = [p.to_dict() for p in self.ground.patches]
        d["gnss"]["dropouts"] = [list(e) for e in self.gnss.dropouts]
        d["gnss"]["outliers"] = [list(e) for e in self.gnss.outliers]
        d["faults"] = [f.to_table() for f in self.faults]
        if not d["faults"]:
            del d["faults"]
        return d


SECTIONS: dict[str, type] = {
    "robot": Robot, "ground": Ground, "drives": Drives, "motion": Motion,
    "control": Control, "imu": ImuSection, "gnss": GnssSection, "sim": Sim,
    "controller_model": ControllerModel,
}
PER_WHEEL = {("ground", "mu_s"), ("ground", "mu_k")}
PATCHES = ("ground", "patches")
"""The list of ground patches (tables; indexed from 0 in overrides: ground.patches[0].mu_s)."""
EVENT_LISTS = {("gnss", "dropouts"): 2, ("gnss", "outliers"): 3}  # key -> numbers per event
INTEGER_KEYS = {("drives", "encoder_increments"), ("sim", "substeps")}
CHOICE_KEYS = {("ground", "spin_model"): ("paper", "shared")}
"""Keys that take one of a few words."""
_ELEMENT = re.compile(r"^(\w+)\[(\d+)\]$")


def _number(key: str, value: Any, *, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{key} must be a number, got {value!r}")
    if isinstance(value, int) and abs(value) >= 2**63:  # TOML's range (float() overflows)
        raise ScenarioError(f"{key} must be within +-2**63, got {value}")
    if integer and (not float(value).is_integer()):
        raise ScenarioError(f"{key} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{key} must be finite, got {value!r}")
    return int(value) if integer else float(value)


def _check_bounds(key: str, value: float, meta: Any) -> None:
    if meta["positive"] and not value > 0:
        raise ScenarioError(f"{key} must be > 0, got {value:g}")
    if meta["nonneg"] and value < 0:
        raise ScenarioError(f"{key} must be >= 0, got {value:g}")
    if meta["at_most"] is not None and value > meta["at_most"]:
        raise ScenarioError(f"{key} must be <= {meta['at_most']:g}, got {value:g}")
    if meta["at_least"] is not None and value < meta["at_least"]:
        raise ScenarioError(f"{key} must be >= {meta['at_least']:g}, got {value:g}")


def _build_section(name: str, cls: type, raw: Any) -> Any:
    if not isinstance(raw, dict):
        raise ScenarioError(f"[{name}] must be a table")
    known = {f.name: f for f in fields(cls)}
    for key in raw:
        if key not in known:
            raise ScenarioError(f"unknown key {name}.{key} (known: {', '.join(known)})")
    values: dict[str, Any] = {}
    for fname, f in known.items():
        key = f"{name}.{fname}"
        if (name, fname) == PATCHES:
            values[fname] = _build_patches(raw.get(fname, []))
            continue
        if fname not in raw:
            raise ScenarioError(f"missing key {key}")
        value = raw[fname]
        if (name, fname) in CHOICE_KEYS:
            choices = CHOICE_KEYS[(name, fname)]
            if value not in choices:
                raise ScenarioError(f"{key} must be one of {', '.join(choices)}, got {value!r}")
            values[fname] = value
            continue
        if (name, fname) in EVENT_LISTS:
            width = EVENT_LISTS[(name, fname)]
            if not isinstance(value, list) or not all(
                    isinstance(ev, list) and len(ev) == width for ev in value):
                raise ScenarioError(f"{key} must be a list of [{width} numbers] lists, "
                                    f"got {value!r}")
            values[fname] = tuple(tuple(_number(f"{key}[{i + 1}]", v) for v in ev)
                                  for i, ev in enumerate(value))
            continue
        if (name, fname) in PER_WHEEL:
            items = value if isinstance(value, list) else [value] * 4
            if len(items) != 4:
                raise ScenarioError(f"{key} must be a number or a list of 4, got {value!r}")
            nums = tuple(_number(f"{key}[{i + 1}]", v) for i, v in enumerate(items))
            for i, v in enumerate(nums):
                _check_bounds(f"{key}[{i + 1}]", v, f.metadata)
            values[fname] = nums
        else:
            num = _number(key, value, integer=(name, fname) in INTEGER_KEYS)
            _check_bounds(key, num, f.metadata)
            values[fname] = num
    return cls(**values)


# ------------------------------------------------------------------ ground patches
_PATCH_BOUNDS = {"mu_s": "positive", "mu_k": "positive", "rolling_resistance": "nonneg",
                 "C_s": "positive", "C_alpha": "positive", "eps_r": "nonneg"}


def _build_patches(raw: Any) -> tuple[GroundPatch, ...]:
    """``[[ground.patches]]`` tables to GroundPatch records, every key checked."""
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
        raise ScenarioError("ground.patches must be a list of tables ([[ground.patches]] "
                            f"in the scenario file), got {raw!r}")
    return tuple(_build_patch(i, t) for i, t in enumerate(raw))


def _build_patch(index: int, raw: dict[str, Any]) -> GroundPatch:
    where = f"ground.patches[{index}]"
    for key in raw:
        if key not in PATCH_KEYS:
            raise ScenarioError(f"unknown key {where}.{key} (known: {', '.join(PATCH_KEYS)})")
    given_rect = [k for k in RECTANGLE_KEYS if k in raw]
    if given_rect and "polygon" in raw:
        raise ScenarioError(f"{where}: give either x_min, x_max, y_min, y_max or polygon, "
                            "not both")
    rectangle = None
    if "polygon" in raw:
        vertices = _polygon(where, raw["polygon"])
    elif len(given_rect) == len(RECTANGLE_KEYS):
        rectangle = tuple(_number(f"{where}.{k}", raw[k]) for k in RECTANGLE_KEYS)
        x_min, x_max, y_min, y_max = rectangle
        if not (x_min < x_max and y_min < y_max):
            raise ScenarioError(f"{where}: needs x_min < x_max and y_min < y_max, got "
                                f"x {x_min:g}..{x_max:g}, y {y_min:g}..{y_max:g}")
        vertices = rectangle_vertices(*rectangle)
    else:
        missing = [k for k in RECTANGLE_KEYS if k not in raw]
        raise ScenarioError(f"{where}: give its shape: x_min, x_max, y_min, y_max "
                            f"(missing {', '.join(missing)}) or polygon = [[x, y], ...]")
    values: dict[str, float] = {}
    surface = raw.get("surface")
    if surface is not None:
        if surface not in SURFACES:
            raise ScenarioError(f"{where}.surface = {surface!r}: unknown surface (known: "
                                f"{', '.join(SURFACES)})")
        values.update(SURFACES[surface].values())
    for key in PATCH_PROPERTIES:
        if key in raw:
            values[key] = _number(f"{where}.{key}", raw[key])
            bound = _PATCH_BOUNDS[key]
            _check_bounds(f"{where}.{key}", values[key],
                          {"positive": bound == "positive", "nonneg": bound == "nonneg",
                           "at_most": None, "at_least": None})
    name = raw.get("name")
    if name is not None and not isinstance(name, str):
        raise ScenarioError(f"{where}.name must be a string, got {name!r}")
    return GroundPatch(vertices=vertices, values=tuple(values.get(k) for k in PATCH_PROPERTIES),
                       surface=surface, name=name, rectangle=rectangle)


def _polygon(where: str, raw: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(raw, list) or len(raw) < 3 or not all(
            isinstance(v, list) and len(v) == 2 for v in raw):
        raise ScenarioError(f"{where}.polygon must be a list of at least 3 [x, y] points, "
                            f"got {raw!r}")
    vertices = tuple((_number(f"{where}.polygon[{i}]", x), _number(f"{where}.polygon[{i}]", y))
                     for i, (x, y) in enumerate(raw))
    if abs(polygon_area(vertices)) < 1e-9:
        raise ScenarioError(f"{where}.polygon encloses no area")
    return vertices


def _check_patch_friction(ground: Ground) -> None:
    """mu_k <= mu_s wherever a patch applies: against what lies underneath if it sets one."""
    under_s, under_k = set(ground.mu_s), set(ground.mu_k)
    for i, patch in enumerate(ground.patches):
        ms, mk = patch.value("mu_s"), patch.value("mu_k")
        pairs = [(ms, mk, "")] if ms is not None and mk is not None else []
        if ms is not None and mk is None:
            pairs = [(ms, k, " (mu_k underneath; give mu_k too)") for k in under_k]
        if mk is not None and ms is None:
            pairs = [(s, mk, " (mu_s underneath; give mu_s too)") for s in under_s]
        for s, k, note in pairs:
            if k > s:
                raise ScenarioError(f"ground.patches[{i}]: mu_k = {k:g} exceeds mu_s = {s:g}"
                                    f"{note} (kinetic friction cannot exceed static)")
        if ms is not None:
            under_s.add(ms)
        if mk is not None:
            under_k.add(mk)


def _check_cross(sc: Scenario) -> None:
    for i, (ms, mk) in enumerate(zip(sc.ground.mu_s, sc.ground.mu_k, strict=True)):
        if mk > ms:
            raise ScenarioError(f"ground.mu_k[{i + 1}] = {mk:g} exceeds ground.mu_s[{i + 1}] = "
                                f"{ms:g} (kinetic friction cannot exceed static)")
    _check_patch_friction(sc.ground)
    g = sc.robot
    if abs(g.com_x) >= g.axle_distance / 2 or abs(g.com_y) >= g.track / 2:
        raise ScenarioError("robot.com_x/com_y put the centre of mass outside the wheelbase")
    static_deflection = g.mass * 9.81 / 4 / g.tyre_radial_stiffness
    if static_deflection >= g.wheel_radius:
        raise ScenarioError("robot.tyre_radial_stiffness too low: the static deflection "
                            "exceeds robot.wheel_radius")


CAMPAIGN_SECTION = "montecarlo"
FAULTS_SECTION = "faults"
"""[[faults]]: the faults of a bus run (bench.faults.spec)."""
"""A Monte Carlo campaign's settings (bench.campaign); not physics, ignored here."""


def from_dict(raw: dict[str, Any]) -> Scenario:
    """Build and validate a scenario from a nested dict (the parsed TOML)."""
    top = set(raw) - set(SECTIONS) - {"seed", CAMPAIGN_SECTION, FAULTS_SECTION}
    if top:
        raise ScenarioError(f"unknown key {sorted(top)[0]} (known sections: seed, "
                            f"{', '.join(SECTIONS)}, {CAMPAIGN_SECTION}, {FAULTS_SECTION})")
    if not isinstance(raw.get(CAMPAIGN_SECTION, {}), dict):
        raise ScenarioError(f"[{CAMPAIGN_SECTION}] must be a table")
    if "seed" not in raw:
        raise ScenarioError("missing key seed")
    seed = int(_number("seed", raw["seed"], integer=True))
    if seed < 0:  # numpy's generators take seeds >= 0
        raise ScenarioError(f"seed must be an integer >= 0, got {seed}")
    parts = {}
    for name, cls in SECTIONS.items():
        if name not in raw:
            raise ScenarioError(f"missing section [{name}]")
        parts[name] = _build_section(name, cls, raw[name])
    try:
        faults = parse_tables(raw.get(FAULTS_SECTION, []))
    except FaultError as exc:
        raise ScenarioError(str(exc)) from None
    sc = Scenario(seed=seed, **parts, faults=faults)
    _check_cross(sc)
    return sc


def default_raw() -> dict[str, Any]:
    """The shipped default scenario as a nested dict."""
    text = resources.files("skidbench.bench").joinpath("scenarios", DEFAULT_SCENARIO).read_text()
    return tomllib.loads(text)


def parse_override(item: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (value in TOML syntax, e.g. ``[0.9,0.1,0.9,0.9]``)."""
    if "=" not in item:
        raise ScenarioError(f"--set {item!r}: expected key=value, e.g. robot.mass=60")
    key, text = item.split("=", 1)
    path = key.strip().split(".")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    except RecursionError:
        raise ScenarioError(f"--set {key.strip()}=...: the value is nested deeper than "
                            "TOML can be read") from None
    return path, value


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``raw`` with ``section.key=value`` overrides applied.

    Besides ``section.key`` and one wheel of a per-wheel key (``ground.mu_s[2]``,
    wheels 1-4), a key of a ground patch: ``ground.patches[0].mu_s`` (patches
    counted from 0, as listed in the scenario file).
    """
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for item in overrides:
        path, value = parse_override(item)
        if len(path) == 1 and path[0] == "seed":
            out["seed"] = value
            continue
        if len(path) == 3 and path[0] == PATCHES[0] and _ELEMENT.match(path[1]):
            _set_patch_key(out, item, path, value)
            continue
        if len(path) != 2 or path[0] not in SECTIONS:
            raise ScenarioError(f"--set {item!r}: unknown key {'.'.join(path)} "
                                f"(use section.key with section in {', '.join(SECTIONS)})")
        section, key = path
        element = _ELEMENT.match(key)
        if element:  # one wheel of a per-wheel key: ground.mu_s[2]=0.1 (wheels 1-4)
            key, index = element.group(1), int(element.group(2))
        if key not in {f.name for f in fields(SECTIONS[section])}:
            raise ScenarioError(f"--set {item!r}: unknown key {section}.{key}")
        if element:
            if (section, key) not in PER_WHEEL or not 1 <= index <= 4:
                wheels = " and ".join(sorted(".".join(k) for k in PER_WHEEL))
                raise ScenarioError(f"--set {item!r}: only {wheels} have elements [1]..[4] "
                                    "(and ground.patches[i].KEY, patches from 0)")
            current = out.setdefault(section, {}).get(key)
            items = list(current) if isinstance(current, list) else [current] * 4
            items[index - 1] = value
            value = items
        out.setdefault(section, {})[key] = value
    return out


def _set_patch_key(out: dict[str, Any], item: str, path: list[str], value: Any) -> None:
    """``ground.patches[i].key=value`` into ``out`` (the patch list copied, not shared)."""
    element = _ELEMENT.match(path[1])
    assert element is not None
    if element.group(1) != PATCHES[1]:
        raise ScenarioError(f"--set {item!r}: unknown key {'.'.join(path)} "
                            "(a patch key is ground.patches[i].KEY)")
    index, key = int(element.group(2)), path[2]
    if key not in PATCH_KEYS:
        raise ScenarioError(f"--set {item!r}: unknown patch key {key} "
                            f"(known: {', '.join(PATCH_KEYS)})")
    ground = out.setdefault(PATCHES[0], {})
    patches = [dict(p) if isinstance(p, dict) else p for p in ground.get(PATCHES[1]) or []]
    if not 0 <= index < len(patches):
        have = (f"ground.patches[0] to [{len(patches) - 1}]" if patches
                else "no [[ground.patches]]")
        raise ScenarioError(f"--set {item!r}: the scenario has {have} (patches count from 0)")
    if not isinstance(patches[index], dict):
        raise ScenarioError(f"--set {item!r}: ground.patches[{index}] is not a table")
    patches[index][key] = value
    ground[PATCHES[1]] = patches


def load_scenario(path: str | Path | None = None, overrides: list[str] | None = None) -> Scenario:
    """Load a scenario file (default: the shipped one) and apply ``--set`` overrides.

    A file may give only some keys: missing keys take the shipped defaults.
    """
    return from_dict(apply_overrides(load_raw(path), overrides or []))


def shipped_scenarios() -> list[str]:
    """The names of the scenario files shipped with skidbench (bench/scenarios)."""
    return sorted(f.name for f in resources.files("skidbench.bench").joinpath("scenarios").iterdir()
                  if f.name.endswith(".toml"))


def resolve_scenario(path: str | Path) -> Path:
    """A scenario file, or the file of a shipped scenario's name (``split_mu`` or
    ``split_mu.toml``) when no such file exists."""
    p = Path(path)
    if p.exists() or p.parent != Path("."):
        return p
    for name in (p.name, f"{p.name}.toml"):
        if name in shipped_scenarios():
            return Path(str(resources.files("skidbench.bench").joinpath("scenarios", name)))
    return p


MAX_SCENARIO_BYTES = 1 << 20
"""Largest scenario file read (1 MiB; the shipped ones are a few kB)."""
_MAX_NESTING = 100  # where the position of a too-deep nesting is reported


def read_user_text(p: Path, what: str, max_bytes: int = MAX_SCENARIO_BYTES) -> str:
    """A user's text file, refused before reading if it is no regular file or too large.

    A device (/dev/zero), a FIFO or a directory would be read until memory runs
    out (or forever); a file that is not UTF-8 is named with the byte offset.
    """
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ScenarioError(f"{what} {p} does not exist (shipped: "
                            f"{', '.join(shipped_scenarios())})") from None
    except OSError as exc:
        raise ScenarioError(f"cannot read {what} {p}: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ScenarioError(f"{what} {p} is {kind}")
        if info.st_size > max_bytes:
            raise ScenarioError(f"{what} {p} is {info.st_size} bytes, more than the "
                                f"{max_bytes} a {what} may have")
        with os.fdopen(fd, "rb") as fh:
            fd = -1
            data = fh.read(max_bytes + 1)
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > max_bytes:  # it grew while we looked
        raise ScenarioError(f"{what} {p} is more than the {max_bytes} bytes a {what} may have")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ScenarioError(f"{what} {p} is not UTF-8 text: byte 0x{data[exc.start]:02X} at "
                            f"offset {exc.start} (line {line})") from None


def _deep_position(text: str) -> str:
    """'line L, column C' where brackets first nest deeper than _MAX_NESTING (or '')."""
    depth = 0
    line, col = 1, 0
    for ch in text:
        col += 1
        if ch == "\n":
            line, col = line + 1, 0
        elif ch in "[{":
            depth += 1
            if depth > _MAX_NESTING:
                return f" (at line {line}, column {col})"
        elif ch in "]}":
            depth -= 1
    return ""


def parse_toml_text(text: str, what: str) -> dict[str, Any]:
    """``tomllib.loads`` with its errors as one ScenarioError line naming ``what``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{what}: arrays or tables nested too deep to read"
                            f"{_deep_position(text)}") from None


def load_raw(path: str | Path | None = None) -> dict[str, Any]:
    """The shipped defaults with a scenario file's keys merged over them (not validated).

    ``path`` may name a shipped scenario (:func:`resolve_scenario`). The file's [drives]
    and [robot] values are also the controllers' belief where its [controller_model]
    does not say otherwise.
    """
    raw = default_raw()
    if path is not None:
        p = resolve_scenario(path)
        user = parse_toml_text(read_user_text(p, "scenario file"), f"scenario file {p}")
        for key, value in user.items():
            if isinstance(value, dict) and isinstance(raw.get(key), dict):
                raw[key] = {**raw[key], **value}
            else:
                raw[key] = value
        _nominal_belief(raw, user)
    return raw


def _nominal_belief(raw: dict[str, Any], user: dict[str, Any]) -> None:
    """The file's own [drives]/[robot] values are its nominal ones: a [controller_model] key
    the file does not give takes them (overrides applied later change the truth only)."""
    belief = raw.get("controller_model")
    if not isinstance(belief, dict):
        return
    given = user.get("controller_model")
    given = given if isinstance(given, dict) else {}
    belief = dict(belief)
    for key, (section, source) in BELIEF_SOURCES.items():
        table = user.get(section)
        if key not in given and isinstance(table, dict) and source in table:
            belief[key] = table[source]
    raw["controller_model"] = belief


def parameter_table() -> str:
    """Markdown table of every parameter: key, default, unit, source; then the named
    surfaces a ground patch may use."""
    raw = default_raw()
    lines = ["| key | default | unit | source / derivation |", "|---|---|---|---|"]
    lines.append(f"| seed | {raw['seed']} | - | reproducible noise (sensors) |")
    for name, cls in SECTIONS.items():
        for f in fields(cls):
            default = raw[name].get(f.name, [])  # ground.patches: none unless a file gives some
            lines.append(f"| {name}.{f.name} | {default} | {f.metadata['unit']} | "
                         f"{f.metadata['source']} |")
    lines += ["", "Named surfaces for `[[ground.patches]]` (`surface = \"ice\"`): rubber tyre on "
              "surface; mu_s peak, mu_k sliding friction, f_r rolling resistance, eps_r "
              "calibrated as the ground's (docs/MODEL_NOTES.md).", "", surface_table().rstrip()]
    return "\n".join(lines) + "\n"
