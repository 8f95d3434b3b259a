"""Running a campaign into its output directory, resumable at any point.

``DIR/campaign.json`` holds the definition (written before the first run), and
``DIR/samples.csv`` the rows. A run appends each finished sample's rows; a
resumed run reads them back and submits only the (sample, controller) pairs
that have no row yet, for the same definition. Rows of failed or infeasible
runs count as done: they are results.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skidbench.bench.campaign.plan import Campaign, CampaignError
from skidbench.bench.campaign.progress import Progress
from skidbench.bench.campaign.runner import Row, SampleTask
from skidbench.bench.campaign.store import SampleStore
from skidbench.bench.outputs import write_json

CAMPAIGN_JSON = "campaign.json"
SAMPLES_CSV = "samples.csv"


@dataclass
class Outcome:
    """A finished campaign: its sorted rows and this session's share of the work."""

    rows: list[Row]
    new_runs: int
    resumed_runs: int
    wall_s: float


def stored_campaign(out: Path, scenario_file: str | None = None) -> Campaign:
    """The campaign defined in ``out/campaign.json`` (for --resume)."""
    path = out / CAMPAIGN_JSON
    if not path.is_file():
        raise CampaignError(f"{out} holds no campaign to resume ({CAMPAIGN_JSON} is missing)")
    try:
        data = json.loads(path.read_text())
        return Campaign.from_definition(data["definition"], data.get("scenario_file")
                                        if scenario_file is None else scenario_file)
    except (ValueError, KeyError, TypeError, RecursionError) as exc:  # Recursion: too deep
        raise CampaignError(f"{path} is not a campaign definition: {exc}") from None


def _first_difference(a: dict[str, Any], b: dict[str, Any]) -> str:
    for key in [*a, *(k for k in b if k not in a)]:
        if a.get(key) != b.get(key):
            return key
    return ""


def check_output(out: Path, campaign: Campaign, resume: bool) -> SampleStore:
    """Check ``out`` against the campaign (nothing written); its SampleStore.

    Without ``resume`` the directory must hold no campaign; with it, the same one.
    """
    store = SampleStore(out / SAMPLES_CSV, campaign.keys)
    if resume:
        stored = stored_campaign(out)
        diff = _first_difference(stored.definition(), campaign.definition())
        if diff:
            raise CampaignError(f"{out} holds a campaign with a different {diff}; resume it "
                                f"with: skidbench montecarlo --resume --out {out}")
        store.read()  # header check, torn line repair
    elif (out / CAMPAIGN_JSON).exists() or (store.path.exists()
                                            and store.path.stat().st_size > 0):
        raise CampaignError(f"{out} already holds a campaign: continue it with --resume, "
                            "or choose another --out")
    return store


def open_output(out: Path, campaign: Campaign, resume: bool) -> SampleStore:
    """``check_output``, then store the definition (a new campaign); its SampleStore."""
    store = check_output(out, campaign, resume)
    if not resume:
        write_json(out / CAMPAIGN_JSON, {"definition": campaign.definition(),
                                         "scenario_file": campaign.scenario_file})
    return store


def pending_tasks(campaign: Campaign, done: set[tuple[int, str]]) -> list[SampleTask]:
    """One task per sample that misses a row for some controller (only those controllers)."""
    tasks = []
    for i, values in enumerate(campaign.values()):
        missing = "".join(c for c in campaign.controllers if (i, c) not in done)
        if missing:
            tasks.append(SampleTask(i, campaign.sample_seed(i), tuple(values),
                                    tuple(campaign.sample_overrides(i, values)), missing,
                                    campaign.estimator))
    return tasks


def run_campaign(campaign: Campaign, store: SampleStore, engine: Any,
                 progress: Progress | None = None,
                 after_sample: Callable[[int], None] | None = None) -> Outcome:
    """Run what is missing from ``store`` on ``engine``; the complete, sorted rows.

    ``after_sample(k)`` is called after the k-th sample of this session is written
    (a hook for tests). KeyboardInterrupt leaves every written row in place.
    """
    done = {(r["sample"], r["controller"]) for r in store.read()}
    tasks = pending_tasks(campaign, done)
    total = campaign.samples * len(campaign.controllers)
    progress = progress or Progress(total, len(done), quiet=True)
    new = 0
    try:
        with contextlib.closing(engine.results(campaign.base, iter(tasks))) as finished:
            for k, rows in enumerate(finished, start=1):
                store.append(rows)
                new += len(rows)
                progress.update(len(rows))
                if after_sample is not None:
                    after_sample(k)
    finally:
        progress.close()
    return Outcome(rows=store.finalize(campaign.controllers), new_runs=new,
                   resumed_runs=len(done), wall_s=progress.elapsed)
