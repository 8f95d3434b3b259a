"""The campaign report: ``report.md`` (figures linked) and ``report.html`` (self-contained,
figures embedded), rendered with the compare report's helpers (bench.report)."""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skidbench.bench import report as base
from skidbench.bench.campaign import figures
from skidbench.bench.campaign.plan import Campaign
from skidbench.bench.campaign.runner import STATUS_OK, Row
from skidbench.bench.campaign.summary import SENSITIVITY_KEYS
from skidbench.bench.metrics import INDEX_KEYS, INDEX_UNITS
from skidbench.bench.outputs import write_text
from skidbench.bench.table import LABELS

MAX_FAILURE_ROWS = 30


def _num(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 100:.0f} %"


def _interval(ci: Sequence[float] | None) -> str:
    return "n/a" if not ci else f"{ci[0] * 100:.0f}–{ci[1] * 100:.0f} %"


@dataclass(frozen=True)
class _Table:
    title: str
    intro: str
    header: list[str]
    rows: list[list[str]]


@dataclass(frozen=True)
class _Figure:
    path: Path
    caption: str


def _tables(campaign: Campaign, summary: Mapping[str, Any], rows: Sequence[Row],
            info: Mapping[str, str]) -> list[_Table]:
    ctrl = list(campaign.controllers)
    runs = summary["runs"]
    counts = ", ".join(f"{n} {s}" for s, n in runs["by_status"].items() if n)
    about = [["samples", str(campaign.samples)], ["controllers", campaign.controllers],
             ["estimator", campaign.estimator], ["sampling", campaign.sampling],
             ["seed", str(campaign.seed)], ["runs", f"{runs['total']} ({counts})"],
             ["samples where every controller ran", str(runs["paired_samples"])],
             ["scenario file", campaign.scenario_file or "(shipped default)"],
             ["fixed overrides", " ".join(campaign.overrides) or "(none)"],
             *[[k, v] for k, v in info.items()]]
    out = [_Table("Campaign", "", ["", ""], about),
           _Table("Varied keys", "Each sample draws every key from its distribution "
                  "(lognormal: mean and sd of the value itself).", ["key", "distribution"],
                  [[k.name, str(k.dist)] for k in campaign.vary] or [["(none)", ""]])]

    paper = summary["paper"]
    if paper["claims"]:
        prow = []
        for i, c in enumerate(paper["claims"], start=1):
            prow.append([f"{i}. {c['claim']}", f"{c['holds']}/{c['n']}", _pct(c["fraction"]),
                         _interval(c["wilson95"])])
            prow += [[f"— {s['check']}", f"{s['holds']}/{s['n']}", _pct(s["fraction"]),
                      _interval(s["wilson95"])] for s in c["checks"]]
        out.append(_Table("The paper's conclusions", "In how many samples each conclusion "
                          "holds (the compare report's verdict 'agrees'), and each of its "
                          "checks, with a 95 % Wilson interval.",
                          ["conclusion / check", "holds", "share", "95 % interval"], prow))
    else:
        out.append(_Table("The paper's conclusions", paper.get("note", ""), ["", ""], []))

    stats = summary["indexes"]
    out.append(_Table("Quality indexes: median [p5, p95]", "Over each controller's "
                      "successful runs.", ["index", "unit", *ctrl],
                      [[LABELS[k], INDEX_UNITS[k],
                        *[f"{_num(stats[c][k]['p50'])} [{_num(stats[c][k]['p5'])}, "
                          f"{_num(stats[c][k]['p95'])}]" for c in ctrl]] for k in INDEX_KEYS]))
    out.append(_Table("Quality indexes: mean ± sd", "", ["index", "unit", *ctrl],
                      [[LABELS[k], INDEX_UNITS[k],
                        *[f"{_num(stats[c][k]['mean'])} ± {_num(stats[c][k]['sd'])}"
                          for c in ctrl]] for k in INDEX_KEYS]))
    ranks = summary["ranks"]
    out.append(_Table("Ranks", f"Mean rank (1 = best) over the {ranks['n_samples']} samples "
                      "where every controller ran, and the share of them in which the "
                      "controller was best.", ["index", *ctrl],
                      [[LABELS[k], *[f"{_num(ranks[k][c]['mean_rank'])} "
                                     f"({_pct((ranks[k][c]['fractions'] or [None])[0])})"
                                     for c in ctrl]] for k in INDEX_KEYS]))
    most = summary["sensitivity"]["most_influential"]
    rho = summary["sensitivity"]["rho"]
    if campaign.vary:
        out.append(_Table("What moves each controller most", "The varied key with the "
                          "largest Spearman rank correlation |ρ| with the index, per "
                          "controller.", ["controller", *[LABELS[k] for k in SENSITIVITY_KEYS]],
                          [[c, *[f"{m['key']} (ρ = {m['rho']:+.2f})" if m else "n/a"
                                 for m in (most[c][k] for k in SENSITIVITY_KEYS)]]
                           for c in ctrl]))
        for k in SENSITIVITY_KEYS:
            out.append(_Table(f"Spearman ρ of {LABELS[k]} with each key", "",
                              ["key", *ctrl],
                              [[v.name, *[("n/a" if rho[c][k][v.name] is None
                                           else f"{rho[c][k][v.name]:+.2f}") for c in ctrl]]
                               for v in campaign.vary if v.dist.numeric]))
    failed = [r for r in rows if r["status"] != STATUS_OK]
    if failed:
        frows = [[str(r["sample"]), r["controller"], r["status"], r["reason"]]
                 for r in failed[:MAX_FAILURE_ROWS]]
        more = len(failed) - len(frows)
        out.append(_Table("Runs without indexes", f"{len(failed)} run(s)" +
                          (f"; the first {len(frows)} shown, all in samples.csv" if more
                           else "") + ".", ["sample", "controller", "status", "reason"], frows))
    return out


