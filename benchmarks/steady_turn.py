"""Steady turns at constant voltages: side torques, slip and the side ICRs against the radius.

    python benchmarks/steady_turn.py [--voltage 12] [--radii 0,0.25,0.5,1,2,4,8]
                                     [--set KEY=VALUE ...] [--figure steady_turn.png]

For each target radius R (left turns, R of point A: the lateral coordinate
v_x/Omega of the platform's instantaneous centre of rotation, ICR, in {A}),
the right (outer) side is held at ``--voltage`` and the left (inner) side at
rho times it; rho is found by a root find (scipy ``brentq``) on
v_x - R Omega = 0 in the steady state reached from rest with constant
voltages (R = 0: v_x = 0, the turn in place). The mean voltage cannot be the
fixed one: it goes to zero in place. For each radius the table gives:

- the voltages, the steady yaw rate and speed, x_ICR = -v_y/Omega (how far
  ahead of A the turn centre lies);
- the driving torque of each side (sum of its two wheels, the gear's output:
  eta n k_m i motoring, n k_m i/eta back-driven) and
  their ratio outer/inner (negative: the inner side brakes);
- the slip of each side: the mean slip ratio lambda and slip velocity
  s_x = v_ix - r omega of its two wheels;
- the side ICRs (track expansion, Mandow et al. 2007): y_L = (v_x - r w_L)/Omega,
  y_R = (v_x - r w_R)/Omega, with w_side the mean wheel speed of a side. They are
  the lateral positions, in {A} (y to the left), of the points that move with
  the side's circumferential speed; without slip y_L = +W/2 and y_R = -W/2, and
  the expansion factor chi = (y_L - y_R)/W is 1. Slip moves them outwards
  (chi > 1).

on the shipped ground (concrete) and on a low-friction one (mu_s 0.3, mu_k 0.25).
The classical skid-steer picture (Wong, Theory of Ground Vehicles, skid steering): the
outer side's torque grows as R falls, the inner side's changes sign (brakes)
below some radius, and in place the two become equal and opposite.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import Scenario, ScenarioError, load_scenario

LEFT, RIGHT = (0, 2), (1, 3)
"""Wheel indices of the left (1 FL, 3 RL) and right (2 FR, 4 RR) sides."""
SURFACES = {"concrete": [], "low friction": ["ground.mu_s=0.3", "ground.mu_k=0.25"]}
"""Surface name -> scenario overrides (concrete: the shipped ground)."""
RADII = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
SETTLE = 8.0
"""Seconds from rest to the steady state (the yaw and speed settle within about 2 s)."""
AVERAGE = 1.0
"""Seconds over which the steady values are averaged (the last second)."""


@dataclass(frozen=True)
class SteadyTurn:
    """The averaged steady state of one constant-voltage turn (SI units, {A} axes)."""

    u_left: float
    u_right: float
    vx: float
    vy: float
    Omega: float
    omega: tuple[float, ...]
    torque: tuple[float, ...]
    lam: tuple[float, ...]
    sx: tuple[float, ...]
    settled: float
    """Relative change of Omega and v between the last two half seconds (0 = steady)."""

    @property
    def radius(self) -> float:
        """v_x/Omega: the lateral position of the platform ICR in {A} (m, > 0 left)."""
        return self.vx / self.Omega if self.Omega else math.inf

    @property
    def x_icr(self) -> float:
        """-v_y/Omega: the longitudinal position of the platform ICR in {A} (m)."""
        return -self.vy / self.Omega if self.Omega else math.nan

    def side(self, wheels: Sequence[int], values: Sequence[float], total: bool = False
             ) -> float:
        picked = [values[j] for j in wheels]
        return sum(picked) if total else sum(picked) / len(picked)

    def side_icr(self, wheels: Sequence[int], r: float) -> float:
        """(v_x - r w_side)/Omega, w_side the side's mean wheel speed (m)."""
        return (self.vx - r * self.side(wheels, self.omega)) / self.Omega


