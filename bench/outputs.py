"""Writing a run's files: metrics.json, CSVs, summaries, reports, all atomic.

Every file is written under a temporary name in its directory and renamed over
its final name when complete (``os.replace`` is atomic on one file system): a
crash or a hard kill leaves either the earlier file or the new one, never half
of one. :func:`out_dir` checks that the output directory can be written
before anything in it is touched.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

TMP_PREFIX = ".skidbench-"
"""Prefix of the temporary files an atomic write uses (next to the final file)."""


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf become null, numpy scalars become floats."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, str):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s content to; renamed to ``path`` on success.

    The temporary name keeps the extension (writers that pick a format by it still
    work); on an exception it is removed and ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | Path, text: str) -> None:
    """Write a text file atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON atomically (a crash never leaves half a file)."""
    write_text(path, json.dumps(_clean(data), indent=2, sort_keys=False) + "\n")


def out_dir(path: str | Path) -> Path:
    """Create the output directory (and parents) if needed and check it can be written.

    Raises ValueError (one line) when it cannot be created or written; nothing in an
    existing directory is changed (the check creates and removes a temporary file).
    """
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create output directory {p}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=TMP_PREFIX, dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"cannot write to output directory {p}: "
                         f"{exc.strerror or exc}") from None
    return p


RUN_FILES = ("metrics.json", "timeseries.csv", "summary.json")
"""What a run, a replay or an open-loop run writes in its result directory (with a trace)."""
DEFAULT_TRACE = "trace.log"


def earlier_run_files(out: str | Path) -> set[Path]:
    """The files an earlier run left in ``out``: RUN_FILES, the default trace and the trace
    its metrics.json names when it is in ``out`` (each also under its partial name)."""
    from skidbench.canbus.trace import partial_path

    out = Path(out)
    found = {out / name for name in RUN_FILES if (out / name).is_file()}
    traces = [out / DEFAULT_TRACE]
    try:
        named = json.loads((out / "metrics.json").read_text(encoding="utf-8")).get("trace")
    except (OSError, ValueError, AttributeError):
        named = None
    if isinstance(named, str) and named:
        traces.append(Path(named))
    here = out.resolve()
    for trace in traces:
        with contextlib.suppress(ValueError):
            for path in (trace, partial_path(trace)):
                if path.is_file() and path.resolve().parent == here:
                    found.add(path)
    return found


def remove_stale(earlier: Iterable[Path], kept: Iterable[str | Path | None]) -> list[Path]:
    """Remove the earlier run's files that this run did not write (``kept``: what it wrote,
    and its input), so a result directory holds one run's files; the removed ones."""
    keep = {Path(p).resolve() for p in kept if p is not None}
    removed = []
    for path in earlier:
        if path.resolve() not in keep:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
                removed.append(path)
    return removed
