"""skidbench as a Python library: load a scenario, run a controller, compare A-D, sweep a key.

The defaults are the command line's: controllers over python-can's ``virtual``
bus in lockstep with the EKF (``skidbench run``/``compare``), the in-process
``skidbench`` bus for sweeps (``skidbench sweep``); ``direct=True`` is the
direct loop (no bus), as ``--direct``. ::

    import skidbench

    sc = skidbench.load_scenario(overrides={"ground.mu_s": 0.6})
    b = skidbench.run(sc, "B")                      # over the bus, EKF
    print(b.metrics["e_p_max"], b.timeseries["X"][-1])
    table = skidbench.compare(sc, direct=True)      # {"A": Result, ..., "D": Result}
    sw = skidbench.sweep("motion.v_d", [0.4, 0.6], sc, direct=True, controllers="BD")

Bad input raises ``ScenarioError`` (or ``TrajectoryError`` for a manoeuvre
that cannot be flown) before anything runs.
"""

from __future__ import annotations

from importlib import metadata
from typing import TYPE_CHECKING, Any

try:
    __version__ = metadata.version("skidbench")
except metadata.PackageNotFoundError:  # pragma: no cover - a bare checkout
    __version__ = "unknown"

# The API is loaded on first use: ``skidbench.canbus``, ``skidbench.controllers`` and the
# python-can plugins (skidbench, skidbench-unix) import this package first, and they must
# not pay for numpy, numba and the plant when all they need is a bus or a control law.
_API = ("CONTROLLERS", "Result", "Scenario", "ScenarioError", "TrajectoryError", "compare",
        "load_scenario", "run", "sweep", "write_report")
__all__ = ["CONTROLLERS", "Result", "Scenario", "ScenarioError", "TrajectoryError", "__version__",
           "compare", "load_scenario", "run", "sweep", "write_report"]

if TYPE_CHECKING:
    from skidbench.api import (
        CONTROLLERS,
        Result,
        Scenario,
        ScenarioError,
        TrajectoryError,
        compare,
        load_scenario,
        run,
        sweep,
        write_report,
    )


def __getattr__(name: str) -> Any:
    if name in _API:
        from skidbench import api

        value = getattr(api, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'skidbench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
