"""The EKF's consistency in the closed loop: a Monte-Carlo NEES check on short runs.

The whole set (the paper run, the shipped scenarios, manoeuvre variants, with and
without GNSS) is benchmarks/ekf_consistency.py; here a short manoeuvre (3 s) over
six noise seeds. For a consistent filter the NEES of (v_x, v_y, Omega) averaged
over N independent runs at one cycle is chi2_{3N}/N (each component's z^2 is
chi2_N/N), so it lies in the two-sided 95 % band at about 95 % of the cycles; the
cycles are correlated, so the share fluctuates from run set to run set and the test
asks for 85 %. The same check on a filter told the GNSS is twice as precise as it
is (overconfident) fails: the check can fail.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from skidbench.bench.ekf_accuracy import probed_run
from skidbench.bench.estimator_scoring import COMPONENTS, chi2_bound, consistency
from skidbench.bench.scenario import load_scenario

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
# Its own 2.9 s manoeuvre, not conftest.SHORT_MOTION: the consistency statistics below
# (bands over SEEDS, MIN_SHARE) are of runs on this one.
SHORT = ["motion.L1=0.5", "motion.L2=0.3", "motion.phi=0.4", "motion.settle_time=0.2"]
SEEDS = range(1, 7)
MIN_SHARE = 0.85


def _band(dof: int, runs: int) -> tuple[float, float]:
    """Two-sided 95 % band of a NEES of ``dof`` averaged over ``runs`` runs."""
    return (chi2_bound(0.025, dof * runs) / runs, chi2_bound(0.975, dof * runs) / runs)


def _monte_carlo(ekf_changes: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per run and cycle: NEES3 (runs, n) and z^2 of v_x, v_y, Omega (runs, n, 3)."""
    sc = load_scenario(None, SHORT)
    nees, z2 = [], []
    for seed in SEEDS:
        _, probe = probed_run(sc, "B", seed=seed, ekf_changes=ekf_changes)
        nees.append(probe.nees3)
        z2.append((np.asarray(probe.err)[:, :3] / np.asarray(probe.sd3)) ** 2)
    return np.asarray(nees), np.asarray(z2)


def _shares(nees: np.ndarray, z2: np.ndarray) -> list[float]:
    """Share of cycles in the band: NEES3's, then each component's."""
    n = len(nees)
    lo, hi = _band(3, n)
    a = nees.mean(axis=0)
    out = [float(np.mean((a >= lo) & (a <= hi)))]
    lo1, hi1 = _band(1, n)
    for i in range(3):
        c = z2[:, :, i].mean(axis=0)
        out.append(float(np.mean((c >= lo1) & (c <= hi1))))
    return out


@pytest.fixture(scope="module")
def derived():
    return _monte_carlo()


def test_averaged_nees_stays_in_its_chi2_band(derived) -> None:
    nees, z2 = derived
    shares = _shares(nees, z2)
    assert min(shares) >= MIN_SHARE, dict(zip(("nees3", *COMPONENTS), shares, strict=True))
    # and on average near its expectation (3), neither conservative nor overconfident
    assert 2.0 <= nees.mean() <= 4.0, nees.mean()


def test_an_overconfident_filter_fails_the_same_check() -> None:
    nees, z2 = _monte_carlo({"gnss_vel_sigma": 0.01, "gnss_pos_sigma": 0.01})
    shares = _shares(nees, z2)
    assert shares[0] < 0.5, shares
    assert nees.mean() > 5.0


def test_consistency_figures_of_a_run() -> None:
    """consistency(): the mean z^2 per component, NEES3 and the within-bound shares."""
    err = np.array([[1.0, 0.0, 2.0], [0.0, 3.0, np.nan], [2.0, 0.0, 0.0]])
    sd = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [2.0, 1.0, 1.0]])
    c = consistency(err, sd, np.array([5.0, 9.0, 1.0]))
    assert c["nees_vx"] == pytest.approx((1 + 0 + 1) / 3)
    assert c["nees_vy"] == pytest.approx(3.0)
    assert c["nees_Omega"] == pytest.approx(2.0)  # the NaN cycle left out
    assert c["nees_vy_in_bounds"] == pytest.approx(2 / 3)  # 9 > 3.84
    assert c["nees3_mean"] == pytest.approx(5.0)
    assert c["nees3_in_bounds"] == pytest.approx(2 / 3)  # 9 > 7.81
    assert chi2_bound(0.95, 3) == pytest.approx(7.8147, abs=1e-4)
    assert chi2_bound(0.95, 1) == pytest.approx(3.8415, abs=1e-4)
    none = consistency(np.full((2, 3), np.nan), np.full((2, 3), np.nan), np.full(2, np.nan))
    assert none["nees_vx"] is None and none["nees3_mean"] is None


def test_the_benchmark_prints_its_figures_against_the_targets(load_script, capsys) -> None:
    """benchmarks/ekf_consistency.py on one short run, with and without GNSS, and --seeds."""
    bench = load_script(ROOT / "benchmarks" / "ekf_consistency.py")
    short = [a for kv in SHORT for a in ("--set", kv)]
    code = bench.main(["--only", "paper", *short])
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith("paper")]
    assert [r[1] for r in rows] == ["yes", "denied"]
    assert all(0.0 < float(r[2]) < 20.0 for r in rows)  # NEES3 mean
    assert (code == 0) == out.rstrip().endswith("\n0 run(s) missed a target")
    assert bench.main(["--only", "paper", "--seeds", "2", *short]) == 0
    out = capsys.readouterr().out
    assert "seeds 1..2" in out and out.count("paper") == 2
