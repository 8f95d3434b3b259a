"""The port's one speed trick the benchmark shows is worth keeping, fenced here.

Each trick here states its measured gain; a trick whose gain is within the
noise of ``benchmarks/speed.py`` is not kept (the port builds its frames and
messages with the ordinary constructors: ``Frame(...)``, ``can.Message(...)``).
``benchmarks/digests.py`` holds the results bit-identical with and without them.

- ``WireData``: python-can's ``virtual`` bus deep-copies every message for every
  receiver, and ``copy.deepcopy`` rebuilds a plain bytearray through
  ``__reduce_ex__``. Measured (``copy.deepcopy`` of a sent ``can.Message`` with
  8 data bytes, best of 7): 18 us with ``WireData`` against 40 us with a plain
  bytearray on the loaded 2-core machine, about 3 us a frame a receiver saved
  when idle: the largest per-frame cost of the ``virtual`` bus after the
  message's own copy.

The candump trace's batch formatter (``canbus/candump_text.py``) is its own
module, with its measured gain in its docstring.
"""

from __future__ import annotations

from typing import Any

__all__ = ["WireData"]


class WireData(bytearray):
    """A sent frame's data: a bytearray, as ``can.Message`` keeps it, with a cheap deep copy.

    The deep copy is the same plain bytearray ``copy.deepcopy`` makes, in one call.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> bytearray:
        return bytearray(self)
