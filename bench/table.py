"""The paper's Table 5: quality indexes of the controllers side by side, with ranks."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from skidbench.bench.metrics import INDEX_KEYS, INDEX_UNITS, ranking

LABELS = {
    "e_omega_max": "e_ω,max", "eps_omega": "ε_ω", "e_v_max": "e_v,max", "eps_v": "ε_v",
    "e_Omega_max": "e_Ω,max", "eps_Omega": "ε_Ω", "e_p_max": "e_p,max", "eps_p": "ε_p",
    "P_max": "P_max", "E": "E", "P_avg": "P_avg",
}


def _fmt(v: float) -> str:
    if v != v:  # NaN
        return "n/a"
    if abs(v) >= 100:
        return f"{v:.1f}"
    if abs(v) >= 1:
        return f"{v:.3f}"
    return f"{v:.4f}"


def table_rows(results: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Header + one row per index: label, unit, then 'value (rank)' per controller."""
    names = list(results)
    ranks = ranking(results)
    rows = [["index", "unit", *names]]
    for key in INDEX_KEYS:
        rows.append([LABELS[key], INDEX_UNITS[key],
                     *[f"{_fmt(results[n][key])} ({ranks[n][key]})" for n in names]])
    return rows


def format_text(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Plain-text table for the terminal; rank 1 = best (lowest)."""
    rows = table_rows(results)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for n, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(row, widths, strict=True))))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines.append("(rank in brackets: 1 = lowest = best)")
    return "\n".join(lines)


def format_markdown(results: Mapping[str, Mapping[str, Any]]) -> str:
    """The same table in Markdown."""
    rows = table_rows(results)
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(out) + "\n"


def format_csv(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Machine-readable table: index,unit,<controller>...,rank_<controller>..."""
    names = list(results)
    ranks = ranking(results)
    lines = [",".join(["index", "unit", *names, *[f"rank_{n}" for n in names]])]
    for key in INDEX_KEYS:
        lines.append(",".join([key, INDEX_UNITS[key], *[repr(float(results[n][key]))
                                                         for n in names],
                               *[str(ranks[n][key]) for n in names]]))
    return "\n".join(lines) + "\n"
