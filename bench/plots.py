"""Figures of the paper (5-9) from a run's columns (name -> numpy array), written as PNG.

Every function takes plain column dicts (the ``timeseries.csv`` columns of
``skidbench.bench.timeseries``), writes one PNG with the Agg backend and returns its path.
A panel whose columns are missing (e.g. a replayed trace without Fz) is kept in
the grid with a note instead of data, so a partial trace never crashes a figure.
Wheel colours, controller colours and the shading of the manoeuvre phases are
the same in every figure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from skidbench.bench.metrics import INDEX_KEYS, INDEX_UNITS, ranking
from skidbench.bench.outputs import atomic_path
from skidbench.bench.plant.patches import signed_distance
from skidbench.bench.table import LABELS
from skidbench.bench.terrain import Outline

Columns = Mapping[str, np.ndarray]
Phases = Sequence[tuple[str, float, float]] | None

DPI = 110
WHEEL_LABELS = ("1 FL", "2 FR", "3 RL", "4 RR")
WHEEL_COLORS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a")  # ColorBrewer Dark2
WHEEL_STYLES = ("-", "-", (0, (4, 2)), (0, (4, 2)))
"""Front wheels solid, rear dashed: left (1, 3) and right (2, 4) traces often coincide."""
WHEEL_WIDTHS = (2.0, 2.0, 1.3, 1.3)
CONTROLLER_COLORS = {"A": "#d62728", "B": "#1f77b4", "C": "#9467bd", "D": "#2ca02c"}
CONTROLLER_STYLES = {"A": "-", "B": "-", "C": (0, (5, 2)), "D": (0, (6, 2, 1, 2))}
"""A and C (and B and D) can run on top of each other: C and D are dashed."""
CONTROLLER_WIDTHS = {"A": 3.2, "B": 3.2, "C": 1.8, "D": 1.8}
_EXTRA_COLORS = ("#9467bd", "#17becf", "#bcbd22", "#7f7f7f")
PHASE_COLORS = {"accelerate": "#c7e9c0", "turn": "#c6dbef", "brake": "#fcbba1"}
"""Shaded phases (cruise is not shaded: the turn lies inside it)."""
SURFACE_COLORS = {"ice": "#9ecae1", "packed snow": "#deebf7", "wet concrete": "#9e9ac8",
                  "wet asphalt": "#807dba", "dry concrete": "#d9d9d9", "asphalt": "#969696",
                  "gravel": "#d8b365", "grass": "#a1d99b"}
"""Fill colour of a ground patch by its named surface (other patches: grey)."""


def controller_color(name: str, index: int = 0) -> str:
    """Colour of a controller: fixed for A-D, a spare colour for any other name."""
    return CONTROLLER_COLORS.get(name, _EXTRA_COLORS[index % len(_EXTRA_COLORS)])


# ------------------------------------------------------------------ helpers
def _col(cols: Columns, name: str, n: int | None = None) -> np.ndarray | None:
    """Column as a float array, or None if missing, empty or of the wrong length."""
    v = cols.get(name)
    if v is None:
        return None
    a = np.asarray(v, dtype=float).ravel()
    if a.size == 0 or (n is not None and a.size != n):
        return None
    return a


def _time(cols: Columns) -> tuple[np.ndarray, str]:
    """Time axis and its label; sample index if the trace has no usable t."""
    t = _col(cols, "t")
    if t is not None:
        return t, "t (s)"
    n = max((np.asarray(v).size for v in cols.values()), default=0)
    return np.arange(n, dtype=float), "sample (no t column)"


def _note(ax: Axes, text: str) -> None:
    """Replace a panel's content by a centred note (panels do not share axes)."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize=10, color="0.35", wrap=True,
            bbox={"boxstyle": "round", "fc": "0.96", "ec": "0.7"})
    ax.set_xticks([])
    ax.set_yticks([])


