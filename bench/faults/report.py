"""The fault matrix's report section: table, outcome figure, what is required and met.

``write_fault_report`` writes ``faults.csv``, ``figures/faults.png``, ``report.md``
and ``report.html`` (the figure embedded) into the output directory.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from skidbench.bench.faults.matrix import CLEAN, FATAL, check_rows, format_csv
from skidbench.bench.outputs import write_text
from skidbench.bench.report import data_uri, html_head, html_table, md_table

OUTCOME_COLOURS = {"completed": "#4c9f70", "safe_stop": "#e0a030", "crashed": "#c0392b"}
HEADER = ("fault", "controller", "outcome", "detect", "stop", "e_p,max (m)", "x clean", "E (J)",
          "trace", "reason")


def _ratio(r: dict[str, Any], clean: dict[str, dict[str, Any]]) -> str:
    base = clean.get(r["controller"], {}).get("e_p_max")
    v = r.get("e_p_max")
    if not base or v is None or v != v or r["outcome"] != "completed":
        return ""
    return f"{v / base:.2f}"


def table_rows(rows: Sequence[dict[str, Any]]) -> list[list[str]]:
    clean = {r["controller"]: r for r in rows if r["fault"] == CLEAN}

    def num(v: Any, fmt: str) -> str:
        return "" if v is None or v != v else format(v, fmt)

    return [[r["fault"], r["controller"], r["outcome"],
             "" if r.get("detect_periods") is None else str(r["detect_periods"]),
             "" if r.get("stop_periods") is None else str(r["stop_periods"]),
             num(r.get("e_p_max"), ".4f"), _ratio(r, clean), num(r.get("E"), ".2f"),
             "yes" if r.get("trace_complete") else "no",
             "" if r["outcome"] == "completed" else str(r.get("reason", ""))[:90]]
            for r in rows]


def outcome_figure(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Fault x controller grid: colour = outcome, text = stop periods or e_p,max / clean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    faults = list(dict.fromkeys(r["fault"] for r in rows))
    letters = list(dict.fromkeys(r["controller"] for r in rows))
    clean = {r["controller"]: r for r in rows if r["fault"] == CLEAN}
    fig, ax = plt.subplots(figsize=(1.4 + 1.1 * len(letters), 0.8 + 0.32 * len(faults)))
    for r in rows:
        y, x = faults.index(r["fault"]), letters.index(r["controller"])
        ax.add_patch(plt.Rectangle((x, y), 1, 1, color=OUTCOME_COLOURS[r["outcome"]], lw=0))
        if r["outcome"] == "safe_stop" and r.get("stop_periods") is not None:
            text = f"stop {r['stop_periods']}"
        elif r["outcome"] == "completed":
            text = f"x{_ratio(r, clean)}" if r["fault"] != CLEAN else "clean"
        else:
            text = r["outcome"]
        ax.text(x + 0.5, y + 0.5, text, ha="center", va="center", fontsize=7)
    ax.set_xlim(0, len(letters))
    ax.set_ylim(len(faults), 0)
    ax.set_xticks([i + 0.5 for i in range(len(letters))], [f"ctrl {c}" for c in letters])
    ax.set_yticks([i + 0.5 for i in range(len(faults))],
                  [f"{f} *" if f in FATAL else f for f in faults], fontsize=7)
    ax.set_title("Fault matrix: outcome (stop = SYNC periods to 0 V; x = e_p,max / clean)",
                 fontsize=8)
    ax.legend(handles=[Patch(color=c, label=k) for k, c in OUTCOME_COLOURS.items()],
              loc="upper center", bbox_to_anchor=(0.5, -0.04), ncol=3, fontsize=7,
              frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def write_fault_report(out: Path, rows: Sequence[dict[str, Any]]) -> list[str]:
    """faults.csv, figures/faults.png, report.md and report.html; returns the unmet requirements."""
    write_text(out / "faults.csv", format_csv(rows))
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig = fig_dir / "faults.png"
    outcome_figure(rows, fig)
    problems = check_rows(rows)
    body = table_rows(rows)
    counts = {k: sum(r["outcome"] == k for r in rows) for k in OUTCOME_COLOURS}
    summary = (f"{len(rows)} runs: {counts['completed']} completed, {counts['safe_stop']} safe "
               f"stops, {counts['crashed']} crashed. Fatal faults (*): "
               f"{', '.join(FATAL)}; each must end in a safe stop within 3 SYNC periods.")
    verdict = ("Every requirement is met." if not problems else
               "Not met:\n" + "\n".join(f"- {p}" for p in problems))
    md = ["# Fault matrix", "", summary, "", verdict, "",
          "![fault matrix](figures/faults.png)", "",
          "detect / stop: SYNC periods from the fault's onset until the controller only "
          "commanded 0 V (on the wire) / until every drive applied 0 V (at the drives).", "",
          md_table(HEADER, body)]
    write_text(out / "report.md", "\n".join(md))
    e = html.escape
    page = [*html_head("Fault matrix"), f"<p>{e(summary)}</p>",
            f"<p>{e(verdict).replace(chr(10), '<br>')}</p>",
            f'<figure><img src="{data_uri(fig)}" alt="fault matrix"></figure>',
            html_table(HEADER, body), "</body></html>"]
    write_text(out / "report.html", "\n".join(page))
    return problems
