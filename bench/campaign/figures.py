"""The campaign report's figures (PNG, Agg): index distributions, ranks, the paper's
conclusions, and e_p,max and E against every varied key. Controller colours are
those of every other skidbench figure (bench.plots)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from skidbench.bench import plots  # sets the Agg backend
from skidbench.bench.campaign.plan import Campaign
from skidbench.bench.campaign.runner import STATUS_OK, Row
from skidbench.bench.metrics import INDEX_KEYS, INDEX_UNITS
from skidbench.bench.table import LABELS

plt = plots.plt
GRID = (3, 4)  # 11 indexes + a legend panel


def _grid(title: str) -> tuple[Any, Any]:
    """The 3 x 4 figure of the per-index plots (a fixed layout: constrained layout would
    take most of the drawing time)."""
    fig, axes = plt.subplots(*GRID, figsize=(15, 10))
    fig.subplots_adjust(left=0.05, right=0.985, bottom=0.06, top=0.93, wspace=0.3, hspace=0.42)
    fig.suptitle(title, fontsize=13)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    return plots._save(fig, path)  # atomic, closes the figure


def _ok_values(rows: Sequence[Row], controller: str, key: str) -> list[float]:
    return [r["indexes"][key] for r in rows if r["controller"] == controller
            and r["status"] == STATUS_OK and math.isfinite(r["indexes"][key])]


def _note(ax: Any, text: str) -> None:
    ax.axis("off")
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.35")


def _legend_panel(ax: Any, controllers: str, note: str = "") -> None:
    ax.axis("off")
    handles = [plots.Patch(facecolor=plots.controller_color(c), label=f"controller {c}")
               for c in controllers]
    ax.legend(handles=handles, loc="center", frameon=False)
    if note:
        ax.text(0.5, 0.05, note, ha="center", va="bottom", transform=ax.transAxes,
                fontsize=9, color="0.35")


def plot_distributions(rows: Sequence[Row], controllers: str, path: Path) -> Path:
    """Box plot of every index per controller (box p25-p75, whiskers 1.5 IQR, points)."""
    fig, axes = _grid("Distribution of each quality index over the samples (lower is better)")
    for ax, key in zip(axes.flat, INDEX_KEYS, strict=False):
        data = [_ok_values(rows, c, key) for c in controllers]
        pos = [i for i, d in enumerate(data) if d]
        if pos:
            box = ax.boxplot([data[i] for i in pos], positions=pos, widths=0.6,
                             patch_artist=True, showfliers=True,
                             medianprops={"color": "k"})
            for patch, i in zip(box["boxes"], pos, strict=True):
                patch.set_facecolor(plots.controller_color(controllers[i]))
                patch.set_alpha(0.6)
        ax.set_xticks(range(len(controllers)), list(controllers))
        ax.set_title(f"{LABELS[key]} ({INDEX_UNITS[key]})", fontsize=10.5)
        ax.grid(True, axis="y", lw=0.4, alpha=0.6)
    n = max((len(_ok_values(rows, c, "E")) for c in controllers), default=0)
    _legend_panel(axes.flat[len(INDEX_KEYS)], controllers, f"{n} successful runs per "
                  "controller")
    return _save(fig, path)


def plot_ranks(ranks: Mapping[str, Any], controllers: str, path: Path) -> Path:
    """Per index: the share of samples in which each controller ranked 1 (best) .. n."""
    fig, axes = _grid("Rank histogram per index")
    n = len(controllers)
    width = 0.8 / n
    x = np.arange(1, n + 1)
    for ax, key in zip(axes.flat, INDEX_KEYS, strict=False):
        for k, c in enumerate(controllers):
            frac = ranks[key][c]["fractions"] or [0.0] * n
            ax.bar(x - 0.4 + width * (k + 0.5), frac, width, color=plots.controller_color(c))
        ax.set_xticks(x)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("rank (1 = best)")
        ax.set_ylabel("share of samples")
        ax.set_title(LABELS[key], fontsize=10.5)
        ax.grid(True, axis="y", lw=0.4, alpha=0.6)
    _legend_panel(axes.flat[len(INDEX_KEYS)], controllers,
                  f"{ranks['n_samples']} samples where every controller ran")
    return _save(fig, path)


def plot_paper(paper: Mapping[str, Any], path: Path) -> Path:
    """Share of samples in which each paper conclusion (bold) and sub-check holds, with
    95 % Wilson intervals."""
    labels, fracs, errs, bold = [], [], [], []
    for i, claim in enumerate(paper.get("claims", []), start=1):
        entries = [(f"{i}. {claim['claim']}", claim, True)]
        entries += [(f"    {s['check']}", s, False) for s in claim["checks"]]
        for text, e, is_claim in entries:
            labels.append(text if len(text) <= 72 else text[:70] + "…")
            f = e["fraction"] if e["fraction"] is not None else math.nan
            lo, hi = e["wilson95"] or (math.nan, math.nan)
            fracs.append(f)
            errs.append((f - lo, hi - f))
            bold.append(is_claim)
    fig, ax = plt.subplots(figsize=(14, 1.2 + 0.32 * max(len(labels), 1)),
                           layout="constrained")
    if not labels:
        _note(ax, paper.get("note", "no sample where every controller ran"))
        return _save(fig, path)
    y = np.arange(len(labels))[::-1]
    colors = ["#1f77b4" if b else "#9ecae1" for b in bold]
    ax.barh(y, np.nan_to_num(fracs), color=colors,
            xerr=np.array(errs).T, error_kw={"ecolor": "0.3", "capsize": 3})
    ax.set_yticks(y, labels, fontsize=8.5)
    for tick, b in zip(ax.get_yticklabels(), bold, strict=True):
        tick.set_fontweight("bold" if b else "normal")
    ax.set_xlim(0, 1)
    ax.set_xlabel(f"share of samples where it holds ({paper['n_samples']} samples; "
                  "bars: 95 % Wilson interval)")
    ax.grid(True, axis="x", lw=0.4, alpha=0.6)
    ax.set_title("The paper's conclusions across the campaign")
    return _save(fig, path)


def plot_against_keys(campaign: Campaign, rows: Sequence[Row], index: str, path: Path) -> Path:
    """``index`` against each varied key, one point per run, coloured by controller."""
    keys = list(campaign.vary)
    ncols = min(max(len(keys), 1), 4)
    nrows = max(math.ceil(len(keys) / ncols), 1)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.0 * ncols + 1, 3.4 * nrows + 0.6),
                             layout="constrained", squeeze=False)
    for ax in axes.flat[len(keys):]:
        ax.axis("off")
    if not keys:
        _note(axes.flat[0], "no varied key")
    for ax, (j, key) in zip(axes.flat, enumerate(keys), strict=False):
        categories = None if key.dist.numeric else [str(v) for v in key.dist.args]
        for c in campaign.controllers:
            ok = [r for r in rows if r["controller"] == c and r["status"] == STATUS_OK]
            if categories is None:
                x = [float(r["values"][j]) for r in ok]
            else:
                x = [categories.index(str(r["values"][j])) for r in ok]
            ax.scatter(x, [r["indexes"][index] for r in ok], s=12, alpha=0.7,
                       color=plots.controller_color(c), label=f"controller {c}",
                       edgecolors="none")
        if categories is not None:
            ax.set_xticks(range(len(categories)), categories, rotation=20, fontsize=7)
            ax.set_xlim(-0.5, len(categories) - 0.5)
        ax.set_xlabel(key.name)
        ax.set_ylabel(f"{LABELS[index]} ({INDEX_UNITS[index]})")
        ax.grid(True, lw=0.4, alpha=0.6)
    if keys:
        axes.flat[0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{LABELS[index]} against each varied key")
    return _save(fig, path)