def steady_turn(sc: Scenario, u_left: float, u_right: float) -> SteadyTurn:
    """Constant voltages (left side, right side) from rest until steady; averaged values."""
    plant = Plant(sc)
    Ts = sc.control.Ts
    u = [u_left, u_right, u_left, u_right]
    n_settle, n_avg = round((SETTLE - AVERAGE) / Ts), round(AVERAGE / Ts)
    for _ in range(n_settle):
        plant.step(u, Ts)
    rows = []
    for _ in range(n_avg):
        plant.step(u, Ts)
        s = plant.snapshot()
        rows.append([s.vx, s.vy, s.Omega, *s.omega, *s.torque, *s.lam, *s.sx])
    a = np.array(rows)
    half = n_avg // 2
    first, last = a[:half].mean(axis=0), a[half:].mean(axis=0)
    scale = max(math.hypot(last[0], last[1]), 1e-3), max(abs(last[2]), 1e-3)
    settled = max(abs(last[0] - first[0]) / scale[0], abs(last[2] - first[2]) / scale[1])
    m = a.mean(axis=0)
    return SteadyTurn(u_left, u_right, m[0], m[1], m[2], tuple(m[3:7]), tuple(m[7:11]),
                      tuple(m[11:15]), tuple(m[15:19]), settled)


RHO_RANGE = (-1.5, 1.0)
"""Inner/outer voltage ratios searched: straight ahead (1) to the inner side backwards
harder than in place (-1.5)."""


def turn_for_radius(sc: Scenario, radius: float, u_outer: float) -> SteadyTurn | None:
    """The steady left turn of radius ``radius`` with the right side at ``u_outer``.

    Root find on the inner/outer voltage ratio rho of v_x - R Omega over
    :data:`RHO_RANGE` (> 0 straight ahead); None if no ratio there gives the radius.
    """
    def mismatch(rho: float) -> float:
        st = steady_turn(sc, rho * u_outer, u_outer)
        return st.vx - radius * st.Omega

    lo, hi = RHO_RANGE
    if mismatch(lo) * mismatch(hi) > 0:
        return None
    rho = brentq(mismatch, lo, hi, xtol=1e-6)
    return steady_turn(sc, rho * u_outer, u_outer)


COLUMNS = ("R m", "U_i/U_o V", "Ω rad/s", "v_x m/s", "x_ICR m", "M_o N m", "M_i N m", "M_o/M_i",
           "λ_o", "λ_i", "s_o m/s", "s_i m/s", "y_L m", "y_R m", "χ")


def table_row(st: SteadyTurn, r: float, W: float) -> list[str]:
    """One table row: outer = right side, inner = left side (left turns)."""
    M_o, M_i = st.side(RIGHT, st.torque, total=True), st.side(LEFT, st.torque, total=True)
    y_L, y_R = st.side_icr(LEFT, r), st.side_icr(RIGHT, r)
    ratio = M_o / M_i if M_i else math.inf
    return [f"{_unsigned_zero(st.radius):.3f}", f"{st.u_left:+.2f}/{st.u_right:+.0f}",
            f"{st.Omega:.3f}", f"{_unsigned_zero(st.vx):.3f}", f"{st.x_icr:+.3f}",
            f"{M_o:+.2f}", f"{M_i:+.2f}", f"{ratio:+.2f}",
            f"{st.side(RIGHT, st.lam):+.3f}", f"{st.side(LEFT, st.lam):+.3f}",
            f"{st.side(RIGHT, st.sx):+.3f}", f"{st.side(LEFT, st.sx):+.3f}",
            f"{y_L:+.3f}", f"{y_R:+.3f}", f"{(y_L - y_R) / W:.2f}"]


