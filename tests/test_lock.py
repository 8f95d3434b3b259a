"""requirements/lock.txt pins every dependency pyproject.toml names, inside its ranges."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements" / "lock.txt"


def locked() -> dict[str, str]:
    """{canonical name: exact version} of the lock file."""
    pins = {}
    for line in LOCK.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9._-]+)==([^\s;]+)", line)
        if m:
            pins[canonicalize_name(m.group(1))] = m.group(2)
    return pins


def declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [Requirement(r) for r in
            project["dependencies"] + project["optional-dependencies"]["dev"]]


def test_every_declared_dependency_is_locked_within_its_range() -> None:
    pins = locked()
    assert len(pins) > 30  # the whole tree, not only the direct dependencies
    outside = {str(req): pins.get(canonicalize_name(req.name)) for req in declared()
               if pins.get(canonicalize_name(req.name)) is None
               or not req.specifier.contains(pins[canonicalize_name(req.name)],
                                             prereleases=True)}
    assert outside == {}


def test_the_dependencies_that_may_break_us_have_an_upper_bound() -> None:
    bounded = {canonicalize_name(r.name) for r in declared()
               if any(s.operator in ("<", "<=", "~=", "==") for s in r.specifier)}
    assert {"numpy", "numba", "python-can", "cantools", "distributed"} <= bounded


def test_the_lock_says_how_it_is_made_and_refreshed() -> None:
    header = LOCK.read_text().split("\n", 6)[:5]
    assert any("uv pip compile pyproject.toml --extra dev" in line for line in header)
    assert any("make lock" in line for line in header)
