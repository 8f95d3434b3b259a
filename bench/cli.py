"""skidbench: emulate a skid-steered robot on CAN and compare wheel controllers A-D."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from skidbench.bench.campaign import cli as campaign_cli
from skidbench.bench.estimator_choice import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from skidbench.bench.outputs import out_dir, write_json, write_text
from skidbench.bench.plant.plant import Plant
from skidbench.bench.scenario import Scenario, ScenarioError, load_scenario, parameter_table
from skidbench.bench.sensors import make_sensors
from skidbench.bench.table import format_csv, format_markdown, format_text
from skidbench.bench.timeseries import PLANT_COLUMNS, Recorder, plant_row

CONTROLLERS = ("A", "B", "C", "D")
DEBUG_ENV = "SKIDBENCH_DEBUG"
DEFAULT_TRACE = "trace.log"


class UsageError(Exception):
    """Bad input from the user: one line, exit code 2."""


# --------------------------------------------------------------------------- helpers
def _scenario(args: argparse.Namespace, manoeuvre: bool = False) -> Scenario:
    """The scenario of --scenario/--set; ``manoeuvre``: also check its motion is feasible
    and the run within the bench's bound (run length, memory)."""
    sc = load_scenario(args.scenario, args.set or [])
    if getattr(args, "fault", None):
        sc = _with_cli_faults(sc, args.fault)
    if manoeuvre:
        from skidbench.bench.simulate import run_steps
        from skidbench.controllers.trajectory import desired_trajectory

        # TrajectoryError, ScenarioError: bad input, before anything runs
        run_steps(desired_trajectory(sc.motion.spec), sc.control.Ts)
    return sc


def _with_cli_faults(sc: Scenario, options: list[str]) -> Scenario:
    """The scenario with the --fault options after its own [[faults]]."""
    import dataclasses

    from skidbench.bench.faults.spec import FaultError, parse_option

    try:
        specs = tuple(parse_option(text) for text in options)
    except FaultError as exc:
        raise UsageError(str(exc)) from None
    return dataclasses.replace(sc, faults=(*sc.faults, *specs))


def _check_faults(sc: Scenario, codec: Any, bitrate: int | None = None) -> None:
    """Every fault's target against the DBC and its parameters (an injecting fault within
    what the wire carries at ``bitrate``), before --out is touched."""
    from skidbench.bench.faults.inject import check_faults
    from skidbench.bench.faults.spec import FaultError

    try:
        check_faults(sc.faults, sc, codec, bitrate)
    except FaultError as exc:
        raise UsageError(str(exc)) from None


def _fault_run(sc: Scenario, codec: Any, side: str, bitrate: int | None = None
               ) -> tuple[Scenario, Any]:
    """(scenario with its GNSS faults, FaultRun or None) for one node alone on the bus."""
    if not sc.faults:
        return sc, None
    from skidbench.bench.faults.inject import FaultRun, scenario_with_faults

    _check_faults(sc, codec, bitrate)
    sc = scenario_with_faults(sc, sc.faults)
    fr = FaultRun(sc.faults, sc, codec, bitrate)
    other = fr.sides() - {side}
    if other:
        where = "skidbench plant" if side == "controller" else "skidbench controller"
        raise UsageError(f"a fault acts on the {other.pop()}'s side, not on this node's: give "
                         f"it to {where} (or use skidbench run)")
    return sc, fr


def _fault_lines(fr: Any) -> list[str]:
    return [f"fault {r['label']}: onset {r['onset']}, "
            f"{r.get('frames_affected', r.get('samples_affected'))} affected"
            for r in fr.records()]


def _add_fault_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fault", action="append", metavar="KIND:KEY=VALUE,...",
                   help="inject a fault, e.g. --fault loss:rate=0.1,start=0.5,ids=0x181-0x184 "
                        "(repeatable; kinds and keys: docs/FAULTS.md)")


def _out(path: str | Path) -> Path:
    """The output directory, created (a path that cannot be one is bad input)."""
    try:
        return out_dir(path)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _progress(quiet: bool, label: str):
    if quiet or not sys.stderr.isatty():
        return None

    def show(t: float, t_end: float) -> None:
        frac = min(t / t_end, 1.0) if t_end > 0 else 1.0
        bar = "#" * int(frac * 30)
        sys.stderr.write(f"\r{label} [{bar:<30}] {frac * 100:5.1f} %")
        sys.stderr.flush()
        if frac >= 1.0:
            sys.stderr.write("\n")

    return show


def _say(args: argparse.Namespace, text: str) -> None:
    """A line on stderr unless --quiet."""
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)


def _check_controller(letter: str) -> str:
    key = letter.strip().upper()
    if key not in CONTROLLERS:
        raise UsageError(f"unknown controller {letter!r} (choose A, B, C or D)")
    return key


def _codec(args: argparse.Namespace):
    """The DBC codec: the packaged granite.dbc or --dbc FILE."""
    from skidbench import dbc

    path = getattr(args, "dbc", None)
    if not path:
        return dbc.default_codec()
    db = dbc.load_database(path)
    dbc.check_database(db, path)
    return dbc.Codec(db)


def _bitrate(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer bit/s, e.g. 500000, "
                                         f"got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0 bit/s, got {value}")
    return value


def _bus_settings(args: argparse.Namespace):
    """The bus from the options, then python-can's configuration, then the default."""
    from skidbench.canbus.interfaces import resolve

    return resolve(args.interface, args.channel, args.bitrate, args.can_config,
                   default=args.default_interface)


