"""Real time that says what it did: the SYNC thread, waiting for the frames due, the warning.

Timing figures belong to benchmarks/realtime.py; these tests check the mechanisms with
frames delayed or dropped on purpose.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from typing import Any

import pytest
from conftest import TINY_MOTION
from skidbench.bench.can_run import degraded_warning, run_on_bus, timing_summary
from skidbench.bench.scenario import load_scenario
from skidbench.controllers.node import Outcome, Timing
from skidbench.controllers.realtime import SyncClock

TINY = [*TINY_MOTION, "motion.settle_time=0.5"]


@pytest.fixture(scope="module")
def tiny():
    return load_scenario(overrides=TINY)


@pytest.mark.wallclock
def test_sync_clock_keeps_the_absolute_schedule_and_counts_what_it_missed() -> None:
    sent: list[tuple[int, float]] = []
    seen: list[int] = []
    done = threading.Event()

    def send(k: int) -> float:
        t = time.monotonic()
        sent.append((k, t))
        if k == 10:
            time.sleep(0.012)  # not scheduled for over two periods
        return t

    def on_sync(k: int, t: float) -> None:
        seen.append(k)
        if len(seen) >= 30:
            done.set()

    clock = SyncClock(0.005, send, on_sync, fifo=False)
    # the schedule starts 50 ms ahead, so the thread's own start-up on a loaded machine
    # cannot skip the first SYNCs (the skip under test is the one after SYNC 10)
    t0 = time.monotonic() + 0.05
    clock.start(t0, 1)
    assert done.wait(5.0)
    clock.stop()
    indices = [k for k, _ in sent]
    assert indices[:10] == list(range(1, 11))
    # 12 ms lost after SYNC 10: SYNC 11 (more than a period overdue) is skipped, not sent
    # late; the next goes out as soon as possible and the schedule stays t0 + k Ts
    assert indices[10] >= 12 and clock.timing.missed == indices[10] - 11 >= 1
    assert indices[10:] == list(range(indices[10], indices[10] + len(indices) - 10))
    for k, t in sent:  # never before its deadline, on the absolute schedule
        assert t >= t0 + k * 0.005
    assert len(clock.timing.jitter) == len(sent) and clock.setup.thread


def _delay(names: set[str], seconds: float, drop_cycle: int | None = None):
    """A setup hook: the emulated robot sends ``names`` ``seconds`` late (real time),
    and not at all in the cycle after ``drop_cycle``."""
    state = {"drop": False}

    def setup(robot_node, node) -> None:
        port = robot_node.port

        def delayed(send):  # DBC-encoded frames (send) and PDOs packed by a drive (send_data)
            def later(name, values):
                if name not in names:
                    return send(name, values)
                if state["drop"]:
                    return 0.0
                values = bytes(values) if isinstance(values, bytes | bytearray) else dict(values)
                asyncio.get_running_loop().call_later(seconds, send, name, values)
                return 0.0
            return later

        port.send, port.send_data = delayed(port.send), delayed(port.send_data)
        progress = node.on_cycle

        def on_cycle(k, n):
            state["drop"] = drop_cycle is not None and k == drop_cycle
            if progress is not None:
                progress(k, n)

        node.on_cycle = on_cycle

    return setup


@pytest.mark.wallclock
def test_real_time_waits_for_a_drive_whose_frames_trickle_in_after_it_missed_one(tiny) -> None:
    """Drive 2's PDOs come 1 ms after the others and miss one cycle: the next cycles wait
    for them again (they used to be given up for good: ~25 % of the PDOs late)."""
    res = run_on_bus(tiny, "A", mode="realtime", channel="rt-trickle",
                     setup=_delay({"TPDO1_2", "TPDO2_2"}, 0.001, drop_cycle=20))
    assert res.outcome.exit_code == 0, res.outcome.reason
    timing = res.metrics["timing"]
    assert timing["missing_frames"] >= 2  # the dropped cycle
    assert timing["missing_fraction"] < 0.10, timing
    assert timing["zeroed_commands"] >= 1  # drive 2 got 0 V in the cycle it was silent


def _drop(names: set[str]):
    """A setup hook: the emulated robot never sends ``names`` (frames lost on the way)."""
    def setup(robot_node, node) -> None:
        port = robot_node.port

        def dropping(send):
            def maybe(name, values):
                return 0.0 if name in names else send(name, values)
            return maybe

        port.send, port.send_data = dropping(port.send), dropping(port.send_data)

    return setup


@pytest.mark.wallclock
def test_missing_frames_above_one_percent_warn_once_and_mark_the_run_degraded(
        tmp_path, monkeypatch, capsys) -> None:
    """Drive 3's TPDO2 never comes: 1 due PDO in 8 missing, one warning line.

    (Lost rather than late: a frame delayed past the compute point races the compute
    point of cycles whose loop came late, which the node extends up to 0.9 Ts, so a
    loaded machine made a delayed-frame version of this test flaky. The trickle test
    above has frames that come late.)"""
    import skidbench.bench.can_run as can_run
    from skidbench.bench.cli import main

    real = can_run.run_on_bus
    monkeypatch.setattr(can_run, "run_on_bus", lambda sc, letter, **kw: real(
        sc, letter, setup=_drop({"TPDO2_3"}), **kw))
    assert main(["run", "--controller", "A", "--mode", "realtime", "--quiet", "--channel",
                 "rt-degraded", "--out", str(tmp_path),
                 *[a for kv in TINY for a in ("--set", kv)]]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    warnings = [line for line in err if line.startswith("skidbench: warning:")]
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert len(warnings) == 1, err
    assert "real time degraded:" in warnings[0] and "drive PDOs" in warnings[0]
    assert m["degraded"] is True and m["timing"]["degraded"] is True
    tm = m["timing"]
    assert tm["missing_frames"] > 0.01 * tm["drive_pdos_due"]  # above the 1 % it says
    assert tm["late_frames"] + tm["lost_frames"] == tm["missing_frames"]
    assert f"{m['timing']['missing_frames']} of {m['timing']['drive_pdos_due']}" in warnings[0]


def test_the_warning_says_nothing_below_one_percent() -> None:
    ok, bad = Outcome(), Outcome()
    ok.timing = Timing(drive_pdos_due=1000, missing_frames=10, late_frames=10)
    bad.timing = Timing(drive_pdos_due=1000, missing_frames=11, late_frames=9)
    assert degraded_warning(timing_summary(ok, 0.005)) is None
    line = degraded_warning(timing_summary(bad, 0.005))
    assert line is not None and "11 of 1000 drive PDOs (1.1 %)" in line
    assert "9 late, 2 lost" in line and "\n" not in line


def _stall_robot_answers(first: int, count: int):
    """A setup hook: for ``count`` SYNCs from control cycle ``first`` on, the event loop is
    held (a slow step, a collector pause) from 1.5 to 3.5 ms after SYNC, and the emulated
    robot's answer goes out at the end of it: the whole answer reaches the controller at
    once, while it waits for it, just after its compute point (3 ms)."""
    state: dict[str, Any] = {"stalled": 0, "heard": []}

    def setup(robot_node, node) -> None:
        robot = robot_node.robot
        on_frame = robot.on_frame
        Ts = node.cfg.Ts

        def stalled(name, signals):
            out = on_frame(name, signals)
            if (name == "SYNC" and node.supervisor.controlling and state["stalled"] < count
                    and node.outcome.cycles >= first):
                state["stalled"] += 1
                now = time.monotonic()
                t0 = node.sync.t0_wall
                t_sync = t0 + (now - t0) // Ts * Ts

                def stall_then_answer() -> None:
                    time.sleep(max(t_sync + 0.7 * Ts - time.monotonic(), 0.0))
                    robot_node._send(out)

                asyncio.get_running_loop().call_at(t_sync + 0.3 * Ts, stall_then_answer)
                return []
            return out

        robot.on_frame = stalled
        supervisor = node.supervisor
        check_silence = supervisor.check_silence

        def heard():  # each stalled cycle's silence counters, at its compute point
            if len(state["heard"]) < state["stalled"]:
                state["heard"].append(list(supervisor.silent.values()))
            return check_silence()

        supervisor.check_silence = heard

    return setup, state


@pytest.mark.wallclock
def test_a_robot_answer_received_all_at_once_after_a_stall_counts_whole(tiny) -> None:
    """Three SYNCs in a row answered after the compute point, all frames at once (the loop
    was held): every drive's PDOs are in the controller's queue when it computes. They used
    to be taken one at a time until the compute point had passed, so only drive 1's first
    PDO counted and three such cycles stopped the run: "drive 2, 3, 4 stopped answering
    SYNC (no PDO for 3 cycles)"."""
    setup, state = _stall_robot_answers(40, 3)
    res = run_on_bus(tiny, "A", mode="realtime", channel="rt-stalled-answers", setup=setup)
    assert state["stalled"] == 3
    assert res.outcome.exit_code == 0, res.outcome.reason
    assert state["heard"] == [[0, 0, 0, 0]] * 3  # every drive heard in the stalled cycles


