"""Campaign definition: distributions, keys, sampling design, validation, [montecarlo]."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from skidbench.bench.campaign.cli import build_campaign
from skidbench.bench.campaign.distributions import (
    DistributionError,
    parse_distribution,
    toml_value,
)
from skidbench.bench.campaign.plan import Campaign, CampaignError, parse_key, parse_vary
from skidbench.bench.campaign.section import parse_section
from skidbench.bench.cli import build_parser, main
from skidbench.bench.scenario import ScenarioError, load_raw, load_scenario
from skidbench.controllers.trajectory import DesiredTrajectory


def campaign(vary: dict[str, str], samples: int = 16, seed: int = 3, **kw) -> Campaign:
    return Campaign(base=load_raw(), overrides=tuple(kw.pop("overrides", ())),
                    vary=parse_vary(vary), samples=samples, seed=seed, **kw)


# ----------------------------------------------------------------- distributions
def test_distributions_parse_and_map_through_their_quantiles() -> None:
    u = np.array([0.0, 0.25, 0.5, 0.999])
    d = parse_distribution("uniform(2, 6)")
    assert d.ppf(u) == [2.0, 3.0, 4.0, pytest.approx(5.996)]
    assert d.checked_values() == [2.0, 6.0] and str(d) == "uniform(2.0, 6.0)"
    n = parse_distribution(" normal( 10 , 2 ) ")
    assert n.median() == pytest.approx(10.0)
    assert n.ppf(np.array([0.8413447460685429]))[0] == pytest.approx(12.0)  # +1 sd
    lo, hi = n.checked_values()  # unbounded: cut at the TAIL quantiles
    assert lo == pytest.approx(10 - 2 * 4.7534243, abs=1e-6) and hi == pytest.approx(
        10 + 2 * 4.7534243, abs=1e-6)
    assert n.ppf(np.array([0.0, 1.0])) == [lo, hi]  # never beyond what was checked
    c = parse_distribution("choice(0.5, 0.7, [0.9, 0.1, 0.9, 0.9])")
    assert c.ppf(np.array([0.0, 0.33, 0.34, 0.66, 0.67, 0.9999])) == [
        0.5, 0.5, 0.7, 0.7, [0.9, 0.1, 0.9, 0.9], [0.9, 0.1, 0.9, 0.9]]
    assert not c.numeric and parse_distribution("choice(1, 2)").numeric


def test_lognormal_takes_the_mean_and_sd_of_the_value_itself() -> None:
    d = parse_distribution("lognormal(55, 5)")
    law = d._law()
    assert law.mean() == pytest.approx(55.0, rel=1e-12)
    assert law.std() == pytest.approx(5.0, rel=1e-12)
    assert all(v > 0 for v in d.checked_values())
    values = d.ppf((np.arange(20000) + 0.5) / 20000)  # stratified: close to the law
    assert np.mean(values) == pytest.approx(55.0, rel=1e-3)
    assert np.std(values) == pytest.approx(5.0, rel=2e-2)


@pytest.mark.parametrize(("text", "match"), [
    ("gauss(1, 2)", "unknown distribution 'gauss'"),
    ("uniform(1)", "two finite numbers"),
    ("uniform(3, 1)", "a < b"),
    ("normal(1, 0)", "sd > 0"),
    ("normal(1, inf)", "two finite numbers"),
    ("lognormal(-1, 1)", "mean > 0"),
    ("uniform(a, b)", "cannot read the arguments"),
    ("choice()", "at least one value"),
    ("0.5", "not a distribution"),
])
def test_invalid_distributions_are_named(text: str, match: str) -> None:
    with pytest.raises(DistributionError, match=match):
        parse_distribution(text)


def test_toml_values_read_back_exactly() -> None:
    for v in (0.1 + 0.2, 1e-300, -2.5e17, 3, [0.9, 1 / 3, 0.9, 0.9], True):
        assert tomllib.loads(f"v = {toml_value(v)}")["v"] == v


# ----------------------------------------------------------------- keys and design
def test_keys_are_checked_against_the_scenario() -> None:
    assert parse_key(" ground.mu_s[02] ") == "ground.mu_s[2]"
    assert parse_key("robot.mass") == "robot.mass"
    for text, match in (("robot.colour", "unknown key robot.colour"),
                        ("robot.mass[1]", "one value, not one per wheel"),
                        ("ground.mu_k[5]", "1 to 4"), ("seed", "section.key"),
                        ("mass", "section.key")):
        with pytest.raises(CampaignError, match=match):
            parse_key(text)
    with pytest.raises(CampaignError, match="given twice"):
        parse_vary({"ground.mu_s[2]": "uniform(0.5,0.9)", "ground.mu_s[02]": "uniform(0,1)"})


def test_whole_keys_are_applied_before_single_wheels() -> None:
    c = campaign({"ground.mu_s[3]": "uniform(0.75, 0.8)", "ground.mu_s": "uniform(0.85, 0.9)",
                  "robot.mass": "uniform(50, 60)"}, samples=4)
    assert c.keys == ["ground.mu_s", "robot.mass", "ground.mu_s[3]"]
    for i, values in enumerate(c.values()):
        sc = load_scenario(overrides=c.sample_overrides(i, values))
        whole, mass, third = values
        assert sc.ground.mu_s == (whole, whole, third, whole)  # one draw for all, wheel 3 own
        assert sc.robot.mass == mass and sc.seed == c.sample_seed(i)


def test_latin_hypercube_puts_one_sample_in_each_stratum() -> None:
    n = 25
    c = campaign({"robot.mass": "uniform(40, 65)", "motion.v_d": "uniform(0.4, 0.9)",
                  "ground.C_s": "uniform(2000, 4000)"}, samples=n)
    u = c.design()
    assert u.shape == (n, 3) and ((u >= 0) & (u < 1)).all()
    for j in range(3):
        assert sorted(np.floor(u[:, j] * n).astype(int)) == list(range(n))
    rand = campaign({"robot.mass": "uniform(40, 65)"}, samples=n, sampling="random").design()
    assert sorted(np.floor(rand[:, 0] * n).astype(int)) != list(range(n))  # plain draws
    assert c.values() == campaign(dict(zip(c.keys, (str(k.dist) for k in c.vary),
                                           strict=True)), samples=n).values()  # seeded
    other = campaign({"robot.mass": "uniform(40, 65)"}, samples=n, seed=4).values()
    assert other != campaign({"robot.mass": "uniform(40, 65)"}, samples=n).values()
    seeds = {c.sample_seed(i) for i in range(n)}
    assert len(seeds) == n and seeds != {campaign({}, seed=4).sample_seed(i) for i in range(n)}


def test_no_varied_key_still_gives_samples_that_differ_by_seed() -> None:
    c = campaign({}, samples=3)
    assert c.values() == [(), (), ()]
    assert len({c.sample_seed(i) for i in range(3)}) == 3


# ----------------------------------------------------------------- validation
def test_a_support_the_scenario_rejects_stops_the_campaign() -> None:
    campaign({"robot.mass": "uniform(30, 80)"}).validate()
    with pytest.raises(CampaignError, match=r"robot\.mass=uniform\(-1\.0, 50\.0\): the value "
                       r"-1\.0 is rejected: robot\.mass must be > 0"):
        campaign({"robot.mass": "uniform(-1, 50)"}).validate()
    with pytest.raises(CampaignError, match=r"robot\.mass must be > 0"):  # normal's lower tail
        campaign({"robot.mass": "normal(55, 20)"}).validate()
    with pytest.raises(CampaignError, match=r"drives\.eta must be <= 1"):
        campaign({"drives.eta": "choice(0.7, 1.2)"}).validate()
    with pytest.raises(CampaignError, match=r"sim\.substeps takes integers; use choice"):
        campaign({"sim.substeps": "uniform(2, 4)"}).validate()
    with pytest.raises(CampaignError, match=r"sim\.substeps must be an integer"):
        campaign({"sim.substeps": "choice(2, 3.5)"}).validate()
    campaign({"sim.substeps": "choice(2, 3)"}).validate()
    # mu_s down to 0.5 is valid with mu_k varied along (its median 0.4), not with mu_k 0.7
    campaign({"ground.mu_s": "uniform(0.5, 1.0)", "ground.mu_k": "uniform(0.3, 0.5)"}).validate()
    with pytest.raises(CampaignError, match="kinetic friction cannot exceed static"):
        campaign({"ground.mu_s": "uniform(0.5, 1.0)"}).validate()
    with pytest.raises(CampaignError, match="controllers"):
        campaign({}, controllers="AE").validate()
    with pytest.raises(CampaignError, match="base scenario is invalid"):
        campaign({}, overrides=["robot.mass=-3"]).validate()


def test_bad_input_exits_2_with_one_line_before_anything_runs(tmp_path, capsys) -> None:
    for vary in ("robot.mass=uniform(-1,50)", "robot.colour=uniform(1,2)",
                 "robot.mass=gauss(1,2)", "robot.mass"):
        out = tmp_path / "x"
        assert main(["montecarlo", "--vary", vary, "--samples", "2", "--workers", "0",
                     "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("skidbench: error: ") and "\n" not in err, err
        assert not (out / "samples.csv").exists() and not (out / "campaign.json").exists()
    assert main(["montecarlo", "--vary", "robot.mass=uniform(40,60)", "--controllers", "AX",
                 "--workers", "0", "--out", str(tmp_path / "y")]) == 2
    assert "--controllers 'AX'" in capsys.readouterr().err


# ----------------------------------------------------------------- [montecarlo] and --set
SECTION = """
[robot]
mass = 60.0

