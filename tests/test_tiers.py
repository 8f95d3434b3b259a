"""The test tiers: conftest fails a test that starts a process without the marker."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent

pytestmark = pytest.mark.subprocess

CASES = '''
import subprocess, sys
import pytest

def test_unmarked_child():
    subprocess.run([sys.executable, "-c", "pass"], check=True)

@pytest.mark.subprocess
def test_marked_child():
    subprocess.run([sys.executable, "-c", "pass"], check=True)

def test_no_child():
    subprocess.run(["true"], check=True)  # not a Python process: no bench node
'''


def test_an_unmarked_test_that_starts_a_python_process_fails(tmp_path) -> None:
    (tmp_path / "test_cases.py").write_text(CASES)
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-p", "conftest", "-o", "addopts=", "-o", "markers=subprocess",
                           "--rootdir", str(tmp_path), str(tmp_path / "test_cases.py")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    out = done.stdout
    assert done.returncode == 1, out + done.stderr
    assert "3 passed, 1 error" in out, out  # the unmarked one errs at its teardown
    assert "ERROR test_cases.py::test_unmarked_child" in out, out
    assert "test_unmarked_child started a process without @pytest.mark.subprocess" in out, out