def _shade_phases(ax: Axes, phases: Phases) -> None:
    """Light background spans for accelerate, turn and brake."""
    for name, t0, t1 in phases or ():
        color = PHASE_COLORS.get(name)
        if color is not None and math.isfinite(t0) and math.isfinite(t1) and t1 > t0:
            ax.axvspan(t0, t1, color=color, alpha=0.55, lw=0, zorder=0)


def _phase_handles(phases: Phases) -> list[Patch]:
    """Legend patches for the phases that are present."""
    seen = []
    for name, *_ in phases or ():
        if name in PHASE_COLORS and name not in seen:
            seen.append(name)
    return [Patch(facecolor=PHASE_COLORS[n], alpha=0.55, label=f"{n} phase") for n in seen]


def _wheel_handles() -> list[Line2D]:
    return [Line2D([], [], color=WHEEL_COLORS[j], ls=WHEEL_STYLES[j], lw=WHEEL_WIDTHS[j],
                   label=f"wheel {WHEEL_LABELS[j]}") for j in range(4)]


def _wheel_panel(ax: Axes, cols: Columns, t: np.ndarray, xlabel: str, prefixes: Sequence[str],
                 title: str, ylabel: str, phases: Phases) -> bool:
    """Plot <prefix>1..4 (first prefix present per wheel); note if none. True if drawn."""
    ax.set_title(title, fontsize=10.5)
    drawn, missing = 0, []
    for j in range(4):
        y = None
        for p in prefixes:
            y = _col(cols, f"{p}{j + 1}", t.size)
            if y is not None:
                break
        if y is None:
            missing.append(f"{prefixes[0]}{j + 1}")
            continue
        ax.plot(t, y, color=WHEEL_COLORS[j], ls=WHEEL_STYLES[j], lw=WHEEL_WIDTHS[j] * 0.8,
                label=f"wheel {WHEEL_LABELS[j]}")
        drawn += 1
    if not drawn:
        _note(ax, f"not in this trace:\n{prefixes[0]}1..{prefixes[0]}4")
        return False
    _shade_phases(ax, phases)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.4, alpha=0.6)
    ax.axhline(0.0, color="0.5", lw=0.6, zorder=1)
    if missing:
        ax.text(0.99, 0.02, "missing: " + ", ".join(missing), transform=ax.transAxes,
                ha="right", va="bottom", fontsize=8, color="0.4")
    return True


def _diff_panel(ax: Axes, cols: Columns, t: np.ndarray, xlabel: str, act: str, des: str,
                title: str, ylabel: str, color: str, label: str, phases: Phases) -> None:
    """Plot act - des, or a note if either column is missing."""
    ax.set_title(title, fontsize=10.5)
    a, d = _col(cols, act, t.size), _col(cols, des, t.size)
    if a is None or d is None:
        _note(ax, "not in this trace:\n" + ", ".join(n for n, v in ((act, a), (des, d))
                                                     if v is None))
        return
    ax.plot(t, a - d, color=color, lw=1.3, label=label)
    _shade_phases(ax, phases)
    ax.axhline(0.0, color="0.5", lw=0.6, zorder=1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.4, alpha=0.6)


def _save(fig: Figure, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=DPI)
    plt.close(fig)
    return out


