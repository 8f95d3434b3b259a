"""Figures (bench.plots) and the report (bench.report): files, content, robustness."""

from __future__ import annotations

import base64
import re
import struct
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from skidbench.bench import plots
from skidbench.bench.metrics import INDEX_KEYS, quality_indexes
from skidbench.bench.report import findings, group_order, paper_comparison, write_report
from skidbench.bench.scenario import load_scenario
from skidbench.bench.simulate import run_direct
from skidbench.bench.table import format_csv, format_markdown
from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS
from skidbench.controllers.trajectory import DesiredTrajectory

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# Its own manoeuvre, not conftest.SHORT_MOTION: PHASES below (the figures' phase
# shading) are this one's phase times.
SHORT = ["motion.L1=0.6", "motion.L2=0.6", "motion.phi=0.5", "motion.settle_time=0.2"]


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the IHDR chunk; fails on anything that is not a PNG."""
    data = Path(path).read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def assert_png(path: Path, min_w: int = 700, max_w: int = 2600) -> None:
    """A real, laptop-sized, non-trivial PNG."""
    path = Path(path)
    assert path.is_file()
    w, h = png_size(path)
    assert min_w <= w <= max_w and 400 <= h <= 2000, (w, h)
    assert path.stat().st_size > 20_000  # a blank canvas compresses to a few kB


def synthetic(n: int = 400, sd: bool = True, controller: float = 1.0) -> dict[str, np.ndarray]:
    """All timeseries columns with smooth made-up signals (sd finite or NaN)."""
    t = np.linspace(0.0, 4.0, n)
    cols = {c: np.zeros(n) for c in PLANT_COLUMNS + CONTROL_COLUMNS}
    cols["t"] = t
    v = np.clip(t, 0, 0.6)
    om = 0.4 * np.exp(-((t - 2.0) ** 2) / 0.3)
    cols.update(vx=v, vx_d=v * 1.02, Omega=om, Omega_d=om * 1.1, X=v * t,
                Y=controller * 0.1 * t**2, X_d=v * t, Y_d=0.1 * t**2,
                vx_hat=v + 0.01 * np.sin(9 * t), Omega_hat=om + 0.01 * np.cos(7 * t))
    for j in range(1, 5):
        phase = j * 0.7
        cols[f"e{j}"] = 0.3 * np.sin(3 * t + phase)
        cols[f"u{j}"] = 12 * v / 0.6 + j
        cols[f"M{j}"] = 5 * np.sin(2 * t + phase)
        cols[f"Fz{j}"] = 130 + 20 * np.sin(t + phase)
        cols[f"sx{j}"] = 0.05 * np.sin(1.5 * t + phase)
        cols[f"shat{j}"] = cols[f"sx{j}"] + 0.005
        cols[f"i{j}"] = 3 * np.sin(2 * t + phase)
        cols[f"P{j}"] = np.abs(cols[f"u{j}"] * cols[f"i{j}"])
        cols[f"shat_sd{j}"] = np.full(n, 0.004 if sd else np.nan)
    for c in ("vx_hat_sd", "vy_hat_sd", "Omega_hat_sd"):
        cols[c] = np.full(n, 0.01 if sd else np.nan)
    return cols


PHASES = [("accelerate", 0.0, 0.6), ("cruise", 0.6, 3.4), ("turn", 1.2, 2.8),
          ("brake", 3.4, 4.0)]


@pytest.fixture(scope="module")
def short_runs() -> tuple[dict, dict, list, dict]:
    """A-D on a short real manoeuvre (about 4 s simulated each)."""
    sc = load_scenario(overrides=SHORT)
    phases = DesiredTrajectory(sc.motion.spec).phases()
    metrics, runs = {}, {}
    for letter in "ABCD":
        res = run_direct(sc, letter)
        metrics[letter] = res.metrics
        runs[letter] = res.recorder.arrays()
    return metrics, runs, phases, {"params": sc.to_dict(), "wall_time_s": 0.25,
                                   "bus_load": {"percent": 31.5}}


# ------------------------------------------------------------------ plots
@pytest.mark.slow
def test_each_plot_writes_valid_png(tmp_path: Path) -> None:
    runs = {"A": synthetic(controller=1.3), "B": synthetic(controller=1.0)}
    metrics = {n: quality_indexes(c) for n, c in runs.items()}
    outs = [plots.plot_paths(runs, tmp_path / "p.png", PHASES),
            plots.plot_controller(runs["A"], "A", PHASES, tmp_path / "c.png"),
            plots.plot_estimator(runs["A"], "A", PHASES, tmp_path / "e.png"),
            plots.plot_comparison_bars(metrics, tmp_path / "sub" / "b.png")]
    for out in outs:
        assert isinstance(out, Path)
        assert_png(out)
    assert plt.get_fignums() == []  # every figure closed


@pytest.mark.slow
def test_missing_columns_do_not_crash(tmp_path: Path) -> None:
    cols = synthetic()
    for c in [f"Fz{j}" for j in range(1, 5)] + ["sx2", "vx_hat", "Omega_d", "X_d", "Y_d"]:
        del cols[c]
    assert_png(plots.plot_controller(cols, "replay", PHASES, tmp_path / "c.png"))
    assert_png(plots.plot_estimator(cols, "replay", None, tmp_path / "e.png"))
    assert_png(plots.plot_paths({"replay": cols}, tmp_path / "p.png"))
    # nothing at all, and a trace without t
    assert_png(plots.plot_controller({}, "empty", [], tmp_path / "empty.png"))
    no_t = {k: v for k, v in synthetic().items() if k != "t"}
    assert_png(plots.plot_controller(no_t, "no_t", PHASES, tmp_path / "no_t.png"))


def test_missing_panel_is_a_note_not_data() -> None:
    cols = synthetic()
    del cols["Fz1"], cols["Fz2"], cols["Fz3"], cols["Fz4"]
    fig, (ax_ok, ax_missing) = plt.subplots(1, 2)
    t = cols["t"]
    assert plots._wheel_panel(ax_ok, cols, t, "t (s)", ["M"], "M", "M (N m)", PHASES)
    assert not plots._wheel_panel(ax_missing, cols, t, "t (s)", ["Fz"], "Fz", "Fz (N)", PHASES)
    assert len(ax_ok.lines) >= 4 and ax_ok.get_ylabel() == "M (N m)"
    assert not ax_missing.lines
    assert any("Fz1" in txt.get_text() for txt in ax_missing.texts)
    plt.close(fig)


@pytest.mark.parametrize("with_sd", [True, False])
def test_estimator_bands_only_when_sigma_finite(with_sd: bool) -> None:
    cols = synthetic(sd=with_sd)
    fig, ax = plt.subplots()
    plots._estimate_panel(ax, cols, cols["t"], "t (s)", "vx_hat", "vx", "vx_hat_sd", "v_x",
                          "v_x (m/s)", "C0", PHASES, "est")
    bands = [c for c in ax.collections if c.get_label() == "estimate ± 2σ"]
    assert bool(bands) is with_sd
    assert ("no σ" in ax.get_title()) is (not with_sd)
    assert ax.get_xlabel() == "t (s)" and ax.get_ylabel() == "v_x (m/s)"
    plt.close(fig)


def test_phases_are_shaded_and_in_legend(tmp_path: Path) -> None:
    fig, ax = plt.subplots()
    plots._shade_phases(ax, PHASES)
    # accelerate, turn, brake shaded; cruise is not (the turn lies inside it)
    assert len(ax.patches) == 3
    labels = [h.get_label() for h in plots._phase_handles(PHASES)]
    assert labels == ["accelerate phase", "turn phase", "brake phase"]
    plt.close(fig)


# ------------------------------------------------------------------ findings
def _metrics_from_orders(orders: dict[str, str]) -> dict[str, dict[str, float]]:
    """Metrics where each index orders the controllers as given (best first)."""
    groups = {"path": ("e_p_max", "eps_p"), "turn": ("e_Omega_max", "eps_Omega"),
              "wheel": ("e_omega_max", "eps_omega"), "vel": ("e_v_max", "eps_v"),
              "energy": ("P_max", "E", "P_avg")}
    m: dict[str, dict[str, float]] = {n: {} for n in "ABCD"}
    for g, keys in groups.items():
        for k in keys:
            for pos, n in enumerate(orders[g], start=1):
                m[n][k] = float(pos)
    return m


def test_paper_comparison_verdicts() -> None:
    paper = _metrics_from_orders({"path": "BDAC", "turn": "BDCA", "wheel": "CABD",
                                  "vel": "DCAB", "energy": "ACBD"})
    assert [c.verdict for c in paper_comparison(paper)] == ["agrees"] * 5
    opposite = _metrics_from_orders({"path": "ACBD", "turn": "CADB", "wheel": "BDAC",
                                     "vel": "ABCD", "energy": "DBAC"})
    assert [c.verdict for c in paper_comparison(opposite)] == ["disagrees"] * 5
    mixed = _metrics_from_orders({"path": "BDAC", "turn": "BDCA", "wheel": "CDAB",
                                  "vel": "DCAB", "energy": "CADB"})
    verdicts = [c.verdict for c in paper_comparison(mixed)]
    assert verdicts == ["agrees", "partly agrees", "agrees", "partly agrees", "agrees"]
    three = {n: paper[n] for n in "ABC"}
    assert {c.verdict for c in paper_comparison(three)} == {"not assessed"}


def test_findings_name_the_best() -> None:
    m = _metrics_from_orders({"path": "BDAC", "turn": "BDCA", "wheel": "CABD",
                              "vel": "DCAB", "energy": "ACBD"})
    assert group_order(m, ("e_p_max", "eps_p"))[0] == ("B", 1.0)
    text = findings(m)
    assert text[0].startswith("Path accuracy") and "best B" in text[0]
    assert "best C" in text[2] and "best D" in text[3] and "best A" in text[4]
    m["A"]["E"] = float("nan")  # a NaN index is left out of the group, not ranked
    assert group_order(m, ("E",)) == []


# ------------------------------------------------------------------ report
@pytest.mark.slow
def test_report_files_and_content(tmp_path: Path, short_runs) -> None:
    metrics, runs, phases, meta = short_runs
    paths = write_report(tmp_path, metrics, runs, phases, meta)
    for key in ("paths", "bars", "report_md", "report_html", "table_csv",
                *[f"controller_{n}" for n in "ABCD"], *[f"estimator_{n}" for n in "ABCD"]):
        assert paths[key].is_file(), key
    figs = [p for p in paths.values() if p.suffix == ".png"]
    assert len(figs) == 10
    for p in figs:
        assert p.parent == tmp_path / "figures"
        assert_png(p)

    md = paths["report_md"].read_text(encoding="utf-8")
    table = format_markdown(metrics)
    for line in table.strip().splitlines():
        assert line in md
    assert md.count("| e_p,max | m |") == 1
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(links) == len(figs)
    for link in links:
        assert not Path(link).is_absolute()
        assert (tmp_path / link).is_file(), link
    assert "Comparison with the paper" in md and "agrees" in md
    assert "L1 = 0.6 m" in md and "bus_load.percent" in md and "31.5" in md
    assert "robot.mass" in md  # scenario parameters rendered

    page = paths["report_html"].read_text(encoding="utf-8")
    srcs = re.findall(r"""src\s*=\s*["']([^"']*)["']""", page)
    assert len(srcs) == len(figs)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r"""(href|url)\s*[=(]\s*["']?(?!#|data:)[\w./]""", page)
    assert "<link" not in page and "<script" not in page
    for s in srcs:
        assert base64.b64decode(s.split(",", 1)[1])[:8] == PNG_MAGIC
    for n in "ABCD":
        assert f"<th>{n}</th>" in page
    assert paths["table_csv"].read_text() == format_csv(metrics)


@pytest.mark.slow
def test_report_tolerates_partial_input(tmp_path: Path) -> None:
    cols = synthetic()
    for c in ("Fz1", "Fz2", "Fz3", "Fz4", "vx_hat", "Omega_hat",
              *[f"shat{j}" for j in range(1, 5)]):
        del cols[c]
    metrics = {"replay": {**{k: None for k in INDEX_KEYS}, "E": 12.0}}
    extra = tmp_path / "extra.png"
    plots.plot_comparison_bars({"x": {k: 1.0 for k in INDEX_KEYS}}, extra)
    paths = write_report(tmp_path / "rep", metrics, {"replay": cols}, None,
                         {"estimator_figures": [str(extra)], "note": object()})
    assert "estimator_replay" not in paths  # no estimate columns, no estimator figure
    md = paths["report_md"].read_text(encoding="utf-8")
    assert "n/a" in md and "not assessed" in md
    assert "figures/meta_estimator_figures_0_extra.png" in md
    assert (tmp_path / "rep" / "figures" / "meta_estimator_figures_0_extra.png").is_file()
    page = paths["report_html"].read_text(encoding="utf-8")
    assert page.count("data:image/png;base64,") == 4  # paths, bars, controller, extra
