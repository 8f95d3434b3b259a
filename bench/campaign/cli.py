"""``skidbench montecarlo``: the command line of a campaign (parser and handler)."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from pathlib import Path
from typing import Any

from skidbench.bench.campaign.distributions import SYNTAX, TAIL
from skidbench.bench.campaign.plan import (
    CONFIRM_RUNS,
    CONTROLLERS,
    MAX_RUNS,
    SAMPLING,
    Campaign,
    CampaignError,
    check_controllers,
    parse_key,
    parse_vary,
    parse_vary_items,
)
from skidbench.bench.campaign.runner import DEFAULT_ESTIMATOR, ESTIMATORS, STATUS_FAILED
from skidbench.bench.campaign.section import parse_section

DEFAULT_SAMPLES = 100
DEFAULT_SEED = 0
DEFINING = ("scenario", "set", "samples", "vary", "controllers", "estimator", "seed",
            "sampling")
"""Options that define a campaign (with --resume, they must match the stored one)."""

DESCRIPTION = f"""\
Monte Carlo campaign: N sampled scenarios, each run with every requested controller
(a paired comparison) in the direct loop, on Dask worker processes.

DIST is one of {SYNTAX}.
lognormal(mean,sd) takes the mean and standard deviation of the value itself, not
of its logarithm; normal and lognormal draws are kept within their {TAIL:g} and
1-{TAIL:g} quantiles. A per-wheel key is varied as a whole (one draw for
all four wheels: ground.mu_s=...) or per wheel (ground.mu_s[2]=...). Every end of
every distribution is validated before anything runs.

The same settings can come from a [montecarlo] section of the --scenario file
(samples, seed, controllers, estimator, sampling and a vary table); options given
here override them, --vary per key.

Writes DIR/samples.csv (one row per sample and controller, appended as runs finish),
DIR/summary.json, DIR/report.md and DIR/report.html. Ctrl-C keeps every finished
run; --resume runs only what is missing.
"""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``montecarlo`` on the skidbench subcommand parsers."""
    p = subparsers.add_parser(
        "montecarlo", help="Monte Carlo campaign: A-D over sampled scenarios, on Dask",
        description=DESCRIPTION, allow_abbrev=False,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", metavar="FILE",
                   help="scenario TOML, optionally with a [montecarlo] section, or the name "
                        "of a shipped one, e.g. terrain_campaign (default: the shipped "
                        "default scenario)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="fixed override for every sample, e.g. --set motion.v_d=0.8 "
                        "(repeatable)")
    p.add_argument("--samples", type=int, metavar="N",
                   help=f"number of sampled scenarios (default {DEFAULT_SAMPLES})")
    p.add_argument("--vary", action="append", metavar="KEY=DIST",
                   help="vary a scenario key, e.g. --vary 'robot.mass=uniform(45,70)' "
                        "--vary 'ground.mu_s[2]=normal(0.8,0.05)' (repeatable; quote it "
                        "for the shell)")
    p.add_argument("--controllers", metavar="LETTERS",
                   help=f"controllers to run on every sample (default {CONTROLLERS})")
    p.add_argument("--estimator", choices=ESTIMATORS,
                   help=f"platform velocity estimate (default {DEFAULT_ESTIMATOR})")
    p.add_argument("--seed", type=int, metavar="S",
                   help=f"campaign seed: the samples and every sample's sensor seed "
                        f"(default {DEFAULT_SEED})")
    p.add_argument("--sampling", choices=SAMPLING,
                   help="lhs: Latin hypercube (default); random: independent draws")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local Dask cluster (default: one per "
                            "core); 0 runs every sample in this process, without Dask")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="submit to a running Dask scheduler, e.g. tcp://10.0.0.5:8786 "
                            "(its workers need skidbench installed)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in DIR: run only the missing runs")
    p.add_argument("--yes", action="store_true",
                   help=f"plan more than {CONFIRM_RUNS} runs (samples x controllers; at most "
                        f"{MAX_RUNS})")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=cmd_montecarlo)
    return p


def build_campaign(args: argparse.Namespace) -> Campaign:
    """The campaign of the options and the scenario file's [montecarlo] section, checked."""
    from skidbench.bench.scenario import CAMPAIGN_SECTION, load_raw, resolve_scenario

    scenario_file = None if args.scenario is None else str(resolve_scenario(args.scenario))
    raw = load_raw(scenario_file)
    section = parse_section(raw)
    vary = {parse_key(k): v for k, v in section.get("vary", {}).items()}
    vary.update(parse_vary_items(args.vary or []))

    def pick(name: str, default: Any) -> Any:
        given = getattr(args, name)
        return given if given is not None else section.get(name, default)

    estimator = pick("estimator", DEFAULT_ESTIMATOR)
    if estimator not in ESTIMATORS:
        raise CampaignError(f"estimator {estimator!r}: choose {' or '.join(ESTIMATORS)}")
    campaign = Campaign(base={k: v for k, v in raw.items() if k != CAMPAIGN_SECTION},
                        overrides=tuple(args.set or ()), vary=parse_vary(vary),
                        samples=pick("samples", DEFAULT_SAMPLES), seed=pick("seed", DEFAULT_SEED),
                        controllers=check_controllers(pick("controllers", CONTROLLERS)),
                        estimator=estimator, sampling=pick("sampling", "lhs"),
                        scenario_file=scenario_file)
    campaign.validate()
    return campaign


