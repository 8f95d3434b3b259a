"""The compiled kernel's cache: a read-only install, a second process, no silent stall."""

from __future__ import annotations

import ctypes
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "canbus", "controllers", "firmware_model", "dbc")
"""Source folders copied as an installed wheel lays them out: skidbench/<folder>."""

PLANT_RUN = """
import os, sys
from pathlib import Path
import skidbench.bench.plant.plant as plant_mod
assert Path(plant_mod.__file__).is_relative_to(Path(sys.argv[1])), plant_mod.__file__
probe = Path(sys.argv[1]) / "skidbench" / "bench" / "plant" / "probe"
try:
    probe.write_text("x")
except OSError:
    pass
else:
    raise SystemExit(77)  # the copy is writable: the test would prove nothing
from skidbench.bench.plant.jit import CACHE_DIR, cache_misses
from skidbench.bench.plant.plant import Plant, _compiled_functions
from skidbench.bench.scenario import load_scenario
p = Plant(load_scenario())
p.step([6.0] * 4, 0.005)
hits = sum(sum(f.stats.cache_hits.values()) for f in _compiled_functions())
print(CACHE_DIR, cache_misses(_compiled_functions()), hits, p.snapshot().vx)
"""


def _read_only_copy(tmp: Path) -> Path:
    dst = tmp / "site"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "skidbench", dst / "skidbench", ignore=ignore)
    for name in PACKAGES:
        shutil.copytree(ROOT / name, dst / "skidbench" / name, ignore=ignore)
    for path in [dst, *dst.rglob("*")]:
        mode = path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)
        path.chmod(mode | stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH
                   | (stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH if path.is_dir() else 0))
    return dst


PR_CAPBSET_DROP = 24
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 1, 2


def _obey_file_modes() -> None:
    """In the child, before exec: root without the capabilities that bypass file modes."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _run(code: str, site: Path, cache: Path, *args: str) -> subprocess.CompletedProcess:
    """Run ``code`` with only the read-only copy importable.

    Root writes anywhere, so as root the child drops the capabilities that
    bypass file modes (it then obeys them as any user would).
    """
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env.update(PYTHONPATH=str(site), XDG_CACHE_HOME=str(cache), HOME=str(cache),
               PYTHONDONTWRITEBYTECODE="1")
    preexec = _obey_file_modes if os.geteuid() == 0 else None
    try:
        res = subprocess.run([sys.executable, "-c", code, str(site), *args], env=env,
                             cwd=str(cache), capture_output=True, text=True, timeout=600,
                             preexec_fn=preexec)
    except subprocess.SubprocessError as exc:
        pytest.skip(f"cannot drop root's file-mode capabilities here: {exc}")
    if res.returncode == 77:
        pytest.skip("the read-only copy is writable for this user: nothing to prove")
    return res


@pytest.fixture()
def site(tmp_path):
    yield _read_only_copy(tmp_path)
    for path in [tmp_path, *tmp_path.rglob("*")]:  # let pytest clean up
        path.chmod(path.stat().st_mode | stat.S_IWUSR)


def _writable_dir(path: Path) -> Path:
    path.mkdir()
    return path


@pytest.mark.subprocess
@pytest.mark.slow
def test_read_only_install_compiles_once_into_the_user_cache(site, tmp_path) -> None:
    cache = _writable_dir(tmp_path / "home")
    first = _run(PLANT_RUN, site, cache)
    assert first.returncode == 0, first.stderr
    cache_dir, misses, _hits, vx = first.stdout.split()
    assert Path(cache_dir).is_relative_to(cache)
    assert int(misses) > 0
    # the one line that says the first run compiles, and how long it took
    lines = [ln for ln in first.stderr.splitlines() if "physics kernel" in ln]
    assert len(lines) == 1 and "compiled in" in lines[0] and " s (" in lines[0], first.stderr
    assert any(p.suffix == ".nbi" for p in Path(cache_dir).rglob("*"))
    assert not any(p.name == "__pycache__" for p in site.rglob("*"))
    second = _run(PLANT_RUN, site, cache)
    assert second.returncode == 0, second.stderr
    cache_dir2, misses2, hits2, vx2 = second.stdout.split()
    assert cache_dir2 == cache_dir and int(misses2) == 0 and int(hits2) > 0
    assert "physics kernel" not in second.stderr
    assert vx2 == vx


@pytest.mark.subprocess
def test_no_writable_cache_still_runs(site, tmp_path) -> None:
    """Nowhere to write: compiled in memory, with a warning; same numbers."""
    cache = tmp_path / "nocache"
    cache.mkdir()
    cache.chmod(0o555)
    code = ("import sys; from skidbench.bench.plant.jit import CACHE_WRITABLE; "
            "from skidbench.bench.plant.tyre import friction; "
            "print(CACHE_WRITABLE, friction(0.9, 0.7, 0.2, 0.5))")
    res = _run(code, site, cache)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", repr(0.9 * 0.9)]
    assert "cannot write the kernel cache" in res.stderr


def test_cache_directory_follows_the_sources(monkeypatch) -> None:
    from skidbench.bench.plant import jit

    assert jit.CACHE_DIR.name == f"kernel-{jit.source_hash()}"
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere")
    assert jit.cache_dir().parent == Path("/somewhere/skidbench")


@pytest.mark.wallclock
def test_compile_notice_one_line_only_when_compiling() -> None:
    import io
    import time
    from types import SimpleNamespace

    from skidbench.bench.plant import jit

    Fake = SimpleNamespace(stats=SimpleNamespace(cache_misses={}))  # a dispatcher's stats

    out = io.StringIO()
    with jit.compile_notice("thing", lambda: iter([Fake]), stream=out):
        pass
    assert out.getvalue() == ""  # nothing compiled: silent
    with jit.compile_notice("thing", lambda: iter([Fake]), stream=out):
        Fake.stats.cache_misses = {"sig": 1}
    assert out.getvalue().startswith("skidbench: compiled the thing in ")
    Fake.stats.cache_misses = {}
    out = io.StringIO()
    with jit.compile_notice("thing", lambda: iter([Fake]), stream=out, announce_after=0.01):
        time.sleep(0.2)
        Fake.stats.cache_misses = {"sig": 1}
    text = out.getvalue()
    assert text.count("\n") == 1 and text.startswith("skidbench: preparing the thing ...")
    assert " compiled in 0." in text and text.rstrip().endswith(")")
    Fake.stats.cache_misses = {}
    out = io.StringIO()  # slow but nothing compiled (a busy machine loading the cache)
    with jit.compile_notice("thing", lambda: iter([Fake]), stream=out, announce_after=0.01):
        time.sleep(0.2)
    assert out.getvalue().startswith("skidbench: preparing the thing ... loaded from the cache")
