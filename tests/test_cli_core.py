"""The command line of the core: run, compare, openloop, params, and bad input."""

from __future__ import annotations

import csv
import itertools
import json

import can
import pytest
from skidbench.bench.cli import main
from skidbench.bench.metrics import INDEX_KEYS

OPENLOOP_COLUMNS = (["t", "X", "Y", "psi", "vx", "vy", "Omega"]
                    + [f"{p}{j}" for p in ("omega", "i", "u", "Fz", "Fx", "Fy", "sx")
                       for j in range(1, 5)])


def test_openloop_writes_timeseries_and_ledger(tmp_path, capsys) -> None:
    assert main(["openloop", "--voltage=-8,8,-8,8", "--duration", "0.5",
                 "--out", str(tmp_path)]) == 0
    with open(tmp_path / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert set(OPENLOOP_COLUMNS) <= set(rows[0])
    assert len(rows) == 101
    assert float(rows[-1]["t"]) == pytest.approx(0.5)
    assert float(rows[-1]["Omega"]) > 0.1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["params"]["robot"]["mass"] == 55.0
    assert summary["params"]["ground"]["mu_s"] == [0.9] * 4
    e = summary["energy"]
    assert e["electric_in"] > 0
    terms = sum(v for k, v in e.items() if k not in ("electric_in", "residual", "electric_abs"))
    assert e["residual"] == pytest.approx(e["electric_in"] - terms)
    assert "ledger residual" in capsys.readouterr().out


@pytest.mark.slow
def test_run_writes_metrics_with_the_contract_keys(tmp_path) -> None:
    assert main(["run", "--controller", "b", "--out", str(tmp_path), "--quiet"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(INDEX_KEYS) <= set(m)
    assert set(m["per_wheel"]) == {"e_omega_max", "eps_omega", "P_max", "E"}
    assert (tmp_path / "timeseries.csv").stat().st_size > 10_000


@pytest.mark.slow
def test_compare_writes_all_four_and_prints_table(tmp_path, capsys) -> None:
    assert main(["compare", "--out", str(tmp_path), "--quiet", "--trace", "trace.asc"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert list(m) == ["A", "B", "C", "D"]
    for letter in "ABCD":
        assert set(INDEX_KEYS) <= set(m[letter])
        trace = tmp_path / letter / "trace.asc"  # one per controller, in the format asked
        assert m[letter]["trace"] == str(trace) and m[letter]["bus_interface"] == "virtual"
        first = list(itertools.islice(can.LogReader(str(trace)), 50))
        assert len(first) == 50 and first[0].arbitration_id == 0x701  # the first boot-up
        assert trace.stat().st_size > 2_000_000  # the whole run: 48 000 frames
        assert not (tmp_path / letter / "trace.log").exists()
    out = capsys.readouterr().out
    assert "e_p,max" in out and "Table 5" in out
    # the paper's central finding: slip compensation keeps the path
    assert m["B"]["e_p_max"] < 0.5 * m["A"]["e_p_max"]
    assert m["D"]["e_p_max"] < 0.5 * m["C"]["e_p_max"]


@pytest.mark.parametrize("argv", [
    ["run", "--controller", "Z", "--out", "OUT"],
    ["compare", "--set", "robot.mass=-3", "--out", "OUT"],
    ["compare", "--set", "nosuch=1", "--out", "OUT"],
    ["openloop", "--voltage", "1,2,3", "--duration", "1", "--out", "OUT"],
    ["openloop", "--voltage", "1,2,3,4", "--duration", "0", "--out", "OUT"],
    ["run", "--controller", "A", "--set", "motion.L1=0.1", "--out", "OUT"],
    ["compare", "--scenario", "/nonexistent.toml", "--out", "OUT"],
])
def test_bad_input_is_one_line_and_exit_2(argv, tmp_path, capsys) -> None:
    argv = [str(tmp_path) if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skidbench: error:") and "\n" not in err
    assert "Traceback" not in err
