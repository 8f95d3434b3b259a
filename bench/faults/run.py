"""A bus run with the configured faults put in (the scenario's and the command line's)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from skidbench.bench.faults.spec import FaultSpec

__all__ = ["run_with_faults"]


def run_with_faults(scenario: Any, letter: str, specs: Sequence[FaultSpec] | None = None,
                    **kwargs: Any) -> tuple[Any, Any]:
    """``skidbench.bench.can_run.run_on_bus`` with the scenario's faults and ``specs`` put in.

    Without any fault this is ``run_on_bus`` itself (no wrapper on the hot path, nothing
    of the fault layer imported). metrics.json's ``faults`` lists what was injected, when,
    and how many frames. Returns the BusRun and the FaultRun (None without faults).
    """
    from skidbench.bench.can_run import run_on_bus

    specs = (*scenario.faults, *(specs or ()))
    if not specs:
        return run_on_bus(scenario, letter, **kwargs), None
    from skidbench.bench.faults.inject import FaultRun, scenario_with_faults

    scenario = scenario_with_faults(scenario, specs)
    settings = kwargs.get("interface")
    fr = FaultRun(specs, scenario, kwargs.get("codec"),
                  kwargs.get("bitrate") or getattr(settings, "bitrate", None))
    outer = kwargs.pop("setup", None)

    def setup(robot_node: Any, node: Any) -> None:
        fr.setup(robot_node, node)
        if outer is not None:
            outer(robot_node, node)

    res = run_on_bus(scenario, letter, setup=setup, **kwargs)
    res.metrics["faults"] = fr.records()
    return res, fr
