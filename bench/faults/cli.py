"""``skidbench faults``: the standard fault matrix, its faults.csv and report."""

from __future__ import annotations

import argparse
import sys
import time

from skidbench.bench.campaign.cli import sigterm_as_interrupt as _sigterm_as_interrupt
from skidbench.bench.campaign.progress import Progress
from skidbench.bench.faults.matrix import (
    STANDARD_FAULTS,
    MatrixInterrupted,
    default_workers,
    fault_names,
    format_csv,
    run_matrix,
)
from skidbench.bench.outputs import write_text


def add_arguments(p: argparse.ArgumentParser) -> None:
    names = ", ".join(fault_names())
    p.add_argument("--controllers", default="ABCD", metavar="LETTERS",
                   help="controllers to run (default ABCD)")
    p.add_argument("--faults", metavar="NAMES",
                   help=f"comma-separated subset of the standard faults (default all: {names})")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"parallel runs (processes; default {default_workers()})")
    p.add_argument("--quiet", action="store_true", help="no progress on the terminal")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")


def cmd_faults(args: argparse.Namespace) -> int:
    """Run the matrix; exit 1 when a requirement is not met (a crash, a fatal fault not
    stopped within 3 periods, e_p,max of B or D above twice the clean run at 10 % loss)."""
    from skidbench.bench.cli import UsageError, _out
    from skidbench.bench.faults.report import write_fault_report

    letters = args.controllers.upper()
    if not letters or any(c not in "ABCD" for c in letters) or len(set(letters)) != len(letters):
        raise UsageError(f"--controllers {args.controllers!r}: letters from ABCD, each once")
    faults = None
    if args.faults is not None:
        faults = [f.strip() for f in args.faults.split(",") if f.strip()]
        unknown = [f for f in faults if f not in dict(STANDARD_FAULTS)]
        if unknown or not faults:
            raise UsageError(f"--faults: unknown fault {unknown[0] if unknown else '(none)'!r} "
                             f"(known: {', '.join(fault_names())})")
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    out = _out(args.out)
    t0 = time.perf_counter()
    runs = len(letters) * (1 + len(faults if faults is not None else fault_names()))
    bar = Progress(runs, quiet=args.quiet, label="fault matrix")  # as campaigns show theirs

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.done)

    try:
        with _sigterm_as_interrupt():
            rows = run_matrix(letters, faults, out, workers, progress)
    except MatrixInterrupted as stop:  # the workers are stopped; what finished is kept
        bar.close()
        write_text(out / "faults.csv", format_csv(stop.rows))
        stopped = "; workers stopped" if workers > 1 else ""
        print(f"skidbench: interrupted: {len(stop.rows)} of {stop.planned} runs finished, "
              f"in {out / 'faults.csv'} (no report){stopped}", file=sys.stderr)
        return 130
    bar.close()
    problems = write_fault_report(out, rows)
    counts = {k: sum(r["outcome"] == k for r in rows) for k in ("completed", "safe_stop",
                                                                "crashed")}
    print(f"fault matrix: {len(rows)} runs in {time.perf_counter() - t0:.1f} s: "
          f"{counts['completed']} completed, {counts['safe_stop']} safe stops, "
          f"{counts['crashed']} crashed")
    for line in problems:
        print(f"not met: {line}")
    print(f"wrote {out / 'faults.csv'}, {out / 'report.md'}, {out / 'report.html'}")
    return 1 if problems else 0
