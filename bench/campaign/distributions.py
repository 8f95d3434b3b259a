"""The distributions a campaign draws scenario values from, written as ``name(args)``.

``uniform(a,b)``, ``normal(mean,sd)``, ``lognormal(mean,sd)`` and ``choice(v1,v2,...)``.
The arguments are TOML values, so ``choice`` takes numbers or per-wheel lists
(``choice([0.9,0.1,0.9,0.9],[0.9,0.9,0.9,0.9])``). A distribution maps a uniform
number u in [0, 1) to a value through its quantile function (ppf), which is how
Latin hypercube points become samples.

``lognormal(mean, sd)`` takes the mean and standard deviation of the variable
itself (e.g. a mass of 55 kg ± 5 kg), not of its logarithm. ``normal`` and
``lognormal`` are unbounded: their draws are kept within the ``TAIL`` and
``1 - TAIL`` quantiles, and those two ends are the values a campaign checks
against the scenario's validation before it runs.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np
from skidbench.dbc.errors import BadInputError

TAIL = 1e-6
"""Quantile at which normal and lognormal draws are cut (±4.75 sd for a normal)."""

SYNTAX = "uniform(a,b), normal(mean,sd), lognormal(mean,sd) or choice(v1,v2,...)"

_CALL = re.compile(r"^\s*([A-Za-z_]+)\s*\((.*)\)\s*$", re.DOTALL)


class DistributionError(BadInputError):
    """A distribution that cannot be parsed or has invalid parameters (one line)."""


def toml_value(value: Any) -> str:
    """``value`` in TOML syntax, exact for floats (repr), as ``--set KEY=VALUE`` reads it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"no TOML form for {value!r}")


@dataclass(frozen=True)
class Distribution:
    """A parsed distribution: its name, its arguments and the scipy law behind it."""

    name: str
    args: tuple[Any, ...]

    def __str__(self) -> str:
        return f"{self.name}({', '.join(toml_value(a) for a in self.args)})"

    @property
    def numeric(self) -> bool:
        """True when every value is a number (so it can be plotted on an axis)."""
        return self.name != "choice" or all(_is_number(v) for v in self.args)

    def _law(self):
        from scipy import stats  # here, not at import: it costs every CLI command 0.7 s

        a, b = self.args
        if self.name == "uniform":
            return stats.uniform(loc=a, scale=b - a)
        if self.name == "normal":
            return stats.norm(loc=a, scale=b)
        sigma2 = math.log1p((b / a) ** 2)  # lognormal from the variable's mean and sd
        return stats.lognorm(s=math.sqrt(sigma2), scale=a * math.exp(-sigma2 / 2))

    def ppf(self, u: np.ndarray) -> list[Any]:
        """The values at the uniform numbers ``u`` (Python floats, or the choice values)."""
        u = np.asarray(u, dtype=float)
        if self.name == "choice":
            k = len(self.args)
            idx = np.minimum((u * k).astype(int), k - 1)
            return [self.args[i] for i in idx]
        if self.name != "uniform":
            u = np.clip(u, TAIL, 1.0 - TAIL)
        return [float(x) for x in self._law().ppf(u)]

    def checked_values(self) -> list[Any]:
        """The values validated before a campaign runs: the ends of the support, or each
        choice (every drawn value lies between the ends, or is one of the choices)."""
        if self.name == "choice":
            return list(self.args)
        if self.name == "uniform":
            return [float(self.args[0]), float(self.args[1])]
        return self.ppf(np.array([0.0, 1.0]))

    def median(self) -> Any:
        """The value at u = 0.5 (for choice the middle one): the other keys' value while
        one key's ends are checked."""
        return self.ppf(np.array([0.5]))[0]


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def parse_distribution(text: str) -> Distribution:
    """Parse ``name(args)``; DistributionError says what is wrong and the syntax."""
    m = _CALL.match(text)
    if not m:
        raise DistributionError(f"{text!r} is not a distribution (use {SYNTAX})")
    name, inner = m.group(1).lower(), m.group(2)
    try:
        args = tuple(tomllib.loads(f"v = [{inner}]")["v"])
    except (tomllib.TOMLDecodeError, RecursionError):  # RecursionError: nested too deep
        raise DistributionError(f"{text!r}: cannot read the arguments {inner!r} "
                                "(numbers or TOML values separated by commas)") from None
    if name == "choice":
        if not args:
            raise DistributionError(f"{text!r}: choice needs at least one value")
        return Distribution(name, args)
    if name not in ("uniform", "normal", "lognormal"):
        raise DistributionError(f"unknown distribution {name!r} in {text!r} (use {SYNTAX})")
    if len(args) != 2 or not all(_is_number(a) and math.isfinite(a) for a in args):
        raise DistributionError(f"{text!r}: {name} takes two finite numbers")
    a, b = (float(x) for x in args)
    if name == "uniform" and not a < b:
        raise DistributionError(f"{text!r}: uniform(a,b) needs a < b")
    if name == "normal" and not b > 0:
        raise DistributionError(f"{text!r}: normal(mean,sd) needs sd > 0")
    if name == "lognormal" and not (a > 0 and b > 0):
        raise DistributionError(f"{text!r}: lognormal(mean,sd) needs mean > 0 and sd > 0 "
                                "(mean and sd of the variable, not of its logarithm)")
    return Distribution(name, (a, b))
