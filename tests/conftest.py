"""Shared fixtures: the default scenario and small helpers."""

from __future__ import annotations

import pytest

from bench.scenario import Scenario, load_scenario


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    """The shipped default scenario."""
    return load_scenario()
