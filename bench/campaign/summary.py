"""What a campaign found: index statistics, ranks, the paper's conclusions, sensitivities.

Computed from the rows of samples.csv alone, so a summary can always be rebuilt
from the file. Per controller: mean, standard deviation (n - 1), p5, p50, p95
of every index over its successful runs. Ranks and the paper's conclusions are
taken per sample, over the samples where every requested controller ran (a
paired comparison); a conclusion holds in a sample when the compare report's
check (bench.report.paper_comparison) says "agrees", and its frequency comes
with a 95 % Wilson score interval. Sensitivity: the Spearman rank correlation of
each index with each numeric varied key, per controller.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats
from skidbench.bench.campaign.plan import Campaign
from skidbench.bench.campaign.runner import STATUS_OK, STATUSES, TURN_SHARE, Row
from skidbench.bench.metrics import INDEX_KEYS, ranking
from skidbench.bench.report import paper_comparison

PERCENTILES = (5, 50, 95)
CONFIDENCE = 0.95
SENSITIVITY_KEYS = ("e_p_max", "E")
"""The indexes whose most influential key the report names (all are in summary.json)."""


def wilson(k: int, n: int, confidence: float = CONFIDENCE) -> list[float] | None:
    """Wilson score interval of the proportion k/n (None when n = 0)."""
    if n == 0:
        return None
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return [float(ci.low), float(ci.high)]


def index_stats(values: Sequence[float]) -> dict[str, float | int | None]:
    """n, mean, sd (n - 1), p5, p50, p95 of the finite values (None where undefined)."""
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    out: dict[str, float | int | None] = {"n": int(a.size)}
    out["mean"] = float(a.mean()) if a.size else None
    out["sd"] = float(a.std(ddof=1)) if a.size > 1 else None
    for p in PERCENTILES:
        out[f"p{p}"] = float(np.percentile(a, p)) if a.size else None
    return out


def _proportion(k: int, n: int) -> dict[str, Any]:
    return {"holds": k, "n": n, "fraction": k / n if n else None, "wilson95": wilson(k, n)}


def complete_samples(rows: Sequence[Row], controllers: str) -> dict[int, dict[str, Row]]:
    """Samples where every controller ran (status ok): sample -> controller -> row."""
    by_sample: dict[int, dict[str, Row]] = defaultdict(dict)
    for r in rows:
        if r["status"] == STATUS_OK:
            by_sample[r["sample"]][r["controller"]] = r
    return {s: d for s, d in sorted(by_sample.items()) if set(d) == set(controllers)}


def rank_distribution(paired: dict[int, dict[str, Row]], controllers: str) -> dict[str, Any]:
    """Per index and controller: how often it ranked 1 (best, lowest) .. n, and its mean rank."""
    n = len(controllers)
    counts = {k: {c: [0] * n for c in controllers} for k in INDEX_KEYS}
    for sample in paired.values():
        ranks = ranking({c: sample[c]["indexes"] for c in controllers})
        for c in controllers:
            for k in INDEX_KEYS:
                counts[k][c][ranks[c][k] - 1] += 1
    m = len(paired)
    out: dict[str, Any] = {"n_samples": m}
    for k in INDEX_KEYS:
        out[k] = {c: {"counts": counts[k][c],
                      "fractions": [x / m for x in counts[k][c]] if m else None,
                      "mean_rank": (sum((i + 1) * x for i, x in enumerate(counts[k][c])) / m
                                    if m else None)}
                  for c in controllers}
    return out


def _check_label(text: str) -> str:
    """A sub-check's text without the sample's own controller name, e.g. '(B)'."""
    return re.sub(r" \([A-D]\)", "", text)


def paper_frequencies(paired: dict[int, dict[str, Row]], controllers: str) -> dict[str, Any]:
    """How often each of the paper's conclusions (and each of its sub-checks) holds."""
    if set(controllers) != set("ABCD"):
        return {"n_samples": 0, "claims": [],
                "note": "the paper's conclusions compare A, B, C and D: run all four"}
    per_claim: list[dict[str, Any]] = []
    for sample in paired.values():
        metrics = {c: sample[c]["indexes"] for c in "ABCD"}
        shares = {c: sample[c]["indexes"][TURN_SHARE] for c in "ABCD"
                  if math.isfinite(sample[c]["indexes"][TURN_SHARE])}
        for i, check in enumerate(paper_comparison(metrics, turn_share=shares)):
            if i == len(per_claim):
                per_claim.append({"claim": check.claim, "verdicts": defaultdict(int),
                                  "checks": {}})
            entry = per_claim[i]
            entry["verdicts"][check.verdict] += 1
            for j, (text, ok) in enumerate(check.checks):
                sub = entry["checks"].setdefault(j, {"check": _check_label(text), "k": 0,
                                                     "n": 0})
                sub["k"] += bool(ok)
                sub["n"] += 1
    claims = []
    for entry in per_claim:
        verdicts = dict(entry["verdicts"])
        n = sum(v for name, v in verdicts.items() if name != "not assessed")
        claims.append({"claim": entry["claim"], **_proportion(verdicts.get("agrees", 0), n),
                       "verdicts": verdicts,
                       "checks": [{"check": s["check"], **_proportion(s["k"], s["n"])}
                                  for _, s in sorted(entry["checks"].items())]})
    return {"n_samples": len(paired), "claims": claims}


