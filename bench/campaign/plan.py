"""A campaign's definition: the base scenario, the varied keys and how they are sampled.

Everything here is decided before anything runs: every key and distribution is
parsed, and every end of every distribution's support is put through the
scenario's own validation (with the other varied keys at their medians), so a
value the bench would reject stops the campaign with one line instead of
failing sample after sample.

Sample i gets the uniform numbers of row i of the design (a Latin hypercube
from ``scipy.stats.qmc`` by default, or plain random numbers), mapped through
each key's quantile function, and a seed of its own for the sensor noise, an
independent child of the campaign seed. A sample is thereby a list of
``--set KEY=VALUE`` overrides that ``skidbench run --direct`` accepts as they are.
"""

from __future__ import annotations

import re
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from skidbench.bench.campaign.distributions import Distribution, parse_distribution, toml_value
from skidbench.bench.scenario import (
    INTEGER_KEYS,
    PATCHES,
    PER_WHEEL,
    SECTIONS,
    ScenarioError,
    apply_overrides,
    from_dict,
)
from skidbench.bench.terrain import PATCH_KEYS

SAMPLING = ("lhs", "random")
"""Latin hypercube (default) or independent uniform draws."""
CONTROLLERS = "ABCD"
CONFIRM_RUNS = 10_000
"""Runs (samples x controllers) a campaign plans without ``--yes`` (about a day of one core)."""
MAX_RUNS = 1_000_000
"""Runs a campaign may plan at all (its samples.csv stays under about 200 MB)."""

_KEY = re.compile(r"^([A-Za-z_]\w*)\.([A-Za-z_]\w*)(?:\[(\d+)\])?$")
_PATCH_KEY = re.compile(r"^ground\.patches\[(\d+)\]\.([A-Za-z_]\w*)$")


class CampaignError(ValueError):
    """A campaign that cannot run as defined (bad key, distribution, value, option)."""


@dataclass(frozen=True)
class VariedKey:
    """One varied scenario key: ``section.key`` (whole value) or ``section.key[i]``."""

    name: str
    dist: Distribution

    @property
    def is_element(self) -> bool:
        """True for one wheel of a per-wheel key (``ground.mu_s[2]``)."""
        return self.name.endswith("]")

    def override(self, value: Any) -> str:
        """The ``--set`` item that puts ``value`` into the scenario."""
        return f"{self.name}={toml_value(value)}"


def parse_key(text: str) -> str:
    """Check a varied key against the scenario's sections; its canonical name.

    ``section.key``, one wheel ``section.key[i]`` (wheels 1-4) or a ground patch's key
    ``ground.patches[i].key`` (patches from 0; that the patch exists is checked with the
    scenario, by :meth:`Campaign.validate`).
    """
    patch = _PATCH_KEY.match(text.strip())
    if patch:
        index, key = int(patch.group(1)), patch.group(2)
        if key not in PATCH_KEYS:
            raise CampaignError(f"--vary {text.strip()}: unknown patch key {key} "
                                f"(known: {', '.join(PATCH_KEYS)})")
        return f"{'.'.join(PATCHES)}[{index}].{key}"
    m = _KEY.match(text.strip())
    if not m:
        raise CampaignError(f"--vary key {text!r}: use section.key, section.key[i] or "
                            "ground.patches[i].key, e.g. robot.mass, ground.mu_s[2] or "
                            "ground.patches[0].mu_s")
    section, key, index = m.groups()
    if section not in SECTIONS or key not in {f.name for f in fields(SECTIONS[section])}:
        raise CampaignError(f"--vary {text.strip()}: unknown key {section}.{key} "
                            "(skidbench params lists every key)")
    if index is None:
        return f"{section}.{key}"
    if (section, key) not in PER_WHEEL:
        raise CampaignError(f"--vary {text.strip()}: {section}.{key} is one value, not one "
                            "per wheel; vary it without [i]")
    if not 1 <= int(index) <= 4:
        raise CampaignError(f"--vary {text.strip()}: wheel index must be 1 to 4")
    return f"{section}.{key}[{int(index)}]"