def _alone_on_the_bus(settings: Any, node: str) -> Any:
    """``plant`` and ``controller`` talk to another process: not over an in-process bus."""
    if settings.in_process:
        raise UsageError(f"the {node} alone on {settings.interface} is out of reach of any other "
                         "process: use --interface skidbench-unix (local), udp_multicast, "
                         "socketcan, pcan, kvaser, slcan, ... (or run/compare for both nodes "
                         "in one process)")
    return settings


def _bus_label(settings: Any, mode: str) -> str:
    from skidbench.canbus.interfaces import FAST_INTERFACE

    fast = " (in-process)" if (
        settings.interface == FAST_INTERFACE) else ""
    return f"{settings.describe()}{fast}, {mode}"


def _check_trace_name(path: str) -> str:
    """A trace file name whose format python-can writes (checked before anything runs)."""
    from skidbench.canbus.trace import trace_format

    trace_format(path)
    return path


def _trace_path(trace: str, out: str | None) -> Path:
    """Where ``--trace`` writes: a bare file name (``t.blf``) inside ``--out`` when it is
    given; a path with a directory part (``./t.blf``, ``runs/t.blf``, absolute) as written."""
    if out is not None and Path(trace).name == trace:
        return Path(out) / trace
    return Path(trace)


def _inside(path: Path, directory: str | None) -> bool:
    """True if ``path`` is ``directory`` or below it (neither need exist yet)."""
    if directory is None:
        return False
    return path.resolve().is_relative_to(Path(directory).resolve())


def _check_trace_path(path: str | Path, out: str | None = None) -> Path:
    """A trace file a node can write: a format python-can writes and reads, in a writable
    directory (or one made with ``--out``: the trace's directory is ``out`` or below it)."""
    _check_trace_name(str(path))
    parent = Path(path).parent
    if _inside(parent, out):
        return Path(path)
    if not parent.is_dir():
        raise UsageError(f"--trace {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"--trace {path}: directory {parent} is not writable")
    return Path(path)


def _reject_bus_options_for_direct(args: argparse.Namespace) -> None:
    """--direct runs without a bus: bus options would do nothing."""
    given = [opt for opt, value in (("--interface", args.interface), ("--channel", args.channel),
                                    ("--bitrate", args.bitrate), ("--can-config", args.can_config),
                                    ("--trace", getattr(args, "trace", None)),
                                    ("--dbc", args.dbc))
             if value is not None]
    if args.mode != "lockstep":
        given.append("--mode")
    if getattr(args, "no_configure", False):
        given.append("--no-configure")
    if getattr(args, "trace_channel", "can0") != "can0":
        given.append("--trace-channel")
    if given:
        raise UsageError(f"--direct runs without a bus: {', '.join(given)} would do nothing")


# ------------------------------------------------------------------- option groups
def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: shipped)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set ground.mu_s=0.5 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress on the terminal")


def _add_dbc_arg(p: Any) -> None:
    p.add_argument("--dbc", metavar="FILE", help="bus definition (default: packaged granite.dbc)")


def _add_bus_args(p: argparse.ArgumentParser, mode_default: str = "lockstep",
                  default_interface: str = "virtual", alone: bool = False) -> None:
    """The bus options; ``alone``: a node without its peer in this process (plant, controller)."""
    fallback = "--interface is needed" if alone else default_interface
    g = p.add_argument_group(
        "bus", "any python-can interface; what is not given comes from python-can's "
               "configuration (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, ~/.canrc, "
               f"~/can.conf, /etc/can.conf); with nothing configured: {fallback}")
    if alone:
        names = ("skidbench-unix (this host, this user only), udp_multicast, socketcan, pcan, "
                 "kvaser, slcan, gs_usb, vector, ...")
        default = "configured (not virtual or skidbench: they only exist in one process)"
    else:
        names = ("virtual, skidbench (in-process, fast), skidbench-unix, udp_multicast, "
                 "socketcan, pcan, kvaser, slcan, gs_usb, ...")
        default = f"configured, else {default_interface}"
    # the short forms are python-can's own (can.logger, can.player, can.viewer)
    g.add_argument("-i", "--interface", "--bus", dest="interface", metavar="NAME",
                   help=f"python-can interface: {names} (default: {default})")
    g.add_argument("-c", "--channel", metavar="NAME",
                   help="channel, e.g. can0, PCAN_USBBUS1, 0, /dev/ttyACM0 "
                        "(default: configured, else the interface's own)")
    g.add_argument("-b", "--bitrate", type=_bitrate, metavar="BPS",
                   help="bit rate given to the interface and used for wire times and bus "
                        "load (default: configured, else the DBC's 1000000)")
    g.add_argument("--can-config", metavar="FILE",
                   help="python-can config file (e.g. can.ini, section [default]) read "
                        "instead of the default locations")
    g.add_argument("--mode", default=mode_default, choices=("lockstep", "realtime"),
                   help=f"time model (default {mode_default})")
    _add_dbc_arg(g)
    p.set_defaults(default_interface=default_interface)


def _add_estimator_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATORS,
                   help="platform velocity for slip compensation: EKF from IMU/GNSS/encoders "
                        "(default) or the ideal (true) velocity")


TRACE_FORMATS_HELP = (".log (candump -L), .asc, .blf, .csv, .trc, .db, .mf4 (needs "
                      "python-can[mf4]); text ones also .gz (every one replayable)")


def _add_trace_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--trace", metavar="FILE",
                   help=f"{what}; the extension picks the format: {TRACE_FORMATS_HELP}")
    p.add_argument("--trace-channel", default="can0", metavar="NAME",
                   help="channel name in a .log trace (default can0)")


def _add_configure_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-configure", action="store_true",
                   help="do not configure the drives over SDO before NMT start (identity, "
                        "PDO mapping against the DBC, heartbeat consumer time, RPDO "
                        "timeout): for drives configured elsewhere")


