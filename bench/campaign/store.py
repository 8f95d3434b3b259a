"""``samples.csv``: one row per sample and controller, appended as runs finish.

Columns: ``sample, controller, status, seed``, the varied keys under their
scenario names, every quality index of metrics.json, the turn share of ε_Ω and
``reason`` (why a run has no indexes). Values are written exactly (repr floats,
TOML syntax for lists), so a row's values given back as ``--set KEY=VALUE``
reproduce its scenario. Each finished sample's rows are appended and flushed at
once: a crash loses at most the runs in flight. A half-written last line (the
process died while writing) is dropped when the file is read again. When the
campaign is complete the file is rewritten sorted by sample and controller, so
an interrupted and resumed campaign ends with the same file as one that ran
through.
"""

from __future__ import annotations

import csv
import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from skidbench.bench.campaign.distributions import toml_value
from skidbench.bench.campaign.runner import TURN_SHARE, Row
from skidbench.bench.metrics import INDEX_KEYS

FIXED = ("sample", "controller", "status", "seed")
RESULTS = (*INDEX_KEYS, TURN_SHARE)


class StoreError(ValueError):
    """samples.csv does not belong to this campaign."""


def columns(keys: Sequence[str]) -> list[str]:
    return [*FIXED, *keys, *RESULTS, "reason"]


def _cell(value: Any) -> str:
    if isinstance(value, float) and math.isnan(value):
        return ""
    return toml_value(value) if not isinstance(value, str) else value


def encode(row: Row, keys: Sequence[str]) -> list[str]:
    """A row as CSV cells."""
    indexes = row.get("indexes", {})
    return [str(row["sample"]), row["controller"], row["status"], str(row["seed"]),
            *[_cell(v) for v in row["values"]],
            *[_cell(indexes[k]) if k in indexes else "" for k in RESULTS],
            row.get("reason", "")]


def parse_value(text: str) -> Any:
    """A varied key's cell back to its value (number or list); '' is None."""
    if text == "":
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):  # RecursionError: nested too deep
        return text


def decode(cells: Mapping[str, str], keys: Sequence[str]) -> Row:
    """A CSV row (column -> text) back to a row."""
    return {"sample": int(cells["sample"]), "controller": cells["controller"],
            "status": cells["status"], "seed": int(cells["seed"]),
            "values": tuple(parse_value(cells[k]) for k in keys),
            "indexes": {k: float(cells[k]) if cells[k] != "" else math.nan for k in RESULTS},
            "reason": cells["reason"]}


class SampleStore:
    """The campaign's samples.csv."""

    def __init__(self, path: str | Path, keys: Sequence[str]) -> None:
        self.path = Path(path)
        self.keys = list(keys)
        self.columns = columns(keys)

    def read(self) -> list[Row]:
        """Every complete row written so far (a torn last line is cut off the file)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
            data = data[:cut]
        lines = data.decode("utf-8").splitlines()
        if not lines:
            return []
        header = next(csv.reader([lines[0]]))
        if header != self.columns:
            raise StoreError(f"{self.path} has the columns {','.join(header)}, not this "
                             "campaign's; use another --out")
        return [decode(cells, self.keys) for cells in csv.DictReader(lines)]

    def append(self, rows: Iterable[Row]) -> None:
        """Append rows and flush them to the file (header first on a new file)."""
        new = not self.path.exists() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            if new:
                w.writerow(self.columns)
            for row in rows:
                w.writerow(encode(row, self.keys))
            fh.flush()
            os.fsync(fh.fileno())

    def finalize(self, controllers: str) -> list[Row]:
        """Rewrite the file sorted by sample and controller (atomically); the rows."""
        rows = sorted(self.read(), key=lambda r: (r["sample"],
                                                   controllers.index(r["controller"])))
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(self.columns)
            w.writerows(encode(r, self.keys) for r in rows)
        os.replace(tmp, self.path)
        return rows