def out_of_reach(radius: float) -> list[str]:
    """The row of a radius no voltage ratio of RHO_RANGE gives."""
    return [f"{radius:g}", "out of reach", *[""] * (len(COLUMNS) - 2)]


def _unsigned_zero(x: float) -> float:
    """x, with values that print as -0.000 printed as 0.000."""
    return 0.0 if abs(x) < 5e-4 else x


def markdown(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def characterise(overrides: list[str], radii: Sequence[float], u_outer: float,
                 ratios: Sequence[float] = ()) -> dict[str, list[SteadyTurn | None]]:
    """Every surface's steady turns for the radii (None: out of reach), then for the
    fixed inner/outer voltage ratios ``ratios``."""
    out: dict[str, list[SteadyTurn | None]] = {}
    for name, surface in SURFACES.items():
        sc = load_scenario(overrides=[*overrides, *surface])
        out[name] = [turn_for_radius(sc, R, u_outer) for R in radii]
        out[name] += [steady_turn(sc, q * u_outer, u_outer) for q in ratios]
    return out


def figure(results: dict[str, list[SteadyTurn]], r: float, path: str) -> None:
    """Side torques and side ICRs against the radius, one colour per surface."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_y) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    for (name, found), color in zip(results.items(), ("#1f77b4", "#d62728"), strict=False):
        turns = sorted((t for t in found if t is not None), key=lambda t: t.radius)
        R = [t.radius for t in turns]
        ax_m.plot(R, [t.side(RIGHT, t.torque, True) for t in turns], "o-", color=color,
                  label=f"outer, {name}")
        ax_m.plot(R, [t.side(LEFT, t.torque, True) for t in turns], "s--", color=color,
                  label=f"inner, {name}")
        ax_y.plot(R, [t.side_icr(LEFT, r) for t in turns], "o-", color=color,
                  label=f"y_L, {name}")
        ax_y.plot(R, [t.side_icr(RIGHT, r) for t in turns], "s--", color=color,
                  label=f"y_R, {name}")
    ax_m.set_xlabel("turn radius R of A (m)")
    ax_m.set_ylabel("side driving torque (N m)")
    ax_m.axhline(0.0, color="0.5", lw=0.6)
    ax_y.set_xlabel("turn radius R of A (m)")
    ax_y.set_ylabel("side ICR y (m, {A}, left > 0)")
    for ax in (ax_m, ax_y):
        ax.set_xscale("symlog", linthresh=0.25)
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--voltage", type=float, default=12.0, help="outer side voltage (V)")
    ap.add_argument("--radii", default=",".join(f"{r:g}" for r in RADII))
    ap.add_argument("--ratios", default="", help="also the steady turns of these inner/outer "
                    "voltage ratios, e.g. 0.5,0.75")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--figure", metavar="PNG", help="also write a figure")
    args = ap.parse_args(argv)
    try:
        radii = [float(v) for v in args.radii.split(",")]
        ratios = [float(v) for v in args.ratios.split(",") if v.strip()]
        sc = load_scenario(overrides=args.set)
    except (ValueError, ScenarioError) as exc:
        print(f"steady_turn: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    results = characterise(args.set, radii, args.voltage, ratios)
    r, W = sc.robot.wheel_radius, sc.robot.track
    for name, turns in results.items():
        print(f"\n{name}: outer (right) side at {args.voltage:g} V, left turns; "
              f"M: side torque (sum of 2 wheels), λ, s: side means, y: side ICRs, "
              f"χ = (y_L - y_R)/W")
        targets = [*radii, *[math.nan] * len(ratios)]
        print(markdown([table_row(t, r, W) if t is not None else out_of_reach(R)
                        for t, R in zip(turns, targets, strict=True)]))
        worst = max(t.settled for t in turns if t is not None)
        print(f"(steady within {worst:.1e} relative over the last second)")
    print(f"\n{time.perf_counter() - t0:.1f} s wall")
    if args.figure:
        figure(results, r, args.figure)
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
