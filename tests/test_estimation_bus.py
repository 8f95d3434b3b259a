"""B and D on the EKF over the bus: estimates only, figures in metrics.json."""

from __future__ import annotations

import json

import pytest
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.cli import main
from skidbench.bench.estimator_choice import make_estimator
from skidbench.bench.scenario import load_scenario
from skidbench.controllers.ekf import EkfEstimator
from skidbench.controllers.estimator import IdealEstimator


@pytest.fixture(scope="module")
def ekf_runs():
    sc = load_scenario()
    return {c: run_on_bus(sc, c, estimator=make_estimator(sc, "ekf")) for c in "ABCD"}


@pytest.mark.slow
def test_ekf_accuracy_over_the_bus(ekf_runs) -> None:
    for letter, run in ekf_runs.items():
        est = run.metrics["estimator"]
        assert est["kind"] == "EkfEstimator"
        assert est["rmse_vx"] <= 0.02, letter
        assert est["rmse_Omega"] <= 0.01, letter
        assert all(s <= 0.03 for s in est["rmse_slip"]), letter
        assert est["nees_in_bounds"] >= 0.9, letter


@pytest.mark.slow
def test_slip_compensation_keeps_its_advantage_with_the_ekf(ekf_runs) -> None:
    e = {c: r.metrics["e_p_max"] for c, r in ekf_runs.items()}
    for good in "BD":
        for bad in "AC":
            assert e[good] < 0.5 * e[bad], e


@pytest.mark.slow
def test_ekf_sees_no_truth(ekf_runs, short_overrides) -> None:
    """The reference frames are on the bus, but the EKF never reads them."""
    sc = load_scenario(overrides=short_overrides)
    from skidbench.bench.robot import RobotOptions

    with_ref = run_on_bus(sc, "B", estimator=make_estimator(sc, "ekf"))
    without = run_on_bus(sc, "B", estimator=make_estimator(sc, "ekf"),
                         options=RobotOptions(reference_pose=False))
    assert with_ref.outcome.exit_code == without.outcome.exit_code == 0
    assert with_ref.metrics["e_p_max"] == pytest.approx(without.metrics["e_p_max"], rel=1e-12)


@pytest.mark.slow
def test_estimator_choice(tmp_path, short_cli_sets) -> None:
    sc = load_scenario()
    assert isinstance(make_estimator(sc, "ekf"), EkfEstimator)
    assert isinstance(make_estimator(sc, "ideal"), IdealEstimator)
    with pytest.raises(ValueError, match="unknown estimator"):
        make_estimator(sc, "oracle")
    short = short_cli_sets
    assert main(["run", "--controller", "D", "--quiet", "--out", str(tmp_path / "e"),
                 *short]) == 0
    assert main(["run", "--controller", "D", "--quiet", "--estimator", "ideal",
                 "--out", str(tmp_path / "i"), *short]) == 0
    ekf = json.loads((tmp_path / "e" / "metrics.json").read_text())["estimator"]
    ideal = json.loads((tmp_path / "i" / "metrics.json").read_text())["estimator"]
    assert ekf["kind"] == "EkfEstimator" and ideal["kind"] == "IdealEstimator"
    assert ekf["rmse_vx"] > 10 * ideal["rmse_vx"]  # the ideal one reads the (quantised) truth
    # the NEES per component and of (v_x, v_y, Omega), with the shares within the bounds
    for key in ("nees_vx", "nees_vy", "nees_Omega", "nees3_mean"):
        assert 0.0 < ekf[key] < 20.0, (key, ekf[key])
        assert ideal[key] is None, key  # no covariance, no NEES
    for key in ("nees_vx_in_bounds", "nees_vy_in_bounds", "nees_Omega_in_bounds",
                "nees3_in_bounds"):
        assert 0.5 <= ekf[key] <= 1.0, (key, ekf[key])