def _node_config(args: argparse.Namespace) -> dict[str, Any]:
    """NodeConfig fields the command line sets."""
    return {"configure": not getattr(args, "no_configure", False)}


def _canopen_summary(outcome: Any) -> dict[str, Any]:
    """What the start-up configuration did, for metrics.json."""
    return {"configured": outcome.configured,
            "drives": {str(n): ident.as_dict() for n, ident in outcome.identities.items()}}


def _add_direct_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--direct", action="store_true",
                   help="direct loop: plant and controller stepped together, no bus")


# ---------------------------------------------------------------------------- runs
def _status(outcome: Any, timing: dict[str, Any] | None) -> dict[str, Any]:
    """What metrics.json says about how a bus run went: complete, reason, degraded, notes."""
    return {"complete": outcome.complete, "reason": outcome.reason,
            "degraded": bool(timing and timing.get("degraded")), "notes": list(outcome.notes),
            "outcome": {"exit_code": outcome.exit_code, "reason": outcome.reason,
                        "cycles": outcome.cycles}}


def _tell(letter: str, metrics: dict[str, Any]) -> None:
    """The notes, the degraded warning and why a run stopped: one line each, on stderr."""
    from skidbench.bench.can_run import degraded_warning

    for note in metrics.get("notes", []):
        print(f"skidbench: note: controller {letter}: {note}", file=sys.stderr)
    warning = degraded_warning(metrics.get("timing") or {})
    if warning:
        print(f"skidbench: warning: controller {letter}: {warning}", file=sys.stderr)
    if not metrics.get("complete", True):
        print(f"skidbench: controller {letter} stopped: {metrics['reason']}", file=sys.stderr)


def _print_indexes(letter: str, metrics: dict[str, Any], planned: float) -> None:
    """The index table of a complete run; a partial run says so instead."""
    if "e_p_max" not in metrics:
        return
    if metrics.get("complete", True):
        print(format_text({letter: metrics}))
        return
    print(f"partial run: controller {letter} stopped after {metrics['T']:.2f} s of "
          f"{planned:.2f} s ({metrics['reason']}); its indexes cover only that part and are "
          "in metrics.json (\"complete\": false), not shown as a result")


def _bus_run(args: argparse.Namespace, sc: Scenario, letter: str, out: Path, settings: Any,
             codec: Any, trace: Path):
    """One controller over the bus in this process; returns (metrics, BusRun)."""
    from skidbench.bench.faults.run import run_with_faults

    show = _progress(args.quiet, f"controller {letter}")
    progress = None
    if show is not None:
        def progress(k: int, n: int) -> None:
            if k % 100 == 0:
                show(k * sc.control.Ts, n * sc.control.Ts)
    started = _now()
    res, _ = run_with_faults(sc, letter, interface=settings, mode=args.mode, trace_path=trace,
                             trace_channel=args.trace_channel, progress=progress, codec=codec,
                             estimator=make_estimator(sc, args.estimator),
                             node_config=_node_config(args))
    if show is not None and res.outcome.complete:
        show(1.0, 1.0)
    elif show is not None:
        sys.stderr.write("\n")
    res.timeseries.write_csv(out / "timeseries.csv")
    metrics = {**res.metrics, **_status(res.outcome, res.metrics.get("timing")),
               "controller": letter, "started": started, "wall_time_s": res.wall_time,
               "mode": args.mode, "bus_interface": settings.interface,
               "bus_channel": str(settings.channel), "trace": str(trace),
               "canopen": _canopen_summary(res.outcome),
               "bus_stats": res.bus_stats}
    write_json(out / "metrics.json", metrics)
    return metrics, res


def _now() -> str:
    import datetime

    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _direct_run(args: argparse.Namespace, sc: Scenario, letter: str, out: Path):
    from skidbench.bench.simulate import run_direct

    sensors = make_sensors(sc) if args.estimator == "ekf" else None
    started = _now()
    res = run_direct(sc, letter, progress=_progress(args.quiet, f"controller {letter}"),
                     estimator=make_estimator(sc, args.estimator), sensors=sensors)
    res.recorder.write_csv(out / "timeseries.csv")
    metrics = {**res.metrics, "complete": True, "reason": "finished", "controller": letter,
               "started": started, "wall_time_s": res.wall_time, "mode": "direct"}
    write_json(out / "metrics.json", metrics)
    write_json(out / "summary.json", {"params": sc.to_dict(), "energy": res.energy_ledger})
    return metrics, res.recorder.arrays()


def _one(args: argparse.Namespace, sc: Scenario, letter: str, out: Path, bus: tuple | None
         ) -> tuple[dict, int, dict]:
    """Run one controller (bus or direct); metrics, exit code, timeseries columns.

    ``bus``: (settings, codec, trace path) of a bus run, None for the direct loop.
    """
    if bus is None:
        metrics, cols = _direct_run(args, sc, letter, out)
        return metrics, 0, cols
    metrics, res = _bus_run(args, sc, letter, out, *bus)
    _tell(letter, metrics)
    return metrics, res.outcome.exit_code, res.timeseries.arrays()


def _one_here(args: argparse.Namespace, sc: Scenario, letter: str, out: Path,
              bus: tuple | None) -> tuple[dict, int, dict]:
    """:func:`_one`, then the earlier run's files it did not rewrite removed from ``out``
    (a result directory holds one run's files: no old trace beside a direct run's)."""
    from skidbench.bench.outputs import earlier_run_files, remove_stale

    earlier = earlier_run_files(out)
    result = _one(args, sc, letter, out, bus)
    written = [out / "metrics.json", out / "timeseries.csv"]
    if bus is None:
        written.append(out / "summary.json")
    else:
        written.append(bus[2])
    remove_stale(earlier, written)
    return result


