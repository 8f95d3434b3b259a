"""Columns sampled every control period, and their CSV form (``timeseries.csv``)."""

from __future__ import annotations

import csv
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from skidbench.bench.outputs import atomic_path
from skidbench.bench.plant.observe import N_RECORDED, OBSERVATION
from skidbench.bench.plant.plant import PlantSnapshot


def _wheel_cols(prefix: str) -> list[str]:
    return [f"{prefix}{j}" for j in range(1, 5)]


PLANT_COLUMNS = OBSERVATION[:N_RECORDED]
"""Plant truth (SI; wheel order 1 FL, 2 FR, 3 RL, 4 RR): t, X, Y, psi, vx, vy, Omega, then per
wheel omega, i, u, Fz, Fx, Fy, sx, lam, alpha, M, P, E, then ax, ay; M = driving torque,
P = |u i|, E = its exact time integral since the start (J). The first entries of the plant's
observation vector (bench.plant.observe), so a row is one array copy."""

CONTROL_COLUMNS = (["X_d", "Y_d", "psi_d", "vx_d", "Omega_d"] + _wheel_cols("omega_d")
                   + _wheel_cols("e") + _wheel_cols("u_cmd") + _wheel_cols("shat")
                   + ["vx_hat", "vy_hat", "Omega_hat", "vx_hat_sd", "vy_hat_sd", "Omega_hat_sd"]
                   + _wheel_cols("shat_sd") + ["nees3"])
"""What the controller wanted and estimated (``*_sd``: the estimator's 1-sigma, NaN if none)."""


def plant_row(s: PlantSnapshot) -> list[float]:
    """One row of PLANT_COLUMNS from a snapshot."""
    return [s.t, s.X, s.Y, s.psi, s.vx, s.vy, s.Omega, *s.omega, *s.current, *s.u, *s.Fz,
            *s.Fx, *s.Fy, *s.sx, *s.lam, *s.alpha, *s.torque, *s.power, *s.energy, s.ax, s.ay]


_SEQUENCES = (list, tuple, np.ndarray)


class Recorder:
    """Rows of named columns in a float64 array that grows as rows are added.

    ``add`` appends one row (any sequence of numbers); ``reserve`` hands out the
    next rows as an array to fill in place (the direct loop writes there, no
    per-row lists). ``capacity``: the rows to allocate up front.
    """

    def __init__(self, columns: Sequence[str], capacity: int = 256) -> None:
        self.columns = list(columns)
        self._pack_row = struct.Struct(f"{len(self.columns)}d").pack_into
        self._hold(np.empty((max(int(capacity), 1), len(self.columns))))
        self._n = 0

    def _hold(self, data: np.ndarray) -> None:
        """Keep ``data`` as the rows (C-contiguous float64: a copy if it is not), and its
        bytes to pack rows into."""
        data = np.ascontiguousarray(data, dtype=np.float64)
        self._data = data
        self._bytes = memoryview(data).cast("B")

    def __getstate__(self) -> dict:
        """Pickled (campaign workers, copies) without the packer, the byte view and the
        rows allocated but not yet written."""
        return {"columns": self.columns, "data": self._data[:self._n], "n": self._n}

    def __setstate__(self, state: dict) -> None:
        self.columns = list(state["columns"])
        self._pack_row = struct.Struct(f"{len(self.columns)}d").pack_into
        data = np.asarray(state["data"], dtype=np.float64)
        self._hold(data if len(data) else np.empty((1, len(self.columns))))
        self._n = state["n"]

    def _room(self, rows: int) -> None:
        need = self._n + rows
        if need > len(self._data):
            grown = np.empty((max(need, 2 * len(self._data)), len(self.columns)))
            grown[:self._n] = self._data[:self._n]
            self._hold(grown)

    def expect(self, rows: int) -> None:
        """Make room for ``rows`` rows in all now (a run that knows its length grows no copies)."""
        self._room(rows - self._n)

    def add(self, row: Iterable[float]) -> None:
        """Append one row (as many values as columns; an array row is copied as it is).

        A list or tuple of numbers is packed straight into the row's bytes as float64
        (struct: about half of numpy's conversion of a Python sequence), the values
        numpy would store; anything struct cannot pack (None, a numeric string) is
        converted by numpy as before.
        """
        values = row if isinstance(row, _SEQUENCES) else list(row)
        width = len(self.columns)
        if len(values) != width:
            raise ValueError(f"a row needs {width} values, got {len(values)}")
        n = self._n
        if n >= len(self._data):
            self._room(1)
        if values.__class__ is np.ndarray:
            self._data[n] = values
        else:
            try:
                self._pack_row(self._bytes, 8 * width * n, *values)
            except struct.error:
                self._data[n] = values
        self._n = n + 1

    def reserve(self, rows: int) -> np.ndarray:
        """Append ``rows`` rows and return them as an array view to fill in place (NaN at first)."""
        self._room(rows)
        block = self._data[self._n:self._n + rows]
        block[:] = np.nan
        self._n += rows
        return block

    def __len__(self) -> int:
        return self._n

    @property
    def rows(self) -> list[list[float]]:
        """All rows as lists of floats (a copy)."""
        return self._data[:self._n].tolist()

    @rows.setter
    def rows(self, rows: Sequence[Sequence[float]]) -> None:
        data = np.array(rows, dtype=float).reshape(-1, len(self.columns))
        self._hold(data if len(data) else np.empty((1, len(self.columns))))
        self._n = len(data)

    def matrix(self) -> np.ndarray:
        """All rows as one (rows, columns) float array (a copy)."""
        return self._data[:self._n].copy()

    def view(self) -> np.ndarray:
        """All rows as a read-only (rows, columns) view, no copy: the rows now (it does
        not show rows added later)."""
        rows = self._data[:self._n]
        rows.flags.writeable = False
        return rows

    @classmethod
    def adopt(cls, columns: Sequence[str], data: np.ndarray) -> Recorder:
        """A recorder holding ``data`` (a float64 (rows, columns) array it takes, no copy)."""
        if data.dtype != np.float64 or data.ndim != 2 or data.shape[1] != len(columns):
            raise ValueError(f"adopt needs a float64 array of (rows, {len(columns)}), "
                             f"got {data.dtype} {data.shape}")
        out = cls(columns, capacity=1)
        if len(data):
            out._hold(np.ascontiguousarray(data))
            out._n = len(data)
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """Column name -> numpy array (copies of the recorded values)."""
        data = self._data[:self._n].copy()
        return {c: data[:, i] for i, c in enumerate(self.columns)}

    def column_views(self) -> dict[str, np.ndarray]:
        """Column name -> read-only view of the recorded values (no copy; the rows now,
        not those added later). The columns of :meth:`arrays` without copying the rows."""
        rows = self.view()
        return {c: rows[:, i] for i, c in enumerate(self.columns)}

    def write_csv(self, path: str | Path) -> None:
        """Write all rows (header first), atomically; floats with full precision."""
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for row in self._data[:self._n].tolist():
                w.writerow([f"{v:.9g}" for v in row])


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a timeseries.csv back into columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}
