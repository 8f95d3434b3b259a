"""The built wheel, installed as a user would: a fresh venv, far from the source tree.

The wheel is built from a copy of what a distribution is made of (pyproject.toml,
README.md, LICENSE and the source roots), so nothing in the working tree but those
can reach it; it is installed with the lock file as constraints into a new venv,
and every command runs from another directory with PYTHONPATH cleared. Checked:
the wheel holds every module and every data file of the source roots, every
installed module imports (from the venv, not the tree), ``skidbench --version``,
``python -m skidbench --version``, a short bus run and the README's API example.
Dependencies come from pip's cache (about 20 s); with no package index reachable
the installed-wheel tests skip and say so.
"""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.subprocess]

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements" / "lock.txt"
DISTRIBUTION_FILES = ("pyproject.toml", "setup.py", "README.md", "LICENSE")
NOT_SHIPPED = ("__pycache__",)
TINY = {"motion.L1": 0.02, "motion.L2": 0.02, "motion.R_t": 1.0, "motion.phi": 0.05,
        "motion.v_d": 0.2, "motion.a_max": 4.0, "motion.eps_max": 8.0}
"""A 0.5 s manoeuvre, as tests/test_api.py runs the README example."""
NO_INDEX = ("NewConnectionError", "Network is unreachable", "Temporary failure in name resolution",
            "Max retries exceeded", "ProxyError", "Connection refused", "ConnectTimeoutError")
"""pip's words for a package index it cannot reach."""


def source_roots() -> list[str]:
    """The source folders setup.py maps into the namespace (``skidbench``, ``bench``, ...)."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    (folders,) = [ast.literal_eval(node.value) for node in ast.walk(tree)
                  if isinstance(node, ast.Assign)
                  and any(getattr(t, "id", "") == "SOURCE_FOLDERS" for t in node.targets)]
    roots = ["skidbench", *folders]
    assert all((ROOT / r / "__init__.py").is_file() for r in roots)
    return roots


def wheel_path(root: str) -> str:
    """Where a source folder's files lie in the wheel: skidbench/ itself, the others below it."""
    return root if root == "skidbench" else f"skidbench/{root}"


def module_name(root: str) -> str:
    return wheel_path(root).replace("/", ".")


def source_files(roots: list[str]) -> set[str]:
    """Every file of the source roots a wheel must carry, as wheel paths
    (``skidbench/dbc/granite.dbc``)."""
    return {f"{wheel_path(r)}/{p.relative_to(ROOT / r).as_posix()}"
            for r in roots for p in (ROOT / r).rglob("*")
            if p.is_file() and not any(part in NOT_SHIPPED for part in p.parts)}


def run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 120
        ) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built (``python -m build``) from a copy of the distribution's files."""
    src = tmp_path_factory.mktemp("src")
    for name in DISTRIBUTION_FILES:
        shutil.copy2(ROOT / name, src / name)
    for root in source_roots():
        shutil.copytree(ROOT / root, src / root, ignore=shutil.ignore_patterns(*NOT_SHIPPED))
    dist = tmp_path_factory.mktemp("dist")
    done = run([sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(src)],
               src, clean_env())
    if done.returncode != 0 and any(word in done.stdout + done.stderr for word in NO_INDEX):
        pytest.skip("no package index reachable to fetch the build backend (setuptools)")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (found,) = dist.glob("skidbench-*.whl")
    return found


def clean_env(venv: Path | None = None) -> dict[str, str]:
    """The environment without PYTHONPATH or an active venv; ``venv``'s bin first on PATH."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "PYTHONSTARTUP")}
    if venv is not None:
        env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return env


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel and its dependencies (the lock as constraints) installed.

    The venv has no pip of its own: this interpreter's pip installs into it
    (``pip --python``), which saves bootstrapping one.
    """
    where = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where)], check=True)
    done = run([sys.executable, "-m", "pip", "--python", str(where / "bin" / "python"),
                "install", "-q", "--no-compile", "-c", str(LOCK), str(wheel)],
               where.parent, clean_env(), timeout=600)
    if done.returncode != 0 and any(word in done.stdout + done.stderr for word in NO_INDEX):
        pytest.skip("no package index reachable to install the dependencies")
    assert done.returncode == 0, done.stderr[-3000:]
    return where


@pytest.fixture(scope="module")
def elsewhere(tmp_path_factory) -> Path:
    """A working directory outside the source tree."""
    return tmp_path_factory.mktemp("elsewhere")