def label_point(vertices: np.ndarray) -> tuple[float, float]:
    """A point well inside a polygon for its label: of the vertex mean and the midpoints
    between opposite vertices, the one farthest inside (also for a bent polygon)."""
    n = len(vertices)
    packed = np.concatenate([[0.0], vertices.ravel()])
    candidates = [vertices.mean(axis=0)] + [0.5 * (vertices[i] + vertices[(i + n // 2) % n])
                                            for i in range(n)]
    best = max(candidates, key=lambda c: signed_distance(packed, 1, n, float(c[0]),
                                                         float(c[1])))
    return float(best[0]), float(best[1])


def draw_patches(ax: Axes, patches: Sequence[Outline]) -> None:
    """Ground patches as shaded polygons under the paths, each labelled with its name."""
    for patch in patches:
        color = SURFACE_COLORS.get(patch.surface or "", "#bdbdbd")
        ax.add_patch(Polygon(patch.vertices, closed=True, facecolor=color, edgecolor="0.45",
                             lw=0.8, alpha=0.55, zorder=0))
        cx, cy = label_point(patch.vertices)
        ax.text(cx, cy, patch.label, ha="center", va="center", fontsize=8.5, color="0.25",
                zorder=1, bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none",
                                "alpha": 0.6})
        ax.update_datalim(patch.vertices)


# ------------------------------------------------------------------ figure 5
def plot_paths(runs: Mapping[str, Columns], out: str | Path, phases: Phases = None,
               patches: Sequence[Outline] = ()) -> Path:
    """Paper Figure 5: desired path of A and each controller's path; path error over time.

    Left: (X_d, Y_d) of the first run that has them (dashed black) and every
    run's (X, Y), equal aspect, start (circle) and end (square) markers, the
    scenario's ground patches (``patches``) shaded underneath.
    Right: e_p = |(X, Y) - (X_d, Y_d)| against time, phases shaded if given.
    """
    fig, (ax, ax_e) = plt.subplots(1, 2, figsize=(14, 6.2), layout="constrained",
                                   gridspec_kw={"width_ratios": [1.15, 1.0]})
    fig.suptitle("Path of point A: desired and actual (paper Figure 5)", fontsize=13)
    ax.set_title("(a) path in the ground frame", fontsize=10.5)
    ax_e.set_title("(b) path error  e_p = |(X, Y) − (X_d, Y_d)|", fontsize=10.5)

    desired = None
    for cols in runs.values():
        xd, yd = _col(cols, "X_d"), _col(cols, "Y_d")
        if xd is not None and yd is not None and xd.size == yd.size:
            desired = (xd, yd)
            break
    any_path = False
    draw_patches(ax, patches)
    if desired is not None:
        ax.plot(*desired, "--", color="k", lw=1.6, label="desired", zorder=3)
        ax.plot(desired[0][-1], desired[1][-1], "s", mfc="none", mec="k", ms=9, zorder=4)
        any_path = True
    any_err = False
    for k, (name, cols) in enumerate(runs.items()):
        x, y = _col(cols, "X"), _col(cols, "Y")
        c = controller_color(name, k)
        if x is not None and y is not None and x.size == y.size:
            ax.plot(x, y, color=c, ls=CONTROLLER_STYLES.get(name, "-"),
                    lw=CONTROLLER_WIDTHS.get(name, 1.6), label=f"controller {name}", zorder=2)
            ax.plot(x[-1], y[-1], "s", color=c, ms=7, zorder=4)
            any_path = True
        t, xlabel = _time(cols)
        x, y = _col(cols, "X", t.size), _col(cols, "Y", t.size)
        xd, yd = _col(cols, "X_d", t.size), _col(cols, "Y_d", t.size)
        if x is not None and y is not None and xd is not None and yd is not None:
            ax_e.plot(t, np.hypot(x - xd, y - yd), color=c, ls=CONTROLLER_STYLES.get(name, "-"),
                      lw=CONTROLLER_WIDTHS.get(name, 1.6), label=f"controller {name}")
            ax_e.set_xlabel(xlabel)
            any_err = True
    if any_path:
        ax.plot(0.0, 0.0, "o", color="k", ms=7, zorder=5)
        handles, _ = ax.get_legend_handles_labels()
        handles += [Line2D([], [], ls="", marker="o", color="k", label="start"),
                    Line2D([], [], ls="", marker="s", color="0.3", label="end")]
        ax.legend(handles=handles, loc="best", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("X (m)")
        ax.set_ylabel("Y (m)")
        ax.grid(True, lw=0.4, alpha=0.6)
    else:
        _note(ax, "no X, Y columns in these traces")
    if any_err:
        _shade_phases(ax_e, phases)
        handles, _ = ax_e.get_legend_handles_labels()
        ax_e.legend(handles=handles + _phase_handles(phases), loc="upper left", fontsize=9)
        ax_e.set_ylabel("e_p (m)")
        ax_e.grid(True, lw=0.4, alpha=0.6)
    else:
        _note(ax_e, "no X, Y, X_d, Y_d columns in these traces")
    return _save(fig, out)


# -------------------------------------------------------------- figures 6-9
def plot_controller(cols: Columns, name: str, phases: Phases, out: str | Path) -> Path:
    """Paper Figures 6-9 for one controller: errors, voltages, torques, loads, slips, power.

    3 x 3 grid: (a) e1..4, (b1) v_x − v_x,d, (b2) Ω − Ω_d, (c) u1..4, (d) M1..4,
    (e) Fz1..4, (f) sx1..4, (g) i1..4, (h) P1..4; one shared legend on top.
    """
    t, xlabel = _time(cols)
    fig, axs = plt.subplots(3, 3, figsize=(15, 10.5), layout="constrained")
    fig.suptitle(f"Controller {name}: wheel and platform signals (paper Figures 6-9)",
                 fontsize=13)
    a = axs.ravel()
    _wheel_panel(a[0], cols, t, xlabel, ["e"], "(a) wheel angular velocity errors e_i",
                 "e_i = ω_i,d − ω_i (rad/s)", phases)
    _diff_panel(a[1], cols, t, xlabel, "vx", "vx_d", "(b1) longitudinal velocity error",
                "v_x − v_x,d (m/s)", "#333333", "v_x − v_x,d", phases)
    _diff_panel(a[2], cols, t, xlabel, "Omega", "Omega_d", "(b2) turning-rate error",
                "Ω − Ω_d (rad/s)", "#333333", "Ω − Ω_d", phases)
    _wheel_panel(a[3], cols, t, xlabel, ["u", "u_cmd"], "(c) control voltages u_i",
                 "u_i (V)", phases)
    _wheel_panel(a[4], cols, t, xlabel, ["M"], "(d) driving torques M_i", "M_i (N m)", phases)
    _wheel_panel(a[5], cols, t, xlabel, ["Fz"], "(e) normal forces Fz_i", "Fz_i (N)", phases)
    _wheel_panel(a[6], cols, t, xlabel, ["sx"], "(f) longitudinal slip velocities s_ix",
                 "s_ix (m/s)", phases)
    _wheel_panel(a[7], cols, t, xlabel, ["i"], "(g) motor currents i_i", "i_i (A)", phases)
    _wheel_panel(a[8], cols, t, xlabel, ["P"], "(h) electric power P_i = |u_i i_i|",
                 "P_i (W)", phases)
    fig.legend(handles=_wheel_handles() + _phase_handles(phases), loc="outside lower center",
               ncol=7, fontsize=9.5, frameon=False)
    return _save(fig, out)


# ----------------------------------------------------------------- estimator
def _estimate_panel(ax: Axes, cols: Columns, t: np.ndarray, xlabel: str, est: str,
                    truth: str, sd: str, title: str, ylabel: str, color: str,
                    phases: Phases, est_label: str) -> None:
    """Truth, estimate and a ±2σ band where the σ column is finite; RMS error noted."""
    ax.set_title(title, fontsize=10.5)
    e, y = _col(cols, est, t.size), _col(cols, truth, t.size)
    if e is None or y is None:
        _note(ax, "not in this trace:\n" + ", ".join(n for n, v in ((est, e), (truth, y))
                                                     if v is None))
        return
    s = _col(cols, sd, t.size)
    band = s is not None and bool(np.any(np.isfinite(s)))
    if band:
        ok = np.isfinite(s) & np.isfinite(e)
        ax.fill_between(t, np.where(ok, e - 2 * s, np.nan), np.where(ok, e + 2 * s, np.nan),
                        where=ok, color=color, alpha=0.22, lw=0, label="estimate ± 2σ",
                        zorder=1)
    ax.plot(t, y, color="k", lw=1.5, label=f"truth ({truth})", zorder=2)
    ax.plot(t, e, "--", color=color, lw=1.4, label=est_label, zorder=3)
    _shade_phases(ax, phases)
    err = e - y
    fin = np.isfinite(err)
    unit = ylabel[ylabel.rfind("(") + 1:-1] if ylabel.endswith(")") else ""
    notes = []
    if fin.any():
        notes.append(f"RMS error {np.sqrt(np.mean(err[fin] ** 2)):.2g} {unit}")
    if not band:
        notes.append("no σ available")
    if np.all(e[np.isfinite(e)] == 0.0) and est.startswith("shat"):
        notes.append("ŝ ≡ 0: no slip compensation")
    if notes:
        ax.set_title(f"{title}\n{'; '.join(notes)}", fontsize=9.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.4, alpha=0.6)
    ax.legend(loc="best", fontsize=8)


def _consistency_panels(ax_z: Axes, ax_n: Axes, cols: Columns, t: np.ndarray, xlabel: str,
                        phases: Phases) -> None:
    """Normalised errors z = e/σ of v_x, v_y, Ω with the ±1.96 (95 %) bounds, and NEES₃
    with its χ²₃ 95 % bound and its mean 3, each with the run's mean NEES noted."""
    from skidbench.bench.estimator_scoring import NEES_PROBABILITY, chi2_bound

    b1, b3 = math.sqrt(chi2_bound(NEES_PROBABILITY, 1)), chi2_bound(NEES_PROBABILITY, 3)
    ax_z.set_title("(g) normalised errors z = (estimate − truth) / σ", fontsize=10.5)
    notes = []
    for k, label, color in (("Omega", "Ω", "#ff7f0e"), ("vx", "v_x", "#1f77b4"),
                            ("vy", "v_y", "#2ca02c")):  # Ω's white error first, underneath
        e, y, s = (_col(cols, c, t.size) for c in (f"{k}_hat", k, f"{k}_hat_sd"))
        if e is None or y is None or s is None or not np.any(np.isfinite(s)):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (e - y) / s
        ax_z.plot(t, z, lw=0.8, color=color, label=f"z of {label}")
        fin = np.isfinite(z)
        notes.append(f"mean z² {label} {np.mean(z[fin] ** 2):.2f}")
    if not notes:
        _note(ax_z, "no σ available")
    else:
        for sign in (-1, 1):
            ax_z.axhline(sign * b1, color="k", ls=":", lw=1.0)
        ax_z.text(0.99, 0.02, " · ".join(notes) + f"   (1 expected; dotted ±{b1:.2f}: 95 %)",
                  transform=ax_z.transAxes, ha="right", va="bottom", fontsize=8.5)
        ax_z.legend(loc="upper right", fontsize=8.5, ncol=3)
    ax_z.set_xlabel(xlabel)
    ax_z.set_ylabel("z (–)")
    ax_z.grid(True, lw=0.4, alpha=0.6)
    _shade_phases(ax_z, phases)
    ax_n.set_title("(h) NEES₃ of (v_x, v_y, Ω) and its χ²₃ bound", fontsize=10.5)
    n3 = _col(cols, "nees3", t.size)
    if n3 is None or not np.any(np.isfinite(n3)):
        _note(ax_n, "no NEES: the estimator gives no covariance")
    else:
        fin = np.isfinite(n3)
        ax_n.semilogy(t, np.where(fin, np.maximum(n3, 1e-4), np.nan), lw=0.8, color="#9467bd",
                      label="NEES₃")
        ax_n.axhline(b3, color="k", ls=":", lw=1.0, label=f"χ²₃ 95 % bound {b3:.2f}")
        ax_n.axhline(3.0, color="k", ls="--", lw=0.8, label="mean of χ²₃ (3)")
        ax_n.text(0.99, 0.02, f"mean {np.mean(n3[fin]):.2f}, {np.mean(n3[fin] <= b3):.1%} "
                  "within the bound", transform=ax_n.transAxes, ha="right", va="bottom",
                  fontsize=8.5)
        ax_n.legend(loc="upper right", fontsize=8.5, ncol=3)
    ax_n.set_xlabel(xlabel)
    ax_n.set_ylabel("NEES₃ (–)")
    ax_n.grid(True, lw=0.4, alpha=0.6)
    _shade_phases(ax_n, phases)


def plot_estimator(cols: Columns, name: str, phases: Phases, out: str | Path) -> Path:
    """Estimates against plant truth: v_x, Ω and the four slip velocities, ±2σ bands;
    the consistency of (v_x, v_y, Ω): normalised errors and NEES₃ with their χ² bounds.

    The slip estimate is the controller's filtered, bounded ŝ_ix (shat); truth is sx.
    """
    t, xlabel = _time(cols)
    fig, axs = plt.subplots(4, 2, figsize=(14, 14), layout="constrained")
    fig.suptitle(f"Controller {name}: estimates vs plant truth (slip panels laid out "
                 "as the wheels: front row on top)", fontsize=13)
    a = axs.ravel()
    _estimate_panel(a[0], cols, t, xlabel, "vx_hat", "vx", "vx_hat_sd",
                    "(a) longitudinal velocity v_x", "v_x (m/s)", "#1f77b4", phases, r"$\hat{v}_x$")
    _estimate_panel(a[1], cols, t, xlabel, "Omega_hat", "Omega", "Omega_hat_sd",
                    "(b) turning rate Ω", "Ω (rad/s)", "#ff7f0e", phases, r"$\hat{\Omega}$")
    for j in range(4):
        _estimate_panel(a[2 + j], cols, t, xlabel, f"shat{j + 1}", f"sx{j + 1}",
                        f"shat_sd{j + 1}",
                        f"({'cdef'[j]}) slip velocity s_{j + 1}x, wheel {WHEEL_LABELS[j]}",
                        f"s_{j + 1}x (m/s)", WHEEL_COLORS[j], phases,
                        r"$\hat{s}$ (filtered, bounded)")
    _consistency_panels(a[6], a[7], cols, t, xlabel, phases)
    if phases:
        fig.legend(handles=_phase_handles(phases), loc="outside lower center", ncol=3,
                   fontsize=9.5, frameon=False)
    return _save(fig, out)


# ------------------------------------------------------------ comparison bars
def plot_comparison_bars(metrics: Mapping[str, Mapping[str, Any]], out: str | Path) -> Path:
    """Each quality index divided by its largest value over the controllers, rank on top."""
    names = list(metrics)
    ranks = ranking(metrics) if names else {}
    fig, ax = plt.subplots(figsize=(14, 5.2), layout="constrained")
    ax.set_title("Quality indexes normalised by the worst controller (lower is better; "
                 "rank above each bar)", fontsize=12)
    if not names:
        _note(ax, "no metrics")
        return _save(fig, out)
    x = np.arange(len(INDEX_KEYS))
    width = 0.8 / len(names)
    for k, name in enumerate(names):
        vals = []
        for key in INDEX_KEYS:
            col = [float(metrics[n].get(key, math.nan)) for n in names]
            top = max((abs(v) for v in col if math.isfinite(v)), default=math.nan)
            v = float(metrics[name].get(key, math.nan))
            vals.append(abs(v) / top if math.isfinite(v) and top > 0 else math.nan)
        pos = x - 0.4 + width * (k + 0.5)
        ax.bar(pos, np.nan_to_num(vals), width, color=controller_color(name, k),
               label=f"controller {name}")
        for p, v, key in zip(pos, vals, INDEX_KEYS, strict=True):
            lab = str(ranks[name][key]) if math.isfinite(v) else "n/a"
            ax.text(p, (v if math.isfinite(v) else 0) + 0.01, lab, ha="center", va="bottom",
                    fontsize=8)
    ax.set_xticks(x, [f"{LABELS[k]}\n({INDEX_UNITS[k]})" for k in INDEX_KEYS])
    ax.set_xlabel("quality index (unit of the raw value)")
    ax.set_ylabel("value / largest value (–)")
    ax.set_ylim(0, 1.12)
    ax.grid(True, axis="y", lw=0.4, alpha=0.6)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=len(names), fontsize=9,
              frameon=False)
    return _save(fig, out)
