"""The paper manoeuvre (A-D, direct loop, ideal estimator) against its recorded results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

MAKE_GOLDEN = Path(__file__).resolve().parent / "golden" / "make_golden.py"


@pytest.fixture(scope="module")
def golden(load_script):
    return load_script(MAKE_GOLDEN)


def test_paper_manoeuvre_matches_the_golden_file(golden) -> None:
    """Final state, every index and the energy ledger within 1e-6 relative, per controller."""
    want = json.loads(golden.GOLDEN.read_text())
    assert set(want) == set(golden.CONTROLLERS)
    diffs = golden.differences(golden.compute(), want)
    bad = {f"{c} {g}": v for c, groups in diffs.items() for g, v in groups.items()
           if not v[1] <= golden.REL_TOL}
    assert not bad, f"differences above {golden.REL_TOL:g}: {bad}"


def test_golden_comparison_can_fail(golden) -> None:
    """A change of one index by 1e-5 relative is caught."""
    want = json.loads(golden.GOLDEN.read_text())
    fresh = json.loads(golden.GOLDEN.read_text())
    fresh["B"]["metrics"]["e_p_max"] *= 1 + 1e-5
    diffs = golden.differences(fresh, want)
    assert diffs["B"]["metrics"][0] == "e_p_max"
    assert diffs["B"]["metrics"][1] == pytest.approx(1e-5, rel=1e-3)
    assert diffs["A"]["metrics"][1] == 0.0
