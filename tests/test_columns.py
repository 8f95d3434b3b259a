"""Every timeseries.csv column any run writes is documented, with one name per quantity."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import TINY_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.columns import COLUMNS, describe, markdown
from skidbench.bench.replay import replay_trace
from skidbench.bench.scenario import load_scenario
from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS
from skidbench.controllers.node import CONTROL_LOG_COLUMNS

DOC = Path(__file__).resolve().parents[1] / "docs" / "TIMESERIES.md"
TINY = list(TINY_MOTION)


def test_every_column_of_the_runs_and_the_controller_log_is_described() -> None:
    for name in [*PLANT_COLUMNS, *CONTROL_COLUMNS, *CONTROL_LOG_COLUMNS]:
        col = describe(name)
        assert col.unit and col.meaning, name


def test_a_replay_writes_only_documented_columns_named_as_the_controller_log(tmp_path) -> None:
    sc = load_scenario(overrides=TINY)
    res = run_on_bus(sc, "B", channel="skidbench-columns", trace_path=tmp_path / "t.log")
    assert res.outcome.exit_code == 0, res.outcome.reason
    _, series = replay_trace(tmp_path / "t.log", sc)
    names = series.columns
    for name in names:
        describe(name)
    # the controller's view carries the controller log's names, the truth the plant's
    assert {"X_ref", "vx_ref", "Omega_ref", "omega_m1", "i_m4", "u_m2"} <= set(names)
    assert {"X", "vx", "Omega", "omega1", "i1", "u1", "P1"} <= set(names)
    assert not [n for n in names if n.startswith("bus_")]


def test_unknown_columns_are_not_described() -> None:
    for name in ("bus_X", "omega5", "speed"):
        with pytest.raises(KeyError):
            describe(name)


def test_wheel_columns_name_their_wheel() -> None:
    assert describe("Fz3").meaning.endswith("wheel 3")
    assert describe("Fz3").unit == "N"
    assert all("{j}" not in name or name.endswith("{j}") for name in COLUMNS)


def test_the_doc_is_the_generated_table() -> None:
    assert DOC.read_text() == markdown()
