"""Replay reads a trace as a stream (memory follows the control grid, not the file) and
says when a trace cannot give the run's indexes honestly.

A trace and the same trace with four more frames per line (heartbeats, which the
replay decodes and counts but never needs) cover the same control cycles: the
peak of Python allocations (tracemalloc, no timing) must stay the same while
the file is four times larger. Holding every frame (what replay did before)
grows the peak about as fast as the file.

Damaged traces are made from a real short bench trace: every line duplicated,
a block removed from the middle, a BLF cut in half. Each gives ``complete:
false`` with its reason, and the CLI exits 1 unless ``--accept-partial``.
"""

from __future__ import annotations

import itertools
import json
import re
import tracemalloc
from pathlib import Path

import can
import pytest
from conftest import SHORT_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.cli import main
from skidbench.bench.replay import GAP_PERIODS, replay, replay_trace
from skidbench.bench.scenario import load_scenario

SHORT = list(SHORT_MOTION)


@pytest.fixture(scope="module")
def sc():
    return load_scenario(overrides=SHORT)


@pytest.fixture(scope="module")
def trace(sc, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("run") / "trace.log"
    res = run_on_bus(sc, "B", trace_path=path)
    assert res.outcome.exit_code == 0, res.outcome.reason
    return path


def _peak(path: Path, sc) -> int:
    tracemalloc.start()
    try:
        replay_trace(path, sc)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_replay_memory_does_not_grow_with_the_file(tmp_path, trace, sc) -> None:
    lines = trace.read_text().splitlines()[:6000]  # ~300 control cycles
    small = tmp_path / "small.log"
    small.write_text("".join(f"{line}\n" for line in lines))
    padded = []
    for line in lines:
        padded.append(line)
        stamp = float(line.split()[0].strip("()"))
        padded.extend(f"({stamp + 1e-6 * (i + 1):.6f}) can0 701#05" for i in range(4))
    big = tmp_path / "big.log"
    big.write_text("".join(f"{line}\n" for line in padded))
    assert big.stat().st_size > 3.5 * small.stat().st_size
    replay_trace(small, sc)  # imports and caches out of the measurement
    p_small, p_big = _peak(small, sc), _peak(big, sc)
    assert p_big < 1.15 * p_small, (p_small, p_big)


@pytest.fixture(scope="module")
def clean(trace, sc):
    m = replay(trace, sc)
    assert m["complete"] and m["reasons"] == []
    return m


@pytest.fixture(scope="module")
def lines(trace) -> list[str]:
    return trace.read_text().splitlines()


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(f"{line}\n" for line in lines))
    return path


def test_every_frame_duplicated_is_detected_and_dropped(tmp_path, sc, lines, clean) -> None:
    doubled = _write(tmp_path / "dup.log", [x for line in lines for x in (line, line)])
    m = replay(doubled, sc)
    assert not m["complete"]
    assert any("logged twice" in r for r in m["reasons"]), m["reasons"]
    # the copies are dropped: the run's own length and energy, not three times them
    assert m["T"] == clean["T"] and m["E"] == pytest.approx(clean["E"], rel=1e-12)
    assert m["replay"]["cycles"] == clean["replay"]["cycles"]


def test_every_cycle_logged_twice_repeats_the_sync_counter(tmp_path, sc, lines) -> None:
    syncs = [i for i, line in enumerate(lines) if " 080#" in line] + [len(lines)]
    twice = lines[: syncs[0]]
    for a, b in itertools.pairwise(syncs):
        twice += lines[a:b] * 2  # SYNC k, its frames, SYNC k again, the same frames
    m = replay(_write(tmp_path / "twice.log", twice), sc)
    assert not m["complete"]
    assert any("SYNC counter repeats" in r for r in m["reasons"]), m["reasons"]


def test_a_block_removed_from_the_middle_is_a_time_gap(tmp_path, sc, lines, clean) -> None:
    mid = len(lines) // 2
    cut = _write(tmp_path / "gap.log", lines[:mid] + lines[mid + 5000:])  # ~1.3 s
    m = replay(cut, sc)
    assert not m["complete"]
    gap = [r for r in m["reasons"] if "gap" in r]
    assert len(gap) == 1 and re.search(r"first: 1\.[23]\d\d s without SYNC", gap[0]), gap
    # the SYNC counter wraps at 240: the timestamps, not the counter, give the lost cycles
    assert m["replay"]["cycles"] == clean["replay"]["cycles"]
    assert m["T"] == clean["T"]


def test_a_short_loss_is_restored_without_a_gap(tmp_path, sc, lines, clean) -> None:
    syncs = [i for i, line in enumerate(lines) if " 080#" in line]
    drop = {syncs[100], syncs[400]}  # two single SYNC lines: fewer than GAP_PERIODS
    assert GAP_PERIODS > 2
    m = replay(_write(tmp_path / "two.log", [x for i, x in enumerate(lines) if i not in drop]),
               sc)
    assert m["complete"], m["reasons"]
    assert any("restored" in n for n in m["replay"]["notes"])


def test_a_blf_cut_in_half_ends_before_the_manoeuvre(tmp_path, sc, trace, clean) -> None:
    blf = tmp_path / "t.blf"
    with can.BLFWriter(blf) as writer:
        for msg in can.CanutilsLogReader(trace):
            writer.on_message_received(msg)
    whole = replay(blf, sc)
    assert whole["complete"] and whole["T"] == clean["T"]
    half = tmp_path / "half.blf"
    half.write_bytes(blf.read_bytes()[: blf.stat().st_size // 2])
    m = replay(half, sc)
    assert not m["complete"] and m["T"] < 0.75 * clean["T"]
    assert any("before the manoeuvre" in r for r in m["reasons"]), m["reasons"]


def test_cli_exits_1_on_a_partial_replay_unless_accepted(tmp_path, sc, lines, capsys) -> None:
    trace = _write(tmp_path / "head.log", lines[: len(lines) // 2])
    sets = [a for s in SHORT for a in ("--set", s)]
    out = tmp_path / "r"
    assert main(["replay", str(trace), "--out", str(out), *sets]) == 1
    captured = capsys.readouterr()
    assert "partial replay" in captured.out and "e_p,max" not in captured.out
    assert "replay incomplete: the control phase covers" in captured.err
    saved = json.loads((out / "metrics.json").read_text())  # the result is kept, marked
    assert saved["complete"] is False and saved["reasons"]
    assert main(["replay", str(trace), "--out", str(out), *sets, "--accept-partial"]) == 0
    captured = capsys.readouterr()
    assert "e_p,max" in captured.out and "replay incomplete" in captured.err
    assert main(["replay", str(_write(tmp_path / "all.log", lines)), "--out", str(out),
                 *sets]) == 0
    assert json.loads((out / "metrics.json").read_text())["complete"] is True


def test_a_trace_longer_than_the_bound_is_read_but_not_held(tmp_path, sc, lines, monkeypatch
                                                            ) -> None:
    import skidbench.bench.replay as rp

    monkeypatch.setattr(rp, "MAX_CYCLES", 300)
    m = replay(_write(tmp_path / "t.log", lines), sc)
    assert not m["complete"] and m["replay"]["cycles"] <= 300
    assert any("more than 300 control cycles" in r for r in m["reasons"]), m["reasons"]
    assert m["replay"]["lines"] == len(lines)  # every line still read and counted


def test_lost_syncs_rebuilt_are_bounded_by_the_syncs_read(tmp_path, sc, monkeypatch) -> None:
    import skidbench.bench.replay as rp

    monkeypatch.setattr(rp, "MAX_RESTORED_GAP", 10)
    # 100 SYNCs without timestamps, each claiming 20 lost before it (a counter step of 21)
    trace = _write(tmp_path / "jumps.log",
                   [f"can0 080 [1] {(21 * k) % 240 + 1:02X}" for k in range(100)])
    m = replay(trace, sc)
    assert any("not rebuilt" in r for r in m["reasons"]), m["reasons"]


def test_a_gap_before_the_control_phase_does_not_count(tmp_path, sc, lines, clean) -> None:
    first = next(i for i, line in enumerate(lines) if " 080#" in line)
    t0 = float(lines[first].split()[0].strip("()"))
    early = f"({t0 - 1.0:.6f}) can0 080#F0"  # a SYNC 1 s before the run's first one
    m = replay(_write(tmp_path / "early.log", [*lines[:first], early, *lines[first:]]), sc)
    assert m["complete"], m["reasons"]
    assert m["e_p_max"] == clean["e_p_max"] and m["E"] == clean["E"]


def test_a_gz_cut_in_half_is_a_damaged_file(tmp_path, sc, trace) -> None:
    import gzip

    whole = gzip.compress(trace.read_bytes())
    cut = tmp_path / "trace.log.gz"
    cut.write_bytes(whole[: len(whole) // 2])
    m = replay(cut, sc)
    assert not m["complete"]
    assert any("the file is damaged at line" in r for r in m["reasons"]), m["reasons"]
    assert any("before the manoeuvre" in r for r in m["reasons"]), m["reasons"]


@pytest.mark.slow
def test_replay_speed_benchmark_reports_its_figures(load_script, lines, tmp_path, capsys
                                                   ) -> None:
    script = load_script(Path(__file__).resolve().parents[1] / "benchmarks" / "replay_speed.py")
    head = _write(tmp_path / "head.log", lines[:3000])  # a tiny workload: figures, no timing
    assert script.main(["--copies", "2", "--repeat", "1", "--trace", str(head)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    figures = json.loads(last)
    assert figures["frames"] > 0 and figures["replay_frames_per_s"] > 0
    assert figures["baseline_frames_per_s"] > 0 and figures["cycles_all"] > figures[
        "cycles_one_copy"]
