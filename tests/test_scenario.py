"""Scenario loading, validation and overrides."""

from __future__ import annotations

import pytest
from skidbench.bench.scenario import ScenarioError, load_scenario, parameter_table
from skidbench.bench.terrain import SURFACES


def test_default_matches_design(scenario) -> None:
    assert scenario.robot.mass == 55.0
    assert scenario.ground.mu_s == (0.9,) * 4
    assert scenario.drives.n == 81.4
    assert scenario.control.Ts == 0.005
    assert scenario.wheel_spin_inertia == pytest.approx(0.04 + 81.4**2 * 1.34e-5)


@pytest.mark.parametrize("override, key", [
    ("robot.mass=-1", "robot.mass"),
    ("robot.wheel_radius=0", "robot.wheel_radius"),
    ("ground.mu_k=0.95", "ground.mu_k[1]"),
    ("robot.colour=3", "robot.colour"),
    ("nosuch.key=1", "nosuch.key"),
    ("drives.eta=1.5", "drives.eta"),
    ("ground.mu_s=[0.9,0.9]", "ground.mu_s"),
    ("ground.mu_s='a'", "ground.mu_s[1]"),
    ("sim.substeps=1.5", "sim.substeps"),
])
def test_bad_values_name_their_key(override: str, key: str) -> None:
    with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(overrides=[override])


def test_per_wheel_friction() -> None:
    sc = load_scenario(overrides=["ground.mu_s=[0.9,0.1,0.9,0.9]",
                                  "ground.mu_k=[0.7,0.05,0.7,0.7]"])
    assert sc.ground.mu_s == (0.9, 0.1, 0.9, 0.9)
    assert sc.ground.mu_k[1] == 0.05


def test_scenario_file_merges_with_defaults(tmp_path) -> None:
    f = tmp_path / "s.toml"
    f.write_text("[robot]\nmass = 60.0\n[motion]\nR_t = -2.0\n")
    sc = load_scenario(f)
    assert sc.robot.mass == 60.0 and sc.motion.R_t == -2.0 and sc.robot.track == 0.5


def test_file_errors(tmp_path) -> None:
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nmass = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
    unknown = tmp_path / "u.toml"
    unknown.write_text("[robots]\nmass = 1\n")
    with pytest.raises(ScenarioError, match="robots"):
        load_scenario(unknown)


def test_every_parameter_documented() -> None:
    table = parameter_table()
    sc = load_scenario().to_dict()
    for section, values in sc.items():
        if isinstance(values, dict):
            for key in values:
                assert f"| {section}.{key} |" in table
    parameters, surfaces = table.split("\n\n", 1)
    for row in parameters.splitlines()[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 4 and all(cells), row  # key, default, unit, source
    rows = [r for r in surfaces.splitlines() if r.startswith("| ")][1:]
    assert len(rows) == len(SURFACES)
    for row, name in zip(rows, SURFACES, strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[0] == name and len(cells) == 7 and all(cells), row  # with both sources
