"""Parameter sweeps: the quality indexes of A-D as one scenario value changes.

The paper compares the controllers at one operating point; a sweep shows
whether the ranking holds, e.g. over ground friction, turn radius or speed.
Every value is validated before anything runs, so a bad value costs nothing.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from skidbench.bench.metrics import INDEX_KEYS, INDEX_UNITS
from skidbench.bench.outputs import atomic_path, write_json
from skidbench.bench.scenario import Scenario, ScenarioError, load_scenario, parse_override
from skidbench.bench.table import LABELS

Runner = Callable[[Scenario, str], dict[str, Any]]
"""Runs one controller on one scenario and returns its quality indexes."""
MAX_RUNS = 1000
"""Runs (values x controllers) a sweep may plan; a larger study is a campaign."""


@dataclass
class Sweep:
    """The sweep's definition and, once run, its results."""

    param: str
    values: list[Any]
    controllers: str
    scenarios: list[Scenario]
    results: dict[tuple[int, str], dict[str, Any]] = field(default_factory=dict)

    def label(self, i: int) -> str:
        return _label(self.values[i])


def _label(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ",".join(_label(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def plan(param: str, raw_values: Sequence[str], controllers: str,
         scenario_file: str | None, overrides: Sequence[str]) -> Sweep:
    """Parse and validate every value of ``param`` (ScenarioError names the bad one)."""
    if not raw_values:
        raise ScenarioError("a sweep needs at least one value")
    if not controllers or any(c not in "ABCD" for c in controllers):
        raise ScenarioError(f"--controllers {controllers!r}: use letters from ABCD")
    load_scenario(scenario_file, overrides)  # a bad --set is named as one
    values, scenarios = [], []
    for text in raw_values:
        item = f"{param}={text}"
        _, value = parse_override(item)
        try:
            sc = load_scenario(scenario_file, [*overrides, item])
        except ScenarioError as exc:  # said of --param/--values, not of a --set never given
            raise ScenarioError(str(exc).replace(f"--set {item!r}",
                                                 f"--param {param} (value {text})", 1)) from None
        if sc.faults:
            raise ScenarioError("a sweep does not inject [[faults]]: run them with skidbench "
                                "run or compare, or the fault matrix (skidbench faults)")
        scenarios.append(sc)
        values.append(value)
    return Sweep(param, values, controllers, scenarios)


def check_size(sweep: Sweep) -> None:
    """ScenarioError (one line) for a sweep of more than MAX_RUNS runs."""
    runs = len(sweep.values) * len(sweep.controllers)
    if runs > MAX_RUNS:
        raise ScenarioError(f"{len(sweep.values)} values x {len(sweep.controllers)} "
                            f"controllers = {runs} runs: a sweep runs at most {MAX_RUNS} "
                            "(docs/RELIABILITY.md); split it, or sample it with skidbench "
                            "montecarlo")


def resume(sweep: Sweep, out: Path, definition: dict[str, Any]) -> int:
    """Take the finished runs of the same sweep from ``out``/sweep.json; how many.

    ScenarioError when there is none or it is another sweep (a different definition).
    """
    import json

    path = out / "sweep.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise ScenarioError(f"--resume: no sweep to resume in {out} (no readable "
                            "sweep.json)") from None
    mine = {"param": sweep.param, "values": sweep.values, "controllers": sweep.controllers,
            **definition}
    theirs = {k: data.get(k) for k in mine}
    if theirs != mine:
        differ = next(k for k in mine if theirs[k] != mine[k])
        raise ScenarioError(f"--resume: the sweep in {out} is another one ({differ} "
                            f"{theirs[differ]!r}, not {mine[differ]!r})")
    index = {(sweep.label(i), c): (i, c) for i in range(len(sweep.values))
             for c in sweep.controllers}
    for key, metrics in (data.get("results") or {}).items():
        label, _, c = key.rpartition("/")
        if (label, c) in index and isinstance(metrics, dict):
            sweep.results[index[(label, c)]] = metrics
    return len(sweep.results)


def run(sweep: Sweep, runner: Runner, progress: Callable[[int, int], None] | None = None
        ) -> Sweep:
    """Run every controller at every value not run yet (a resumed sweep's are); a failed
    run is recorded with its reason. ``progress(done, total)`` after each run."""
    total = len(sweep.values) * len(sweep.controllers)
    done = len(sweep.results)
    for i, sc in enumerate(sweep.scenarios):
        for c in sweep.controllers:
            if (i, c) in sweep.results:
                continue
            try:
                sweep.results[(i, c)] = runner(sc, c)
            except (ValueError, RuntimeError) as exc:  # e.g. an infeasible manoeuvre
                sweep.results[(i, c)] = {"error": str(exc)}
            done += 1
            if progress is not None:
                progress(done, total)
    return sweep


def write_state(sweep: Sweep, out: Path, definition: dict[str, Any]) -> Path:
    """sweep.json as it stands (after every run): ``complete`` false until every run is in.

    ``definition``: what else defines the sweep (scenario, overrides, estimator, loop),
    compared by :func:`resume`.
    """
    total = len(sweep.values) * len(sweep.controllers)
    data = {"param": sweep.param, "values": sweep.values, "controllers": sweep.controllers,
            **definition, "complete": len(sweep.results) >= total,
            "runs": {"planned": total, "finished": len(sweep.results)},
            "results": {f"{sweep.label(i)}/{c}": {k: m.get(k) for k in (*INDEX_KEYS, "error")
                                                   if k in m}
                        for (i, c), m in sorted(sweep.results.items())}}
    write_json(out / "sweep.json", data)
    return out / "sweep.json"


def write_csv(sweep: Sweep, out: Path) -> Path:
    """sweep.csv: one row per finished value and controller."""
    csv_path = out / "sweep.csv"
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([sweep.param, "controller", *INDEX_KEYS, "error"])
        for (i, c), m in sorted(sweep.results.items()):
            w.writerow([sweep.label(i), c, *[repr(float(m[k])) if m.get(k) is not None
                                             else "" for k in INDEX_KEYS], m.get("error", "")])
    return csv_path


def write(sweep: Sweep, out: Path, loop: str | None = None,
          definition: dict[str, Any] | None = None) -> dict[str, Path]:
    """sweep.csv (one row per value and controller), sweep.json and sweep.png.

    ``loop``: how the runs ran (direct loop, or the bus and time model), kept in sweep.json
    with the rest of ``definition`` (see :func:`write_state`).
    """
    definition = {**(definition or {}), **({"loop": loop} if loop is not None else {})}
    return {"csv": write_csv(sweep, out), "json": write_state(sweep, out, definition),
            "png": plot(sweep, out / "sweep.png")}


def _value(m: dict[str, Any], key: str) -> float:
    """An index as a float; NaN when absent or null (a resumed run's NaN is null)."""
    v = m.get(key)
    return math.nan if v is None else float(v)


def plot(sweep: Sweep, path: Path) -> Path:
    """Every index against the swept value, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skidbench.bench.plots import controller_color

    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in sweep.values)
    n = len(sweep.values)
    order = sorted(range(n), key=lambda i: float(sweep.values[i])) if numeric else list(range(n))
    xs = [float(sweep.values[i]) for i in order] if numeric else list(range(n))
    fig, axes = plt.subplots(3, 4, figsize=(15, 9.5), dpi=110)
    for ax, key in zip(axes.flat, INDEX_KEYS, strict=False):
        for c in sweep.controllers:
            ys = [_value(sweep.results.get((i, c), {}), key) for i in order]
            ax.plot(xs, ys, marker="o", color=controller_color(c), label=f"controller {c}")
        ax.set_title(f"{LABELS[key]} ({INDEX_UNITS[key]})")
        ax.set_xlabel(sweep.param)
        if not numeric:
            ax.set_xticks(xs, [sweep.label(i) for i in range(len(xs))], rotation=30,
                          fontsize=7)
        ax.grid(alpha=0.3)
    legend_ax = axes.flat[len(INDEX_KEYS)]
    legend_ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    legend_ax.legend(handles, labels, loc="center")
    fig.suptitle(f"Quality indexes against {sweep.param}")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


SUMMARY_KEYS = ("e_p_max", "e_Omega_max", "e_omega_max", "e_v_max", "E")


def format_summary(sweep: Sweep, keys: Sequence[str] = SUMMARY_KEYS) -> str:
    """One line per value and controller with the headline indexes."""
    head = [sweep.param, "ctrl", *[f"{LABELS[k]} ({INDEX_UNITS[k]})" for k in keys]]
    rows = [head]
    for (i, c), m in sorted(sweep.results.items()):
        if "error" in m:
            rows.append([sweep.label(i), c, f"failed: {m['error']}"] + [""] * (len(keys) - 1))
        else:
            rows.append([sweep.label(i), c, *[f"{_value(m, k):.4g}" for k in keys]])
    widths = [max(len(r[j]) for r in rows) for j in range(len(head))]
    return "\n".join("  ".join(cell.rjust(w) if j > 1 else cell.ljust(w)
                                for j, (cell, w) in enumerate(zip(r, widths, strict=True)))
                      for r in rows)
