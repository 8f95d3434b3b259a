"""skidbench sweep: A-D over the values of one scenario key."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import SHORT_MOTION, TINY_MOTION, as_cli_sets
from skidbench.bench import sweep as sw
from skidbench.bench.cli import main
from skidbench.bench.metrics import INDEX_KEYS
from skidbench.bench.scenario import ScenarioError

SHORT = as_cli_sets(SHORT_MOTION)


@pytest.mark.slow
def test_sweep_writes_csv_json_and_figure(tmp_path, capsys) -> None:
    assert main(["sweep", "--param", "motion.v_d", "--values", "0.3", "0.6",
                 "--controllers", "AB", "--direct", "--estimator", "ideal", "--quiet",
                 "--out", str(tmp_path), *SHORT]) == 0
    with open(tmp_path / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["motion.v_d"], r["controller"]) for r in rows] == [
        ("0.3", "A"), ("0.3", "B"), ("0.6", "A"), ("0.6", "B")]
    assert set(INDEX_KEYS) <= set(rows[0])
    # faster driving needs more power: a sweep that did not change the value would fail here
    p = {(r["motion.v_d"], r["controller"]): float(r["P_avg"]) for r in rows}
    assert p[("0.6", "A")] > p[("0.3", "A")]
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["values"] == [0.3, 0.6] and "0.6/B" in data["results"]
    assert (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "e_p,max" in capsys.readouterr().out


def test_every_value_is_validated_before_running() -> None:
    with pytest.raises(ScenarioError, match=r"robot\.mass"):
        sw.plan("robot.mass", ["50", "-1"], "AB", None, [])
    with pytest.raises(ScenarioError, match="unknown key"):
        sw.plan("robot.colour", ["1"], "A", None, [])
    with pytest.raises(ScenarioError, match="controllers"):
        sw.plan("robot.mass", ["50"], "AZ", None, [])


@pytest.mark.slow
def test_an_infeasible_value_is_reported_not_fatal(tmp_path, capsys) -> None:
    code = main(["sweep", "--param", "motion.L1", "--values", "0.8", "0.1", "--controllers", "A",
                 "--direct", "--estimator", "ideal", "--quiet", "--out", str(tmp_path),
                 *SHORT])
    assert code == 1
    assert "run failed" in capsys.readouterr().err
    with open(tmp_path / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["error"] == "" and "L1" in rows[1]["error"]


def test_a_bus_that_cannot_open_stops_the_sweep() -> None:
    """A BusError is bad input for the whole sweep (exit 2), not one value's failed run,
    though like the values' errors it is a ValueError."""
    from skidbench.canbus.interfaces import BusError

    plan = sw.plan("robot.mass", ["50", "60"], "A", None, [])
    calls = []

    def runner(sc, letter):
        calls.append(letter)
        raise BusError("cannot open socketcan channel 'can9': no such device")

    with pytest.raises(BusError, match="can9"):
        sw.run(plan, runner)
    assert calls == ["A"] and plan.results == {}


def test_sweep_over_the_bus_picks_the_in_process_interface_and_says_so(tmp_path,
                                                                       capsys) -> None:
    tiny = [*TINY_MOTION, "motion.settle_time=0.0"]
    argv = ["sweep", "--param", "motion.v_d", "--values", "0.2", "0.3", "--controllers", "B",
            "--estimator", "ideal", "--quiet", "--out", str(tmp_path)]
    for item in tiny:
        argv += ["--set", item]
    assert main(argv) == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["loop"].startswith("bus: skidbench channel") and "lockstep" in data["loop"]
    assert "in-process" in capsys.readouterr().out
    assert set(data["results"]) == {"0.2/B", "0.3/B"}