@pytest.mark.wallclock
def test_a_cycle_whose_loop_came_after_its_compute_point_still_hears_the_robot(tiny) -> None:
    """The loop is held 4.5 ms after SYNC, past the last moment the cycle collects
    (0.9 Ts): the in-process robot, held with it, has not answered yet. The cycle still
    gives it a moment (it used to compute at once on nothing: 0 V for every wheel)."""
    state: dict[str, Any] = {"held": None, "heard": None}

    def setup(robot_node, node) -> None:
        collector, supervisor = node.collector, node.supervisor
        begin_cycle, check_silence = collector.begin_cycle, supervisor.check_silence

        def held_begin(t_sync, sync_deadline, controlling):
            if controlling and node.outcome.cycles == 40 and state["held"] is None:
                state["held"] = node.sync_index - 1
                time.sleep(max(sync_deadline + 0.9 * node.cfg.Ts - time.monotonic(),
                               0.0) + 0.0002)
            begin_cycle(t_sync, sync_deadline, controlling)

        def heard():
            if state["held"] is not None and state["heard"] is None:
                state["heard"] = list(supervisor.silent.values())
            return check_silence()

        collector.begin_cycle, supervisor.check_silence = held_begin, heard

    res = run_on_bus(tiny, "A", mode="realtime", channel="rt-late-loop", setup=setup)
    assert res.outcome.exit_code == 0, res.outcome.reason
    assert state["heard"] == [0, 0, 0, 0]
