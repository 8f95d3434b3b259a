"""Shared fixtures: the default scenario and small helpers."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest
from skidbench.bench.scenario import Scenario, load_scenario


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    """The shipped default scenario."""
    return load_scenario()


@pytest.fixture(scope="session")
def load_script() -> Iterator[Callable[[Path], ModuleType]]:
    """Load a script of the repository (benchmarks/, tests/golden/) as a module, by path.

    Registered in sys.modules under ``skidbench_script_<stem>`` while the session runs
    (dataclasses look their module up), each script once.
    """
    loaded: dict[Path, ModuleType] = {}

    def load(path: Path) -> ModuleType:
        if path not in loaded:
            spec = importlib.util.spec_from_file_location(f"skidbench_script_{path.stem}", path)
            assert spec is not None and spec.loader is not None
            mod = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = mod
            spec.loader.exec_module(mod)
            loaded[path] = mod
        return loaded[path]

    yield load
    for mod in loaded.values():
        sys.modules.pop(mod.__name__, None)


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel() -> None:
    """Compile (or load) the physics kernel once, before any test starts a subprocess.

    On a cold cache the first compile takes several seconds; a plant subprocess
    that had to do it would miss the start-up time some bus tests allow it.
    """
    from skidbench.bench.plant.plant import ensure_compiled

    ensure_compiled()


@pytest.fixture(autouse=True)
def _no_python_can_configuration(monkeypatch):
    """Tests see no CAN_* environment and no ~/.canrc: python-can's configuration is theirs
    to set (tests/test_interfaces.py does)."""
    import can
    import can.util

    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    monkeypatch.setattr(can, "rc", {})
