"""How fast the bench runs: direct loop, lockstep CAN loop, raw bus, physics, real time.

``python benchmarks/speed.py`` (``make bench``) prints, from one run:

- the direct loop's (ideal estimator, and with the EKF and simulated sensors)
  and the lockstep CAN loop's simulated seconds per wall second for
  controllers A-D on the default scenario (the CAN loop is the full
  stack: physics, drive/sensor nodes, DBC codec, bus, controller node with the
  ideal estimator, candump trace), on python-can's ``virtual`` bus and on the
  in-process ``skidbench`` interface;
- frames per second of that full stack against the raw bus (the same
  interface carrying the same frame mix with no other work: the ceiling);
- where a lockstep cycle's time goes (an instrumented run per interface:
  physics, robot devices, controller computation; codec and trace from micro
  benchmarks; the rest of the control phase is the ports' and nodes' frame
  handling and the event loop; what the run spends before and after its
  control phase is shown spread over its cycles);
- the physics alone (``Plant.step`` over one control period) and the compiled
  kernel's start-up: compiling it into an empty cache, loading it from the cache;
- the targets, each with the worst controller: physics <= 15 us per period,
  the direct loop >= 80x real time with the ideal estimator and >= 25x with
  the EKF, the lockstep full stack (ideal estimator) >= 10x on ``virtual`` and
  >= 30x on ``skidbench``;
- the real-time mode's SYNC period jitter, missed cycles and drive PDOs missing at the
  compute point (60 s at 200 Hz; benchmarks/realtime.py compares the timing variants
  and measures the machine's load).

Wall-clock figures on a shared machine are noisy, so a trivial pure-Python
baseline (31 float multiply-adds x 7, one "baseline unit") is timed in the same
run, before and after the rest; compare ratios, not absolute numbers.
Micro benchmarks (baseline, plant, raw bus), the direct loops and the lockstep
runs (the whole manoeuvre per controller, the controllers taking turns) report
the best of ``--repeat`` repetitions, the lockstep rows with every run's figure
too (the DBC, loaded once per process, is loaded before the first run).
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.estimator_choice import make_estimator
from skidbench.bench.outputs import write_json
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import Scenario, ScenarioError, load_scenario
from skidbench.bench.sensors import make_sensors
from skidbench.bench.simulate import run_direct
from skidbench.canbus.port import WireData
from skidbench.controllers.trajectory import DesiredTrajectory

from skidbench import dbc

CONTROLLERS = ("A", "B", "C", "D")
REALTIME_SECONDS = 60.0
QUICK_REALTIME_SECONDS = 10.0
PLANT_STEPS = 2000
REPEAT = 3
BASELINE_UNITS = 20_000
CHANNEL = "skidbench-speed"
INTERFACES = ("virtual", "skidbench")
"""python-can's virtual bus (deep copies per receiver) and the in-process plugin."""
TARGET_PLANT_US = 15.0
"""Physics per control period (us)."""
TARGET_DIRECT_RTF = {"ideal": 80.0, "ekf": 25.0}
"""Direct loop, simulated s per wall s, per estimator."""
TARGET_LOCKSTEP_RTF = {"virtual": 10.0, "skidbench": 30.0}
"""Lockstep full stack, simulated s per wall s, ideal estimator, per interface."""
PARTS = {
    "physics_us": "physics (Plant.step + observe)",
    "drives_us": "drive firmware (4 drives)",
    "sensor_models_us": "IMU/GNSS noise models",
    "robot_nodes_us": "sensor nodes, sorting, recording",
    "controller_us": "controller (law, trajectory, estimator)",
    "bus_us": "bus (raw, same frames)",
    "codec_us": "DBC codec (encode + decode)",
    "trace_us": "candump trace",
    "rest_us": "ports, frame dispatch, event loop",
    "run_edges_us": "run set-up and wrap-up (spread)",
}
"""The parts of a lockstep cycle the breakdown reports (key: label)."""

TINY_MOTION = ["motion.L1=0.02", "motion.L2=0.02", "motion.R_t=1.0", "motion.phi=0.05",
               "motion.v_d=0.2", "motion.a_max=4.0", "motion.eps_max=8.0"]
"""A 0.5 s manoeuvre (smoke runs, and real-time runs shorter than the default one)."""


# scenarios -----------------------------------------------------------------------------------
def manoeuvre_seconds(sc: Scenario) -> float:
    """Duration of the scenario's desired motion, without the settle time."""
    return DesiredTrajectory(sc.motion.spec).duration