def parse_vary(items: Mapping[str, str]) -> tuple[VariedKey, ...]:
    """``{key: 'dist(...)'}`` to VariedKeys: whole keys first, then single wheels.

    That order is the order the overrides are applied (and the CSV's column order),
    so a wheel's own value wins over a draw for the whole key.
    """
    out: dict[str, VariedKey] = {}
    for text, dist_text in items.items():
        name = parse_key(text)
        if name in out:
            raise CampaignError(f"--vary {name} is given twice")
        try:
            out[name] = VariedKey(name, parse_distribution(str(dist_text)))
        except ValueError as exc:
            raise CampaignError(f"--vary {name}: {exc}") from None
    keys = list(out.values())
    return tuple([k for k in keys if not k.is_element] + [k for k in keys if k.is_element])


def parse_vary_items(items: Sequence[str]) -> dict[str, str]:
    """``['KEY=DIST', ...]`` (the command line) to ``{KEY: DIST}``; a key given twice is
    bad input (which of the two was meant cannot be told)."""
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise CampaignError(f"--vary {item!r}: expected KEY=DIST, e.g. "
                                "robot.mass=uniform(45,65)")
        key, dist = item.split("=", 1)
        name = parse_key(key)
        if name in out:
            raise CampaignError(f"--vary {name} is given twice")
        out[name] = dist.strip()
    return out


