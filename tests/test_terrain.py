"""Ground patches: scenario keys, the kernel's geometry and blending, physics across an edge,
the shipped patch scenarios, overrides and campaign keys, the path figure."""

from __future__ import annotations

import itertools
import math

import matplotlib.pyplot as plt
import numpy as np
import pytest
from skidbench.bench import plots
from skidbench.bench.campaign.plan import Campaign, CampaignError, parse_key, parse_vary
from skidbench.bench.plant.constants import P_NPATCH
from skidbench.bench.plant.dynamics import N_STATE, VCX, W0, X, Y, rhs
from skidbench.bench.plant.loads import normal_forces, patch_radii
from skidbench.bench.plant.patches import ground_at, patch_weight, signed_distance, smooth_step
from skidbench.bench.plant.plant import Plant
from skidbench.bench.plant.reference import ReferencePlant
from skidbench.bench.scenario import (
    ScenarioError,
    apply_overrides,
    from_dict,
    load_raw,
    load_scenario,
    shipped_scenarios,
)
from skidbench.bench.terrain import SURFACES, pack_patches, scenario_outlines
from skidbench.controllers.trajectory import DesiredTrajectory

ICE = SURFACES["ice"]
RIGHT_ON_ICE = {"x_min": 0.5, "x_max": 3.0, "y_min": -1.0, "y_max": 0.0, "surface": "ice"}
"""An ice patch under the right-hand wheels (y < 0) of a robot driving along the X axis."""


def scenario_with(*patches: dict) -> object:
    raw = load_raw()
    raw["ground"]["patches"] = list(patches)
    return from_dict(raw)


def packed(*patches: dict) -> np.ndarray:
    """The kernel's parameter vector of a scenario with these patches."""
    from skidbench.bench.plant.constants import PlantConstants

    return PlantConstants.from_scenario(scenario_with(*patches)).packed


# ----------------------------------------------------------------- scenario keys
def test_rectangles_polygons_surfaces_and_explicit_values() -> None:
    sc = scenario_with(
        {"x_min": 0.0, "x_max": 2.0, "y_min": -1.0, "y_max": 1.0, "surface": "ice",
         "mu_s": 0.12},
        {"polygon": [[0, 0], [1, 0], [0, 1]], "mu_k": 0.1, "C_s": 2000.0, "name": "corner"})
    ice, corner = sc.ground.patches
    assert ice.vertices == ((0.0, -1.0), (2.0, -1.0), (2.0, 1.0), (0.0, 1.0))
    assert ice.value("mu_s") == 0.12  # an explicit key over the surface's value
    assert ice.value("mu_k") == ICE.mu_k and ice.value("rolling_resistance") == 0.013
    assert ice.value("eps_r") == pytest.approx((1 - 0.07 / 0.1) / 1.11)
    assert ice.value("C_s") is None  # not set: the value underneath
    assert corner.value("mu_s") is None and corner.value("mu_k") == 0.1
    assert (ice.label, corner.label) == ("ice", "corner")
    # the scenario dict reads back to the same patches
    raw = load_raw()
    raw["ground"]["patches"] = sc.to_dict()["ground"]["patches"]
    assert from_dict(raw).ground.patches == sc.ground.patches