def sensitivity(campaign: Campaign, rows: Sequence[Row]) -> dict[str, Any]:
    """Spearman ρ of every index with every numeric varied key, per controller."""
    numeric = [j for j, k in enumerate(campaign.vary) if k.dist.numeric]
    out: dict[str, Any] = {}
    for c in campaign.controllers:
        ok = [r for r in rows if r["controller"] == c and r["status"] == STATUS_OK]
        per_index: dict[str, dict[str, float | None]] = {}
        for key in INDEX_KEYS:
            y = np.array([r["indexes"][key] for r in ok], dtype=float)
            per_key: dict[str, float | None] = {}
            for j in numeric:
                x = np.array([float(r["values"][j]) for r in ok], dtype=float)
                rho = None
                if len(ok) >= 3 and np.ptp(x) > 0 and np.ptp(y) > 0:
                    rho = float(stats.spearmanr(x, y).statistic)
                per_key[campaign.vary[j].name] = rho
            per_index[key] = per_key
        out[c] = per_index
    return out


def most_influential(sens: dict[str, Any], keys: Sequence[str] = SENSITIVITY_KEYS
                     ) -> dict[str, dict[str, dict[str, Any] | None]]:
    """Per controller and index: the varied key with the largest |ρ|."""
    out: dict[str, dict[str, dict[str, Any] | None]] = {}
    for c, per_index in sens.items():
        out[c] = {}
        for k in keys:
            cand = [(name, rho) for name, rho in per_index.get(k, {}).items() if rho is not None]
            best = max(cand, key=lambda t: abs(t[1]), default=None)
            out[c][k] = {"key": best[0], "rho": best[1]} if best else None
    return out


def summarize(campaign: Campaign, rows: Sequence[Row]) -> dict[str, Any]:
    """summary.json's content (without the timing of the session that wrote it)."""
    controllers = campaign.controllers
    by_status = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    by_controller = {c: {s: sum(r["status"] == s and r["controller"] == c for r in rows)
                         for s in STATUSES} for c in controllers}
    indexes = {c: {k: index_stats([r["indexes"][k] for r in rows
                                   if r["controller"] == c and r["status"] == STATUS_OK])
                   for k in INDEX_KEYS} for c in controllers}
    paired = complete_samples(rows, controllers)
    sens = sensitivity(campaign, rows)
    example = next((r for r in rows if r["status"] == STATUS_OK), None)
    return {
        "campaign": {"samples": campaign.samples, "seed": campaign.seed,
                     "controllers": controllers, "estimator": campaign.estimator,
                     "sampling": campaign.sampling,
                     "vary": {k.name: str(k.dist) for k in campaign.vary},
                     "overrides": list(campaign.overrides),
                     "scenario_file": campaign.scenario_file},
        "runs": {"total": len(rows), "by_status": by_status, "by_controller": by_controller,
                 "paired_samples": len(paired)},
        "indexes": indexes,
        "ranks": rank_distribution(paired, controllers),
        "paper": paper_frequencies(paired, controllers),
        "sensitivity": {"method": "Spearman rank correlation over the successful runs",
                        "rho": sens, "most_influential": most_influential(sens)},
        "reproduce": (campaign.reproduce_command(example["controller"], example["seed"],
                                                 example["values"])
                      if example else None),
    }