@dataclass(frozen=True)
class Campaign:
    """What to run: ``samples`` draws of ``vary`` on ``base`` + ``overrides``, each with
    every controller, the given estimator, in the direct loop."""

    base: Mapping[str, Any]
    """The raw scenario (shipped defaults + the scenario file), as bench.scenario reads it."""
    overrides: tuple[str, ...]
    """Fixed ``--set`` items, applied before the sampled values."""
    vary: tuple[VariedKey, ...]
    samples: int
    seed: int
    controllers: str = CONTROLLERS
    estimator: str = "ekf"
    sampling: str = "lhs"
    scenario_file: str | None = field(default=None, compare=False)
    """Only for the reproduce command; the base already holds the file's values."""

    @property
    def keys(self) -> list[str]:
        return [k.name for k in self.vary]

    def definition(self) -> dict[str, Any]:
        """Everything that decides the results, as JSON (stored for --resume)."""
        return {"samples": self.samples, "seed": self.seed, "controllers": self.controllers,
                "estimator": self.estimator, "sampling": self.sampling,
                "vary": {k.name: str(k.dist) for k in self.vary},
                "overrides": list(self.overrides), "base": _plain(self.base)}

    @classmethod
    def from_definition(cls, d: Mapping[str, Any], scenario_file: str | None = None
                        ) -> Campaign:
        return cls(base=d["base"], overrides=tuple(d["overrides"]),
                   vary=parse_vary(d["vary"]), samples=int(d["samples"]), seed=int(d["seed"]),
                   controllers=d["controllers"], estimator=d["estimator"],
                   sampling=d["sampling"], scenario_file=scenario_file)

    # ------------------------------------------------------------- samples
    def design(self) -> np.ndarray:
        """(samples x keys) uniform numbers in [0, 1), from the campaign seed."""
        d = len(self.vary)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed))
        if d == 0:
            return np.empty((self.samples, 0))
        if self.sampling == "lhs":
            from scipy.stats import qmc  # here, not at import (slow to load)

            return qmc.LatinHypercube(d=d, rng=rng).random(self.samples)
        return rng.random((self.samples, d))

    def values(self) -> list[tuple[Any, ...]]:
        """The varied keys' values of every sample."""
        u = self.design()
        cols = [k.dist.ppf(u[:, j]) for j, k in enumerate(self.vary)]
        return [tuple(c[i] for c in cols) for i in range(self.samples)]

    def sample_seed(self, sample: int) -> int:
        """The scenario seed of sample ``sample`` (an independent child of the campaign seed)."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(sample,))
        return int(ss.generate_state(1, dtype=np.uint32)[0])

    def sample_overrides(self, sample: int, values: Sequence[Any]) -> list[str]:
        """The ``--set`` items of one sample: fixed ones, its seed, its values."""
        return [*self.overrides, f"seed={self.sample_seed(sample)}",
                *[k.override(v) for k, v in zip(self.vary, values, strict=True)]]

    def reproduce_command(self, controller: str, seed: int, values: Sequence[Any]) -> str:
        """The ``skidbench run --direct`` command that gives one row's indexes."""
        parts = ["skidbench run --direct", f"--controller {controller}",
                 f"--estimator {self.estimator}"]
        if self.scenario_file:
            parts.append(f"--scenario {shlex.quote(self.scenario_file)}")
        items = [*self.overrides, f"seed={seed}",
                 *[k.override(v) for k, v in zip(self.vary, values, strict=True)]]
        parts += [f"--set {shlex.quote(i)}" for i in items]
        return " ".join(parts + ["--out DIR"])

    # ------------------------------------------------------------- checks
    def check_size(self, confirmed: bool = False) -> None:
        """Refuse a campaign above MAX_RUNS, or above CONFIRM_RUNS without ``--yes``."""
        runs = self.samples * len(self.controllers)
        what = f"--samples {self.samples} x {len(self.controllers)} controllers = {runs} runs"
        if runs > MAX_RUNS:
            raise CampaignError(f"{what}: above the bound of {MAX_RUNS} runs a campaign may "
                                "plan (docs/RELIABILITY.md)")
        if runs > CONFIRM_RUNS and not confirmed:
            raise CampaignError(f"{what}: more than {CONFIRM_RUNS} runs; give --yes to plan "
                                "them (docs/RELIABILITY.md)")

    def validate(self) -> None:
        """Reject the campaign (CampaignError, one line) before anything runs."""
        if self.samples < 1:
            raise CampaignError(f"--samples must be >= 1, got {self.samples}")
        if self.seed < 0:
            raise CampaignError(f"--seed must be >= 0, got {self.seed}")
        if self.sampling not in SAMPLING:
            raise CampaignError(f"--sampling {self.sampling!r}: choose {' or '.join(SAMPLING)}")
        check_controllers(self.controllers)
        try:
            base = from_dict(apply_overrides(dict(self.base), list(self.overrides)))
        except ScenarioError as exc:
            raise CampaignError(f"the base scenario is invalid: {exc}") from None
        if base.faults:
            raise CampaignError("a campaign does not inject [[faults]]: run them with "
                                "skidbench run or compare, or the fault matrix (skidbench faults)")
        for key in self.vary:
            section, name = key.name.split("[")[0].split(".")
            if (section, name) in INTEGER_KEYS and key.dist.name != "choice":
                raise CampaignError(f"--vary {key.name}={key.dist}: {key.name} takes integers; "
                                    "use choice(...), e.g. choice(2, 3, 4)")
        medians = [k.dist.median() for k in self.vary]
        for j, key in enumerate(self.vary):
            for value in key.dist.checked_values():
                vals = [*medians[:j], value, *medians[j + 1:]]
                items = [*self.overrides, *[k.override(v) for k, v in
                                            zip(self.vary, vals, strict=True)]]
                try:
                    from_dict(apply_overrides(dict(self.base), items))
                except ScenarioError as exc:
                    raise CampaignError(f"--vary {key.name}={key.dist}: the value "
                                        f"{toml_value(value)} is rejected: {exc}") from None


def check_controllers(text: str) -> str:
    """Controller letters, e.g. 'ABCD' or 'BD' (upper case, no repeats)."""
    letters = text.strip().upper()
    if not letters or any(c not in CONTROLLERS for c in letters) or len(set(letters)) != len(
            letters):
        raise CampaignError(f"--controllers {text!r}: use distinct letters from ABCD")
    return letters


def _plain(obj: Any) -> Any:
    """A JSON-ready deep copy (tuples as lists)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj
