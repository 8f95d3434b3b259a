"""Replay reads a trace as a stream: memory follows the control grid, not the file.

A trace and the same trace with four more frames per line (heartbeats, which the
replay decodes and counts but never needs) cover the same control cycles: the
peak of Python allocations (tracemalloc, no timing) must stay the same while
the file is four times larger. Holding every frame (what replay did before)
grows the peak about as fast as the file.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest

from bench.can_run import run_on_bus
from bench.replay import replay_trace
from bench.scenario import load_scenario

SHORT = ["motion.L1=0.8", "motion.L2=0.8", "motion.R_t=1.0", "motion.phi=1.0",
         "motion.settle_time=0.2"]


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
