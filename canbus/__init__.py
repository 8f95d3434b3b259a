"""What both sides of the bus share: the port, the frame type, interfaces, traces, bus load.

``canbus`` sits between the bus contract (``dbc``) and the two sides that speak
it: the robot-side controller (``controllers``) and the emulated robot
(``firmware_model``, ``bench``). It imports only ``dbc`` and third-party
libraries, so the controller stays deployable without the bench.

- :mod:`skidbench.canbus.frame`: :class:`Frame`, the frame type (name, signals, time), and
  :class:`RawFrame`, a frame a node packed itself (name, data);
- :mod:`skidbench.canbus.port`: :class:`CanPort`, one node's access to a python-can bus;
- :mod:`skidbench.canbus.interfaces`: opening any python-can interface with its configuration;
- :mod:`skidbench.canbus.inprocess`: the ``skidbench`` in-process interface (a python-can plugin);
- :mod:`skidbench.canbus.trace` / :mod:`skidbench.canbus.tracereader`: traces in every
  python-can format;
- :mod:`skidbench.canbus.busload`: frame bits (worst-case stuffing) and the DBC's bus load.
"""

from skidbench.canbus.frame import Frame, RawFrame
from skidbench.canbus.port import CanPort, PortStats

__all__ = ["CanPort", "Frame", "PortStats", "RawFrame"]
