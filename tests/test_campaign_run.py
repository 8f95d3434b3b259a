"""Campaigns in this process: files, statistics, reproduction from the CLI, resume."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_MOTION
from scipy.stats import norm, spearmanr
from skidbench.bench.campaign import runner
from skidbench.bench.campaign.cli import cmd_montecarlo
from skidbench.bench.campaign.engine import SerialEngine
from skidbench.bench.campaign.execute import open_output, run_campaign, stored_campaign
from skidbench.bench.campaign.plan import Campaign, parse_vary
from skidbench.bench.campaign.progress import Progress, format_progress
from skidbench.bench.campaign.store import SampleStore, columns
from skidbench.bench.campaign.summary import summarize
from skidbench.bench.cli import build_parser, main
from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.outputs import write_json
from skidbench.bench.scenario import load_raw

TINY = [*TINY_MOTION, "motion.settle_time=0.1"]
"""A 0.6 s manoeuvre (benchmarks/speed.py's TINY_MOTION with a short settle time)."""
VARY = {"robot.mass": "uniform(45, 70)", "ground.mu_s": "uniform(0.85, 1.0)",
        "ground.mu_s[2]": "uniform(0.75, 0.95)", "ground.C_s": "lognormal(3000, 300)"}


def set_args(items=TINY) -> list[str]:
    return [a for item in items for a in ("--set", item)]


def vary_args(vary: dict[str, str]) -> list[str]:
    return [a for k, v in vary.items() for a in ("--vary", f"{k}={v}")]


def tiny_campaign(samples: int = 3, controllers: str = "ABCD", estimator: str = "ideal",
                  vary: dict[str, str] = VARY, seed: int = 5) -> Campaign:
    c = Campaign(base=load_raw(), overrides=tuple(TINY), vary=parse_vary(vary),
                 samples=samples, seed=seed, controllers=controllers, estimator=estimator)
    c.validate()
    return c


def run_serial(c: Campaign, out: Path) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    return run_campaign(c, open_output(out, c, resume=False), SerialEngine()).rows


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def wilson_by_hand(k: int, n: int) -> tuple[float, float]:
    z = norm.ppf(0.975)
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    return centre - half, centre + half


@pytest.mark.slow
def test_campaign_writes_rows_summary_and_report(tmp_path, monkeypatch, capsys) -> None:
    """6 samples x A-D: one sample infeasible by design, one run made to fail; interrupted
    after 3 samples and completed by --resume."""
    real = runner.run_sample

    def flaky(raw, overrides, controller, estimator):
        if controller == "C" and "motion.L1=0.0001" not in overrides and flaky.calls == 0:
            flaky.calls += 1
            raise RuntimeError("solver\nexploded")
        return real(raw, overrides, controller, estimator)

    flaky.calls = 0
    monkeypatch.setattr(runner, "run_sample", flaky)
    vary = {**VARY, "motion.L1": "choice(0.02, 0.0001, 0.02, 0.02, 0.02, 0.02)"}
    out = tmp_path / "mc"
    args = build_parser().parse_args([
        "montecarlo", *set_args(), *vary_args(vary), "--samples", "6", "--seed", "5",
        "--estimator", "ideal", "--workers", "0", "--quiet", "--out", str(out)])

    def interrupt(k: int) -> None:
        if k == 3:
            raise KeyboardInterrupt

    assert cmd_montecarlo(args, after_sample=interrupt) == 130
    assert len(read_csv(out / "samples.csv")) == 12 and not (out / "summary.json").exists()
    capsys.readouterr()
    code = main(["montecarlo", "--resume", "--workers", "0", "--quiet", "--out", str(out)])
    assert code == 1  # a run failed (the campaign still completed)
    stdout = capsys.readouterr().out
    assert "24 runs: 19 ok, 4 infeasible, 1 failed" in stdout
    assert "paper conclusion 1 holds in" in stdout

    c = stored_campaign(out)
    rows = read_csv(out / "samples.csv")
    assert list(rows[0]) == columns(c.keys) == [
        "sample", "controller", "status", "seed", "robot.mass", "ground.mu_s", "ground.C_s",
        "motion.L1", "ground.mu_s[2]", *INDEX_KEYS, "eps_Omega_turn_share", "reason"]
    assert [(int(r["sample"]), r["controller"]) for r in rows] == [
        (i, x) for i in range(6) for x in "ABCD"]
    values = c.values()
    for r in rows:
        i = int(r["sample"])
        assert int(r["seed"]) == c.sample_seed(i)
        assert [float(r[k]) for k in c.keys] == list(values[i])  # exact (repr floats)
    infeasible = [r for r in rows if r["status"] == "infeasible"]
    assert len({r["sample"] for r in infeasible}) == 1 and len(infeasible) == 4
    assert all(float(r["motion.L1"]) == 0.0001 and "TrajectoryError" in r["reason"]
               and r["E"] == "" for r in infeasible)
    failed = [r for r in rows if r["status"] == "failed"]
    assert [(f["controller"], f["reason"]) for f in failed] == [
        ("C", "RuntimeError: solver exploded")]

    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"]["by_status"] == {"ok": 19, "invalid": 0, "infeasible": 4,
                                            "failed": 1}
    assert summary["runs"]["paired_samples"] == 4
    for ctrl in "ABCD":
        e = np.array([float(r["E"]) for r in rows if r["controller"] == ctrl
                      and r["status"] == "ok"])
        got = summary["indexes"][ctrl]["E"]
        assert got["n"] == len(e) == (4 if ctrl == "C" else 5)
        assert got["mean"] == pytest.approx(e.mean(), rel=1e-12)
        assert got["sd"] == pytest.approx(e.std(ddof=1), rel=1e-12)
        assert [got["p5"], got["p50"], got["p95"]] == pytest.approx(
            np.percentile(e, [5, 50, 95]).tolist(), rel=1e-12)
        m = np.array([float(r["robot.mass"]) for r in rows if r["controller"] == ctrl
                      and r["status"] == "ok"])
        rho = summary["sensitivity"]["rho"][ctrl]["E"]["robot.mass"]
        assert rho == pytest.approx(spearmanr(m, e).statistic)
        assert rho > 0.8  # a heavier robot needs more energy for the same manoeuvre
    for key in INDEX_KEYS:
        for ctrl in "ABCD":
            assert sum(summary["ranks"][key][ctrl]["counts"]) == 4
        for rank in range(4):
            assert sum(summary["ranks"][key][x]["counts"][rank] for x in "ABCD") == 4
    claims = summary["paper"]["claims"]
    assert len(claims) == 5 and all(cl["n"] == 4 for cl in claims)
    for entry in claims + [s for cl in claims for s in cl["checks"]]:
        assert entry["wilson95"] == pytest.approx(wilson_by_hand(entry["holds"], entry["n"]))
    assert "ground.mu_s[2]" in summary["reproduce"]

    md = (out / "report.md").read_text()
    for head in ("## The paper's conclusions", "## Quality indexes: median [p5, p95]", "## Ranks",
                 "## What moves each controller most", "## Runs without indexes",
                 "## Reproducing a row"):
        assert head in md
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert figs == ["E_vs_keys.png", "distributions.png", "e_p_max_vs_keys.png",
                    "paper_checks.png", "ranks.png"]
    for name in figs:
        assert f"](figures/{name})" in md
    page = (out / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == 5 and 'src="figures/' not in page


def test_a_row_is_reproduced_by_skidbench_run(tmp_path) -> None:
    """The row's controller, seed and values as --set items give its indexes (EKF: the seed
    decides the sensor noise, so a row without its seed would not reproduce)."""
    c = tiny_campaign(samples=2, controllers="AD", estimator="ekf")
    run_serial(c, tmp_path / "mc")
    rows = read_csv(tmp_path / "mc" / "samples.csv")
    assert all(r["status"] == "ok" for r in rows) and len(rows) == 4

    def run(row: dict[str, str], seed: str, name: str) -> dict:
        out = tmp_path / name
        assert main(["run", "--direct", "--controller", row["controller"], "--estimator", "ekf",
                     "--quiet", *set_args(), "--set", f"seed={seed}",
                     *set_args([f"{k}={row[k]}" for k in c.keys]), "--out", str(out)]) == 0
        return json.loads((out / "metrics.json").read_text())

    for n, row in enumerate(rows):
        metrics = run(row, row["seed"], f"run{n}")
        for key in INDEX_KEYS:
            assert abs(metrics[key] - float(row[key])) <= 1e-9 * abs(float(row[key])), key
    d = next(r for r in rows if r["controller"] == "D")  # D uses the estimate (A does not)
    other = run(d, str(int(d["seed"]) + 1), "other_seed")
    assert abs(other["e_p_max"] - float(d["e_p_max"])) > 1e-6 * float(d["e_p_max"])


def test_interrupted_and_resumed_equals_uninterrupted(tmp_path, capsys) -> None:
    vary = {"robot.mass": "uniform(45, 70)", "ground.mu_s[3]": "uniform(0.8, 1.0)"}
    c = tiny_campaign(samples=5, controllers="AB", vary=vary)
    reference = run_serial(c, tmp_path / "ref")

    out = tmp_path / "cut"
    args = build_parser().parse_args(["montecarlo", *set_args(), *vary_args(vary),
                                      "--samples", "5", "--seed", "5", "--controllers", "AB",
                                      "--estimator", "ideal", "--workers", "0", "--quiet",
                                      "--out", str(out)])

    def interrupt(k: int) -> None:
        if k == 2:
            raise KeyboardInterrupt

    assert cmd_montecarlo(args, after_sample=interrupt) == 130
    err = capsys.readouterr().err
    assert f"4 of 10 runs are in {out / 'samples.csv'}" in err
    assert f"resume with: skidbench montecarlo --resume --out {out}" in err
    assert len(read_csv(out / "samples.csv")) == 4
    with open(out / "samples.csv", "a") as fh:  # the process died while writing a row
        fh.write("2,A,ok,12345,50.1")

    assert main(["montecarlo", "--out", str(out), "--workers", "0"]) == 2  # not without --resume
    assert "already holds a campaign" in capsys.readouterr().err
    assert main(["montecarlo", "--resume", *set_args(), "--samples", "6",
                 *vary_args(vary), "--controllers", "AB", "--estimator", "ideal",
                 "--seed", "5", "--workers", "0", "--out", str(out)]) == 2
    assert "different samples" in capsys.readouterr().err

    calls = []
    store = open_output(out, stored_campaign(out), resume=True)
    counting = SerialEngine(lambda base, task: calls.append(task) or runner.run_task(base, task))
    resumed = run_campaign(stored_campaign(out), store, counting)
    assert [t.sample for t in calls] == [2, 3, 4] and resumed.new_runs == 6
    assert resumed.resumed_runs == 4
    assert (out / "samples.csv").read_bytes() == (tmp_path / "ref" / "samples.csv").read_bytes()
    write_json(tmp_path / "a.json", summarize(c, reference))
    write_json(tmp_path / "b.json", summarize(stored_campaign(out), resumed.rows))
    assert (tmp_path / "a.json").read_text() == (tmp_path / "b.json").read_text()


def test_store_drops_a_torn_line_and_rejects_another_campaigns_file(tmp_path) -> None:
    store = SampleStore(tmp_path / "samples.csv", ["robot.mass"])
    row = {"sample": 0, "controller": "A", "status": "ok", "seed": 7, "values": (50.5,),
           "indexes": {k: 0.1 * (i + 1) for i, k in enumerate(INDEX_KEYS)}, "reason": ""}
    store.append([row])
    with open(store.path, "a") as fh:
        fh.write("1,A,o")
    (back,) = store.read()
    assert back["values"] == (50.5,) and back["indexes"]["E"] == row["indexes"]["E"]
    assert store.path.read_text().endswith("\n")
    with pytest.raises(ValueError, match="not this campaign's"):
        SampleStore(store.path, ["robot.com_x"]).read()


def test_progress_shows_rate_and_eta_or_nothing_when_quiet(tmp_path) -> None:
    assert format_progress(30, 120, 30, 60.0, bar=False) == (
        "30/120 runs (25 %), 30 runs/min, ETA 3m00s")
    assert format_progress(0, 10, 0, 0.0, bar=True).startswith("[....")

    class Stream(list):
        def write(self, s):
            self.append(s)

        def flush(self):
            pass

    shown, quiet = Stream(), Stream()
    p = Progress(8, 2, stream=shown)
    for _ in range(6):
        p.update(1)
    Progress(8, 2, stream=quiet, quiet=True).update(6)
    assert shown[0].startswith("montecarlo: 3/8 runs") and shown[-1].startswith(
        "montecarlo: 8/8 runs (100 %)") and not quiet
    assert len(shown) == 2  # not a terminal: the first line, then every few seconds and the end


def test_resume_onto_a_foreign_samples_file_is_bad_input(tmp_path, capsys) -> None:
    """samples.csv with another campaign's columns: one line, exit 2, the file untouched."""
    out = tmp_path / "c"
    assert main(["montecarlo", *set_args(), *vary_args({"robot.mass": "uniform(45, 70)"}),
                 "--samples", "1", "--controllers", "A", "--estimator", "ideal",
                 "--workers", "0", "--quiet", "--out", str(out)]) == 0
    foreign = "sample,controller,status,seed,ground.mu_s\n"
    (out / "samples.csv").write_text(foreign)
    capsys.readouterr()
    assert main(["montecarlo", "--resume", "--workers", "0", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("skidbench: error: ")
    assert err[0].endswith("not this campaign's; use another --out")
    assert (out / "samples.csv").read_text() == foreign
