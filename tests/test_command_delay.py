"""The one-period delay: a command computed at SYNC k acts from SYNC k+1, in both loops."""

from __future__ import annotations

import numpy as np
from conftest import SHORT_MOTION
from skidbench.bench.can_run import run_on_bus
from skidbench.bench.scenario import load_scenario
from skidbench.bench.simulate import run_direct

SHORT = list(SHORT_MOTION)


def _check(cols: dict[str, np.ndarray], tol: float) -> None:
    """Row k's applied voltage acted over [t_k-1, t_k]: it is the command of row k-2."""
    for j in range(1, 5):
        u_cmd, u_applied = cols[f"u_cmd{j}"], cols[f"u{j}"]
        assert np.max(np.abs(u_cmd)) > 1.0  # the wheels were driven
        np.testing.assert_allclose(u_applied[2:], u_cmd[:-2], atol=tol)
        # and not the command of the same or the previous row
        assert np.max(np.abs(u_applied[2:] - u_cmd[1:-1])) > 10 * tol


def test_direct_loop_applies_each_command_one_period_later() -> None:
    res = run_direct(load_scenario(overrides=SHORT), "A")
    _check(res.recorder.arrays(), 1e-9)


def test_can_loop_applies_each_command_one_period_later() -> None:
    res = run_on_bus(load_scenario(overrides=SHORT), "A")
    _check(res.timeseries.arrays(), 0.0011)  # the command travels in mV (RPDO1 LSB)
