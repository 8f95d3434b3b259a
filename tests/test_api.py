"""The Python API: the README example runs, and the API keeps the command line's defaults."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from skidbench.bench.cli import main
from skidbench.bench.estimator_choice import DEFAULT_ESTIMATOR

import skidbench

ROOT = Path(__file__).resolve().parents[1]
TINY = {"motion.L1": 0.02, "motion.L2": 0.02, "motion.R_t": 1.0, "motion.phi": 0.05,
        "motion.v_d": 0.2, "motion.a_max": 4.0, "motion.eps_max": 8.0}


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_the_readme_example_runs(tmp_path, monkeypatch, capsys) -> None:
    """The example as written, on a 0.5 s manoeuvre (the paper's takes too long for here)."""
    monkeypatch.chdir(tmp_path)
    load = skidbench.load_scenario

    def tiny(path=None, overrides=None):
        return load(path, {**TINY, **dict(overrides or {})})

    monkeypatch.setattr(skidbench, "load_scenario", tiny)
    reports = []  # the report itself is tested in test_plots_report.py (figures take ~10 s)
    monkeypatch.setattr("skidbench.bench.report.write_report",
                        lambda out, metrics, runs, phases, meta: reports.append((out, metrics)))
    exec(compile(readme_example(), "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert re.search(r"^B: e_p,max \d\.\d{3} m, E \d+ J$", out, flags=re.M)
    assert re.search(r"^most accurate on the path: [ABCD]$", out, flags=re.M)
    assert (tmp_path / "runs" / "api" / "D.blf").stat().st_size > 0
    assert [(str(out), sorted(m)) for out, m in reports] == [("runs/api", list("ABCD"))]
    assert re.search(r"virtual bus, lockstep True \d", out)


def test_run_uses_the_command_lines_defaults(tmp_path) -> None:
    sc = skidbench.load_scenario(overrides=TINY)
    res = skidbench.run(sc, "b", trace=tmp_path / "t.log")
    assert res.controller == "B" and res.complete and res.loop == "virtual bus, lockstep"
    assert res.metrics["estimator"]["kind"] == "EkfEstimator" and DEFAULT_ESTIMATOR == "ekf"
    # the same run through the CLI gives the same indexes
    assert main(["run", "--controller", "B", "--quiet", "--out", str(tmp_path / "cli"),
                 *(x for k, v in TINY.items() for x in ("--set", f"{k}={v}"))]) == 0
    import json

    cli = json.loads((tmp_path / "cli" / "metrics.json").read_text())
    for key in ("e_p_max", "E", "eps_omega"):
        assert res.metrics[key] == pytest.approx(cli[key], rel=1e-12)


def test_direct_and_ideal_match_the_direct_loop() -> None:
    from skidbench.bench.simulate import run_direct

    sc = skidbench.load_scenario(overrides=TINY)
    res = skidbench.run(sc, "C", direct=True, estimator="ideal")
    ref = run_direct(sc, "C")
    assert res.metrics["e_p_max"] == ref.metrics["e_p_max"]
    assert res.loop == "direct loop" and res.energy_ledger


def test_bad_input_raises_before_running() -> None:
    with pytest.raises(skidbench.ScenarioError):
        skidbench.load_scenario(overrides={"robot.mass": -1})
    with pytest.raises(skidbench.ScenarioError):
        skidbench.run(None, "E", direct=True)
    with pytest.raises(skidbench.TrajectoryError):
        skidbench.run(skidbench.load_scenario(overrides={"motion.L1": 0.0001,
                                                         "motion.a_max": 0.01}), "A")
    with pytest.raises(skidbench.ScenarioError):
        skidbench.sweep("robot.mass", [50, -3], direct=True)


def test_overrides_take_python_values_and_set_strings() -> None:
    a = skidbench.load_scenario(overrides={"ground.mu_s": [0.9, 0.1, 0.9, 0.9],
                                           "ground.mu_k": 0.08, "motion.v_d": 0.5})
    b = skidbench.load_scenario(overrides=["ground.mu_s=[0.9,0.1,0.9,0.9]", "ground.mu_k=0.08",
                                           "motion.v_d=0.5"])
    assert a.ground.mu_s == b.ground.mu_s and a.motion == b.motion
