"""Fault injection: faults from the scenario's ``[[faults]]`` or ``--fault``, put into a run.

- :mod:`skidbench.bench.faults.spec`: the fault kinds, their parameters, parsing and checks;
- :mod:`skidbench.bench.faults.inject`: the fault layer on the buses and the faults inside the
  emulated robot for one run, and the measurements of the reaction to a fault;
- :mod:`skidbench.bench.faults.run`: :func:`~skidbench.bench.faults.run.run_with_faults`, a
  bus run with faults;
- :mod:`skidbench.bench.faults.matrix`: the standard fault matrix (``skidbench faults``).

The frame-level fault layer itself is :mod:`skidbench.canbus.faults`.
"""

