"""The comparison report: figures, Table 5, findings, in Markdown, self-contained HTML and CSV.

``write_report`` writes ``figures/*.png``, ``report.md`` (figures linked relatively),
``report.html`` (the same content with every PNG embedded as a base64 data URI,
so the one file opens anywhere) and ``table.csv``. The findings are derived from
the ranks of the quality indexes and checked against the paper's findings
(docs/MODEL.md, 'What the paper found'); the verdicts say plainly where they differ.
"""

from __future__ import annotations

import base64
import html
import math
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from skidbench.bench import plots
from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.outputs import write_text
from skidbench.bench.table import LABELS, format_csv, format_markdown, table_rows
from skidbench.bench.terrain import Outline, scenario_outlines

Columns = Mapping[str, np.ndarray]
Phases = Sequence[tuple[str, float, float]] | None

GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("path accuracy", ("e_p_max", "eps_p")),
    ("turning-rate accuracy", ("e_Omega_max", "eps_Omega")),
    ("wheel-speed tracking", ("e_omega_max", "eps_omega")),
    ("longitudinal velocity", ("e_v_max", "eps_v")),
    ("energy", ("P_max", "E", "P_avg")),
)
"""Index groups of the findings; a group's order is by the mean rank over its indexes."""


# ----------------------------------------------------------------- findings
def _clean_metrics(metrics: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """Every INDEX_KEY present as a float (None, missing or bad -> NaN), extra keys kept."""
    out: dict[str, dict[str, float]] = {}
    for name, m in metrics.items():
        row: dict[str, Any] = dict(m)
        for k in INDEX_KEYS:
            v = m.get(k)
            try:
                row[k] = float(v) if v is not None else math.nan
            except (TypeError, ValueError):
                row[k] = math.nan
        out[str(name)] = row
    return out


def group_order(metrics: Mapping[str, Mapping[str, Any]], keys: Sequence[str]
                ) -> list[tuple[str, float]]:
    """Controllers by mean rank over ``keys`` (1 = best), only indexes finite for all."""
    m = _clean_metrics(metrics)
    names = list(m)
    usable = [k for k in keys if names and all(math.isfinite(m[n][k]) for n in names)]
    if not usable:
        return []
    score = dict.fromkeys(names, 0.0)
    for k in usable:
        for pos, n in enumerate(sorted(names, key=lambda n, k=k: m[n][k]), start=1):
            score[n] += pos
    first = usable[0]
    order = sorted(names, key=lambda n: (score[n], m[n][first]))
    return [(n, score[n] / len(usable)) for n in order]


def _spread(metrics: Mapping[str, Mapping[str, float]], keys: Sequence[str]) -> float:
    """Largest (worst - best)/best over the group's indexes (NaN if none usable)."""
    best = math.nan
    for k in keys:
        vals = [metrics[n][k] for n in metrics]
        if vals and all(math.isfinite(v) for v in vals) and min(vals) > 0:
            s = (max(vals) - min(vals)) / min(vals)
            best = s if not math.isfinite(best) else max(best, s)
    return best


def phase_share(runs: Mapping[str, Columns], phases: Phases, phase: str
                 ) -> dict[str, float]:
    """Share of each run's ∫|Ω − Ω_d| dt accrued inside ``phase`` (needs t, Omega, Omega_d)."""
    window = next(((a, b) for n, a, b in phases or () if n == phase), None)
    out: dict[str, float] = {}
    if window is None:
        return out
    for name, cols in runs.items():
        t, om, omd = (cols.get(c) for c in ("t", "Omega", "Omega_d"))
        if t is None or om is None or omd is None or len(t) < 2:
            continue
        t = np.asarray(t, dtype=float)
        e = np.abs(np.asarray(om, dtype=float) - np.asarray(omd, dtype=float))
        total = float(np.trapezoid(e, t))
        inside = (t >= window[0]) & (t <= window[1])
        if total > 0 and inside.sum() > 1:
            out[name] = float(np.trapezoid(e[inside], t[inside])) / total
    return out


def findings(metrics: Mapping[str, Mapping[str, Any]], runs: Mapping[str, Columns] | None = None,
             phases: Phases = None) -> list[str]:
    """One sentence per index group: best controller, the order, how far apart they are."""
    m = _clean_metrics(metrics)
    lines = []
    for title, keys in GROUPS:
        order = group_order(m, keys)
        labels = ", ".join(LABELS[k] for k in keys)
        if not order:
            lines.append(f"{title.capitalize()} ({labels}): not available (no finite values).")
            continue
        best = order[0][0]
        rest = ", then ".join(f"{n} ({r:.1f})" for n, r in order[1:])
        text = (f"{title.capitalize()} ({labels}): best {best} (mean rank {order[0][1]:.1f})"
                + (f", then {rest}" if rest else "") + ".")
        spread = _spread(m, keys)
        if math.isfinite(spread):
            text += (f" Worst up to {1 + spread:.1f}× the best." if spread >= 1 else
                     f" All within {spread * 100:.0f} % of the best.")
        lines.append(text)
    share = phase_share(runs or {}, phases, "turn")
    if share:
        lines.append("Share of ε_Ω accrued during the turn phase: "
                     + ", ".join(f"{n} {s * 100:.0f} %" for n, s in share.items()) + ".")
    return lines


@dataclass(frozen=True)
class PaperCheck:
    """One of the paper's findings, the sub-claims tested and the verdict."""

    claim: str
    verdict: str  # "agrees", "partly agrees", "disagrees" or "not assessed"
    detail: str
    checks: tuple[tuple[str, bool], ...] = ()  # the sub-claims and whether each held


def _verdict(checks: Sequence[tuple[str, bool]]) -> tuple[str, str]:
    held = sum(ok for _, ok in checks)
    verdict = ("agrees" if held == len(checks) else "disagrees" if held == 0
               else "partly agrees")
    detail = "; ".join(f"{text}: {'yes' if ok else 'no'}" for text, ok in checks)
    return verdict, detail


def paper_comparison(metrics: Mapping[str, Mapping[str, Any]],
                     runs: Mapping[str, Columns] | None = None, phases: Phases = None, *,
                     turn_share: Mapping[str, float] | None = None) -> list[PaperCheck]:
    """Test the paper's findings (docs/MODEL.md) against this bench's ranks.

    With ``runs`` and ``phases`` (or the shares already computed by ``phase_share``, as
    ``turn_share``) the claim that A and C deviate mainly while turning is tested too
    (more than half of their ε_Ω accrues in the turn phase).
    """
    m = _clean_metrics(metrics)
    share = (dict(turn_share) if turn_share is not None
             else phase_share(runs or {}, phases, "turn"))
    order = {title: [n for n, _ in group_order(m, keys)] for title, keys in GROUPS}
    claims = [
        ("Path and turning-rate accuracy: best with slip compensation (B best, D close); "
         "A and C deviate most", ("path accuracy", "turning-rate accuracy")),
        ("Wheel-speed tracking: best with the drive unit model (C); worst where slip "
         "compensation is added (B, D)", ("wheel-speed tracking",)),
        ("Longitudinal velocity: best D, then C", ("longitudinal velocity",)),
        ("Energy: lowest for A and C; highest for B and D (D highest)", ("energy",)),
        ("Accuracy costs energy", ("path accuracy", "energy")),
    ]
    out = []
    for i, (claim, groups) in enumerate(claims):
        if any(set(order[g]) != set("ABCD") for g in groups):
            out.append(PaperCheck(claim, "not assessed",
                                  "needs finite indexes of exactly controllers A, B, C, D"))
            continue
        if i == 0:
            p, w = order["path accuracy"], order["turning-rate accuracy"]
            checks = [("B best on path", p[0] == "B"),
                      ("B and D the two best on path", set(p[:2]) == {"B", "D"}),
                      ("B and D the two best on turning rate", set(w[:2]) == {"B", "D"}),
                      ("A and C the two worst on path", set(p[2:]) == {"A", "C"})]
            if "A" in share and "C" in share:
                checks.append(("A and C deviate mainly while turning (> 50 % of ε_Ω in the "
                               "turn phase)", share["A"] > 0.5 and share["C"] > 0.5))
        elif i == 1:
            o = order["wheel-speed tracking"]
            checks = [("C best", o[0] == "C"), ("B and D the two worst", set(o[2:]) == {"B", "D"})]
        elif i == 2:
            o = order["longitudinal velocity"]
            checks = [("D best", o[0] == "D"), ("C second", o[1] == "C")]
        elif i == 3:
            o = order["energy"]
            checks = [("A and C the two lowest (B and D the two highest)",
                       set(o[:2]) == {"A", "C"}),
                      ("D highest", o[-1] == "D")]
        else:
            best, o = order["path accuracy"][0], order["energy"]
            checks = [(f"The most accurate on path ({best}) needs more energy than A and C",
                       best not in "AC" and o.index(best) > max(o.index("A"), o.index("C")))]
        verdict, detail = _verdict(checks)
        orders = "; ".join(f"{g}: {' < '.join(order[g])}" for g in groups)
        out.append(PaperCheck(claim, verdict, f"{detail} (bench order, best first: {orders})",
                              tuple(checks)))
    return out


# ----------------------------------------------------------------- meta
def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return "n/a" if not math.isfinite(v) else f"{v:.6g}"
    if isinstance(v, list | tuple):
        return ", ".join(_fmt_value(x) for x in v)
    if hasattr(v, "item") and not isinstance(v, str):
        try:
            return _fmt_value(v.item())
        except (TypeError, ValueError):
            pass
    return str(v)


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    rows: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            rows += _flatten(v, key + ".")
        else:
            rows.append((key, v))
    return rows


def _is_png(v: Any) -> bool:
    return (isinstance(v, str | Path) and str(v).lower().endswith(".png")
            and Path(v).is_file())


def scenario_summary(meta: Mapping[str, Any], phases: Phases,
                     metrics: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Sentences on the manoeuvre from meta['params'] (if any), the phases and T."""
    out = []
    params = meta.get("params") if isinstance(meta.get("params"), Mapping) else {}
    mo = params.get("motion") if isinstance(params.get("motion"), Mapping) else {}
    try:
        if mo:
            side = "left" if float(mo["R_t"]) > 0 else "right"
            out.append(
                f"Manoeuvre (paper §5.2): straight L1 = {mo['L1']:g} m, {side} arc of radius "
                f"|R_t| = {abs(float(mo['R_t'])):g} m through φ = "
                f"{math.degrees(float(mo['phi'])):.0f}°, straight L2 = {mo['L2']:g} m; "
                f"v_d = {mo['v_d']:g} m/s, a_max = {mo['a_max']:g} m/s², "
                f"ε_max = {mo['eps_max']:g} rad/s².")
    except (KeyError, TypeError, ValueError):
        pass
    ctrl = params.get("control") if isinstance(params.get("control"), Mapping) else {}
    if {"Ts", "K_P", "K_I"} <= set(ctrl):
        out.append(f"Control period Ts = {float(ctrl['Ts']) * 1e3:g} ms; gains K_P = "
                   f"{ctrl['K_P']:g}, K_I = {ctrl['K_I']:g}, K_D = {ctrl.get('K_D', 0):g} "
                   "(C, D: mapped by the drive's static gain).")
    if phases:
        out.append("Phases: " + ", ".join(f"{n} {a:.2f}–{b:.2f} s" for n, a, b in phases) + ".")
    T = [float(m["T"]) for m in metrics.values() if isinstance(m.get("T"), int | float)]
    if T:
        out.append(f"Run time T = {max(T):.2f} s (incl. settle time) for every index.")
    return out


# ----------------------------------------------------------------- document model
@dataclass(frozen=True)
class _Fig:
    path: Path
    caption: str


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)) or "run"


def _make_figures(fig_dir: Path, metrics: Mapping[str, Mapping[str, Any]],
                  runs: Mapping[str, Columns], phases: Phases, patches: Sequence[Outline] = ()
                  ) -> tuple[dict[str, Path], list[_Fig], list[_Fig], list[_Fig]]:
    """All PNGs; returns paths by key and the figure lists of each report section."""
    paths: dict[str, Path] = {}
    main: list[_Fig] = []
    ctrl: list[_Fig] = []
    est: list[_Fig] = []
    if runs:
        paths["paths"] = plots.plot_paths(runs, fig_dir / "paths.png", phases, patches)
        main.append(_Fig(paths["paths"], "Figure 5: desired and actual paths of point A, "
                         "and the path error over time" + (", ground patches shaded"
                                                            if patches else "") + "."))
    if metrics:
        paths["bars"] = plots.plot_comparison_bars(metrics, fig_dir / "indexes.png")
        main.append(_Fig(paths["bars"], "Quality indexes normalised by the worst controller, "
                         "rank above each bar."))
    for name, cols in runs.items():
        key = f"controller_{_slug(name)}"
        paths[key] = plots.plot_controller(cols, name, phases, fig_dir / f"{key}.png")
        ctrl.append(_Fig(paths[key], f"Controller {name}: wheel speed errors, velocity errors, "
                         "voltages, torques, normal forces, slips, currents, power "
                         "(paper Figures 6-9)."))
    for name, cols in runs.items():
        if not any(c in cols for c in ("vx_hat", "Omega_hat", "shat1")):
            continue
        key = f"estimator_{_slug(name)}"
        paths[key] = plots.plot_estimator(cols, name, phases, fig_dir / f"{key}.png")
        est.append(_Fig(paths[key], f"Controller {name}: estimates v̂_x, Ω̂, ŝ_ix against plant "
                        "truth (±2σ where the estimator gives a covariance)."))
    return paths, main, ctrl, est


def _extra_figures(meta: Mapping[str, Any], fig_dir: Path) -> list[_Fig]:
    """PNG files named in meta (e.g. estimator figures), copied into figures/."""
    out = []
    for key, v in _flatten(meta):
        items = v if isinstance(v, list | tuple) else [v]
        for i, item in enumerate(items):
            if _is_png(item):
                src = Path(item)
                dst = fig_dir / f"meta_{_slug(key)}_{i}_{_slug(src.name)}"
                if src.resolve() != dst.resolve():
                    shutil.copyfile(src, dst)
                out.append(_Fig(dst, f"{key}: {src.name}"))
    return out


def _meta_rows(meta: Mapping[str, Any]) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(run information rows, scenario parameter rows); PNG paths left out."""
    info, params = [], []
    for key, v in _flatten(meta):
        if _is_png(v) or (isinstance(v, list | tuple) and v and all(_is_png(x) for x in v)):
            continue
        (params if key.startswith("params.") else info).append(
            (key.removeprefix("params."), _fmt_value(v)))
    return info, params


# ----------------------------------------------------------------- rendering
def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    def cell(s: str) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    out = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def html_table(header: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "") -> str:
    e = html.escape
    head = "".join(f"<th>{e(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    attr = f' class="{cls}"' if cls else ""
    return f"<table{attr}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>\n"


def data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


REPORT_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;max-width:1200px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.7em;margin-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.8em 0;font-size:.92em}
th,td{border:1px solid #ccc;padding:.3em .6em;text-align:right}
th:first-child,td:first-child,table.kv td{text-align:left}
thead th{background:#f2f4f7}tbody tr:nth-child(even){background:#fafbfc}
figure{margin:1.2em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.9em;color:#555}
.agrees{color:#1a7f37}.disagrees{color:#b42318}.partly{color:#b26b00}.na{color:#666}
details summary{cursor:pointer;font-weight:600}
"""


def html_head(title: str) -> list[str]:
    """The opening lines of a self-contained report page, up to its <h1> title."""
    e = html.escape
    return ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{e(title)}</title><style>{REPORT_CSS}</style></head><body>",
            f"<h1>{e(title)}</h1>"]


def verdict_class(v: str) -> str:
    return {"agrees": "agrees", "disagrees": "disagrees", "partly agrees": "partly"}.get(v, "na")


def write_report(out_dir: str | Path, metrics: Mapping[str, Mapping[str, Any]],
                 runs: Mapping[str, Columns], phases: Phases,
                 meta: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """Write figures/, report.md, report.html (self-contained) and table.csv; return paths.

    ``metrics``: controller -> quality indexes (metrics.json); ``runs``: controller ->
    timeseries columns; ``phases``: DesiredTrajectory.phases(); ``meta``: optional
    key/values (``params`` = scenario dict, wall times, bus load, PNG paths, ...).
    """
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    m = _clean_metrics(metrics)
    runs = {str(k): v for k, v in runs.items()}

    patches = scenario_outlines(meta.get("params") if isinstance(meta.get("params"), Mapping)
                                else None)
    paths, main_figs, ctrl_figs, est_figs = _make_figures(fig_dir, m, runs, phases, patches)
    extra_figs = _extra_figures(meta, fig_dir)
    summary = scenario_summary(meta, phases, m)
    info_rows, param_rows = _meta_rows(meta)
    found = findings(m, runs, phases)
    checks = paper_comparison(m, runs, phases)
    rows = table_rows(m) if m else [["index", "unit"]]
    title = str(meta.get("title", "skidbench: wheel controllers A–D of a skid-steered robot"))
    table_intro = ("Quality indexes over the run time T (the paper's Table 5): indexes as rows, "
                   "controllers as columns, rank in brackets (1 = lowest = best).")
    sections: list[tuple[str, list[_Fig]]] = [
        ("Paths and index overview", main_figs),
        ("Controllers (paper Figures 6-9)", ctrl_figs),
        ("Estimator", est_figs),
        ("Additional figures", extra_figs),
    ]

    # ---------------- Markdown
    md = [f"# {title}\n"]
    if summary:
        md += ["## Scenario\n", *[f"{s}\n" for s in summary]]
    if info_rows:
        md += ["## Run information\n", md_table(["key", "value"], info_rows)]
    md += ["## Quality indexes (Table 5)\n", table_intro + "\n",
           format_markdown(m) if m else "No metrics.\n"]
    md += ["## Findings\n", *[f"- {s}" for s in found], ""]
    md += ["## Comparison with the paper\n"]
    md += [f"- **{c.verdict}** — {c.claim}. {c.detail}." for c in checks] + [""]
    for head, figs in sections:
        if figs:
            md.append(f"## {head}\n")
            for f in figs:
                rel = f.path.relative_to(out).as_posix()
                md.append(f"![{f.caption}]({rel})\n\n*{f.caption}*\n")
    if param_rows:
        md += ["## Scenario parameters\n", md_table(["key", "value"], param_rows)]
    md_path = out / "report.md"
    write_text(md_path, "\n".join(md))

    # ---------------- HTML (self-contained)
    e = html.escape
    h = html_head(title)
    if summary:
        h += ["<h2>Scenario</h2>", *[f"<p>{e(s)}</p>" for s in summary]]
    if info_rows:
        h += ["<h2>Run information</h2>", html_table(["key", "value"], info_rows, "kv")]
    h += ["<h2>Quality indexes (Table 5)</h2>", f"<p>{e(table_intro)}</p>",
          html_table(rows[0], rows[1:]) if m else "<p>No metrics.</p>"]
    h += ["<h2>Findings</h2><ul>", *[f"<li>{e(s)}</li>" for s in found], "</ul>"]
    h += ["<h2>Comparison with the paper</h2><ul>"]
    h += [f'<li><strong class="{verdict_class(c.verdict)}">{e(c.verdict)}</strong> — '
          f"{e(c.claim)}. <small>{e(c.detail)}.</small></li>" for c in checks]
    h.append("</ul>")
    for head, figs in sections:
        if figs:
            h.append(f"<h2>{e(head)}</h2>")
            for f in figs:
                h.append(f'<figure><img alt="{e(f.caption)}" src="{data_uri(f.path)}">'
                         f"<figcaption>{e(f.caption)}</figcaption></figure>")
    if param_rows:
        h += ["<h2>Scenario parameters</h2>", "<details><summary>show all "
              f"{len(param_rows)} parameters</summary>",
              html_table(["key", "value"], param_rows, "kv"), "</details>"]
    h.append("</body></html>\n")
    html_path = out / "report.html"
    write_text(html_path, "\n".join(h))

    csv_path = out / "table.csv"
    write_text(csv_path, format_csv(m) if m else "index,unit\n")
    paths.update({f"meta_{i}": f.path for i, f in enumerate(extra_figs)})
    paths.update({"report_md": md_path, "report_html": html_path, "table_csv": csv_path})
    return paths
