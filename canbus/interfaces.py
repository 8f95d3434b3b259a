"""Opening any python-can interface, with python-can's configuration and one-line errors.

Every interface python-can knows can be named: its built-ins (pcan, kvaser,
slcan, socketcan, gs_usb, vector, ...) and plugins registered under the
``can.interface`` entry point, this project's in-process ``skidbench`` bus
among them. What is not given (interface, channel, bit rate) comes from
python-can's configuration, in its order: ``can.rc``, the environment
(``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` as JSON),
then the config files (``~/can.conf``, ``/etc/can.conf``, ``~/.can``,
``~/.canrc`` on Linux and macOS; ``can.ini`` and ``%APPDATA%/can.ini`` on
Windows) or the one file given. With nothing configured the interface is
``virtual``.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.interfaces
import can.util

DEFAULT_INTERFACE = "virtual"
FAST_INTERFACE = "skidbench"
"""The in-process lockstep interface (:mod:`skidbench.canbus.inprocess`)."""
LOCAL_INTERFACE = "skidbench-unix"
"""The local-only cross-process interface over Unix-domain sockets
(:mod:`skidbench.canbus.unixbus`)."""
DEFAULT_CHANNELS = {
    "virtual": "skidbench",
    FAST_INTERFACE: "skidbench",
    LOCAL_INTERFACE: "skidbench",  # $XDG_RUNTIME_DIR/skidbench-can/skidbench
    "udp_multicast": "239.74.163.2",  # python-can's default IPv4 group
    "socketcan": "can0",
}
"""Channels used when neither the caller nor the configuration names one
(other interfaces: the backend's own default, e.g. PCAN_USBBUS1 for pcan)."""
ECHOING = frozenset({"udp_multicast"})
"""Interfaces that hand a node its own frames back."""
IN_PROCESS = frozenset({"virtual", FAST_INTERFACE})
"""Interfaces whose buses only exist inside this process."""
LOCKSTEP_OPTION = frozenset({FAST_INTERFACE, LOCAL_INTERFACE})
"""Interfaces that take ``lockstep=True``: a frame's 0.0 timestamp is then simulated time
and kept (otherwise a frame sent without a timestamp gets the time of reception)."""



class BusError(Exception):
    """The interface or channel cannot be opened (exit code 2 at the CLI)."""


def available_interfaces() -> list[str]:
    """Interface names python-can knows here: built-ins and ``can.interface`` plugins."""
    return sorted(can.interfaces.VALID_INTERFACES)


def check_interface(name: str, origin: str = "") -> str:
    """``name`` if python-can knows it, else BusError listing what it offers."""
    if name not in can.interfaces.VALID_INTERFACES:
        where = f" ({origin})" if origin else ""
        raise BusError(f"unknown interface {name!r}{where}; python-can offers: "
                       + ", ".join(available_interfaces()))
    return name


@dataclass(frozen=True)
class BusSettings:
    """A resolved bus configuration: what ``open_bus`` passes to ``can.Bus``."""

    interface: str
    channel: Any = None
    bitrate: int | None = None
    options: dict[str, Any] = field(default_factory=dict)  # other keys of the configuration

    @property
    def in_process(self) -> bool:
        """Both nodes must share this process (virtual, skidbench)."""
        return self.interface in IN_PROCESS

    @property
    def echoes(self) -> bool:
        """The interface hands a node its own frames back."""
        return self.interface in ECHOING

    def describe(self) -> str:
        """``interface channel 'x' [at bitrate]`` for messages and metrics."""
        channel = "default channel" if self.channel is None else f"channel {self.channel!r}"
        text = f"{self.interface} {channel}"
        return text + (f" at {self.bitrate} bit/s" if self.bitrate else "")

    def with_channel(self, channel: Any) -> BusSettings:
        """The same settings on another channel."""
        return BusSettings(self.interface, channel, self.bitrate, dict(self.options))


def lockstep_options(settings: BusSettings) -> dict[str, Any]:
    """What to open a lockstep run's bus with: the bench's interfaces keep 0.0 timestamps."""
    return {"lockstep": True} if settings.interface in LOCKSTEP_OPTION else {}


def _configured_interface(config_file: str | Path | None) -> tuple[str | None, str]:
    """The interface python-can's configuration names, and where it comes from."""
    sources = ((can.rc, "can.rc"),
               (can.util.load_environment_config(), "environment CAN_INTERFACE/CAN_CONFIG"),
               (can.util.load_file_config(config_file),
                f"config file {config_file}" if config_file else "python-can config file"))
    for source, origin in sources:
        name = source.get("interface") or source.get("bustype")
        if name:
            return str(name), origin
    return None, ""


MAX_CONFIG_BYTES = 1 << 20
"""Largest python-can config file read (1 MiB; such a file holds a few lines)."""


def resolve(interface: str | None = None, channel: Any = None, bitrate: int | None = None,
            config_file: str | Path | None = None, default: str = DEFAULT_INTERFACE
            ) -> BusSettings:
    """Bus settings from the arguments, then python-can's configuration, then defaults.

    ``default``: the interface when neither the arguments nor the configuration
    name one.

    Raises BusError for an unknown interface name (wherever it came from), a
    bit rate that is not a positive integer, or a config file that is missing.
    """
    if config_file is not None and not Path(config_file).is_file():
        raise BusError(f"CAN config file not found: {config_file}"
                       if not Path(config_file).exists()
                       else f"CAN config file {config_file} is not a regular file")
    if config_file is not None and Path(config_file).stat().st_size > MAX_CONFIG_BYTES:
        raise BusError(f"CAN config file {config_file} is more than {MAX_CONFIG_BYTES} bytes")
    if interface is not None:
        check_interface(interface)
    else:
        interface, origin = _configured_interface(config_file)
        interface = check_interface(interface, origin) if interface else check_interface(default)
    given: dict[str, Any] = {"interface": interface}
    if channel is not None:
        given["channel"] = channel
    if bitrate is not None:
        given["bitrate"] = bitrate
    try:
        config = dict(can.util.load_config(path=config_file, config=given))
    except (ValueError, TypeError, can.CanInterfaceNotImplementedError) as exc:
        raise BusError(f"python-can configuration: {exc}") from None
    config.pop("interface", None)
    chan = config.pop("channel", None)
    if chan is None:
        chan = DEFAULT_CHANNELS.get(interface)
    rate = config.pop("bitrate", None)
    if rate is not None:
        try:
            rate = int(rate)
        except (TypeError, ValueError):
            raise BusError(f"bit rate {rate!r} is not an integer bit/s") from None
        if rate <= 0:
            raise BusError(f"bit rate must be > 0 bit/s, got {rate}")
    return BusSettings(interface, chan, rate, config)


def open_bus(settings: BusSettings | str | None = None, channel: Any = None, *,
             bitrate: int | None = None, config_file: str | Path | None = None,
             **options: Any) -> can.BusABC:
    """Open a bus: ``open_bus(resolve(...))``, or ``open_bus("virtual", "chan")``.

    A name (or None) is resolved first, with python-can's configuration.
    ``options`` go to the interface as keyword arguments.
    """
    if not isinstance(settings, BusSettings):
        settings = resolve(settings, channel, bitrate, config_file)
    kwargs: dict[str, Any] = {**settings.options, **options}
    if settings.bitrate is not None:
        kwargs["bitrate"] = settings.bitrate
    if settings.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", True)
    try:
        return can.Bus(interface=settings.interface, channel=settings.channel,
                       ignore_config=True, **kwargs)
    except (OSError, can.CanError, ValueError, TypeError, ImportError,
            NotImplementedError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise BusError(f"cannot open {settings.describe()}: {reason}") from None


def socketcan_available(channel: str = "can0") -> tuple[bool, str]:
    """Whether a SocketCAN device exists here, and why not if it does not."""
    if not sys.platform.startswith("linux"):
        return False, "SocketCAN needs Linux"
    if not os.path.exists(f"/sys/class/net/{channel}"):
        return False, f"no CAN network device {channel!r} (the kernel here has no vcan)"
    try:
        bus = can.Bus(interface="socketcan", channel=channel, ignore_config=True)
    except (OSError, can.CanError) as exc:
        return False, f"cannot open {channel}: {exc}"
    bus.shutdown()
    return True, ""