def _engine(args: argparse.Namespace):
    from skidbench.bench.campaign.engine import DaskEngine, SerialEngine

    if args.workers is not None and args.workers < 0:
        raise CampaignError(f"--workers must be >= 0, got {args.workers}")
    if args.workers == 0:
        return SerialEngine()
    return DaskEngine(workers=args.workers, scheduler=args.scheduler)


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM ends a campaign (a matrix, a sweep) like Ctrl-C: finished runs stay, exit 130."""
    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def cmd_montecarlo(args: argparse.Namespace, after_sample=None) -> int:
    """Run (or resume) a campaign; 0 when every run has a row, 1 if a run failed."""
    from skidbench.bench.campaign.engine import EngineError, SerialEngine
    from skidbench.bench.campaign.execute import (
        check_output,
        open_output,
        run_campaign,
        stored_campaign,
    )
    from skidbench.bench.campaign.progress import Progress
    from skidbench.bench.outputs import out_dir

    if args.resume and all(getattr(args, n) is None for n in DEFINING):
        out = out_dir(args.out)
        campaign = stored_campaign(out)  # accepted when it was planned
    else:
        campaign = build_campaign(args)
        campaign.check_size(args.yes)  # before anything in --out is touched
        out = out_dir(args.out)
    store = check_output(out, campaign, args.resume)
    total = campaign.samples * len(campaign.controllers)
    done = len(store.read())
    try:
        engine = _engine(args) if done < total else SerialEngine()  # nothing left to run
    except EngineError as exc:
        raise CampaignError(str(exc)) from None
    try:
        open_output(out, campaign, args.resume)
    except BaseException:
        engine.close()
        raise
    if not args.quiet:
        print(f"montecarlo: {campaign.samples} samples x {campaign.controllers} = {total} runs"
              + (f", {done} already in {store.path}" if done else "")
              + f"; {engine.description}", file=sys.stderr)
    progress = Progress(total, done, quiet=args.quiet)
    try:
        with sigterm_as_interrupt():
            outcome = run_campaign(campaign, store, engine, progress, after_sample)
    except KeyboardInterrupt:
        written = len(store.read())
        print(f"skidbench: interrupted: {written} of {total} runs are in {store.path}; "
              f"resume with: skidbench montecarlo --resume --out {out}", file=sys.stderr)
        return 130
    finally:
        engine.close()
    return _finish(out, campaign, outcome, engine.description)


def _finish(out: Path, campaign: Campaign, outcome: Any, engine: str) -> int:
    from skidbench.bench.campaign.report import write_campaign_report
    from skidbench.bench.campaign.summary import summarize
    from skidbench.bench.outputs import write_json

    summary = summarize(campaign, outcome.rows)
    rate = outcome.new_runs / outcome.wall_s * 60 if outcome.wall_s > 0 else None
    summary["session"] = {"engine": engine, "wall_s": outcome.wall_s,
                          "runs": outcome.new_runs, "resumed_runs": outcome.resumed_runs,
                          "runs_per_min": rate}
    write_json(out / "summary.json", summary)
    info = {"engine": engine,
            "this session": f"{outcome.new_runs} runs in {outcome.wall_s:.1f} s"
                            + (f" ({rate:.0f} runs/min)" if rate else "")}
    paths = write_campaign_report(out, campaign, summary, outcome.rows, info)
    counts = ", ".join(f"{n} {s}" for s, n in summary["runs"]["by_status"].items() if n)
    print(f"{summary['runs']['total']} runs: {counts}")
    for i, c in enumerate(summary["paper"]["claims"], start=1):
        frac = "n/a" if c["fraction"] is None else f"{c['fraction'] * 100:.0f} %"
        print(f"paper conclusion {i} holds in {c['holds']}/{c['n']} samples ({frac}): "
              f"{c['claim']}")
    print(f"wrote {out / 'samples.csv'}, {out / 'summary.json'}, {paths['report_md']}, "
          f"{paths['report_html']}")
    return 1 if summary["runs"]["by_status"][STATUS_FAILED] else 0
