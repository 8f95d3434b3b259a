"""ground.spin_model: the paper's spin torque (default) and one sharing the friction budget.

"paper": M_z = mu_k Fz rho sgn(Omega), on top of saturated sliding forces whatever the
patch's translational sliding. "shared": the same times the rotational share of the
patch's sliding, |Omega| rho / sqrt((Omega rho)^2 + v_s^2) (docs/MODEL_NOTES.md).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from skidbench.bench.plant.dynamics import (
    CT_MUK,
    CT_SX,
    CT_SY,
    N_CONTACT,
    rhs,
    spin_torque_slope_at,
)
from skidbench.bench.plant.plant import Plant
from skidbench.bench.plant.reference import ReferencePlant
from skidbench.bench.plant.tyre import spin_share, spin_torque, spin_torque_shared
from skidbench.bench.scenario import ScenarioError, load_scenario


def test_the_share_is_one_for_a_pure_spin_and_falls_with_translational_sliding() -> None:
    rho, Om = 0.03, 1.5
    assert spin_share(Om, rho, 0.0) == pytest.approx(1.0, abs=1e-9)
    assert spin_share(-Om, rho, 0.0) == pytest.approx(1.0, abs=1e-9)
    shares = [spin_share(Om, rho, v) for v in np.linspace(0.0, 1.0, 41)]
    assert all(b < a for a, b in itertools.pairwise(shares))
    assert spin_share(Om, rho, 2.0) == pytest.approx(Om * rho / 2.0, rel=1e-3)  # ~ w rho/v_s
    assert spin_share(0.0, rho, 0.0) == 0.0
    # the torque keeps the paper's sign and never exceeds the paper's magnitude
    for v in (0.0, 0.05, 0.3):
        for w in (-2.0, -0.01, 0.01, 2.0):
            paper = spin_torque(0.7, 135.0, rho, w, 100.0)
            shared = spin_torque_shared(0.7, 135.0, rho, w, 100.0, v)
            assert shared * paper >= 0.0 and abs(shared) <= abs(paper) + 1e-15


def test_the_paper_form_is_the_default_and_the_key_is_checked() -> None:
    assert load_scenario().ground.spin_model == "paper"
    assert load_scenario(overrides=["ground.spin_model=shared"]).ground.spin_model == "shared"
    with pytest.raises(ScenarioError, match=r"ground\.spin_model must be one of paper, shared"):
        load_scenario(overrides=["ground.spin_model=contensou"])


def test_the_jacobian_slope_is_the_derivative_of_the_shared_torque() -> None:
    sc = load_scenario(overrides=["ground.spin_model=shared"])
    P = Plant(sc).p.packed
    Fz = np.array([117.0, 117.0, 152.0, 152.0])
    rho = np.array([0.028, 0.028, 0.031, 0.031])
    contact = np.zeros((N_CONTACT, 4))
    contact[CT_MUK] = 0.7
    contact[CT_SX] = [0.1, -0.2, 0.05, 0.0]
    contact[CT_SY] = [0.2, 0.1, -0.3, 0.01]
    v_s = np.hypot(contact[CT_SX], contact[CT_SY])

    def total(Om: float) -> float:
        return sum(spin_torque_shared(0.7, Fz[j], rho[j], Om, 100.0, v_s[j]) for j in range(4))

    for Om in (-1.0, -0.02, 0.003, 0.5, 2.0):
        h = 1e-7
        fd = (total(Om + h) - total(Om - h)) / (2 * h)
        assert spin_torque_slope_at(P, contact, Fz, rho, Om) == pytest.approx(fd, rel=1e-5)


def _turn(plant: Plant, periods: int = 400) -> None:
    """+-12 V in place, reached over 0.1 s."""
    for k in range(1, periods + 1):
        U = 12.0 * min(1.0, k * plant.Ts / 0.1)
        plant.step([-U, U, -U, U], plant.Ts)


def test_the_shared_model_takes_less_spin_friction_and_the_ledger_closes() -> None:
    paper, shared = Plant(load_scenario()), Plant(load_scenario(
        overrides=["ground.spin_model=shared"]))
    for p in (paper, shared):
        _turn(p)
    lp, ls = paper.energy_ledger(), shared.energy_ledger()
    for ledger in (lp, ls):
        assert abs(ledger["residual"]) < 0.01 * ledger["electric_in"]
    assert 0.0 < ls["spin_friction"] < 0.5 * lp["spin_friction"]  # the patches slide
    assert shared.snapshot().Omega > paper.snapshot().Omega  # less yaw resistance
    # the torque the kernel applies is the shared form at the wheel's sliding speed
    from skidbench.bench.plant.loads import patch_radii

    s = shared.snapshot()
    Fz = list(s.Fz)
    rho = patch_radii(shared.p, Fz)
    _, c = rhs(shared.p, shared.y, [-12, 12, -12, 12], Fz, rho)
    for j in range(4):
        want = spin_torque_shared(c.mu_k[j], Fz[j], rho[j], s.Omega, shared.p.k_spin,
                                  math.hypot(c.s_x[j], c.s_y[j]))
        assert c.Mz[j] == pytest.approx(want, rel=1e-12)
        paper_value = spin_torque(c.mu_k[j], Fz[j], rho[j], s.Omega, shared.p.k_spin)
        assert 0.05 * paper_value < c.Mz[j] < 0.9 * paper_value  # shared, not zero


@pytest.mark.slow
def test_the_shared_model_matches_radau_on_an_in_place_turn() -> None:
    sc = load_scenario(overrides=["ground.spin_model=shared"])
    fast, ref = Plant(sc), ReferencePlant(sc, rtol=1e-8, atol=1e-9)
    for p in (fast, ref):
        _turn(p)
    a, b = fast.snapshot(), ref.snapshot()
    for q in ("Omega", "vx", "vy"):
        assert getattr(a, q) == pytest.approx(getattr(b, q), rel=1e-6, abs=1e-9)
    assert a.omega == pytest.approx(b.omega, rel=1e-6)
    assert math.hypot(a.X - b.X, a.Y - b.Y) < 0.005
    lr = ref.energy_ledger()
    assert abs(lr["residual"]) < 1e-5 * lr["electric_in"]
    assert lr["spin_friction"] > 0.0
