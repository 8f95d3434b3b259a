"""Runs over the CAN bus: emulated robot and controller node on one python-can channel.

In one process (``run_on_bus``) both nodes share an event loop; on ``virtual``
in lockstep this is deterministic and as fast as the machine allows. The same
nodes run alone for two-process and hardware-in-the-loop use (``run_plant``,
``run_controller``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from skidbench.bench.estimator_scoring import estimator_metrics
from skidbench.bench.metrics import quality_indexes
from skidbench.bench.robot import EmulatedRobot, RobotNode, RobotOptions
from skidbench.bench.scenario import Scenario
from skidbench.bench.simulate import run_steps
from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder
from skidbench.canbus.busload import database_bitrate
from skidbench.canbus.interfaces import (
    DEFAULT_CHANNELS,
    BusSettings,
    check_interface,
    lockstep_options,
    open_bus,
)
from skidbench.canbus.port import UNREADABLE, CanPort
from skidbench.canbus.trace import SIM_EPOCH, TraceWriter
from skidbench.controllers.estimator import Estimator, IdealEstimator
from skidbench.controllers.node import CONTROL_LOG_COLUMNS, ControllerNode, NodeConfig, Outcome
from skidbench.controllers.realtime import realtime_thread
from skidbench.controllers.trajectory import desired_trajectory
from skidbench.controllers.wheel_law import WheelController

from skidbench import dbc

MODES = ("lockstep", "realtime")
START_STOP_ROWS = 64
"""Log rows allowed for beyond the control cycles (start-up and safe stop; more just grow)."""


def _column_runs(index: list[int]) -> tuple[tuple[int, int, int], ...]:
    """(first wanted, first source, count) of each run of consecutive source columns."""
    runs: list[list[int]] = []
    for k, col in enumerate(index):
        if runs and col == runs[-1][1] + runs[-1][2]:
            runs[-1][2] += 1
        else:
            runs.append([k, col, 1])
    return tuple((a, b, n) for a, b, n in runs)


_CONTROL_RUNS = _column_runs([CONTROL_LOG_COLUMNS.index(c) for c in CONTROL_COLUMNS])
"""CONTROL_COLUMNS in the controller's log, as runs of adjacent columns (slices to copy)."""


@dataclass
class BusRun:
    """Everything a bus run produced."""

    controller: str
    outcome: Outcome
    metrics: dict[str, Any]
    timeseries: Recorder  # merged plant truth + controller columns (in-process runs)
    control_log: Recorder  # what the controller saw
    wall_time: float
    trace_path: Path | None
    bus_stats: dict[str, Any] = field(default_factory=dict)


def make_controller(scenario: Scenario, letter: str, port: CanPort, mode: str,
                    estimator: Estimator | None, record: Callable[[list[float]], None] | None,
                    on_cycle: Callable[[int, int], None] | None = None,
                    node_config: dict[str, Any] | None = None) -> ControllerNode:
    """A controller node for the scenario's manoeuvre (``node_config``: NodeConfig fields)."""
    belief = scenario.controller_model  # the controllers' model; the plant has the truth
    law = WheelController(letter, belief.geometry, belief.drive, scenario.control.config)
    trajectory = desired_trajectory(scenario.motion.spec)
    cfg = NodeConfig(Ts=scenario.control.Ts, mode=mode, gear_ratio=belief.n,
                     **(node_config or {}))
    return ControllerNode(port, law, trajectory, estimator or IdealEstimator(), cfg,
                          n_cycles=run_steps(trajectory, scenario.control.Ts), record=record,
                          on_cycle=on_cycle)


