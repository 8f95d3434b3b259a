"""Turn-taking of the nodes that share one process and one asyncio event loop.

The bench runs the emulated robot and the controller in one event loop on an
in-process bus (python-can's ``virtual``, ``skidbench``). Each node's port
would then wait for the other node by yielding to the loop; the scheduler
lets them hand the turn over directly instead. It is made where the pair is
built (``skidbench.bench.can_run``) and given to the ports of that process
(``join``), which call it at three points:

- ``sent(port)`` after each frame a port sends, in real time only
  (``wakes_on_send``): the other ports of the process stop waiting for their
  next poll (``CanPort.wake``).
- ``serve(port)`` when a port waiting in lockstep has nothing to read: the
  node serving that port (``serve_with``: the robot for the controller)
  answers what it has received, now; True if it answered, and the port looks
  again instead of yielding a round of the loop. A cycle needs no round.
- ``idle(port)`` after a look that found nothing: True when no frame can come
  any more now (a fault layer that holds or drops frames, ``quiet_when``), so
  the port returns at once instead of waiting out its timeout.

A port without a scheduler (a node alone in its process, a real bus) waits
for its bus as usual.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from skidbench.canbus.port import CanPort

__all__ = ["InProcessScheduler"]


class InProcessScheduler:
    """The ports of one process and event loop, and who answers whom (see the module doc)."""

    def __init__(self, *, realtime: bool) -> None:
        """``realtime``: the nodes run on the wall clock (a frame sent wakes the others)."""
        self.wakes_on_send = realtime
        self.ports: list[CanPort] = []
        self._servers: dict[int, Callable[[], bool]] = {}  # id(port) -> its peer's serve
        self._quiet: dict[int, Callable[[], bool]] = {}  # id(port) -> no frame can come

    def join(self, port: CanPort) -> None:
        """``port`` takes turns through this scheduler from now on."""
        if port not in self.ports:
            self.ports.append(port)
        port.use_scheduler(self)

    def serve_with(self, port: CanPort, serve: Callable[[], bool]) -> None:
        """When ``port`` waits with nothing to read, ``serve`` has its peer answer (lockstep)."""
        self._servers[id(port)] = serve

    def quiet_when(self, port: CanPort, idle: Callable[[], bool]) -> None:
        """``idle()`` True: no frame can reach ``port`` any more now (a fault layer)."""
        self._quiet[id(port)] = idle

    def server(self, port: CanPort) -> Callable[[], bool] | None:
        """What answers ``port`` when it waits (None: nothing, it yields to the loop)."""
        return self._servers.get(id(port))

    def quiet_check(self, port: CanPort) -> Callable[[], bool] | None:
        """What says no frame can reach ``port`` now (None: nothing)."""
        return self._quiet.get(id(port))

    # the ports' protocol ---------------------------------------------------------
    def sent(self, port: CanPort) -> None:
        """``port`` sent a frame: wake the other ports of this process."""
        for other in self.ports:
            if other is not port:
                other.wake()

    def serve(self, port: CanPort) -> bool:
        """Have ``port``'s peer answer now; True if it did (``port`` looks again)."""
        serve = self._servers.get(id(port))
        return serve is not None and serve()

    def idle(self, port: CanPort) -> bool:
        """True when no frame can reach ``port`` any more now."""
        quiet = self._quiet.get(id(port))
        return quiet is not None and quiet()
