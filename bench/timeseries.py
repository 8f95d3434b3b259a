"""Columns sampled every control period, and their CSV form (``timeseries.csv``)."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from bench.plant.plant import PlantSnapshot


def _wheel_cols(prefix: str) -> list[str]:
    return [f"{prefix}{j}" for j in range(1, 5)]


PLANT_COLUMNS = (["t", "X", "Y", "psi", "vx", "vy", "Omega"] + _wheel_cols("omega")
                 + _wheel_cols("i") + _wheel_cols("u") + _wheel_cols("Fz") + _wheel_cols("Fx")
                 + _wheel_cols("Fy") + _wheel_cols("sx") + _wheel_cols("lam")
                 + _wheel_cols("alpha") + _wheel_cols("M") + _wheel_cols("P") + _wheel_cols("E")
                 + ["ax", "ay"])
"""Plant truth (SI; wheel order 1 FL, 2 FR, 3 RL, 4 RR); M = driving torque, P = |u i|,
E = its exact time integral since the start (J)."""

CONTROL_COLUMNS = (["X_d", "Y_d", "psi_d", "vx_d", "Omega_d"] + _wheel_cols("omega_d")
                   + _wheel_cols("e") + _wheel_cols("u_cmd") + _wheel_cols("shat")
                   + ["vx_hat", "vy_hat", "Omega_hat", "vx_hat_sd", "vy_hat_sd", "Omega_hat_sd"]
                   + _wheel_cols("shat_sd") + ["nees3"])
"""What the controller wanted and estimated (``*_sd``: the estimator's 1-sigma, NaN if none)."""


def plant_row(s: PlantSnapshot) -> list[float]:
    """One row of PLANT_COLUMNS from a snapshot."""
    return [s.t, s.X, s.Y, s.psi, s.vx, s.vy, s.Omega, *s.omega, *s.current, *s.u, *s.Fz,
            *s.Fx, *s.Fy, *s.sx, *s.lam, *s.alpha, *s.torque, *s.power, *s.energy, s.ax, s.ay]


class Recorder:
    """Appends rows of named columns; cheap enough for the lockstep loop."""

    def __init__(self, columns: Sequence[str]) -> None:
        self.columns = list(columns)
        self.rows: list[list[float]] = []

    def add(self, row: Iterable[float]) -> None:
        self.rows.append(list(row))

    def __len__(self) -> int:
        return len(self.rows)

    def arrays(self) -> dict[str, np.ndarray]:
        """Column name -> numpy array."""
        if not self.rows:
            return {c: np.zeros(0) for c in self.columns}
        data = np.asarray(self.rows, dtype=float)
        return {c: data[:, i] for i, c in enumerate(self.columns)}

    def write_csv(self, path: str | Path) -> None:
        """Write all rows (header first); floats with full precision."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for row in self.rows:
                w.writerow([f"{v:.9g}" for v in row])


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a timeseries.csv back into columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}