def _last_rows(keys: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Per wanted key, the index of the last row of ``keys`` holding it (-1: none)."""
    if not len(keys):
        return np.full(len(wanted), -1, dtype=np.int64)
    order = np.argsort(keys, kind="stable")  # equal keys keep their order: the last is last
    ordered = keys[order]
    pos = np.searchsorted(ordered, wanted, side="right") - 1
    found = pos >= 0
    found[found] = ordered[pos[found]] == wanted[found]
    return np.where(found, order[np.maximum(pos, 0)], -1)


def _rows(index: np.ndarray) -> np.ndarray | slice:
    """Row indices as a slice when they are consecutive (a view, not a gathered copy)."""
    n = len(index)
    if n and index[-1] - index[0] == n - 1 and (n < 2 or bool(np.all(np.diff(index) == 1))):
        return slice(int(index[0]), int(index[0]) + n)
    return index


def merge_truth(plant_log: Recorder, control_log: Recorder) -> Recorder:
    """Join plant truth and controller rows on the SYNC index; trajectory time as t.

    A SYNC index the plant recorded twice joins its last row; controller rows
    without plant truth are left out. Read from the logs in place, written once.
    """
    plant, control = plant_log.view(), control_log.view()
    last = _last_rows(plant[:, 0].astype(np.int64), control[:, 0].astype(np.int64))
    rows_c = np.flatnonzero(last >= 0)
    take_c, take_p = _rows(rows_c), _rows(last[rows_c])
    n_plant = len(PLANT_COLUMNS)
    merged = np.empty((len(rows_c), n_plant + len(CONTROL_COLUMNS)))
    merged[:, :n_plant] = plant[take_p, 1:]
    merged[:, 0] = control[take_c, 1]  # trajectory time
    picked = control[take_c]
    for first, source, count in _CONTROL_RUNS:
        merged[:, n_plant + first:n_plant + first + count] = picked[:, source:source + count]
    return Recorder.adopt(PLANT_COLUMNS + CONTROL_COLUMNS, merged)


def bus_metrics(control_log: Recorder) -> dict[str, Any]:
    """Quality indexes from what the bus carried (controller's view, reference frames)."""
    a = control_log.column_views()
    cols = {"t": a["t"], "vx": a["vx_ref"], "vx_d": a["vx_d"], "Omega": a["Omega_ref"],
            "Omega_d": a["Omega_d"], "X": a["X_ref"], "Y": a["Y_ref"], "X_d": a["X_d"],
            "Y_d": a["Y_d"]}
    for j in range(1, 5):
        cols[f"omega{j}"] = a[f"omega_m{j}"]
        cols[f"omega_d{j}"] = a[f"omega_d{j}"]
        cols[f"P{j}"] = np.abs(a[f"u_m{j}"] * a[f"i_m{j}"])
    return quality_indexes(cols)


def timing_summary(outcome: Outcome, Ts: float) -> dict[str, Any]:
    """SYNC jitter (actual - deadline), period error, missed cycles, late and missing PDOs.

    Frame counts are drive PDOs (TPDO1 and TPDO2 of every drive, every control cycle):
    ``missing_frames`` were not in by the compute point, ``late_frames`` of them came
    before the next SYNC, ``lost_frames`` never; ``zeroed_commands`` drive commands were
    0 V because the drive had sent nothing that cycle. ``degraded``: missing above 1 %.
    Statistics are NaN when empty (lockstep has no wall-clock SYNC).
    """
    tm = outcome.timing

    def stats(xs: list[float]) -> dict[str, float]:
        if not xs:
            return {"median": math.nan, "p99": math.nan, "max": math.nan}
        arr = np.abs(np.asarray(xs))
        return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)),
                "max": float(arr.max())}

    period_dev = [p - Ts for p in tm.sync_period]
    return {"sync_jitter_s": stats(tm.sync_jitter), "sync_period_s": stats(period_dev),
            "missed_cycles": tm.missed_cycles, "overruns": tm.overruns,
            "drive_pdos_due": tm.drive_pdos_due, "missing_frames": tm.missing_frames,
            "late_frames": tm.late_frames, "lost_frames": tm.lost_frames,
            "missing_fraction": tm.missing_fraction, "zeroed_commands": tm.zeroed_commands,
            "degraded": tm.degraded, "clock": dict(tm.clock)}


def degraded_warning(timing: dict[str, Any]) -> str | None:
    """The one line a degraded run prints (late or missing drive PDOs above 1 %), else None."""
    if not timing.get("degraded"):
        return None
    period = timing["sync_period_s"]["p99"]
    clock = timing.get("clock") or {}
    sync = (f"; SYNC period error p99 {period * 1e3:.3f} ms" if period == period else "")
    sched = f" ({clock['scheduler']})" if clock.get("scheduler") else ""
    return (f"real time degraded: {timing['missing_frames']} of {timing['drive_pdos_due']} "
            f"drive PDOs ({timing['missing_fraction'] * 100:.1f} %) were not in by the compute "
            f"point ({timing['late_frames']} late, {timing['lost_frames']} lost), "
            f"{timing['zeroed_commands']} commands zeroed, {timing['missed_cycles']} missed "
            f"cycles{sync}{sched}; metrics.json: \"degraded\": true")


