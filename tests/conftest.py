"""Shared fixtures: the default scenario, the short manoeuvres the tests run, small helpers.

Test modules use the manoeuvre constants at module level with ``from conftest import
SHORT_MOTION`` (pytest puts tests/ on sys.path) and the fixtures inside a test.
"""

from __future__ import annotations

import importlib.util
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType

import pytest
from skidbench.bench.scenario import Scenario, load_scenario

SHORT_MOTION: tuple[str, ...] = ("motion.L1=0.8", "motion.L2=0.8", "motion.R_t=1.0",
                                 "motion.phi=1.0", "motion.settle_time=0.2")
"""The short manoeuvre (scenario overrides): 0.8 m straight, a 1 rad turn of 1 m radius,
0.8 m straight, 0.2 s settle; a 5.1 s run with every phase of the default one (11.2 s + 1 s)."""

TINY_MOTION: tuple[str, ...] = ("motion.L1=0.02", "motion.L2=0.02", "motion.R_t=1.0",
                                "motion.phi=0.05", "motion.v_d=0.2", "motion.a_max=4.0",
                                "motion.eps_max=8.0")
"""A 0.5 s manoeuvre (benchmarks/speed.py's TINY_MOTION) for tests that need a run, not
its tracking; each test adds the ``motion.settle_time`` it needs."""


EARLIER = {"metrics.json": '{"earlier": true}\n', "timeseries.csv": "t\n0\n",
           "trace.log": "(1700000000.000000) can0 080#01\n"}
"""The files of an earlier run in an --out: what a later run must leave whole or replace."""


def earlier_run(out: Path) -> dict[str, bytes]:
    """Lay out :data:`EARLIER` in ``out``; its files' bytes, to compare after a run."""
    out.mkdir(parents=True, exist_ok=True)
    for name, text in EARLIER.items():
        (out / name).write_text(text)
    return {p.name: p.read_bytes() for p in out.iterdir()}


def wait_until_on_bus(plant: subprocess.Popen, timeout: float = 120.0) -> str:
    """Wait until the plant says it is on the bus; return that line.

    Lines before it (the kernel cache's "preparing the physics kernel ..." on a cold or
    loaded machine) are skipped. The pipe is read by a thread, so a plant that stays
    silent or hangs fails the test after ``timeout`` instead of blocking it forever; the
    thread stops reading at the ready line, leaving the rest to ``communicate``.
    """
    assert plant.stderr is not None
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert plant.stderr is not None
        for text in iter(plant.stderr.readline, ""):
            lines.put(text)
            if "emulated robot on" in text:
                return
        lines.put(None)  # the plant closed its stderr: it ended

    threading.Thread(target=pump, daemon=True).start()
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            break
        seen.append(line)
        if "emulated robot on" in line:
            time.sleep(0.3)  # its boot-up frames go out right after
            return line
    plant.kill()
    pytest.fail("the plant never said it was on the bus: " + "".join(seen))


def as_cli_sets(overrides: Sequence[str]) -> list[str]:
    """Scenario overrides as command-line arguments: ``["--set", kv, ...]``."""
    return [arg for kv in overrides for arg in ("--set", kv)]


@pytest.fixture
def short_overrides() -> list[str]:
    """:data:`SHORT_MOTION` as a fresh list (a test may extend it)."""
    return list(SHORT_MOTION)


@pytest.fixture
def short_cli_sets() -> list[str]:
    """:data:`SHORT_MOTION` as ``--set`` arguments for a CLI call."""
    return as_cli_sets(SHORT_MOTION)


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


def _is_python_child(args) -> bool:
    """Whether a Popen argv starts this venv's Python or one of its scripts (CLI, dask, pip)."""
    argv0 = args if isinstance(args, str | bytes | Path) else (args[0] if args else "")
    path = Path(str(argv0.decode() if isinstance(argv0, bytes) else argv0))
    return str(path) == sys.executable or path.parent == Path(sys.executable).parent


@pytest.fixture(autouse=True)
def _processes_only_where_marked(request, monkeypatch):
    """A test that starts a Python process (the CLI, a node, dask workers, pip) or a
    multiprocessing worker must carry ``@pytest.mark.subprocess``: the fast tier leaves
    those out, and an unmarked one would make it slow and load-sensitive."""
    if request.node.get_closest_marker("subprocess") is not None:
        yield
        return
    import multiprocessing.process
    import subprocess

    started: list[str] = []
    popen_init = subprocess.Popen.__init__
    process_start = multiprocessing.process.BaseProcess.start

    def counting_init(self, args, *rest, **kwargs):
        if _is_python_child(args):
            started.append(str(args))
        popen_init(self, args, *rest, **kwargs)

    def counting_start(self):
        started.append(f"multiprocessing {self.name}")
        process_start(self)

    monkeypatch.setattr(subprocess.Popen, "__init__", counting_init)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", counting_start)
    yield
    if started:
        pytest.fail(f"{request.node.nodeid} started a process without "
                    f"@pytest.mark.subprocess: {started[0][:200]}", pytrace=False)