def _figures(campaign: Campaign, summary: Mapping[str, Any], rows: Sequence[Row],
             fig_dir: Path) -> list[_Figure]:
    ctrl = campaign.controllers
    figs = [_Figure(figures.plot_paper(summary["paper"], fig_dir / "paper_checks.png"),
                    "Share of samples in which each of the paper's conclusions (bold) and "
                    "each of its checks holds, with 95 % Wilson intervals."),
            _Figure(figures.plot_distributions(rows, ctrl, fig_dir / "distributions.png"),
                    "Distribution of every quality index per controller."),
            _Figure(figures.plot_ranks(summary["ranks"], ctrl, fig_dir / "ranks.png"),
                    "Rank histogram: how often each controller ranked 1 (best) to "
                    f"{len(ctrl)} on each index.")]
    for k in SENSITIVITY_KEYS:
        figs.append(_Figure(figures.plot_against_keys(campaign, rows, k,
                                                      fig_dir / f"{k}_vs_keys.png"),
                            f"{LABELS[k]} against each varied key, one point per run."))
    return figs


def write_campaign_report(out: Path, campaign: Campaign, summary: Mapping[str, Any],
                          rows: Sequence[Row], info: Mapping[str, str] | None = None
                          ) -> dict[str, Path]:
    """Write figures/, report.md and report.html into ``out``; their paths."""
    fig_dir = out / "figures"
    tables = _tables(campaign, summary, rows, info or {})
    figs = _figures(campaign, summary, rows, fig_dir)
    title = (f"skidbench Monte Carlo campaign: controllers {campaign.controllers} over "
             f"{campaign.samples} sampled scenarios")
    reproduce = summary.get("reproduce")
    repro_text = ("Any row of samples.csv is reproduced by `skidbench run --direct` with the "
                  "row's controller, seed and values, e.g.")

    md = [f"# {title}\n"]
    for t in tables:
        md.append(f"## {t.title}\n")
        if t.intro:
            md.append(t.intro + "\n")
        if t.rows:
            md.append(base.md_table(t.header, t.rows))
    if reproduce:
        md += ["## Reproducing a row\n", repro_text + "\n", f"```\n{reproduce}\n```\n"]
    md.append("## Figures\n")
    for f in figs:
        md.append(f"![{f.caption}]({f.path.relative_to(out).as_posix()})\n\n*{f.caption}*\n")
    md_path = out / "report.md"
    write_text(md_path, "\n".join(md))

    e = html.escape
    h = base.html_head(title)
    for t in tables:
        h.append(f"<h2>{e(t.title)}</h2>")
        if t.intro:
            h.append(f"<p>{e(t.intro)}</p>")
        if t.rows:
            h.append(base.html_table(t.header, t.rows, "kv" if t.title == "Campaign" else ""))
    if reproduce:
        h += ["<h2>Reproducing a row</h2>", f"<p>{e(repro_text)}</p>",
              f"<pre>{e(reproduce)}</pre>"]
    h.append("<h2>Figures</h2>")
    for f in figs:
        h.append(f'<figure><img alt="{e(f.caption)}" src="{base.data_uri(f.path)}">'
                 f"<figcaption>{e(f.caption)}</figcaption></figure>")
    h.append("</body></html>\n")
    html_path = out / "report.html"
    write_text(html_path, "\n".join(h))
    return {"report_md": md_path, "report_html": html_path,
            **{f.path.stem: f.path for f in figs}}