def _prepare_bus(args: argparse.Namespace) -> tuple[Any, Any] | None:
    """(bus settings, codec) for a bus run, None with --direct; all checked before running."""
    if getattr(args, "direct", False):
        _reject_bus_options_for_direct(args)
        if getattr(args, "fault", None):
            raise UsageError("--fault acts on a bus run: drop --direct")
        return None
    return _bus_settings(args), _codec(args)


# ------------------------------------------------------------------------ commands
def _planned_seconds(sc: Scenario) -> float:
    from skidbench.bench.simulate import run_steps
    from skidbench.controllers.trajectory import desired_trajectory

    return run_steps(desired_trajectory(sc.motion.spec), sc.control.Ts) * sc.control.Ts


def cmd_run(args: argparse.Namespace) -> int:
    sc = _scenario(args, manoeuvre=True)
    letter = _check_controller(args.controller)
    bus = _prepare_bus(args)
    if bus is None and sc.faults:
        raise UsageError("the scenario's [[faults]] act on a bus run: drop --direct")
    if sc.faults:
        _check_faults(sc, bus[1], bus[0].bitrate)
    chosen = (_check_trace_path(_trace_path(args.trace, args.out), args.out)
              if bus and args.trace else None)
    out = _out(args.out)
    if bus is not None:
        trace = chosen if chosen is not None else out / DEFAULT_TRACE
        _out(trace.parent)  # a directory below --out is made with it
        bus = (*bus, trace)
    metrics, code, _ = _one_here(args, sc, letter, out, bus)
    _print_indexes(letter, metrics, _planned_seconds(sc))
    print(f"wrote {out / 'metrics.json'}, {out / 'timeseries.csv'}"
          + ("" if bus is None else f", {bus[2]} (bus: {_bus_label(bus[0], args.mode)})"))
    return code


REPORT_FILES = ("report.md", "report.html")
"""What a comparison writes only when it ran every controller it could."""


def cmd_compare(args: argparse.Namespace) -> int:
    sc = _scenario(args, manoeuvre=True)
    bus = _prepare_bus(args)
    if bus is None and sc.faults:
        raise UsageError("the scenario's [[faults]] act on a bus run: drop --direct")
    if sc.faults:
        _check_faults(sc, bus[1], bus[0].bitrate)
    trace_name = DEFAULT_TRACE
    if args.trace is not None:
        if Path(args.trace).name != args.trace:
            raise UsageError(f"--trace {args.trace!r}: compare writes one trace per controller, "
                             "give a file name (e.g. --trace trace.blf gives DIR/A/trace.blf)")
        trace_name = _check_trace_name(args.trace)
    out = _out(args.out)
    loop = "direct" if bus is None else _bus_label(bus[0], args.mode)
    results, runs, walls, loads = {}, {}, {}, {}
    status: dict[str, str] = {}
    worst = 0
    for letter in CONTROLLERS:
        sub = _out(out / letter)
        one_bus = None if bus is None else (*bus, sub / trace_name)
        metrics, code, cols = _one_here(args, sc, letter, sub, one_bus)
        worst = max(worst, code)
        if code == 130:  # Ctrl-C: stop the comparison, keep what was written
            status[letter] = "interrupted"
            break
        if code != 0 or "e_p_max" not in metrics:
            status[letter] = f"stopped: {metrics.get('reason', 'no indexes')}"
            continue
        status[letter] = "complete"
        results[letter] = {k: v for k, v in metrics.items()
                           if k not in ("bus_stats", "outcome", "canopen")}
        runs[letter] = cols
        walls[letter] = metrics["wall_time_s"]
        if "bus_stats" in metrics:
            loads[letter] = metrics["bus_stats"].get("bus_load")
        _say(args, f"controller {letter}: {metrics['wall_time_s']:.2f} s wall, "
                   f"{metrics['T'] / metrics['wall_time_s']:.1f}x real time ({loop})")
    complete = all(status.get(c) == "complete" for c in CONTROLLERS)
    reason = "; ".join(f"{c} {status.get(c, 'not run')}" for c in CONTROLLERS
                       if status.get(c) != "complete")
    doc: dict[str, Any] = dict(results)
    if not complete:
        doc.update({"complete": False, "reason": reason})
    write_json(out / "metrics.json", doc)
    write_json(out / "summary.json", {"params": sc.to_dict(), "loop": loop,
                                      "complete": complete, "controllers": status})
    write_text(out / "table.md", format_markdown(results))
    write_text(out / "table.csv", format_csv(results))
    interrupted = "interrupted" in status.values()
    if interrupted or not results:
        for name in REPORT_FILES:  # an earlier run's report would contradict metrics.json
            with contextlib.suppress(FileNotFoundError):
                (out / name).unlink()
        print(f"partial comparison ({reason}): wrote {out / 'metrics.json'} "
              f"(\"complete\": false), {out / 'summary.json'}, {out / 'table.csv'}; no report")
        if interrupted:
            print("skidbench: interrupted", file=sys.stderr)
        return worst
    from skidbench.bench.report import write_report
    from skidbench.controllers.trajectory import desired_trajectory

    meta = {"params": sc.to_dict(), "loop": loop,
            "wall time per controller (s)": {k: round(v, 2) for k, v in walls.items()},
            "simulated / wall time": {k: round(results[k]["T"] / v, 1)
                                      for k, v in walls.items()}}
    if loads:
        meta["measured bus load"] = {k: f"{v * 100:.1f} %" for k, v in loads.items() if v}
    if not complete:
        meta["incomplete"] = reason
    write_report(out, results, runs, desired_trajectory(sc.motion.spec).phases(), meta)
    print("Quality indexes (the paper's Table 5)"
          + ("" if complete else f", without {reason}"))
    print(format_text(results))
    print(f"wrote {out / 'metrics.json'}, {out / 'report.md'}, {out / 'report.html'}, "
          f"{out / 'table.csv'} ({loop})")
    return worst