def bus_settings(interface: str | BusSettings = "virtual", channel: Any = None,
                 bitrate: int | None = None) -> BusSettings:
    """Settings for an interface name as given (no python-can configuration read)."""
    if isinstance(interface, BusSettings):
        return interface
    name = check_interface(interface)
    return BusSettings(name, channel if channel is not None else DEFAULT_CHANNELS.get(name),
                       bitrate)


def open_trace(path: str | Path | None, channel: str, mode: str) -> TraceWriter | None:
    """A staged trace file in the format of its name; lockstep time counts from SIM_EPOCH.

    It is written as ``trace.partial.log`` (for ``trace.log``) and takes its name when
    closed, so an earlier run's trace stays whole until this one is complete.
    """
    if path is None:
        return None
    return TraceWriter(path, channel, SIM_EPOCH if mode == "lockstep" else 0, staged=True)


def make_port(bus: Any, codec: dbc.Codec, settings: BusSettings, mode: str, Ts: float,
              trace: TraceWriter | None = None, poll_interval: float = 0.0002) -> CanPort:
    """A node's port on ``bus``: lockstep clock on SYNC, the bus's bit rate, echo dropping.

    Polling (buses without a file descriptor): at once in lockstep (the other node is
    in this process), every ``poll_interval`` s in real time.
    """
    simulated = mode == "lockstep"
    return CanPort(bus, codec, trace=trace, simulated=simulated,
                   cycle_period=Ts if simulated else None,
                   poll_interval=0.0 if simulated else poll_interval,
                   echoes=settings.echoes,
                   bitrate=settings.bitrate or database_bitrate(codec.db))


def _trace_closer(trace: TraceWriter) -> Callable[..., bool]:
    """An ExitStack exit callback: the trace takes its name only when no exception ends
    the block (a failed run never replaces an earlier complete trace)."""
    def close(exc_type: Any, exc: Any, tb: Any) -> bool:
        trace.close(commit=exc_type is None)
        return False
    return close


Setup = Callable[[RobotNode, ControllerNode], None]
"""Called with the emulated robot's node and the controller node before they start
(tests; a fault layer can wrap their ports here)."""


async def _run_pair(scenario: Scenario, letter: str, settings: BusSettings, mode: str,
                    buses: tuple[Any, Any], trace: TraceWriter | None,
                    robot_trace: TraceWriter | None,
                    estimator: Estimator | None, options: RobotOptions,
                    progress: Callable[[int, int], None] | None,
                    plant_log: Recorder, control_log: Recorder, codec: dbc.Codec,
                    node_config: dict[str, Any] | None, box: dict[str, Any],
                    setup: Setup | None) -> tuple[Outcome, dict[str, Any]]:
    simulated = mode == "lockstep"
    Ts = scenario.control.Ts
    if not simulated:  # lockstep: the signals set a flag each cycle checks (LockstepStop)
        install_stop_signals(asyncio.current_task())  # type: ignore[arg-type]
    ctrl_bus, robot_bus = buses
    clock = None
    if not simulated:
        t0 = time.monotonic()
        clock = lambda: time.monotonic() - t0  # noqa: E731
    robot = EmulatedRobot(scenario, options, clock=clock, record=plant_log.add,
                          codec=codec)
    ctrl_port = make_port(ctrl_bus, codec, settings, mode, Ts, trace)
    robot_port = make_port(robot_bus, codec, settings, mode, Ts, robot_trace)
    node = make_controller(scenario, letter, ctrl_port, mode, estimator, control_log.add,
                           progress, node_config)
    box["node"], box["port"] = node, ctrl_port
    for log in (plant_log, control_log):  # the run's rows, allocated once
        log.expect(node.n_cycles + START_STOP_ROWS)
    robot_node = RobotNode(robot, robot_port)
    if not simulated:  # one event loop: a frame sent wakes the other node at once
        ctrl_port.peers.append(robot_port)
        robot_port.peers.append(ctrl_port)
    else:  # one event loop: the robot answers when the controller waits, no loop round
        ctrl_port.serve_peer = robot_node.serve
    if setup is not None:
        setup(robot_node, node)
    robot_task = asyncio.create_task(robot_node.run())
    for _ in range(20):  # boot-up frames before NMT start
        await asyncio.sleep(0)
    ctrl_task = asyncio.create_task(node.run())
    try:
        await asyncio.wait({ctrl_task, robot_task}, return_when=asyncio.FIRST_COMPLETED)
        if robot_task.done() and not ctrl_task.done():  # the emulated robot crashed
            ctrl_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ctrl_task
            exc = robot_task.exception()
            node.outcome.exit_code = 1
            node.outcome.reason = (f"emulated robot stopped: {type(exc).__name__}: {exc}"
                                   if exc else "emulated robot stopped")
            outcome = node.outcome
        else:
            outcome = await ctrl_task
    except asyncio.CancelledError:  # Ctrl-C: let the controller stop safely first
        if not ctrl_task.done():
            ctrl_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ctrl_task
        raise
    finally:
        robot_node.stop()
        if simulated and not robot_task.done():
            robot_task.cancel()  # lockstep: it only waits for frames and none will come
            with contextlib.suppress(asyncio.CancelledError):
                await robot_task
        if not robot_task.done():
            await asyncio.wait_for(robot_task, 5.0)
    stats = port_summary(ctrl_port, node.sync_index * Ts)
    stats["robot_short_frames"] = port_summary(robot_port, 0.0)["short_frames"]
    return outcome, stats


def run_on_bus(scenario: Scenario, letter: str, *, interface: str | BusSettings = "virtual",
               channel: str | None = None, bitrate: int | None = None,
               mode: str = "lockstep", trace_path: str | Path | None = None,
               trace_channel: str = "can0", robot_trace_path: str | Path | None = None,
               estimator: Estimator | None = None, options: RobotOptions | None = None,
               progress: Callable[[int, int], None] | None = None,
               codec: dbc.Codec | None = None,
               node_config: dict[str, Any] | None = None,
               setup: Setup | None = None) -> BusRun:
    """Run controller ``letter`` against the emulated robot over one bus, in this process.

    ``interface``: a python-can interface name (``channel``, ``bitrate`` as given,
    no configuration read) or resolved :class:`skidbench.canbus.interfaces.BusSettings`.
    ``trace_path`` / ``robot_trace_path``: what the controller / the emulated robot
    saw, in the format of the file name (``.log``, ``.asc``, ``.blf``, ...).
    Ctrl-C ends the run after the controller's safe stop; the result then carries
    exit code 130 and everything recorded up to that moment. The buses are opened
    before any trace file is created (a bus that cannot open leaves earlier traces
    alone); traces are staged (:func:`open_trace`). ``setup``: see :data:`Setup`.

    ``estimator``: an estimator object; None is the ideal one (the low-level default
    of the tests and benchmarks). The CLI's and the Python API's default is the EKF:
    :func:`skidbench.bench.runs.bus_run` and :func:`skidbench.run` build it.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (choose lockstep or realtime)")
    settings = bus_settings(interface, channel, bitrate)
    stop = LockstepStop()
    if mode == "lockstep":  # the loop seldom yields: a signal is seen between cycles
        progress = stop.checking(progress)
    wall0 = time.perf_counter()
    plant_log = Recorder(["sync", *PLANT_COLUMNS])
    control_log = Recorder(CONTROL_LOG_COLUMNS)
    box: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        if mode == "lockstep":
            stack.enter_context(stop.installed())
        buses = []
        for _ in range(2):
            bus = open_bus(settings, **(lockstep_options(settings) if mode == "lockstep" else {}))
            stack.callback(bus.shutdown)
            buses.append(bus)
        trace = open_trace(trace_path, trace_channel, mode)
        if trace is not None:
            stack.push(_trace_closer(trace))
        robot_trace = open_trace(robot_trace_path, trace_channel, mode)
        if robot_trace is not None:
            stack.push(_trace_closer(robot_trace))
        try:
            outcome, stats = asyncio.run(_run_pair(
                scenario, letter, settings, mode, (buses[0], buses[1]), trace, robot_trace,
                estimator, options or RobotOptions(), progress, plant_log, control_log,
                codec or dbc.default_codec(), node_config, box, setup))
        except (KeyboardInterrupt, asyncio.CancelledError):  # Ctrl-C or SIGTERM
            node = box.get("node")
            outcome = node.outcome if node is not None else Outcome(130, "interrupted")
            outcome.exit_code = 130
            outcome.reason = "interrupted (Ctrl-C or SIGTERM); drives stopped safely"
            stats = (port_summary(box["port"], node.sync_index * scenario.control.Ts)
                     if node is not None else {})
        # inside the traces' block: a failure here leaves them partial, an earlier one whole
        merged = merge_truth(plant_log, control_log)
        arrays = merged.column_views()
        metrics = quality_indexes(arrays) if len(merged) > 1 else {}
        if metrics:
            metrics["estimator"] = {"kind": type(estimator or IdealEstimator()).__name__,
                                    **estimator_metrics(arrays, scenario.robot.geometry.wheel_y)}
            metrics["bus"] = bus_metrics(control_log)
        metrics["timing"] = timing_summary(outcome, scenario.control.Ts)
    return BusRun(controller=letter, outcome=outcome, metrics=metrics, timeseries=merged,
                  control_log=control_log, wall_time=time.perf_counter() - wall0,
                  trace_path=Path(trace_path) if trace_path else None,
                  bus_stats=stats)


def port_summary(port: CanPort, duration: float) -> dict[str, Any]:
    """Frames and the bus load a node saw (worst-case stuffed bits over the run time).

    ``foreign_frames``: frames on the node's own IDs it did not send, per ID;
    ``malformed_frames``: per ID, per reason (unknown ID, undecodable data, extended
    ID, remote frame, error frame, CAN FD frame; datagrams the interface could not
    read under ``unreadable``), the MALFORMED_IDS_SHOWN IDs with the most frames and
    the rest under ``others`` (:func:`malformed_summary`).
    """
    st = port.stats
    codec = port.codec
    foreign = {f"0x{fid:03X}" + (f" {codec.name_of(fid)}" if codec.name_of(fid) else ""): n
               for fid, n in sorted(st.foreign.items())}
    return {"frames_sent": st.sent, "frames_received": st.received,
            "unknown_frames": st.unknown, "undecodable_frames": st.undecodable,
            "foreign_frames": foreign, "malformed_frames": malformed_summary(st.malformed),
            "echoes_dropped": st.echoes,
            "bits": st.bits, "bitrate": port.bitrate, "duration_s": duration,
            "bus_load": st.bits / duration / port.bitrate if duration > 0 else math.nan,
            "frames": dict(sorted(st.by_name.items())),
            "short_frames": {f"0x{fid:03X}": n for fid, n in sorted(st.short.items())}}


class LockstepStop:
    """SIGINT and SIGTERM in a lockstep run: a flag the controller checks every cycle.

    A lockstep run's event loop seldom yields (the robot answers inline), so neither
    asyncio's Ctrl-C handling nor a loop signal handler would act before the run's end.
    The handler only records the signal; the next control cycle ends the run with
    exit code 130 through the controller's safe stop (drives to 0 V), and the trace and
    metrics are written as for any stopped run. A second signal acts at once
    (KeyboardInterrupt), for a run stuck outside the control cycles.
    """

    REASON = "interrupted ({}); drives stopped safely"

    def __init__(self) -> None:
        self.signum: int | None = None

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    @contextlib.contextmanager
    def installed(self) -> Any:
        """The handlers for the block (main thread only; elsewhere nothing changes)."""
        import threading

        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {sig: signal.signal(sig, self._handle)
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def checking(self, progress: Callable[[int, int], None] | None
                 ) -> Callable[[int, int], None]:
        """The per-cycle callback: ends the run once a signal came, then ``progress``."""
        from skidbench.controllers.node import StopRun

        def on_cycle(k: int, n: int) -> None:
            if self.signum is not None:
                name = signal.Signals(self.signum).name
                raise StopRun(self.REASON.format("Ctrl-C" if name == "SIGINT" else name), 130)
            if progress is not None:
                progress(k, n)
        return on_cycle


MALFORMED_IDS_SHOWN = 32
"""IDs listed one by one in ``bus_stats.malformed_frames``; the others are summed."""


def malformed_summary(counts: dict[tuple[int, str], int]) -> dict[str, dict[str, int]]:
    """Malformed frames per ID and reason: the MALFORMED_IDS_SHOWN IDs with the most
    frames (ties: lower ID), ``unreadable`` datagrams, everything else under ``others``
    (the port's own overflow, OTHER_IDS, included). Every frame is counted once."""
    per_id: dict[int, dict[str, int]] = {}
    for (fid, reason), n in counts.items():
        per_id.setdefault(fid, {})[reason] = n
    ranked = sorted((fid for fid in per_id if fid >= 0),
                    key=lambda fid: (-sum(per_id[fid].values()), fid))
    shown = set(ranked[:MALFORMED_IDS_SHOWN])
    out: dict[str, dict[str, int]] = {}
    others: dict[str, int] = {}
    for fid in sorted(per_id):
        if fid in shown:
            out[f"0x{fid:03X}"] = dict(sorted(per_id[fid].items()))
        elif fid == UNREADABLE:
            out["unreadable"] = dict(sorted(per_id[fid].items()))
        else:
            for reason, n in per_id[fid].items():
                others[reason] = others.get(reason, 0) + n
    if others:
        out["others"] = dict(sorted(others.items()))
    return out


def install_stop_signals(task: asyncio.Task) -> None:
    """SIGTERM cancels ``task`` like Ctrl-C does (clean, safe stop)."""
    loop = asyncio.get_running_loop()
    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGTERM, task.cancel)


async def serve_plant(scenario: Scenario, bus: Any, settings: BusSettings, mode: str,
                      options: RobotOptions | None = None, codec: dbc.Codec | None = None,
                      plant_log: Recorder | None = None,
                      trace: TraceWriter | None = None,
                      on_ready: Callable[[], None] | None = None,
                      setup: Callable[[RobotNode], None] | None = None) -> None:
    """The emulated robot alone on an open bus until cancelled (Ctrl-C, SIGTERM).

    ``on_ready`` is called once the robot is built (its nodes' object dictionaries
    loaded) and about to boot.
    """
    codec = codec or dbc.default_codec()
    clock = None
    if mode == "realtime":
        t0 = time.monotonic()
        clock = lambda: time.monotonic() - t0  # noqa: E731
    robot = EmulatedRobot(scenario, options, clock=clock, codec=codec,
                          record=plant_log.add if plant_log is not None else None)
    port = make_port(bus, codec, settings, mode, scenario.control.Ts, trace)
    port.poll_interval = 0.0002  # alone in its process: poll, do not spin
    node = RobotNode(robot, port)
    if setup is not None:  # e.g. a fault layer (bench.faults)
        setup(node)
    install_stop_signals(asyncio.current_task())  # type: ignore[arg-type]
    if on_ready is not None:
        on_ready()
    with contextlib.ExitStack() as stack:
        if mode == "realtime":  # its clock-driven duties as a real-time thread, if permitted
            stack.enter_context(realtime_thread())
        try:
            await node.run()
        finally:
            port.detach()


async def serve_controller(scenario: Scenario, letter: str, bus: Any, settings: BusSettings,
                           mode: str, trace: TraceWriter | None,
                           control_log: Recorder, estimator: Estimator | None = None,
                           codec: dbc.Codec | None = None,
                           progress: Callable[[int, int], None] | None = None,
                           node_config: dict[str, Any] | None = None,
                           box: dict[str, Any] | None = None,
                           setup: Callable[[ControllerNode], None] | None = None) -> Outcome:
    """The controller alone on an open bus (the robot, or an emulated plant elsewhere).

    ``node_config``: NodeConfig fields (e.g. ``{"configure": False}``); ``box`` receives
    the node and its port (for the statistics after Ctrl-C).
    """
    codec = codec or dbc.default_codec()
    port = make_port(bus, codec, settings, mode, scenario.control.Ts, trace)
    port.poll_interval = 0.0002
    node = make_controller(scenario, letter, port, mode, estimator, control_log.add,
                           progress, node_config)
    if box is not None:
        box["node"], box["port"] = node, port
    if setup is not None:  # e.g. a fault layer (bench.faults)
        setup(node)
    install_stop_signals(asyncio.current_task())  # type: ignore[arg-type]
    try:
        return await node.run()
    finally:
        port.detach()
