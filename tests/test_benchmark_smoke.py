"""benchmarks/speed.py runs on a tiny workload and reports every figure (no timing asserts)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
from skidbench.bench.simulate import run_steps
from skidbench.controllers.trajectory import DesiredTrajectory

SPEED_PY = Path(__file__).resolve().parents[1] / "benchmarks" / "speed.py"


@pytest.fixture(scope="module")
def speed(load_script):
    return load_script(SPEED_PY)


def _cycles(sc) -> int:
    return run_steps(DesiredTrajectory(sc.motion.spec), sc.control.Ts)


def test_realtime_scenario_lasts_the_requested_time(speed) -> None:
    sc = speed.realtime_scenario(60.0)
    assert speed.manoeuvre_seconds(sc) > 11.0  # the default manoeuvre, settle time added
    assert _cycles(sc) == 12_000
    short = speed.realtime_scenario(10.0)  # shorter than the default manoeuvre: TINY_MOTION
    assert speed.manoeuvre_seconds(short) == pytest.approx(0.5)
    assert _cycles(short) == 2_000
    assert _cycles(speed.realtime_scenario(0.5)) == 100
    with pytest.raises(ValueError):
        speed.realtime_scenario(0.0)


def test_schedule_spreads_fractional_rates(speed) -> None:
    mix = speed.frame_mix({"SYNC": 40, "HEARTBEAT_1": 2, "HEARTBEAT_127": 2}, 40)
    by_name = {e.name: e for e in mix}
    assert by_name["SYNC"].from_controller and by_name["HEARTBEAT_127"].from_controller
    assert not by_name["HEARTBEAT_1"].from_controller
    assert by_name["SYNC"].dlc == 1 and by_name["SYNC"].frame_id == 0x080
    plan = speed._schedule(mix, 40)
    assert sum(len(c) for c, _ in plan) == 42
    assert sum(len(r) for _, r in plan) == 2
    for interface in ("virtual", "skidbench"):
        raw = speed.bench_raw_bus(mix, 40, 0.005, repeat=1, channel="smoke-raw",
                                  interface=interface)
        assert raw["frames"] == 44
        assert raw["frames_per_s"] > 0 and raw["rtf"] > 0


def test_stopwatch_times_and_restores_methods(speed) -> None:
    class Work:
        def slow(self) -> int:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 0.002:
                pass
            return 7

    original = Work.__dict__["slow"]
    with speed.stopwatch({"slow": [(Work, "slow")]}) as spent:
        assert Work().slow() == 7
        assert Work().slow() == 7
    assert Work.__dict__["slow"] is original
    assert 0.004 <= spent["slow"] < 0.5


def _positive(d: dict, *keys: str) -> None:
    for k in keys:
        assert math.isfinite(d[k]) and d[k] > 0, (k, d[k])


@pytest.mark.slow
@pytest.mark.subprocess
def test_whole_benchmark_on_a_tiny_workload(speed, tmp_path, capsys) -> None:
    out = tmp_path / "speed.json"
    argv = ["--quick", "--realtime-seconds", "0.5", "--plant-steps", "20", "--repeat", "1",
            "--json", str(out)]
    for item in [*speed.TINY_MOTION, "motion.settle_time=0.0"]:
        argv += ["--set", item]
    assert speed.main(argv) == 0
    text = capsys.readouterr().out
    for head in ("Cost per control period", "physics alone", "direct loop, controller A",
                 "lockstep on virtual, A", "lockstep on skidbench, A", "raw virtual bus",
                 "raw skidbench bus", "Simulated s per wall s", "Frames on virtual",
                 "Frames on skidbench", "full stack, controller A", "Where a lockstep cycle goes",
                 "physics (Plant.step + observe)", "ports, frame dispatch, event loop",
                 "direct loop + EKF, controller A", "Compiled kernel start-up", "Targets",
                 "Real time", "SYNC |period - Ts|", "missed cycles"):
        assert head in text, head
    r = json.loads(out.read_text())
    assert r["controllers"] == ["A"]
    assert r["Ts"] == 0.005
    _positive(r["baseline"], "us_per_unit", "drift")
    _positive(r["plant"], "steps_per_s", "us_per_step", "rtf", "baseline_units")
    d = r["direct"]["A"]
    _positive(r["direct_ekf"]["A"], "sim_s", "wall_s", "rtf", "us_per_cycle")
    _positive(r["kernel"], "cold_s", "warm_s")
    assert r["kernel"]["cold_s"] > r["kernel"]["warm_s"]
    assert set(r["targets"]) == {"physics_us", "direct_ideal_rtf", "direct_ekf_rtf",
                                 "lockstep_virtual_rtf", "lockstep_skidbench_rtf"}
    _positive(d, "sim_s", "wall_s", "rtf", "us_per_cycle")
    assert d["cycles"] == 100
    assert set(r["lockstep"]) == set(r["raw_bus"]) == {"virtual", "skidbench"}
    for interface in ("virtual", "skidbench"):
        lk = r["lockstep"][interface]["A"]
        _positive(lk, "sim_s", "wall_s", "rtf", "frames", "frames_per_s", "full_over_raw",
                  "bus_load")
        assert lk["frame_counts"]["SYNC"] >= 100
        raw = r["raw_bus"][interface]
        _positive(raw, "frames", "frames_per_s", "rtf", "frames_per_cycle")
        assert raw["cycles"] == lk["cycles"]
        assert sum(lk["frame_counts"].values()) == lk["frames"] == raw["frames"]
        parts = r["breakdown"][interface]
        _positive(parts, "total_us", "physics_us", "drives_us", "sensor_models_us",
                  "controller_us", "bus_us", "codec_us", "trace_us")
        assert set(speed.PARTS) <= set(parts)
        assert parts["physics_us"] < parts["total_us"]
        # the timed methods are the ones a cycle calls: four drives' firmware in Python
        # cannot cost under a microsecond a cycle (0.1 us: methods no longer called)
        assert parts["drives_us"] > 1.0 and parts["controller_us"] > 1.0
        t = r["targets"][f"lockstep_{interface}_rtf"]
        assert t["target"] == {"virtual": 10.0, "skidbench": 30.0}[interface]
        assert t["measured"] == min(row["rtf"] for row in r["lockstep"][interface].values())
        assert t["met"] == (t["measured"] >= t["target"])
    # the two interfaces carry the very same frames
    assert r["lockstep"]["virtual"]["A"]["frame_counts"] == \
        r["lockstep"]["skidbench"]["A"]["frame_counts"]
    rt = r["realtime"]
    assert rt["controller"] == "A" and rt["exit_code"] == 0
    _positive(rt, "sim_s", "wall_s", "rtf")
    for key in ("period_error_s", "sync_jitter_s"):
        assert set(rt[key]) == {"median", "p99", "max"}
        assert all(v is not None and v >= 0 for v in rt[key].values())
    assert rt["missed_cycles"] >= 0


def test_bad_options_exit_2(speed, capsys) -> None:
    assert speed.main(["--realtime-seconds", "0"]) == 2
    assert speed.main(["--quick", "--set", "robot.nope=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("speed.py: error:") == 2


@pytest.mark.subprocess
@pytest.mark.wallclock
def test_realtime_benchmark_prints_its_figures_and_the_load(load_script, capsys) -> None:
    mod = load_script(SPEED_PY.parent / "realtime.py")
    assert mod.main(["--seconds", "0.5", "--variants", "default"]) == 0
    assert mod.main(["--variants", "nosuch"]) == 2
    out = capsys.readouterr().out
    for text in ("SYNC |period - Ts| us", "missing at the compute point", "other processes",
                 "thread SCHED_", "targets (idle machine)"):
        assert text in out


DIGESTS_PY = SPEED_PY.parent / "digests.py"


def test_digests_hold_results_identical_and_catch_a_change(load_script, tmp_path,
                                                           capsys) -> None:
    digests = load_script(DIGESTS_PY)
    saved = tmp_path / "before.json"
    assert digests.main(["--save", str(saved), "--quick", "--controllers", "B"]) == 0
    items = json.loads(saved.read_text())["digests"]
    assert len(items) == 10  # 2 interfaces x 4 lockstep items + 2 direct loops
    # virtual and skidbench carry the same frames: identical traces and records
    for part in ("controller trace", "robot trace", "time series", "control log"):
        assert items[f"lockstep virtual B: {part}"] == items[f"lockstep skidbench B: {part}"]
    assert digests.main(["--check", str(saved), "--quick", "--controllers", "B"]) == 0
    assert "all 10 results identical" in capsys.readouterr().out
    items["direct ekf B: time series"] = "0" * 64
    saved.write_text(json.dumps({"digests": items}))
    assert digests.main(["--check", str(saved), "--quick", "--controllers", "B"]) == 1
    assert "differs: direct ekf B: time series" in capsys.readouterr().out
    assert digests.main(["--check", str(tmp_path / "missing.json"), "--quick"]) == 2
    assert digests.main(["--save", str(saved), "--controllers", "X"]) == 2


def test_lockstep_rows_keep_the_fastest_of_the_repeated_runs(speed, tmp_path) -> None:
    from skidbench.bench.scenario import load_scenario

    sc = load_scenario(overrides=[*speed.TINY_MOTION, "motion.settle_time=0.0"])
    rows = speed.bench_lockstep(sc, ("A", "B"), tmp_path, "skidbench", repeat=2)
    for row in rows.values():
        assert len(row["rtf_runs"]) == 2
        assert row["rtf"] == pytest.approx(max(row["rtf_runs"]))