def cmd_plant(args: argparse.Namespace) -> int:
    import asyncio

    from skidbench.bench.can_run import open_trace, serve_plant
    from skidbench.canbus.interfaces import open_bus

    sc = _scenario(args)
    codec = _codec(args)
    settings = _alone_on_the_bus(_bus_settings(args), "emulated robot")
    sc, faults = _fault_run(sc, codec, "robot", settings.bitrate)
    if args.trace is not None:
        _check_trace_path(args.trace)
    bus = open_bus(settings)  # BusError: one line, before any trace file is made
    trace = open_trace(args.trace, args.trace_channel, args.mode)

    def ready() -> None:
        print(f"emulated robot on {_bus_label(settings, args.mode)}; Ctrl-C or SIGTERM stops "
              "it", file=sys.stderr)

    try:
        with contextlib.suppress(KeyboardInterrupt, asyncio.CancelledError):
            asyncio.run(serve_plant(sc, bus, settings, args.mode, codec=codec, trace=trace,
                                    on_ready=ready,
                                    setup=faults.setup_robot if faults else None))
    finally:
        if trace is not None:  # a failure never replaces an earlier complete trace
            trace.close(commit=sys.exc_info()[0] is None)
        bus.shutdown()
    print("emulated robot stopped" + (f"; wrote {args.trace}" if trace else ""),
          file=sys.stderr)
    for line in _fault_lines(faults) if faults else []:
        print(line, file=sys.stderr)
    return 0


def cmd_controller(args: argparse.Namespace) -> int:
    import asyncio

    from skidbench.bench.can_run import (
        bus_metrics,
        open_trace,
        port_summary,
        serve_controller,
        timing_summary,
    )
    from skidbench.bench.estimator_scoring import estimator_metrics
    from skidbench.canbus.interfaces import open_bus
    from skidbench.controllers.node import CONTROL_LOG_COLUMNS, Outcome

    sc = _scenario(args, manoeuvre=True)
    letter = _check_controller(args.controller)
    codec = _codec(args)
    settings = _alone_on_the_bus(_bus_settings(args), "controller")
    sc, faults = _fault_run(sc, codec, "controller", settings.bitrate)
    if args.reset_world and "BENCH_RESET" not in {m.name for m in codec.db.messages}:
        raise UsageError("--reset-world needs the bench-only frame BENCH_RESET in the DBC "
                         "(the packaged granite.dbc has it)")
    chosen = (_check_trace_path(_trace_path(args.trace, args.out), args.out)
              if args.trace is not None else None)
    estimator = make_estimator(sc, args.estimator)
    out = _out(args.out) if args.out else None
    path = chosen if chosen is not None else (out / DEFAULT_TRACE if out else None)
    if path is not None:
        _out(path.parent)  # a directory below --out is made with it
    from skidbench.bench.outputs import earlier_run_files

    earlier = earlier_run_files(out) if out is not None else set()
    bus = open_bus(settings)  # BusError: one line, before any trace file is made
    trace = open_trace(path, args.trace_channel, args.mode)
    log = Recorder(CONTROL_LOG_COLUMNS)
    box: dict[str, Any] = {}
    started = _now()
    try:
        outcome = asyncio.run(serve_controller(
            sc, letter, bus, settings, args.mode, trace, log, codec=codec,
            estimator=estimator, box=box,
            node_config={**_node_config(args), "reset_world": args.reset_world},
            setup=faults.setup_controller if faults else None))
    except (KeyboardInterrupt, asyncio.CancelledError):
        node = box.get("node")
        outcome = node.outcome if node is not None else Outcome()
        outcome.exit_code = 130
        outcome.reason = "interrupted (Ctrl-C or SIGTERM); drives stopped safely"
    finally:
        if trace is not None:  # a failure never replaces an earlier complete trace
            trace.close(commit=sys.exc_info()[0] is None)
        bus.shutdown()
    Ts = sc.control.Ts
    node = box.get("node")
    timing = timing_summary(outcome, Ts)
    metrics: dict[str, Any] = bus_metrics(log) if len(log) > 1 else {}
    if metrics:
        a = log.arrays()
        metrics["estimator"] = estimator_metrics(
            {"vx_hat": a["vx_hat"], "Omega_hat": a["Omega_hat"], "vx": a["vx_ref"],
             "Omega": a["Omega_ref"], "nees3": a["nees3"], "vy_hat": a["vy_hat"],
             "vy": a["vy_ref"], "vx_hat_sd": a["vx_hat_sd"], "vy_hat_sd": a["vy_hat_sd"],
             "Omega_hat_sd": a["Omega_hat_sd"]}, sc.robot.geometry.wheel_y)
    metrics["timing"] = timing
    metrics.update(_status(outcome, timing))
    metrics.update({"controller": letter, "started": started, "mode": args.mode,
                    "bus_interface": settings.interface, "bus_channel": str(settings.channel),
                    "trace": str(path) if path else None,
                    "canopen": _canopen_summary(outcome),
                    "bus_stats": (port_summary(box["port"], node.sync_index * Ts)
                                  if node is not None else {})})
    if faults is not None:
        metrics["faults"] = faults.records()
    if out is not None:
        log.write_csv(out / "timeseries.csv")
        write_json(out / "metrics.json", metrics)
        from skidbench.bench.outputs import remove_stale

        remove_stale(earlier, [out / "timeseries.csv", out / "metrics.json", path])
    _tell(letter, metrics)
    if outcome.exit_code == 130:
        print("skidbench: interrupted; drives stopped safely", file=sys.stderr)
    _print_indexes(letter, metrics, _planned_seconds(sc))
    print(f"controller {letter} on {_bus_label(settings, args.mode)}: {outcome.reason} after "
          f"{outcome.cycles} cycles", file=sys.stderr)
    return outcome.exit_code


