"""python-can's own bus tests, run against ``skidbench`` and ``skidbench-unix``.

The tests come from python-can's source distribution of the installed version
(downloaded with pip once, into the user's cache; skipped, saying why, when the
package index cannot be reached), never from a copy in this repository. Each
file is run with only the interface name changed (the literal ``"virtual"``
becomes the interface under test), in a subprocess with a private runtime
directory, so no channel is shared with anything else. Only the tests that read
``VirtualBus`` internals (``bus.queue``) are deselected; every other test must pass.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.subprocess

VERSION = can.__version__
SUITE = ("back2back_test.py", "notifier_test.py", "simplecyclic_test.py",
         "contextmanager_test.py", "test_bus.py", "test_message_filtering.py",
         "zero_dlc_test.py")
HELPERS = ("__init__.py", "config.py", "message_helper.py", "data/__init__.py",
           "data/example_data.py")
DESELECTED = {
    "simplecyclic_test.py::SimpleCyclicSendTaskTest::test_cycle_time":
        "reads VirtualBus internals (bus2.queue.qsize())",
    "simplecyclic_test.py::SimpleCyclicSendTaskTest::test_restart_perodic_tasks":
        "reads VirtualBus internals (bus.queue.empty())",
    "back2back_test.py::BasicTestUdpMulticastBusIPv4":
        "python-can's udp_multicast bus, not the interface under test (its fixed "
        "multicast group is shared by the two runs, which then see each other's frames)",
    "back2back_test.py::BasicTestUdpMulticastBusIPv6":
        "python-can's udp_multicast bus, not the interface under test (as IPv4)",
}
"""The only python-can tests not run, with the reason (the socketcan and etas classes
skip themselves without their hardware)."""
DESELECTED_COUNT = 2 + 2 * 16
"""Two simplecyclic tests, and the 16 back2back tests of each udp_multicast class."""
INTERFACES = ("skidbench", "skidbench-unix")
RUN_TIMEOUT = 120.0


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "skidbench" / f"python-can-{VERSION}-tests"


def _download_tests() -> Path:
    """python-can's test files of this version, from its sdist (cached); skip if unreachable."""
    root = _cache_root()
    if (root / "test" / SUITE[0]).is_file() and (root / "complete").is_file():
        return root
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run(
            [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--no-binary", ":all:",
             "--disable-pip-version-check", f"python-can=={VERSION}", "-d", tmp],
            capture_output=True, text=True, timeout=300)
        sdists = sorted(Path(tmp).glob("python[_-]can-*.tar.gz"))
        if done.returncode != 0 or not sdists:
            lines = [ln for ln in (done.stderr + done.stdout).splitlines()
                     if ln.strip() and not ln.startswith("WARNING: Location")]
            pytest.skip(f"python-can {VERSION} sdist not downloadable from the package index: "
                        + (lines[-1].strip() if lines else f"pip exit {done.returncode}"))
        staging = Path(tempfile.mkdtemp(dir=tmp))
        with tarfile.open(sdists[0]) as tar:
            for member in tar.getmembers():
                parts = member.name.split("/", 1)
                if len(parts) == 2 and parts[1].startswith("test/") and (
                        parts[1][len("test/"):] in SUITE + HELPERS) and member.isfile():
                    target = staging / parts[1]
                    target.parent.mkdir(parents=True, exist_ok=True)
                    source = tar.extractfile(member)
                    assert source is not None
                    target.write_bytes(source.read())
        missing = [n for n in SUITE + HELPERS if not (staging / "test" / n).is_file()]
        assert not missing, f"python-can {VERSION} sdist lacks {missing}"
        (staging / "complete").write_text(VERSION)
        root.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(root, ignore_errors=True)
        os.replace(staging, root)
    return root


def _suite_for(interface: str, pristine: Path, where: Path) -> Path:
    """A copy of the tests with the interface name ``"virtual"`` replaced by ``interface``."""
    shutil.copytree(pristine / "test", where / "test")
    for name in SUITE:
        path = where / "test" / name
        text, n = re.subn(r'"virtual"', f'"{interface}"', path.read_text())
        assert n, f"{name}: no interface name to change"
        path.write_text(text)
    return where


def _pytest_args(where: Path) -> list[str]:
    return [sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", "-o", "addopts=",
            "--rootdir", str(where), "-W", "ignore::pytest.PytestUnknownMarkWarning"]


def _env(where: Path) -> dict[str, str]:
    """No CAN_* configuration or ~/.canrc of the user's; a private runtime dir and channel."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    run = where / "run"
    run.mkdir(mode=0o700, exist_ok=True)
    env["XDG_RUNTIME_DIR"] = str(run)
    env["CAN_CHANNEL"] = f"pycan-suite-{os.getpid()}"
    env["HOME"] = str(where)
    return env


@pytest.fixture(scope="module")
def suite_runs(tmp_path_factory) -> Iterator[dict[str, tuple[Path, subprocess.Popen[str]]]]:
    """Both interfaces' runs, started together (they mostly sleep)."""
    pristine = _download_tests()
    runs: dict[str, tuple[Path, subprocess.Popen[str]]] = {}
    for interface in INTERFACES:
        where = tmp_path_factory.mktemp(f"pycan-{interface}")
        _suite_for(interface, pristine, where)
        args = _pytest_args(where)
        for test in DESELECTED:
            args += ["--deselect", f"test/{test}"]
        args += [f"test/{name}" for name in SUITE]
        runs[interface] = (where, subprocess.Popen(
            args, cwd=where, env=_env(where), text=True, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT))
    yield runs
    for _, proc in runs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _finish(proc: subprocess.Popen[str], interface: str) -> str:
    try:
        out, _ = proc.communicate(timeout=RUN_TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"python-can's tests on {interface} took over {RUN_TIMEOUT} s:\n{out[-4000:]}")
    return out


@pytest.mark.parametrize("interface", INTERFACES)
def test_python_can_bus_tests_pass(suite_runs, interface) -> None:
    """Every python-can bus test passes; one that fails is run once more alone (several
    of them time sleeps and threads to 10 ms, which a loaded machine can miss), and
    must pass then."""
    where, proc = suite_runs[interface]
    out = _finish(proc, interface)
    summary = out.strip().splitlines()[-1] if out.strip() else ""
    failed = re.findall(r"^FAILED (\S+)", out, flags=re.M)
    assert proc.returncode == 0 or failed, (f"python-can {VERSION}'s tests did not run on "
                                            f"{interface}: {summary}\n{out[-6000:]}")
    if failed:
        again = subprocess.run(_pytest_args(where) + failed, cwd=where, env=_env(where),
                               text=True, capture_output=True, timeout=RUN_TIMEOUT)
        assert again.returncode == 0, (
            f"python-can {VERSION}'s bus tests fail on {interface} (twice): {failed}\n"
            f"{again.stdout[-6000:]}")
    passed = re.search(r"(\d+) passed", summary)
    assert passed and int(passed.group(1)) + len(failed) >= 45, f"too few tests ran: {summary}"
    assert f"{DESELECTED_COUNT} deselected" in summary, summary