def test_the_wheel_holds_every_module_and_data_file(wheel) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(source_files(source_roots()) - names)
    assert missing == []
    # the packages (e.g. bench.faults, once forgotten), data files and typing markers
    assert {"skidbench/bench/faults/__init__.py", "skidbench/dbc/granite.dbc",
            "skidbench/firmware_model/eds/drive.eds", "skidbench/bench/scenarios/default.toml",
            "skidbench/__main__.py", "skidbench/py.typed"} <= names
    # one top-level import name: nothing else at the wheel's root but its metadata
    assert {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")} == {
        "skidbench"}
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("/METADATA"))).decode()
    assert re.search(r"^License-Expression: MIT$", meta, flags=re.M)
    assert any(n.endswith("/licenses/LICENSE") for n in names)


def test_the_source_file_list_sees_a_new_file(tmp_path) -> None:
    """The completeness check compares against the tree itself: any new file counts."""
    files = source_files(source_roots())
    assert "skidbench/bench/cli.py" in files and "skidbench/dbc/granite.dbc" in files
    assert not any("__pycache__" in f for f in files)


def test_every_installed_module_imports_from_the_venv(venv, elsewhere) -> None:
    script = (
        "import importlib, json, pkgutil, sys\n"
        f"roots = {[module_name(r) for r in source_roots()]!r}\n"
        "files = {}\n"
        "for root in roots:\n"
        "    pkg = importlib.import_module(root)\n"
        "    files[root] = pkg.__file__\n"
        "    for m in pkgutil.walk_packages(pkg.__path__, root + '.'):\n"
        "        files[m.name] = importlib.import_module(m.name).__file__\n"
        "print(json.dumps({'files': files, 'path': sys.path}))\n")
    done = run([str(venv / "bin" / "python"), "-c", script], elsewhere, clean_env(venv))
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout)
    assert "skidbench.bench.faults.run" in found["files"] and "skidbench.__main__" in found["files"]
    outside = {m: f for m, f in found["files"].items()
               if not Path(f).resolve().is_relative_to(venv.resolve())}
    assert outside == {}
    assert not [p for p in found["path"] if p and Path(p).resolve().is_relative_to(ROOT)]


def test_the_installed_commands_say_their_version(venv, elsewhere) -> None:
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    for cmd in ([str(venv / "bin" / "skidbench"), "--version"],
                [str(venv / "bin" / "python"), "-m", "skidbench", "--version"]):
        done = run(cmd, elsewhere, clean_env(venv))
        assert (done.returncode, done.stdout.strip()) == (0, f"skidbench {version}"), done.stderr


def test_a_short_bus_run_from_the_installed_wheel(venv, elsewhere) -> None:
    sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    done = run(["skidbench", "run", "--controller", "B", "-i", "virtual", "--quiet",
                "--out", "runs/b", *sets], elsewhere, clean_env(venv))
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = json.loads((elsewhere / "runs" / "b" / "metrics.json").read_text())
    assert metrics["complete"] is True and metrics["bus_interface"] == "virtual"
    assert (elsewhere / "runs" / "b" / "trace.log").stat().st_size > 0


def readme_example() -> str:
    section = (ROOT / "README.md").read_text().split("## Python API", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    return block


def test_the_readme_api_example_runs_from_the_installed_wheel(venv, elsewhere) -> None:
    """The example as written, on the 0.5 s manoeuvre (the scenario loader adds TINY); the
    report's figures (about 10 s, tested in tests/test_plots_report.py) are left out: the
    report writer records what it was given."""
    script = (
        "import json, skidbench, skidbench.bench.report\n"
        "load = skidbench.load_scenario\n"
        f"TINY = {TINY!r}\n"
        "skidbench.load_scenario = lambda path=None, overrides=None: "
        "load(path, {**TINY, **dict(overrides or {})})\n"
        "reports = []\n"
        "skidbench.bench.report.write_report = lambda out, metrics, *a: reports.append([str(out), "
        "sorted(metrics)])\n"
        f"exec(compile({readme_example()!r}, 'README.md', 'exec'), {{}})\n"
        "print('reports', json.dumps(reports))\n")
    done = run([str(venv / "bin" / "python"), "-c", script], elsewhere, clean_env(venv))
    assert done.returncode == 0, done.stderr[-3000:]
    assert re.search(r"^most accurate on the path: [ABCD]$", done.stdout, flags=re.M)
    assert (elsewhere / "runs" / "api" / "D.blf").stat().st_size > 0
    assert 'reports [["runs/api", ["A", "B", "C", "D"]]]' in done.stdout