def _voltages(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--voltage {text!r}: expected four numbers, e.g. 12,12,12,12") from None
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--voltage {text!r}: expected four finite numbers U1,U2,U3,U4")
    return values


def cmd_openloop(args: argparse.Namespace) -> int:
    from skidbench.bench.simulate import check_run_length

    sc = _scenario(args)
    u = _voltages(args.voltage)
    supply = sc.drives.U_max
    over = [v for v in u if abs(v) > supply]
    if over:
        raise UsageError(f"--voltage {args.voltage}: {over[0]:g} V is beyond the supply "
                         f"drives.U_max = {supply:g} V (the drives saturate to it)")
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise UsageError(f"--duration must be a finite number > 0, got {args.duration}")
    Ts = sc.control.Ts
    n = int(math.ceil(args.duration / Ts - 1e-9))
    check_run_length(n, args.duration, f"--duration {args.duration:g}")
    out = _out(args.out)
    plant = Plant(sc)
    rec = Recorder(PLANT_COLUMNS)
    show = _progress(args.quiet, "openloop")
    rec.add(plant_row(plant.snapshot()))
    for k in range(n):
        plant.step(u, Ts)
        rec.add(plant_row(plant.snapshot()))
        if show and k % 200 == 0:
            show(k * Ts, n * Ts)
    rec.write_csv(out / "timeseries.csv")
    ledger = plant.energy_ledger()
    write_json(out / "summary.json", {
        "params": sc.to_dict(), "voltage_command": u,
        "voltage_applied": "timeseries.csv u1..u4: after the supply and current limits",
        "voltage_applied_final": list(plant.snapshot().u), "duration": n * Ts,
        "energy": ledger})
    s = plant.snapshot()
    print(f"t = {s.t:.3f} s  X = {s.X:.4f} m  Y = {s.Y:.4f} m  psi = {math.degrees(s.psi):.2f} deg"
          f"  vx = {s.vx:.4f} m/s  Omega = {s.Omega:.4f} rad/s")
    print("wheel speeds (rad/s): " + ", ".join(f"{w:.3f}" for w in s.omega))
    print("currents (A): " + ", ".join(f"{i:.3f}" for i in s.current))
    print("applied voltages (V): " + ", ".join(f"{v:.3f}" for v in s.u)
          + f" (commanded {', '.join(f'{v:g}' for v in u)}; supply and current limits)")
    rel = ledger["residual"] / ledger["electric_in"] if ledger["electric_in"] else 0.0
    print(f"energy in {ledger['electric_in']:.2f} J, ledger residual {ledger['residual']:.4f} J "
          f"({rel * 100:.3f} %)")
    print(f"wrote {out / 'timeseries.csv'} and {out / 'summary.json'}")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    text = parameter_table()
    if args.out:
        write_text(args.out, "# Parameters\n\nGenerated by `skidbench params`.\n\n" + text)
    else:
        print(text, end="")
    return 0


def cmd_busload(args: argparse.Namespace) -> int:
    """Bus load of the DBC's frames at ``--rate`` Hz: warn above 50 %, fail above 100 %."""
    from skidbench.canbus.busload import compute_busload, format_table

    try:
        rate = float(args.rate)
    except ValueError:
        raise UsageError(f"--rate {args.rate!r}: expected a number of Hz, e.g. 200") from None
    try:
        bitrate = int(args.bitrate) if args.bitrate is not None else None
    except ValueError:
        raise UsageError(f"--bitrate {args.bitrate!r}: expected an integer bit/s, "
                         "e.g. 500000") from None
    if not (math.isfinite(rate) and rate > 0):
        raise UsageError(f"--rate must be a finite number > 0 Hz, got {args.rate}")
    if bitrate is not None and bitrate <= 0:
        raise UsageError(f"--bitrate must be > 0 bit/s, got {args.bitrate}")
    result = compute_busload(_codec(args).db, bitrate=bitrate, control_rate=rate)
    print(format_table(result))
    load = result.load * 100
    if load > 100:
        print(f"skidbench: error: bus overloaded: {load:.1f} % at {rate:g} Hz", file=sys.stderr)
    elif load > 50:
        print(f"warning: bus load {load:.1f} % at {rate:g} Hz is above 50 %", file=sys.stderr)
    print(f"bus load: {load:.1f} % of {result.bitrate} bit/s")
    return 1 if load > 100 else 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Recompute the indexes from a trace in any format python-can reads."""
    from skidbench.bench.replay import replay_trace, write_replay

    trace = Path(args.trace)
    if not trace.is_file():
        raise UsageError(f"trace file not found: {trace}" if not trace.exists()
                         else f"trace {trace} is not a file")
    sc = _scenario(args)
    codec = _codec(args)
    metrics, series = replay_trace(trace, sc, codec=codec)
    info = metrics["replay"]
    skipped = ", ".join(f"{n} {r}" for r, n in info["skipped_reasons"].items())
    if info["frames"] == 0:
        raise UsageError(f"{trace}: no frame of this bus in {info['lines']} "
                         f"{info['unit']}(s)" + (f" (skipped: {skipped})" if skipped else ""))
    if info["cycles"] == 0:
        raise UsageError(f"{trace}: {info['frames']} frames but no control cycle (needs SYNC "
                         "frames and at least two cycles with the controller's frames)")
    out = _out(args.out)
    from skidbench.bench.outputs import earlier_run_files, remove_stale

    earlier = earlier_run_files(out)
    write_replay(out, metrics, series)
    remove_stale(earlier, [out / "metrics.json", out / "timeseries.csv", trace])
    complete = metrics["complete"]
    if complete or args.accept_partial:
        print(format_text({"replay": metrics}))
    else:
        print(f"partial replay: the trace does not give the run's indexes honestly; what it "
              f"gives ({metrics['T']:.2f} s) is in metrics.json (\"complete\": false), not "
              "shown as a result (--accept-partial shows it and exits 0)")
    print(f"{info['frames']} frames, {info['cycles']} control cycles; "
          f"skipped {info['skipped_lines']} {info['unit']}(s)"
          + (f" ({skipped})" if skipped else ""))
    if info["unknown_ids"]:
        print("unknown IDs: " + ", ".join(f"{k} x{v}" for k, v in info["unknown_ids"].items()))
    if info["missing"]:
        print("frame types never seen: " + ", ".join(info["missing"]))
    if not args.quiet:
        for note in info["notes"]:
            print(f"note: {note}")
    print(f"wrote {out / 'metrics.json'}, {out / 'timeseries.csv'}")
    for reason in metrics["reasons"]:
        print(f"skidbench: replay incomplete: {reason}", file=sys.stderr)
    return 0 if complete or args.accept_partial else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    from skidbench.bench import sweep as sw
    from skidbench.bench.campaign.cli import sigterm_as_interrupt
    from skidbench.bench.campaign.progress import Progress

    plan = sw.plan(args.param, args.values, args.controllers.upper(), args.scenario,
                   args.set or [])
    sw.check_size(plan)
    bus = _prepare_bus(args)
    out = _out(args.out)
    loop = "direct loop" if bus is None else f"bus: {_bus_label(bus[0], args.mode)}"
    definition = {"scenario": args.scenario, "set": list(args.set or []),
                  "estimator": args.estimator, "loop": loop}
    done = sw.resume(plan, out, definition) if args.resume else 0

    def runner(sc: Scenario, letter: str) -> dict:
        if bus is None:
            from skidbench.bench.simulate import run_direct

            sensors = make_sensors(sc) if args.estimator == "ekf" else None
            return run_direct(sc, letter, estimator=make_estimator(sc, args.estimator),
                              sensors=sensors).metrics
        from skidbench.bench.can_run import run_on_bus

        settings, codec = bus
        res = run_on_bus(sc, letter, interface=settings, mode=args.mode, codec=codec,
                         estimator=make_estimator(sc, args.estimator))
        if res.outcome.exit_code == 130:
            raise KeyboardInterrupt
        if res.outcome.exit_code != 0:
            return {"error": res.outcome.reason}
        return res.metrics

    total = len(plan.values) * len(plan.controllers)
    bar = Progress(total, done, quiet=args.quiet, label=f"sweep {args.param}")

    def progress(finished: int, planned: int) -> None:
        sw.write_state(plan, out, definition)  # a crash or a signal loses no finished run
        bar.update(1)

    try:
        with sigterm_as_interrupt():
            sw.run(plan, runner, progress)
    except KeyboardInterrupt:
        bar.close()
        sw.write_state(plan, out, definition)
        sw.write_csv(plan, out)
        print(f"skidbench: interrupted: {len(plan.results)} of {total} runs are in "
              f"{out / 'sweep.json'} (\"complete\": false) and {out / 'sweep.csv'}; resume "
              "with the same command and --resume", file=sys.stderr)
        return 130
    bar.close()
    paths = sw.write(plan, out, loop, definition)
    print(sw.format_summary(plan))
    failed = [f"{plan.label(i)}/{c}: {m['error']}" for (i, c), m in plan.results.items()
              if "error" in m]
    for line in failed:
        print(f"skidbench: run failed: {line}", file=sys.stderr)
    print(f"wrote {paths['csv']}, {paths['json']}, {paths['png']} ({loop})")
    return 1 if failed else 0


# ------------------------------------------------------------------------- parsers
Subparsers = Any
"""What ``ArgumentParser.add_subparsers`` returns."""


def _command(sub: Subparsers, name: str, help_text: str,
             func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """A subcommand parser: no prefix abbreviations, --debug accepted here too."""
    p = sub.add_parser(name, help=help_text, description=help_text, allow_abbrev=False)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help=f"show the traceback of an internal error (or set {DEBUG_ENV}=1)")
    p.set_defaults(func=func)
    return p


def add_compare(sub: Subparsers) -> None:
    p = _command(sub, "compare", "run A-D on the paper manoeuvre, write metrics and a report",
                 cmd_compare)
    _add_scenario_args(p)
    _add_bus_args(p)
    _add_estimator_arg(p)
    _add_trace_args(p, "trace file name written in each controller's directory (default "
                       f"{DEFAULT_TRACE}: DIR/A/{DEFAULT_TRACE} ...)")
    _add_fault_arg(p)
    _add_configure_arg(p)
    _add_direct_arg(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")


def add_run(sub: Subparsers) -> None:
    p = _command(sub, "run", "run one controller against the emulated robot", cmd_run)
    _add_scenario_args(p)
    _add_bus_args(p)
    _add_estimator_arg(p)
    _add_trace_args(p, f"the trace of what the controller saw (default DIR/{DEFAULT_TRACE}; a "
                       "bare file name is written in DIR, a path with a directory as written)")
    p.add_argument("--controller", required=True, metavar="X", help="A, B, C or D")
    _add_fault_arg(p)
    _add_configure_arg(p)
    _add_direct_arg(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")


def add_sweep(sub: Subparsers) -> None:
    from skidbench.canbus.interfaces import FAST_INTERFACE

    p = _command(sub, "sweep", "A-D over a range of one scenario value", cmd_sweep)
    _add_scenario_args(p)
    _add_bus_args(p, default_interface=FAST_INTERFACE)
    _add_estimator_arg(p)
    p.add_argument("--param", required=True, metavar="KEY", help="scenario key, e.g. ground.mu_s")
    p.add_argument("--values", required=True, nargs="+", metavar="V",
                   help="values in TOML syntax, e.g. 0.5 0.7 0.9 or [0.9,0.1,0.9,0.9]")
    p.add_argument("--controllers", default="ABCD", metavar="LETTERS",
                   help="controllers to run (default ABCD)")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted sweep in DIR (the same options): run only "
                        "the runs its sweep.json does not hold")
    _add_direct_arg(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")


def add_openloop(sub: Subparsers) -> None:
    p = _command(sub, "openloop", "constant voltages, no controller", cmd_openloop)
    _add_scenario_args(p)
    p.add_argument("--voltage", required=True, metavar="U1,U2,U3,U4",
                   help="volts per wheel FL,FR,RL,RR; write --voltage=-8,8,-8,8 for negatives")
    p.add_argument("--duration", required=True, type=float, metavar="S",
                   help="simulated seconds")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")


def add_plant(sub: Subparsers) -> None:
    p = _command(sub, "plant", "only the emulated robot on a bus (until Ctrl-C/SIGTERM)",
                 cmd_plant)
    _add_scenario_args(p)
    _add_fault_arg(p)
    _add_bus_args(p, mode_default="realtime", alone=True)
    _add_trace_args(p, "the trace of what the emulated robot saw (default: none)")


def add_controller(sub: Subparsers) -> None:
    p = _command(sub, "controller", "only the controller node (for the robot)", cmd_controller)
    _add_scenario_args(p)
    _add_fault_arg(p)
    _add_bus_args(p, alone=True)
    _add_estimator_arg(p)
    _add_trace_args(p, f"the trace of what the controller saw (default DIR/{DEFAULT_TRACE} "
                       "with --out, else none; with --out a bare file name is written in DIR, "
                       "a path with a directory as written)")
    p.add_argument("--controller", required=True, metavar="X", help="A, B, C or D")
    p.add_argument("--reset-world", action="store_true",
                   help="first reset the emulated robot (the bench-only BENCH_RESET frame: at "
                        "rest at the origin, devices powered on), so a session starts as the "
                        "first one did; never for a real robot")
    _add_configure_arg(p)
    p.add_argument("--out", metavar="DIR",
                   help="write the trace, metrics.json and timeseries.csv here")


def add_replay(sub: Subparsers) -> None:
    p = _command(sub, "replay", "recompute the indexes from a trace", cmd_replay)
    p.add_argument("trace", metavar="TRACE",
                   help="a trace in any format python-can reads (.log, .asc, .blf, .csv, .trc, "
                        ".db, .mf4, .gz) or candump's screen output (e.g. a run's trace.log)")
    _add_scenario_args(p)
    _add_dbc_arg(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--accept-partial", action="store_true",
                   help="exit 0 and show the indexes of an incomplete trace (duplicated "
                        "frames, time gaps, ends before the manoeuvre, damaged file)")


def add_busload(sub: Subparsers) -> None:
    p = _command(sub, "busload", "bus load of the DBC's frames (worst-case stuffing)",
                 cmd_busload)
    p.add_argument("--rate", default="200", metavar="HZ", help="control rate (default 200)")
    p.add_argument("-b", "--bitrate", metavar="BPS",
                   help="bit rate (default: the DBC's, 1000000)")
    _add_dbc_arg(p)


def add_params(sub: Subparsers) -> None:
    p = _command(sub, "params", "print the parameter table (key, default, unit, source)",
                 cmd_params)
    p.add_argument("--out", metavar="FILE", help="write Markdown to FILE")


def add_montecarlo(sub: Subparsers) -> None:
    p = campaign_cli.add_parser(sub)  # the campaign's own options (bench/campaign/cli.py)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help=f"show the traceback of an internal error (or set {DEBUG_ENV}=1)")


def add_faults(sub: Subparsers) -> None:
    from skidbench.bench.faults import cli as faults_cli

    p = _command(sub, "faults", "the standard fault matrix: every fault against every "
                 "controller", faults_cli.cmd_faults)
    faults_cli.add_arguments(p)


COMMANDS: list[Callable[[Subparsers], None]] = [
    add_compare, add_run, add_sweep, add_openloop, add_plant, add_controller, add_replay,
    add_busload, add_params, add_montecarlo, add_faults]
"""One function per subcommand; a new command appends its own."""


def _version() -> str:
    try:
        return metadata.version("skidbench")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="skidbench", description=__doc__, allow_abbrev=False)
    ap.add_argument("--version", action="version", version=f"skidbench {_version()}")
    ap.add_argument("--debug", action="store_true",
                    help=f"show the traceback of an internal error (or set {DEBUG_ENV}=1)")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return ap


def _one_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: exit 0 on success, 2 on bad input, 1 on a failed run or internal error."""
    from skidbench.bench.campaign.plan import CampaignError
    from skidbench.bench.replay import ReplayError
    from skidbench.canbus.interfaces import BusError
    from skidbench.canbus.trace import TraceError
    from skidbench.controllers.trajectory import TrajectoryError
    from skidbench.dbc import DbcError

    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    try:
        return args.func(args)
    except (UsageError, ScenarioError, TrajectoryError, BusError, DbcError, TraceError,
            ReplayError, CampaignError) as exc:
        print(f"skidbench: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("skidbench: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            raise
        print(f"skidbench: internal error: {type(exc).__name__}: {_one_line(exc)} "
              f"(run with --debug or {DEBUG_ENV}=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
