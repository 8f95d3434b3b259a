"""The ``[montecarlo]`` section of a scenario file: a campaign's settings.

```toml
[montecarlo]
samples = 200
seed = 7
controllers = "ABCD"
estimator = "ideal"
sampling = "lhs"

[montecarlo.vary]
"robot.mass" = "uniform(45, 70)"
"ground.mu_s[2]" = "uniform(0.4, 1.0)"
```

Keys of ``vary`` are scenario keys (quoted, or written as nested tables:
``[montecarlo.vary.robot] mass = "..."``), values the distributions of
``skidbench.bench.campaign.distributions``. Command-line options override these settings;
``--vary KEY=DIST`` replaces the file's distribution of KEY and adds to the others.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from skidbench.bench.campaign.plan import CampaignError
from skidbench.bench.scenario import CAMPAIGN_SECTION

SETTINGS = {"samples": int, "seed": int, "controllers": str, "estimator": str,
            "sampling": str}


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def parse_section(raw: Mapping[str, Any]) -> dict[str, Any]:
    """The settings of ``raw[CAMPAIGN_SECTION]`` (the parsed scenario file), checked.

    Returns a dict with any of SETTINGS and ``vary`` (``{key: distribution text}``).
    """
    table = raw.get(CAMPAIGN_SECTION, {})
    name = CAMPAIGN_SECTION
    if not isinstance(table, Mapping):
        raise CampaignError(f"[{name}] must be a table")
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key == "vary":
            if not isinstance(value, Mapping):
                raise CampaignError(f"{name}.vary must be a table of KEY = \"DIST\"")
            vary = _flatten(value)
            for k, v in vary.items():
                if not isinstance(v, str):
                    raise CampaignError(f"{name}.vary.{k} must be a string such as "
                                        f"\"uniform(0.4, 1.0)\", got {v!r}")
            out["vary"] = vary
        elif key in SETTINGS:
            kind = SETTINGS[key]
            if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
                raise CampaignError(f"{name}.{key} must be an integer, got {value!r}")
            if kind is str and not isinstance(value, str):
                raise CampaignError(f"{name}.{key} must be a string, got {value!r}")
            out[key] = value
        else:
            raise CampaignError(f"unknown key {name}.{key} (known: "
                                f"{', '.join([*SETTINGS, 'vary'])})")
    return out