[montecarlo]
samples = 7
seed = 11
controllers = "BD"
estimator = "ideal"

[montecarlo.vary]
"ground.mu_s[2]" = "uniform(0.75, 0.9)"
"robot.com_x" = "uniform(-0.05, 0.0)"

[montecarlo.vary.motion]
v_d = "uniform(0.4, 0.8)"
"""


def test_the_scenario_file_section_and_options_merge(tmp_path) -> None:
    path = tmp_path / "mc.toml"
    path.write_text(SECTION)
    assert load_scenario(path).robot.mass == 60.0  # physics ignores [montecarlo]
    settings = parse_section(load_raw(path))
    assert settings["vary"] == {"ground.mu_s[2]": "uniform(0.75, 0.9)",
                                "robot.com_x": "uniform(-0.05, 0.0)",
                                "motion.v_d": "uniform(0.4, 0.8)"}
    args = build_parser().parse_args(["montecarlo", "--scenario", str(path), "--out", "o"])
    c = build_campaign(args)
    assert (c.samples, c.seed, c.controllers, c.estimator) == (7, 11, "BD", "ideal")
    assert c.base["robot"]["mass"] == 60.0 and "montecarlo" not in c.base
    args = build_parser().parse_args([
        "montecarlo", "--scenario", str(path), "--samples", "3", "--controllers", "abcd",
        "--vary", "motion.v_d=choice(0.5,0.6)", "--vary", "robot.mass=uniform(50,70)",
        "--out", "o"])
    c = build_campaign(args)
    assert (c.samples, c.seed, c.controllers) == (3, 11, "ABCD")
    assert {k.name: str(k.dist) for k in c.vary} == {
        "robot.com_x": "uniform(-0.05, 0.0)", "motion.v_d": "choice(0.5, 0.6)",
        "robot.mass": "uniform(50.0, 70.0)", "ground.mu_s[2]": "uniform(0.75, 0.9)"}


@pytest.mark.parametrize(("table", "match"), [
    ("samples = 'many'", "montecarlo.samples must be an integer"),
    ("colour = 1", "unknown key montecarlo.colour"),
    ("vary = 3", "table of KEY"),
    ("[montecarlo.vary]\n'robot.mass' = 50", "must be a string"),
])
def test_section_errors_name_the_key(table: str, match: str) -> None:
    with pytest.raises(CampaignError, match=match):
        parse_section(tomllib.loads("[montecarlo]\n" + table))


def test_single_wheel_overrides_reach_the_scenario() -> None:
    sc = load_scenario(overrides=["ground.mu_s[2]=0.8", "ground.mu_k[4]=0.3"])
    assert sc.ground.mu_s == (0.9, 0.8, 0.9, 0.9) and sc.ground.mu_k == (0.7, 0.7, 0.7, 0.3)
    sc = load_scenario(overrides=["ground.mu_s=[1.0,0.95,0.9,0.85]", "ground.mu_s[1]=0.8"])
    assert sc.ground.mu_s == (0.8, 0.95, 0.9, 0.85)
    for bad, match in (("robot.mass[1]=50", "only ground.mu_k and ground.mu_s"),
                       ("ground.mu_s[5]=0.5", r"elements \[1\]..\[4\]"),
                       ("ground.mu_z[1]=0.5", "unknown key ground.mu_z")):
        with pytest.raises(ScenarioError, match=match):
            load_scenario(overrides=[bad])
    assert math.isclose(load_scenario().ground.mu_s[1], 0.9)  # the default is untouched


def test_the_shipped_terrain_campaign_is_valid_and_found_by_name() -> None:
    args = build_parser().parse_args(["montecarlo", "--scenario", "terrain_campaign",
                                      "--out", "o"])
    c = build_campaign(args)  # every support end validated
    assert c.scenario_file is not None and c.scenario_file.endswith("terrain_campaign.toml")
    assert (c.samples, c.controllers, c.estimator) == (400, "ABCD", "ekf")
    assert {"ground.mu_s[1]", "ground.mu_s[4]", "ground.mu_k", "ground.C_s", "robot.mass",
            "robot.com_x", "robot.com_y", "motion.v_d", "motion.R_t",
            "ground.patches[0].x_min", "ground.patches[0].mu_s"} <= set(c.keys)
    for i, values in enumerate(c.values()[:40]):  # the sampled manoeuvres are feasible
        sc = load_scenario(c.scenario_file, c.sample_overrides(i, values))
        assert DesiredTrajectory(sc.motion.spec).duration > 0
        patch = sc.ground.patches[0]  # the low-friction patch where the robot turns
        assert patch.value("mu_s") == values[c.keys.index("ground.patches[0].mu_s")]
        assert patch.value("mu_s") < min(sc.ground.mu_s)
