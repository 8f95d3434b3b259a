"""[controller_model]: what the controllers believe is not the plant (issue: perfect knowledge).

The plant runs on [drives]/[robot] (the truth), the controllers on [controller_model] (the
belief, default the nominal values); --set, sweeps and campaigns change the truth only,
unless they name a controller_model.* key.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from skidbench.bench.campaign.plan import Campaign, parse_vary
from skidbench.bench.scenario import (
    BELIEF_SOURCES,
    ScenarioError,
    apply_overrides,
    from_dict,
    load_raw,
    load_scenario,
)
from skidbench.bench.simulate import run_direct

QUICK = ["motion.L1=0.6", "motion.L2=0.6", "motion.R_t=1.0", "motion.phi=0.8",
         "motion.settle_time=0.2"]


def test_the_default_belief_is_the_nominal_robot() -> None:
    sc = load_scenario()
    for key, (section, source) in BELIEF_SOURCES.items():
        assert getattr(sc.controller_model, key) == getattr(getattr(sc, section), source), key
    assert sc.controller_model.drive == sc.drives.model
    assert sc.controller_model.geometry == sc.robot.geometry


def test_overrides_change_the_truth_only_unless_they_name_the_belief() -> None:
    sc = load_scenario(overrides=["drives.k_e=0.03", "robot.track=0.55"])
    assert (sc.drives.k_e, sc.robot.track) == (0.03, 0.55)
    assert (sc.controller_model.k_e, sc.controller_model.track) == (0.0302, 0.50)
    sc = load_scenario(overrides=["controller_model.k_e=0.0257"])
    assert (sc.drives.k_e, sc.controller_model.k_e) == (0.0302, 0.0257)
    with pytest.raises(ScenarioError, match=r"controller_model\.eta must be <= 1"):
        load_scenario(overrides=["controller_model.eta=1.2"])
    with pytest.raises(ScenarioError, match=r"unknown key controller_model\.mass"):
        load_scenario(overrides=["controller_model.mass=50"])


def test_a_scenario_files_own_robot_is_its_nominal_belief(tmp_path) -> None:
    path = tmp_path / "other_motor.toml"
    path.write_text("[drives]\nk_m = 0.0401\nk_e = 0.0401\n[robot]\nwheel_radius = 0.15\n"
                    "[controller_model]\nk_e = 0.036\n")
    sc = load_scenario(path, ["drives.k_m=0.05"])
    assert sc.drives.k_m == 0.05 and sc.controller_model.k_m == 0.0401  # the file's nominal
    assert sc.controller_model.k_e == 0.036  # the file's own belief
    assert sc.controller_model.wheel_radius == 0.15 == sc.robot.wheel_radius
    assert sc.controller_model.R_a == sc.drives.R_a == 0.316  # neither given: the default


def test_campaign_samples_vary_the_truth_and_keep_the_belief_nominal() -> None:
    c = Campaign(base=load_raw(), overrides=(), samples=6, seed=2,
                 vary=parse_vary({"drives.k_e": "uniform(0.025, 0.035)",
                                  "controller_model.R_a": "uniform(0.3, 0.33)"}))
    c.validate()
    for i, values in enumerate(c.values()):
        sc = from_dict(apply_overrides(dict(c.base), c.sample_overrides(i, values)))
        assert sc.drives.k_e == values[0] and sc.controller_model.k_e == 0.0302
        assert sc.controller_model.R_a == values[1] and sc.drives.R_a == 0.316


def _series(sc, letter: str) -> dict[str, np.ndarray]:
    return run_direct(sc, letter).recorder.arrays()


def test_a_wrong_drive_belief_changes_c_and_d_only() -> None:
    """k_e believed 15 % low: C/D's inverse model (back-EMF feed-forward, current clip)
    changes their commands; A/B do not use the drive model and run bit-identically."""
    truth = load_scenario(overrides=QUICK)
    wrong = load_scenario(overrides=[*QUICK, "controller_model.k_e=0.02567"])
    assert wrong.drives == truth.drives  # the plant is the same
    for letter in "ABCD":
        a, b = _series(truth, letter), _series(wrong, letter)
        same = all(np.array_equal(a[f"u_cmd{j}"], b[f"u_cmd{j}"]) for j in range(1, 5))
        if letter in "AB":
            assert same, letter
        else:
            du = max(np.max(np.abs(a[f"u_cmd{j}"] - b[f"u_cmd{j}"])) for j in range(1, 5))
            assert du > 0.5, letter  # volts: the feed-forward is 15 % short


def test_a_wrong_geometry_belief_changes_every_controller() -> None:
    """The inverse kinematics use the believed track: A-D all command differently."""
    truth = load_scenario(overrides=QUICK)
    wrong = load_scenario(overrides=[*QUICK, "controller_model.track=0.55"])
    for letter in "AD":
        a, b = _series(truth, letter), _series(wrong, letter)
        assert not np.array_equal(a["u_cmd1"], b["u_cmd1"]), letter


def test_the_plant_ignores_the_belief() -> None:
    """A belief change never reaches the plant: open-loop physics identical."""
    from skidbench.bench.plant.plant import Plant

    truth = load_scenario()
    wrong = dataclasses.replace(truth, controller_model=dataclasses.replace(
        truth.controller_model, k_e=0.02, R_a=0.4, wheel_radius=0.1))
    p, q = Plant(truth), Plant(wrong)
    for _ in range(100):
        p.step([8.0, 12.0, 8.0, 12.0], 0.005)
        q.step([8.0, 12.0, 8.0, 12.0], 0.005)
    assert np.array_equal(p.y, q.y)


def test_the_bus_controller_node_gets_the_belief() -> None:
    from skidbench.bench.can_run import make_controller
    from skidbench.canbus.interfaces import open_bus
    from skidbench.canbus.port import CanPort

    from skidbench import dbc

    sc = load_scenario(overrides=["controller_model.k_e=0.025", "controller_model.n=70",
                                  "controller_model.track=0.52"])
    bus = open_bus("virtual", "belief-test")
    try:
        node = make_controller(sc, "C", CanPort(bus, dbc.default_codec()), "lockstep", None,
                               None)
        assert node.law.drive == sc.controller_model.drive != sc.drives.model
        assert node.law.geometry.W == 0.52 and node.cfg.gear_ratio == 70
    finally:
        bus.shutdown()
