"""skidbench command line: compare, run, openloop, params (and the CAN bench commands)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.outputs import out_dir, write_json
from bench.plant.plant import Plant
from bench.scenario import Scenario, ScenarioError, load_scenario, parameter_table
from bench.table import format_csv, format_markdown, format_text
from bench.timeseries import PLANT_COLUMNS, Recorder, plant_row

CONTROLLERS = ("A", "B", "C", "D")


class UsageError(Exception):
    """Bad input from the user: one line, exit code 2."""


def _scenario(args: argparse.Namespace) -> Scenario:
    return load_scenario(args.scenario, args.set or [])


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: shipped)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set ground.mu_s=0.5 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress on the terminal")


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


def _check_controller(letter: str) -> str:
    key = letter.strip().upper()
    if key not in CONTROLLERS:
        raise UsageError(f"unknown controller {letter!r} (choose A, B, C or D)")
    return key


def cmd_run(args: argparse.Namespace) -> int:
    from bench.simulate import run_direct

    sc = _scenario(args)
    letter = _check_controller(args.controller)
    out = out_dir(args.out)
    res = run_direct(sc, letter, progress=_progress(args.quiet, f"controller {letter}"))
    res.recorder.write_csv(out / "timeseries.csv")
    write_json(out / "metrics.json", {**res.metrics, "controller": letter,
                                      "wall_time_s": res.wall_time})
    write_json(out / "summary.json", {"params": sc.to_dict(), "energy": res.energy_ledger})
    print(format_text({letter: res.metrics}))
    print(f"wrote {out / 'metrics.json'} and {out / 'timeseries.csv'}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from bench.simulate import run_direct

    sc = _scenario(args)
    out = out_dir(args.out)
    results = {}
    for letter in CONTROLLERS:
        res = run_direct(sc, letter, progress=_progress(args.quiet, f"controller {letter}"))
        sub = out_dir(out / letter)
        res.recorder.write_csv(sub / "timeseries.csv")
        write_json(sub / "metrics.json", {**res.metrics, "controller": letter,
                                          "wall_time_s": res.wall_time})
        results[letter] = res.metrics
        if not args.quiet:
            print(f"controller {letter}: {res.wall_time:.2f} s wall, "
                  f"{res.metrics['T'] / res.wall_time:.1f}x real time", file=sys.stderr)
    write_json(out / "metrics.json", results)
    write_json(out / "summary.json", {"params": sc.to_dict()})
    (out / "table.md").write_text(format_markdown(results))
    (out / "table.csv").write_text(format_csv(results))
    print("Quality indexes (the paper's Table 5)")
    print(format_text(results))
    print(f"wrote {out / 'metrics.json'}, {out / 'table.md'}, {out / 'table.csv'}")
    return 0


def _voltages(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--voltage {text!r}: expected four numbers, e.g. 12,12,12,12") from None
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--voltage {text!r}: expected four finite numbers U1,U2,U3,U4")
    return values


def cmd_openloop(args: argparse.Namespace) -> int:
    sc = _scenario(args)
    u = _voltages(args.voltage)
    if not args.duration > 0:
        raise UsageError(f"--duration must be > 0, got {args.duration}")
    out = out_dir(args.out)
    plant = Plant(sc)
    Ts = sc.control.Ts
    rec = Recorder(PLANT_COLUMNS)
    n = int(math.ceil(args.duration / Ts - 1e-9))
    show = _progress(args.quiet, "openloop")
    rec.add(plant_row(plant.snapshot()))
    for k in range(n):
        plant.step(u, Ts)
        rec.add(plant_row(plant.snapshot()))
        if show and k % 200 == 0:
            show(k * Ts, n * Ts)
    rec.write_csv(out / "timeseries.csv")
    ledger = plant.energy_ledger()
    write_json(out / "summary.json", {"params": sc.to_dict(), "voltage": u,
                                      "duration": n * Ts, "energy": ledger})
    s = plant.snapshot()
    print(f"t = {s.t:.3f} s  X = {s.X:.4f} m  Y = {s.Y:.4f} m  psi = {math.degrees(s.psi):.2f} deg"
          f"  vx = {s.vx:.4f} m/s  Omega = {s.Omega:.4f} rad/s")
    print("wheel speeds (rad/s): " + ", ".join(f"{w:.3f}" for w in s.omega))
    print("currents (A): " + ", ".join(f"{i:.3f}" for i in s.current))
    rel = ledger["residual"] / ledger["electric_in"] if ledger["electric_in"] else 0.0
    print(f"energy in {ledger['electric_in']:.2f} J, ledger residual {ledger['residual']:.4f} J "
          f"({rel * 100:.3f} %)")
    print(f"wrote {out / 'timeseries.csv'} and {out / 'summary.json'}")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    text = parameter_table()
    if args.out:
        Path(args.out).write_text("# Parameters\n\nGenerated by `skidbench params`.\n\n" + text)
    else:
        print(text, end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="skidbench", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("compare", help="run A-D on the paper manoeuvre, write metrics.json")
    _add_scenario_args(p)
    p.add_argument("--out", required=True, metavar="DIR")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("run", help="run one controller")
    _add_scenario_args(p)
    p.add_argument("--controller", required=True, metavar="X", help="A, B, C or D")
    p.add_argument("--out", required=True, metavar="DIR")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("openloop", help="constant voltages, no controller")
    _add_scenario_args(p)
    p.add_argument("--voltage", required=True, metavar="U1,U2,U3,U4",
                   help="volts per wheel FL,FR,RL,RR; write --voltage=-8,8,-8,8 for negatives")
    p.add_argument("--duration", required=True, type=float, metavar="S")
    p.add_argument("--out", required=True, metavar="DIR")
    p.set_defaults(func=cmd_openloop)

    p = sub.add_parser("params", help="print the parameter table (key, default, unit, source)")
    p.add_argument("--out", metavar="FILE", help="write Markdown to FILE")
    p.set_defaults(func=cmd_params)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: exit 0 on success, 2 on bad input, 1 on a failed run."""
    from controllers.trajectory import TrajectoryError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, ScenarioError, TrajectoryError) as exc:
        print(f"skidbench: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"skidbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("skidbench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