def realtime_scenario(seconds: float, overrides: Sequence[str] = ()) -> Scenario:
    """A scenario whose run lasts ``seconds``: its manoeuvre plus a settle time.

    When the manoeuvre alone is longer than ``seconds`` the 0.5 s TINY_MOTION
    replaces it (the run then lasts at least 0.5 s).
    """
    if not seconds > 0 or not math.isfinite(seconds):
        raise ValueError(f"real-time seconds must be > 0, got {seconds}")
    base = list(overrides)
    duration = manoeuvre_seconds(load_scenario(overrides=base))
    if duration > seconds:
        base = base + TINY_MOTION
        duration = manoeuvre_seconds(load_scenario(overrides=base))
    settle = max(seconds - duration, 0.0)
    return load_scenario(overrides=base + [f"motion.settle_time={settle!r}"])


# timing helpers ------------------------------------------------------------------------------
def _best(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls of ``fn()`` (seconds)."""
    times = []
    for _ in range(max(repeat, 1)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_baseline(units: int = BASELINE_UNITS, repeat: int = REPEAT) -> dict[str, float]:
    """The trivial baseline: ``units`` x (7 passes of 31 float multiply-adds)."""
    def work() -> None:
        y = [0.1] * 31
        k = [0.2] * 31
        h = 0.005
        for _ in range(units):
            for _ in range(7):
                for i in range(31):
                    y[i] = y[i] + h * k[i]

    wall = _best(work, repeat)
    return {"units": units, "wall_s": wall, "us_per_unit": wall / units * 1e6,
            "units_per_s": units / wall}


def bench_plant(sc: Scenario, steps: int = PLANT_STEPS, repeat: int = REPEAT) -> dict[str, float]:
    """``Plant.step(u, Ts)`` alone: a straight start then an arc, fresh plant each repeat."""
    Ts = sc.control.Ts

    def work() -> None:
        plant = Plant(sc)
        for k in range(steps):
            plant.step((6.0, 6.0, 6.0, 6.0) if k < steps // 2 else (3.0, 9.0, 3.0, 9.0), Ts)

    wall = _best(work, repeat)
    return {"steps": steps, "substeps": sc.sim.substeps, "wall_s": wall,
            "steps_per_s": steps / wall, "us_per_step": wall / steps * 1e6,
            "rtf": steps * Ts / wall, "budget_fraction": wall / steps / Ts}


KERNEL_START = """
import sys, time
t0 = time.perf_counter()
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import load_scenario
sc = load_scenario()
t1 = time.perf_counter()
Plant(sc).step([1.0] * 4, sc.control.Ts)
print(t1 - t0, time.perf_counter() - t1)
"""


def bench_kernel_start() -> dict[str, float]:
    """Start-up of the compiled kernel in a fresh process: into an empty cache, then from it.

    Each figure is the first ``Plant`` of a process (imports excluded); the
    cache is a temporary directory, so the user's cache is left alone.
    """
    root = Path(__file__).resolve().parents[1]
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="skidbench-kernel-") as cache:
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env["XDG_CACHE_HOME"] = cache
        for label in ("cold_s", "warm_s"):
            res = subprocess.run([sys.executable, "-c", KERNEL_START], env=env, cwd=root,
                                 capture_output=True, text=True, timeout=900, check=True)
            imports, start = (float(x) for x in res.stdout.split())
            out[label] = start
            out[f"imports_{label}"] = imports
    return out


def bench_direct(sc: Scenario, letters: Sequence[str], estimator: str = "ideal",
                 repeat: int = REPEAT) -> dict[str, dict[str, float]]:
    """Direct loop (no bus): simulated seconds per wall second per controller.

    ``estimator``: "ideal" (the true velocity) or "ekf" (simulated IMU and GNSS
    from the scenario, the EKF in the loop). The fastest of ``repeat`` runs of
    the whole manoeuvre (each under a second; one run is at the mercy of the
    machine's other load).
    """
    out = {}
    for letter in letters:
        runs = []
        for _ in range(max(repeat, 1)):
            sensors = make_sensors(sc) if estimator == "ekf" else None
            runs.append(run_direct(sc, letter, estimator=make_estimator(sc, estimator),
                                   sensors=sensors))
        res = min(runs, key=lambda r: r.wall_time)
        T = float(res.metrics["T"])
        cycles = len(res.recorder) - 1
        out[letter] = {"sim_s": T, "wall_s": res.wall_time, "rtf": T / res.wall_time,
                       "cycles": cycles, "us_per_cycle": res.wall_time / cycles * 1e6}
    return out


# the raw bus ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class MixEntry:
    """One frame of the per-cycle mix."""

    name: str
    frame_id: int
    dlc: int
    per_cycle: float
    from_controller: bool


def frame_mix(frame_counts: dict[str, int], cycles: int,
              codec: dbc.Codec | None = None) -> list[MixEntry]:
    """The frames per cycle a lockstep run carried, with DBC ids, DLCs and senders."""
    if cycles <= 0:
        raise ValueError(f"cycles must be > 0, got {cycles}")
    codec = codec or dbc.default_codec()
    ctrl = dbc.NODE_NAMES[dbc.CONTROLLER_NODE]
    mix = []
    for name, count in sorted(frame_counts.items()):
        msg = codec.message(name)
        mix.append(MixEntry(name, msg.frame_id, msg.length, count / cycles,
                            ctrl in (msg.senders or [])))
    return mix


def _schedule(mix: Sequence[MixEntry], cycles: int) -> list[tuple[list[MixEntry], list[MixEntry]]]:
    """Per cycle, the frames each side sends (fractional rates spread evenly)."""
    plan = []
    for k in range(cycles):
        ctrl: list[MixEntry] = []
        robot: list[MixEntry] = []
        for e in mix:
            n = math.floor((k + 1) * e.per_cycle + 1e-9) - math.floor(k * e.per_cycle + 1e-9)
            (ctrl if e.from_controller else robot).extend([e] * n)
        plan.append((ctrl, robot))
    return plan


def bench_raw_bus(mix: Sequence[MixEntry], cycles: int, Ts: float, repeat: int = REPEAT,
                  channel: str = f"{CHANNEL}-raw", interface: str = "virtual"
                  ) -> dict[str, float]:
    """Two buses of ``interface`` exchanging the mix, nothing else: the ceiling.

    Each frame is a fresh ``can.Message`` with a timestamp (as any sender must make),
    its data as a port sends it (:class:`skidbench.canbus.port.WireData`);
    the controller side sends its frames and the robot side drains them, then the
    other way round, every cycle.
    """
    plan = _schedule(mix, cycles)
    n_frames = sum(len(c) + len(r) for c, r in plan)
    # as the lockstep run opens them: virtual keeping timestamps; skidbench port to port
    # (lockstep=True: frames handed over as sent, python-can users get copies)
    opts = {"preserve_timestamps": True} if interface == "virtual" else {"lockstep": True}
    a = can.Bus(interface=interface, channel=channel, ignore_config=True, **opts)
    b = can.Bus(interface=interface, channel=channel, ignore_config=True, **opts)
    received = [0]

    def work() -> None:
        got = 0
        for k, (ctrl, robot) in enumerate(plan):
            t = k * Ts
            for src, dst, frames in ((a, b, ctrl), (b, a, robot)):
                for e in frames:
                    src.send(can.Message(arbitration_id=e.frame_id, data=WireData(e.dlc),
                                         is_extended_id=False, timestamp=t))
                while dst.recv(0) is not None:
                    got += 1
        received[0] = got

    try:
        wall = _best(work, repeat)
    finally:
        a.shutdown()
        b.shutdown()
    if received[0] != n_frames:
        raise RuntimeError(f"raw bus lost frames: sent {n_frames}, received {received[0]}")
    fps = n_frames / wall
    per_cycle = n_frames / cycles
    return {"cycles": cycles, "frames": n_frames, "frames_per_cycle": per_cycle,
            "wall_s": wall, "frames_per_s": fps, "rtf": fps * Ts / per_cycle,
            "us_per_cycle": wall / cycles * 1e6}


def bench_lockstep(sc: Scenario, letters: Sequence[str], tmp: Path,
                   interface: str = "virtual", repeat: int = 1) -> dict[str, dict[str, Any]]:
    """Lockstep CAN loop with a trace file on ``interface``: the full stack.

    Each controller runs ``repeat`` times in turn (A, B, C, D, A, ...), so a burst of
    load on the shared machine falls on one run of one controller; its fastest run
    is kept, as for the micro benchmarks, and every run's figure is in ``rtf_runs``.
    """
    best: dict[str, dict[str, Any]] = {}
    runs: dict[str, list[float]] = {letter: [] for letter in letters}
    for _ in range(max(repeat, 1)):
        for letter in letters:
            res = run_on_bus(sc, letter, interface=interface, mode="lockstep",
                             channel=f"{CHANNEL}-{interface}-{letter}",
                             trace_path=tmp / f"trace_{interface}_{letter}.log")
            if res.outcome.exit_code != 0:
                raise RuntimeError(f"lockstep run of {letter} on {interface} failed: "
                                   f"{res.outcome.reason}")
            row = _lockstep_row(res, sc)
            runs[letter].append(row["rtf"])
            if letter not in best or row["wall_s"] < best[letter]["wall_s"]:
                best[letter] = row
    return {letter: {**best[letter], "rtf_runs": runs[letter]} for letter in letters}


def _lockstep_row(res: Any, sc: Scenario) -> dict[str, Any]:
    st = res.bus_stats
    T = float(res.metrics["T"])
    frames = st["frames_sent"] + st["frames_received"]  # every frame on the bus once
    cycles = round(st["duration_s"] / sc.control.Ts)  # SYNC periods on the bus
    return {"sim_s": T, "wall_s": res.wall_time, "rtf": T / res.wall_time,
            "cycles": cycles, "us_per_cycle": res.wall_time / cycles * 1e6,
            "frames": frames, "frames_per_s": frames / res.wall_time,
            "bus_load": st["bus_load"], "frame_counts": dict(st["frames"])}


@contextlib.contextmanager
def stopwatch(groups: dict[str, list[tuple[Any, str]]]) -> Iterator[dict[str, float]]:
    """Seconds spent in each group of methods (owner, name) while the block runs.

    The methods are wrapped in place and restored afterwards; a call costs about
    0.3 us more while wrapped (a few us a cycle for the per-cycle methods timed).
    A coroutine method is timed from its start to its return (wall time, what
    other tasks do meanwhile included).
    """
    totals = dict.fromkeys(groups, 0.0)
    saved = []
    clock = time.perf_counter

    def wrap(fn: Callable[..., Any], group: str) -> Callable[..., Any]:
        if inspect.iscoroutinefunction(fn):
            async def timed_async(*args: Any, **kwargs: Any) -> Any:
                t0 = clock()
                try:
                    return await fn(*args, **kwargs)
                finally:
                    totals[group] += clock() - t0
            return timed_async

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[group] += clock() - t0
        return timed

    try:
        for group, methods in groups.items():
            for owner, name in methods:
                fn = owner.__dict__[name]
                saved.append((owner, name, fn))
                setattr(owner, name, wrap(fn, group))
        yield totals
    finally:
        for owner, name, fn in reversed(saved):
            setattr(owner, name, fn)


def bench_breakdown(sc: Scenario, letter: str, tmp: Path, interface: str) -> dict[str, float]:
    """Per-cycle time of the physics, the robot devices and the controller's computation.

    One instrumented lockstep run: physics = Plant.step + Plant.observe; drive
    firmware = DriveDevice.on_sync_into/on_rpdo/on_frame/tick_into; sensor models = the IMU/GNSS
    noise models' measure; robot nodes = the rest of EmulatedRobot.on_frame
    (sensor nodes, frame sorting, recording); controller = wheel law, trajectory,
    estimator, sample assembly, heartbeat check and its log row. The control
    phase (ControllerNode._control) is timed too: the rest of the run (opening
    the buses, boot-up and enable sequence, the safe stop, the robot's end,
    merging and scoring the records) is reported spread over the cycles
    (``run_edges_us``), so the per-cycle parts are the control phase's.
    """
    from skidbench.bench.plant.plant import Plant as _Plant
    from skidbench.bench.robot import EmulatedRobot
    from skidbench.controllers.estimator import IdealEstimator
    from skidbench.controllers.node import ControllerNode
    from skidbench.controllers.trajectory import DesiredTrajectory as _Trajectory
    from skidbench.controllers.wheel_law import WheelController
    from skidbench.firmware_model.drive import DriveDevice

    sensors = type(EmulatedRobot(sc).sensor_models)
    groups = {
        "physics": [(_Plant, "step"), (_Plant, "observe")],  # snapshot calls observe
        "robot": [(EmulatedRobot, "on_frame")],
        "drives": [(DriveDevice, "on_sync_into"), (DriveDevice, "on_rpdo"),
                   (DriveDevice, "on_frame"), (DriveDevice, "tick_into")],
        "sensors": [(sensors, "measure")],
        "controller": [(WheelController, "step"), (_Trajectory, "sample"),
                       (IdealEstimator, "update"), (ControllerNode, "_log"),
                       (ControllerNode, "_sample_now"), (ControllerNode, "_check_heartbeats")],
        "control_phase": [(ControllerNode, "_control")],
    }
    with stopwatch(groups) as spent:
        res = run_on_bus(sc, letter, interface=interface, mode="lockstep",
                         channel=f"{CHANNEL}-{interface}-breakdown",
                         trace_path=tmp / f"trace_{interface}_breakdown.log")
    row = _lockstep_row(res, sc)
    us = {k: v / row["cycles"] * 1e6 for k, v in spent.items()}
    return {"cycles": row["cycles"], "total_us": row["us_per_cycle"],
            "control_phase_us": us["control_phase"],
            "run_edges_us": row["us_per_cycle"] - us["control_phase"],
            "physics_us": us["physics"], "drives_us": us["drives"],
            "sensor_models_us": us["sensors"],
            "robot_nodes_us": us["robot"] - us["physics"] - us["drives"] - us["sensors"],
            "controller_us": us["controller"]}


def bench_frame_work(mix: Sequence[MixEntry], cycles: int, tmp: Path,
                     repeat: int = REPEAT, codec: dbc.Codec | None = None
                     ) -> dict[str, float]:
    """Per cycle: the DBC codec (encode + decode) and the candump trace of the frame mix."""
    from skidbench.canbus.trace import SIM_EPOCH, CandumpWriter

    codec = codec or dbc.default_codec()
    plan = _schedule(mix, cycles)
    values = {e.name: {s: (lo + hi) / 2 for s, (lo, hi) in codec.limits(e.name).items()}
              for e in mix}
    frames = [(e.name, e.frame_id) for c, r in plan for e in (*c, *r)]
    encoded = [(fid, codec.encode(name, values[name])) for name, fid in frames]

    def codec_work() -> None:
        for name, fid in frames:
            codec.decode(fid, codec.encode(name, values[name]))

    def trace_work() -> None:
        with CandumpWriter(tmp / "frame_work.log", "can0", SIM_EPOCH) as w:
            write = w.write_frame
            t = 0.0
            for fid, data in encoded:
                t += 1e-4
                write(t, fid, data)

    return {"codec_us": _best(codec_work, repeat) / cycles * 1e6,
            "trace_us": _best(trace_work, repeat) / cycles * 1e6}


def bench_can_loop(sc: Scenario, letters: Sequence[str], tmp: Path, repeat: int = REPEAT,
                   interfaces: Sequence[str] = INTERFACES,
                   say: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    """The lockstep CAN loop on every interface: runs, raw bus, breakdown."""
    lockstep, raw, breakdown = {}, {}, {}
    for interface in interfaces:
        say(f"lockstep CAN loop on {interface}, {''.join(letters)} ...")
        rows = bench_lockstep(sc, letters, tmp, interface, repeat)
        first = rows[letters[0]]
        mix = frame_mix(first["frame_counts"], first["cycles"])
        say(f"raw {interface} bus ...")
        raw[interface] = bench_raw_bus(mix, first["cycles"], sc.control.Ts, repeat,
                                       channel=f"{CHANNEL}-raw-{interface}",
                                       interface=interface)
        for row in rows.values():
            row["full_over_raw"] = row["frames_per_s"] / raw[interface]["frames_per_s"]
        say(f"where the time goes on {interface} (instrumented run) ...")
        parts = bench_breakdown(sc, letters[0], tmp, interface)
        parts.update(bench_frame_work(mix, first["cycles"], tmp, repeat))
        parts["bus_us"] = raw[interface]["us_per_cycle"]
        parts["rest_us"] = parts["control_phase_us"] - sum(
            parts[k] for k in PARTS if k not in ("rest_us", "run_edges_us"))
        breakdown[interface] = parts
        lockstep[interface] = rows
    return {"lockstep": lockstep, "raw_bus": raw, "breakdown": breakdown}


def targets(plant: dict[str, float], direct: dict[str, dict[str, float]],
            direct_ekf: dict[str, dict[str, float]],
            lockstep: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, Any]]:
    """Each target with its measured figure (the worst controller) and whether it is met."""
    def worst(rows: dict[str, dict[str, float]]) -> tuple[str, float]:
        letter = min(rows, key=lambda k: rows[k]["rtf"])
        return letter, rows[letter]["rtf"]

    out: dict[str, dict[str, Any]] = {"physics_us": {
        "target": TARGET_PLANT_US, "measured": plant["us_per_step"],
        "met": plant["us_per_step"] <= TARGET_PLANT_US}}
    rtf_rows = [(f"direct_{key}_rtf", rows, TARGET_DIRECT_RTF[key])
                for key, rows in (("ideal", direct), ("ekf", direct_ekf))]
    rtf_rows += [(f"lockstep_{interface}_rtf", rows, TARGET_LOCKSTEP_RTF[interface])
                 for interface, rows in lockstep.items() if interface in TARGET_LOCKSTEP_RTF]
    for key, rows, target in rtf_rows:
        letter, rtf = worst(rows)
        out[key] = {"target": target, "measured": rtf, "controller": letter,
                    "met": rtf >= target}
    return out


# real time -----------------------------------------------------------------------------------
def bench_realtime(seconds: float, letter: str, tmp: Path,
                   overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Real-time mode on the virtual bus: SYNC period error |period - Ts| and missed cycles."""
    sc = realtime_scenario(seconds, overrides)
    res = run_on_bus(sc, letter, mode="realtime", channel=f"{CHANNEL}-rt",
                     trace_path=tmp / "trace_realtime.log")
    tm = res.metrics["timing"]
    T = float(res.metrics["T"])
    return {"controller": letter, "Ts": sc.control.Ts, "sim_s": T, "wall_s": res.wall_time,
            "rtf": T / res.wall_time, "cycles": res.outcome.cycles,
            "exit_code": res.outcome.exit_code, "reason": res.outcome.reason,
            "period_error_s": dict(tm["sync_period_s"]), "sync_jitter_s": dict(tm["sync_jitter_s"]),
            "missed_cycles": tm["missed_cycles"], "late_frames": tm["late_frames"],
            "missing_frames": tm["missing_frames"], "lost_frames": tm["lost_frames"],
            "drive_pdos_due": tm["drive_pdos_due"], "missing_fraction": tm["missing_fraction"],
            "scheduler": tm["clock"].get("scheduler")}


# the whole benchmark -------------------------------------------------------------------------
def run_all(letters: Sequence[str] = CONTROLLERS, realtime_seconds: float = REALTIME_SECONDS,
            overrides: Sequence[str] = (), plant_steps: int = PLANT_STEPS,
            baseline_units: int = BASELINE_UNITS, repeat: int = REPEAT,
            log=None) -> dict[str, Any]:
    """Every figure of the benchmark, measured in this one run."""
    def say(text: str) -> None:
        if log is not None:
            log(text)

    sc = load_scenario(overrides=list(overrides))
    say("baseline ...")
    base0 = bench_baseline(baseline_units, repeat)
    say("physics ...")
    plant = bench_plant(sc, plant_steps, repeat)
    say("kernel start-up (compile into an empty cache, then load) ...")
    kernel = bench_kernel_start()
    say(f"direct loop {''.join(letters)} ...")
    direct = bench_direct(sc, letters, repeat=repeat)
    say(f"direct loop with the EKF {''.join(letters)} ...")
    direct_ekf = bench_direct(sc, letters, "ekf", repeat)
    dbc.default_codec()  # the DBC and its packers load once per process, as the kernel does
    with tempfile.TemporaryDirectory(prefix="skidbench-speed-") as d:
        tmp = Path(d)
        can_loop = bench_can_loop(sc, letters, tmp, repeat, say=say)
        say(f"real time, {realtime_seconds:g} s ...")
        realtime = bench_realtime(realtime_seconds, letters[0], tmp, overrides)
    base1 = bench_baseline(baseline_units, repeat)
    unit = min(base0["us_per_unit"], base1["us_per_unit"])
    return {"python": sys.version.split()[0], "python_can": can.__version__,
            "Ts": sc.control.Ts, "controllers": list(letters),
            "baseline": {"before": base0, "after": base1, "us_per_unit": unit,
                         "drift": base1["us_per_unit"] / base0["us_per_unit"]},
            "plant": {**plant, "baseline_units": plant["us_per_step"] / unit},
            "kernel": kernel, "direct": direct, "direct_ekf": direct_ekf, **can_loop,
            "targets": targets(plant, direct, direct_ekf, can_loop["lockstep"]),
            "realtime": realtime}


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{x * 100:.2f} %"


def _stat_us(d: dict[str, float]) -> str:
    return "  ".join(f"{k} {v * 1e6:8.1f}" for k, v in d.items())


def format_report(r: dict[str, Any]) -> str:
    """The benchmark's tables as plain text."""
    Ts = r["Ts"]
    budget = Ts * 1e6
    unit = r["baseline"]["us_per_unit"]
    w = 36  # label column
    lines = [f"skidbench speed (Python {r['python']}, python-can {r['python_can']}, "
             f"Ts = {Ts * 1e3:g} ms)",
             f"baseline unit (31 float multiply-adds x 7): {unit:.2f} us; "
             f"after/before = {r['baseline']['drift']:.2f} (noise indicator)", "",
             f"{'Cost per control period (same run)':<{w}}{'us/period':>10}{'x baseline':>12}"
             f"{'% of Ts':>9}{'sim s/wall s':>14}"]

    def cost(label: str, us: float, rtf: float) -> None:
        lines.append(f"  {label:<{w - 2}}{us:10.1f}{us / unit:12.1f}"
                     f"{us / budget * 100:9.1f}{rtf:14.1f}")

    p = r["plant"]
    cost(f"physics alone (Plant.step, {p['substeps']} sub)", p["us_per_step"], p["rtf"])
    for letter in r["controllers"]:
        row = r["direct"][letter]
        cost(f"direct loop, controller {letter}", row["us_per_cycle"], row["rtf"])
    for letter in r["controllers"]:
        row = r["direct_ekf"][letter]
        cost(f"direct loop + EKF, controller {letter}", row["us_per_cycle"], row["rtf"])
    for interface, rows in r["lockstep"].items():
        for letter in r["controllers"]:
            row = rows[letter]
            cost(f"lockstep on {interface}, {letter}", row["us_per_cycle"], row["rtf"])
            if len(row.get("rtf_runs", ())) > 1:
                lines.append(f"    (best of {len(row['rtf_runs'])} runs: "
                             + ", ".join(f"{x:.1f}" for x in row["rtf_runs"]) + ")")
    for interface, raw in r["raw_bus"].items():
        cost(f"raw {interface} bus, same frames", raw["us_per_cycle"], raw["rtf"])

    k = r["kernel"]
    lines += ["", f"Compiled kernel start-up (first Plant of a process): "
                  f"{k['cold_s']:.1f} s compiling into an empty cache, "
                  f"{k['warm_s']:.2f} s loading it from the cache"]

    interfaces = list(r["lockstep"])
    lines += ["", f"{'Simulated s per wall s':<{w}}{'direct':>10}"
                  + "".join(f"{i:>12}" for i in interfaces)
                  + "".join(f"{'direct/' + i:>18}" for i in interfaces)]
    for letter in r["controllers"]:
        d = r["direct"][letter]["rtf"]
        lk = [r["lockstep"][i][letter]["rtf"] for i in interfaces]
        lines.append(f"  {'controller ' + letter:<{w - 2}}{d:10.1f}"
                     + "".join(f"{x:12.1f}" for x in lk) + "".join(f"{d / x:18.2f}" for x in lk))

    for interface in interfaces:
        raw = r["raw_bus"][interface]
        head = f"Frames on {interface} ({raw['frames_per_cycle']:.2f}/cycle)"
        lines += ["", f"{head:<{w}}{'frames/s':>10}{'sim s/wall s':>14}{'full/raw':>10}",
                  f"  {'raw ' + interface + ' bus':<{w - 2}}{raw['frames_per_s']:10.0f}"
                  f"{raw['rtf']:14.1f}{1.0:10.3f}"]
        for letter in r["controllers"]:
            row = r["lockstep"][interface][letter]
            lines.append(f"  {'full stack, controller ' + letter:<{w - 2}}"
                         f"{row['frames_per_s']:10.0f}{row['rtf']:14.1f}"
                         f"{row['full_over_raw']:10.3f}")

    parts = list(PARTS.items())
    lines += ["", f"{'Where a lockstep cycle goes (us)':<{w + 6}}"
                  + "".join(f"{i:>12}" for i in interfaces)]
    for key, label in parts:
        lines.append(f"  {label:<{w + 4}}"
                     + "".join(f"{r['breakdown'][i][key]:12.1f}" for i in interfaces))
    lines.append(f"  {'total (instrumented run, controller ' + r['controllers'][0] + ')':<{w + 4}}"
                 + "".join(f"{r['breakdown'][i]['total_us']:12.1f}" for i in interfaces))
    lines.append("  (physics, robot and controller timed in the run; bus, codec and trace in "
                 "micro benchmarks of the same frames; the rest by difference within the control "
                 "phase; set-up and wrap-up = the run outside it, divided by the cycles)")

    lines += ["", "Targets (worst controller)"]
    tg = r["targets"]
    p_t = tg["physics_us"]
    lines.append(f"  {'physics per control period':<{w + 4}}{p_t['measured']:8.1f} us"
                 f"  target <= {p_t['target']:g} us  {'met' if p_t['met'] else 'NOT met'}")
    labels = {"direct_ideal_rtf": "direct loop, ideal estimator",
              "direct_ekf_rtf": "direct loop, EKF"}
    labels.update({f"lockstep_{i}_rtf": f"lockstep on {i}, ideal estimator" for i in interfaces})
    for key, label in labels.items():
        if key not in tg:
            continue
        t = tg[key]
        lines.append(f"  {label:<{w + 4}}{t['measured']:8.1f} x   target >= {t['target']:g} x"
                     f"  {'met' if t['met'] else 'NOT met'} (controller {t['controller']})")

    rt = r["realtime"]
    pe = rt["period_error_s"]
    lines += ["", f"Real time ({rt['sim_s']:.1f} s at {1 / rt['Ts']:.0f} Hz, controller "
                  f"{rt['controller']}, virtual bus + trace, {rt['cycles']} cycles, "
                  f"sim s/wall s {rt['rtf']:.3f})",
              f"  SYNC |period - Ts|, us:   {_stat_us(pe)}",
              f"  SYNC |t - deadline|, us:  {_stat_us(rt['sync_jitter_s'])}",
              f"  p99 = {pe['p99'] / rt['Ts'] * 100:.1f} % of Ts, max = "
              f"{pe['max'] / rt['Ts'] * 100:.1f} % of Ts; missed cycles {rt['missed_cycles']}; "
              f"SYNC thread {rt['scheduler']}",
              f"  drive PDOs missing at the compute point: {rt['missing_frames']} of "
              f"{rt['drive_pdos_due']} ({_pct(rt['missing_fraction'])}; {rt['late_frames']} "
              f"late, {rt['lost_frames']} lost); targets (idle machine): <= 1 %, period p99 <= "
              f"0.3 ms (benchmarks/realtime.py: variants and the load measured)"]
    if rt.get("exit_code"):
        lines.append(f"  the real-time run stopped early (exit {rt['exit_code']}): "
                     f"{rt.get('reason', '')}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's options."""
    ap = argparse.ArgumentParser(prog="benchmarks/speed.py", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"controller A only, {QUICK_REALTIME_SECONDS:g} s real time (smoke run)")
    ap.add_argument("--realtime-seconds", type=float, metavar="S",
                    help=f"length of the real-time run (default {REALTIME_SECONDS:g}, "
                         f"--quick {QUICK_REALTIME_SECONDS:g})")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override, as for skidbench (repeatable)")
    ap.add_argument("--plant-steps", type=int, default=PLANT_STEPS, metavar="N",
                    help=f"control periods of the physics-alone timing (default {PLANT_STEPS})")
    ap.add_argument("--repeat", type=int, default=REPEAT, metavar="N",
                    help=f"repetitions of the micro benchmarks, best taken (default {REPEAT})")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the tables; exit 2 on bad options."""
    args = build_parser().parse_args(argv)
    seconds = args.realtime_seconds
    if seconds is None:
        seconds = QUICK_REALTIME_SECONDS if args.quick else REALTIME_SECONDS
    if not (math.isfinite(seconds) and seconds > 0) or args.plant_steps < 1 or args.repeat < 1:
        print("speed.py: error: --realtime-seconds must be > 0, --plant-steps and --repeat >= 1",
              file=sys.stderr)
        return 2
    letters = ("A",) if args.quick else CONTROLLERS
    t0 = time.perf_counter()
    try:
        results = run_all(letters, seconds, args.set, args.plant_steps, BASELINE_UNITS,
                          args.repeat, log=lambda s: print(s, file=sys.stderr, flush=True))
    except (ScenarioError, ValueError) as exc:
        print(f"speed.py: error: {exc}", file=sys.stderr)
        return 2
    results["total_wall_s"] = time.perf_counter() - t0
    print(format_report(results))
    medians = ", ".join(f"{i} {statistics.median(r['rtf'] for r in rows.values()):.2f}"
                        for i, rows in results["lockstep"].items())
    print(f"(benchmark wall time {results['total_wall_s']:.0f} s; median lockstep "
          f"sim s/wall s: {medians})")
    if args.json:
        write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