@pytest.mark.parametrize(("patch", "match"), [
    ({"x_min": 0, "x_max": 1, "y_min": 0, "y_max": 1, "polygon": [[0, 0], [1, 0], [0, 1]]},
     "not both"),
    ({"x_min": 0, "x_max": 1, "y_min": 0}, "missing y_max"),
    ({"x_min": 1, "x_max": 0, "y_min": 0, "y_max": 1}, "x_min < x_max"),
    ({"polygon": [[0, 0], [1, 1], [2, 2]]}, "encloses no area"),
    ({"polygon": [[0, 0], [1, 1]]}, "at least 3"),
    ({"polygon": [[0, 0], [1, 0], [0, 1]], "mu": 0.3}, r"unknown key ground.patches\[0\].mu"),
    ({"polygon": [[0, 0], [1, 0], [0, 1]], "surface": "mud"}, "unknown surface"),
    ({"polygon": [[0, 0], [1, 0], [0, 1]], "mu_s": -0.1}, r"patches\[0\].mu_s must be > 0"),
    ({"polygon": [[0, 0], [1, 0], [0, 1]], "mu_s": 0.3}, "mu_k underneath; give mu_k too"),
    ({"polygon": [[0, 0], [1, 0], [0, 1]], "mu_s": 0.3, "mu_k": 0.4}, "exceeds mu_s"),
])
def test_bad_patches_name_their_key(patch: dict, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        scenario_with(patch)


def test_overrides_reach_a_patch_and_leave_the_base_alone() -> None:
    raw = load_raw()
    raw["ground"]["patches"] = [dict(RIGHT_ON_ICE)]
    out = apply_overrides(raw, ["ground.patches[0].mu_s=0.2", "ground.patches[0].x_min=1.5"])
    sc = from_dict(out)
    assert sc.ground.patches[0].value("mu_s") == 0.2
    assert sc.ground.patches[0].vertices[0] == (1.5, -1.0)
    assert raw["ground"]["patches"][0] == RIGHT_ON_ICE  # the base is not changed
    for bad, match in (("ground.patches[1].mu_s=0.2", r"patches\[0\] to \[0\]"),
                       ("ground.patches[0].grip=1", "unknown patch key grip"),
                       ("ground.tiles[0].mu_s=1", "unknown key")):
        with pytest.raises(ScenarioError, match=match):
            apply_overrides(raw, [bad])
    with pytest.raises(ScenarioError, match=r"no \[\[ground.patches\]\]"):
        apply_overrides(load_raw(), ["ground.patches[0].mu_s=0.2"])


def test_shipped_scenarios_are_found_by_name() -> None:
    assert {"split_mu.toml", "wet_patch.toml", "default.toml"} <= set(shipped_scenarios())
    assert load_scenario("split_mu").ground.patches[0].surface == "ice"
    assert load_scenario("wet_patch.toml").ground.patches[0].surface == "wet concrete"
    with pytest.raises(ScenarioError, match=r"shipped: default\.toml"):
        load_scenario("no_such_scenario")


# ----------------------------------------------------------------- kernel geometry
def test_signed_distance_and_the_blend_across_an_edge() -> None:
    P = packed({"x_min": 0.0, "x_max": 1.0, "y_min": 0.0, "y_max": 1.0, "mu_s": 0.5,
                "mu_k": 0.4})
    FIRST = P_NPATCH + 1  # after the count
    start = FIRST + 11  # the patch header
    assert signed_distance(P, start, 4, 0.5, 0.5) == pytest.approx(0.5)
    assert signed_distance(P, start, 4, 2.0, 0.5) == pytest.approx(-1.0)
    assert signed_distance(P, start, 4, 1.0, 0.3) == pytest.approx(0.0, abs=1e-15)
    width = 0.05
    assert patch_weight(P, FIRST, 1.0, 0.5, width) == pytest.approx(0.5)  # half on, at the edge
    assert patch_weight(P, FIRST, 1.0 - width / 2, 0.5, width) == pytest.approx(1.0, abs=1e-12)
    assert patch_weight(P, FIRST, 1.0 + width / 2, 0.5, width) == pytest.approx(0.0, abs=1e-12)
    assert patch_weight(P, FIRST, 1.0 - 0.6 * width, 0.5, width) == 1.0  # fully on
    assert patch_weight(P, FIRST, 1.0 + 0.6 * width, 0.5, width) == 0.0
    xs = np.linspace(0.9, 1.1, 2001)
    w = np.array([patch_weight(P, FIRST, float(x), 0.5, width) for x in xs])
    assert np.all(np.diff(w) <= 0)  # monotone from inside to outside
    slope = np.diff(w) / np.diff(xs)
    assert np.max(np.abs(np.diff(slope))) < 0.5  # no kink: the slope is continuous
    assert smooth_step(0.5) == 0.5 and smooth_step(-1.0) == 0.0 and smooth_step(2.0) == 1.0


def test_later_patches_override_and_unset_properties_come_from_underneath() -> None:
    P = packed({"x_min": 0, "x_max": 2, "y_min": 0, "y_max": 2, "mu_s": 0.5, "mu_k": 0.4,
                "rolling_resistance": 0.05},
               {"x_min": 1, "x_max": 3, "y_min": 0, "y_max": 2, "surface": "ice"},
               {"x_min": 2.5, "x_max": 4, "y_min": 0, "y_max": 2, "C_s": 1500.0})
    ground = (0.9, 0.7, 0.02, 3000.0, 2000.0, 0.2)
    width = 0.05
    assert ground_at(P, -1.0, 1.0, width, *ground) == ground  # outside every patch
    assert ground_at(P, 0.5, 1.0, width, *ground) == (0.5, 0.4, 0.05, 3000.0, 2000.0, 0.2)
    ice = (ICE.mu_s, ICE.mu_k, ICE.rolling_resistance, 3000.0, 2000.0, ICE.eps_r)
    assert ground_at(P, 1.5, 1.0, width, *ground) == pytest.approx(ice)  # over the first
    assert ground_at(P, 2.75, 1.0, width, *ground) == pytest.approx(
        (*ice[:3], 1500.0, 2000.0, ICE.eps_r))  # stiffness from the third, the rest ice
    mid = ground_at(P, 1.0, 1.0, width, *ground)  # on the ice edge inside the first patch
    assert mid[0] == pytest.approx(0.5 * (0.5 + ICE.mu_s))


def test_pack_layout_matches_the_kernel() -> None:
    sc = scenario_with(RIGHT_ON_ICE)
    numbers = pack_patches(sc.ground.patches)
    assert numbers[0] == 1.0 and numbers[1] == 4.0  # one patch of four vertices
    assert math.isnan(numbers[5])  # C_s not set
    assert numbers[8:12] == [0.5, 3.0, -1.0, 0.0]  # bounding box
    assert len(numbers) == 1 + 11 + 8


# ----------------------------------------------------------------- physics
def test_each_wheel_takes_the_ground_at_its_own_contact_point() -> None:
    from skidbench.bench.plant.constants import PlantConstants

    sc = scenario_with({**RIGHT_ON_ICE, "x_min": -1.0})  # the right wheels of a robot at rest
    p = PlantConstants.from_scenario(sc)
    y = np.zeros(N_STATE)
    y[VCX] = 0.3  # sliding forward on locked wheels
    Fz = normal_forces(p, 0.0, 0.0)
    _, c = rhs(p, y, [0.0] * 4, Fz, patch_radii(p, Fz))
    assert c.mu_k == pytest.approx([0.7, ICE.mu_k, 0.7, ICE.mu_k])
    assert c.f_r == pytest.approx([0.02, ICE.rolling_resistance, 0.02, ICE.rolling_resistance])
    for j in range(4):  # a locked wheel slides on mu_s (1 - eps_r v) at most
        mu = ICE.mu_s * (1 - ICE.eps_r * 0.3) if j in (1, 3) else 0.9 * (1 - 0.2 * 0.3)
        assert abs(c.Fx[j]) == pytest.approx(mu * Fz[j], rel=1e-9)
    y[X], y[Y] = 10.0, 10.0  # far away from the patch: the ground section everywhere
    _, c = rhs(p, y, [0.0] * 4, Fz, patch_radii(p, Fz))
    assert c.mu_k == pytest.approx([0.7] * 4)


def _start_rolling(plant: Plant, v: float, x0: float) -> None:
    y = plant.y
    y[VCX] = v
    y[W0:W0 + 4] = v / plant.p.r
    y[X] = x0
    plant.y = y
    plant.y0 = plant.y.copy()


@pytest.mark.slow
def test_crossing_an_ice_edge_keeps_the_ledger_and_agrees_with_radau() -> None:
    """Right-hand wheels from concrete onto ice at 0.3 m/s, then a left turn on the split
    (the rear right wheel crosses while turning): the friction falls over the contact
    length, the fast plant matches Radau (0.14 mm and 0.006 deg after 2.5 s; held to 0.5 mm
    and 0.02 deg) and the ledger closes over each crossing (0.002 % and 0.18 % of the
    energy put in meanwhile; held to 0.5 %)."""
    sc = scenario_with(RIGHT_ON_ICE)
    fast, ref = Plant(sc), ReferencePlant(sc, rtol=1e-8, atol=1e-9)
    for plant in (fast, ref):
        _start_rolling(plant, 0.4, 0.0)
    u = [6.8, 6.8, 6.8, 6.8]
    mu_right, travelled, ledgers = [], [], []
    for k in range(500):
        if k in (100, 300, 499):
            ledgers.append((fast.energy_ledger(), ref.energy_ledger()))
        if k == 300:
            u = [5.0, 9.0, 5.0, 9.0]  # and turn left with the right wheels on ice
        for plant in (fast, ref):
            plant.step(u, 0.005)
        s = fast.snapshot()
        Fz = list(s.Fz)
        _, c = rhs(fast.p, fast.y, u, Fz, patch_radii(fast.p, Fz))
        mu_right.append(c.mu_k[1])
        travelled.append(s.X + fast.p.wheel_x[1])  # the front-right contact's X
    a, b = fast.snapshot(), ref.snapshot()
    assert math.hypot(a.X - b.X, a.Y - b.Y) < 5e-4
    assert abs(math.degrees(a.psi - b.psi)) < 0.02
    assert b.psi > 0.05  # it turned
    mu = np.array(mu_right)
    assert mu[0] == 0.7 and mu[299] == pytest.approx(ICE.mu_k)
    assert np.all(np.diff(mu[:300]) <= 1e-12)  # falls monotonically
    blending = np.array(travelled)[(mu < 0.7 - 1e-9) & (mu > ICE.mu_k + 1e-9)]
    length = blending.max() - blending.min()
    assert 0.03 < length < 0.07  # over the contact length (about 5 cm)
    for (f0, r0), (f1, r1) in itertools.pairwise(ledgers):
        energy_in = f1["electric_in"] - f0["electric_in"]
        assert energy_in > 1.0
        assert abs(f1["residual"] - f0["residual"]) < 5e-3 * energy_in
        assert abs(r1["residual"] - r0["residual"]) < 1e-6 * energy_in


def test_the_shipped_patches_lie_where_their_scenarios_say() -> None:
    """split_mu: through the arc (heading 15-75 deg) the desired path puts the right wheels
    on ice and the left ones on concrete; wet_patch: all four on wet concrete."""
    for name, inside in (("split_mu", (1, 3)), ("wet_patch", (0, 1, 2, 3))):
        sc = load_scenario(name)
        p = Plant(sc).p
        P = p.packed
        surface = SURFACES[sc.ground.patches[0].surface]
        traj = DesiredTrajectory(sc.motion.spec)
        ground = (0.9, 0.7, 0.02, 3000.0, 2000.0, 0.2)
        samples = [traj.sample(float(t)) for t in np.linspace(0.0, traj.duration, 400)]
        arc = [d for d in samples if math.radians(15) < d.psi < math.radians(75)]
        assert len(arc) > 50
        for d in arc:
            for j in range(4):
                wx, wy = p.wheel_x[j], p.wheel_y[j]
                x = d.X + math.cos(d.psi) * wx - math.sin(d.psi) * wy
                yy = d.Y + math.sin(d.psi) * wx + math.cos(d.psi) * wy
                mu_s = ground_at(P, x, yy, 0.05, *ground)[0]
                assert mu_s == pytest.approx(surface.mu_s if j in inside else 0.9), (name, d, j)
        d = traj.sample(0.5)  # on the first straight: the ground section
        assert ground_at(P, d.X, d.Y, 0.05, *ground)[0] == 0.9


# ----------------------------------------------------------------- campaign keys
def test_campaigns_vary_patch_keys() -> None:
    assert parse_key("ground.patches[0].mu_s") == "ground.patches[0].mu_s"
    assert parse_key(" ground.patches[02].x_min") == "ground.patches[2].x_min"
    with pytest.raises(CampaignError, match="unknown patch key grip"):
        parse_key("ground.patches[0].grip")
    base = load_raw()
    base["ground"]["patches"] = [dict(RIGHT_ON_ICE)]
    c = Campaign(base=base, overrides=(), samples=6, seed=2,
                 vary=parse_vary({"ground.patches[0].mu_s": "uniform(0.1, 0.3)",
                                  "ground.patches[0].x_min": "uniform(0.0, 1.0)"}))
    c.validate()
    for i, values in enumerate(c.values()):
        patch = from_dict(apply_overrides(dict(base), c.sample_overrides(i, values))
                          ).ground.patches[0]
        assert patch.value("mu_s") == values[0] and patch.vertices[0][0] == values[1]
    assert base["ground"]["patches"][0] == RIGHT_ON_ICE
    wrong = Campaign(base=base, overrides=(), samples=2, seed=2,
                     vary=parse_vary({"ground.patches[1].mu_s": "uniform(0.1, 0.3)"}))
    with pytest.raises(CampaignError, match=r"patches\[0\] to \[0\]"):
        wrong.validate()
    low = Campaign(base=base, overrides=(), samples=2, seed=2,
                   vary=parse_vary({"ground.patches[0].mu_s": "uniform(0.05, 0.3)"}))
    with pytest.raises(CampaignError, match="exceeds mu_s"):  # below the ice's mu_k 0.07
        low.validate()


# ----------------------------------------------------------------- figure
def test_patches_are_drawn_on_the_path_figure(tmp_path) -> None:
    sc = load_scenario("split_mu")
    outlines = scenario_outlines(sc.to_dict())
    assert [o.label for o in outlines] == ["ice (right of the arc)"]
    fig, ax = plt.subplots()
    plots.draw_patches(ax, outlines)
    polygons = [p for p in ax.patches if isinstance(p, plots.Polygon)]
    assert len(polygons) == 1
    assert np.allclose(polygons[0].get_xy()[:-1], outlines[0].vertices)
    label = [t for t in ax.texts if t.get_text() == "ice (right of the arc)"]
    x, y = label[0].get_position()
    P = np.concatenate([[0.0], outlines[0].vertices.ravel()])
    assert signed_distance(P, 1, len(outlines[0].vertices), x, y) > 0.3  # well inside
    plt.close(fig)
    cols = {"t": np.linspace(0, 1, 5), "X": np.linspace(0, 4, 5), "Y": np.zeros(5)}
    out = plots.plot_paths({"A": cols}, tmp_path / "paths.png", None, outlines)
    assert out.stat().st_size > 10_000
    assert scenario_outlines(load_scenario().to_dict()) == []
