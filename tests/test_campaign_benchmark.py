"""benchmarks/campaign.py measures through the campaign engine and prints every figure
(a tiny workload in this process; no timing asserts)."""

from __future__ import annotations

from pathlib import Path

import pytest
from skidbench.bench.campaign.engine import SerialEngine
from skidbench.bench.scenario import load_raw
from test_campaign_run import TINY

CAMPAIGN_PY = Path(__file__).resolve().parents[1] / "benchmarks" / "campaign.py"


@pytest.fixture(scope="module")
def bench(load_script):
    return load_script(CAMPAIGN_PY)


def test_figures_are_measured_and_printed(bench) -> None:
    engine = SerialEngine()
    tiny = bench.make_campaign(1, "ideal", TINY, vary={"robot.mass": "uniform(45, 65)"})
    rate = bench.throughput(engine, tiny)
    assert rate["runs"] == 4 and rate["runs_per_min"] > 0
    over = bench.task_overhead(engine, load_raw(), 20)
    assert over["tasks"] == 20 and over["us_per_task"] > 0
    assert engine.function is not None and engine.function.__name__ == "run_task"  # restored
    with pytest.raises(RuntimeError, match="did not succeed"):  # v_d too fast for 2 cm
        bench.throughput(engine, bench.make_campaign(1, "ideal", TINY))
    r = {"threads": 2, "cpu_count": 2, "vary": bench.VARY, "serial": rate,
         "dask_ideal": rate, "dask_ekf": rate, "serial_overhead": over,
         "dask_overhead": {**over, "window_per_thread": 2},
         "dask_overhead_wide": {**over, "window_per_thread": 50},
         "baseline": {"us_per_unit": 10.0, "drift": 1.0}, "efficiency": 0.5,
         "overhead_share": 0.01, "startup_s": 3.0, "warmup_s": 1.0}
    text = bench.format_report(r)
    for part in ("ideal estimator, in this process", "EKF, Dask (2 workers)",
                 "target >= 600/min", "wide window (50 per worker)", "cluster start-up"):
        assert part in text
    assert bench.main(["--workers", "0"]) == 2
