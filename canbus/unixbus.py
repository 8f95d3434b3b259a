"""``skidbench-unix``: a local-only python-can interface over Unix-domain sockets.

The cross-process variant of the in-process ``skidbench`` bus, for two-process
runs on one host (``skidbench plant`` and ``skidbench controller``) that
nothing outside this user account can reach: unlike ``udp_multicast``, which
binds its port on every address and takes datagrams from any host that can
reach it, a channel here is a directory only its owner may enter (mode 0700),
and every bus on the channel is a datagram socket in it.

Registered under python-can's ``can.interface`` entry point (``pyproject.toml``),
so ``can.Bus(interface="skidbench-unix", channel="bench")`` and every tool that
takes an interface name open it. The channel is

- a name (``bench``, no ``/``): the directory ``$XDG_RUNTIME_DIR/skidbench-can/bench``
  (without ``XDG_RUNTIME_DIR``: ``/tmp/skidbench-can-<uid>/bench``);
- an absolute path (``/home/me/run/bus``): that directory, whose parent must
  exist (it is not created) and be private (this user's, closed to group and
  others). A relative path (``a/b``, ``./bus``) is refused: it would depend on the
  working directory and create directories there.

The channel directory is created with mode 0700; one owned by another user
or open to group or others is refused. Each bus listens on a
``SOCK_SEQPACKET`` socket ``<pid>.<n>.sock`` there; a bus that joins connects
to every bus already listening (joins are serialised by a lock file, so each
pair has exactly one connection) and every frame goes to every connection.
Sequenced packets keep message boundaries and each sender's order, and their
buffers hold hundreds of frames (datagram sockets queue only
``net.unix.max_dgram_qlen`` messages, 10 on many systems). A socket whose
process died is removed by the next bus that finds it. A frame a peer cannot
take (its buffer full) is dropped for that peer and counted (``dropped``), as
a CAN controller overruns. ``fileno()`` is an epoll descriptor over the
connections and the bus's own-echo socket pair, so asyncio (a ``can.Notifier``
with ``loop=``) wakes on each frame, own echoes included, and a ``recv``
blocked in one thread returns the echo of a frame another thread sends (Linux).

A packet is ``struct`` ``<dIBB`` (timestamp, arbitration ID, flags, DLC) and
the data; one that is not is raised as ``can.CanOperationError`` on ``recv``
(the port counts it). Frames keep the sender's timestamp (as the in-process
buses do); one sent without a timestamp (0.0) gets the time of reception,
unless the bus was opened with ``lockstep=True`` (0.0 is then simulated time).
A received frame's ``channel`` is the receiving bus's channel as given
(``bench``, or the absolute path), so traces logged from it read back in
python-can, cantools and ``skidbench replay``. ``recv`` after ``shutdown``
raises ``can.CanOperationError``. ``can.detect_available_configs(["skidbench-unix"])``
lists the named channels with a live bus on them.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import select
import socket
import stat
import struct
import tempfile
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from can.typechecking import AutoDetectedConfig, CanFilters

INTERFACE = "skidbench-unix"
"""The name python-can knows this interface by."""
DEFAULT_CHANNEL = "skidbench"
BASE_NAME = "skidbench-can"
SUFFIX = ".sock"
HEADER = struct.Struct("<dIBB")
MAX_DATA = 64
BUFFER_BYTES = 1 << 20
"""Socket buffer size asked for (the kernel may cap it): about 10 000 frames."""
LOCK_NAME = ".join.lock"
MAX_SUN_PATH = 107

_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = (1 << i for i in range(6))
_counter = itertools.count(1)


def runtime_base() -> Path:
    """Where named channels live: ``$XDG_RUNTIME_DIR/skidbench-can`` or a private /tmp dir."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / BASE_NAME
    return Path(tempfile.gettempdir()) / f"{BASE_NAME}-{os.getuid()}"


def channel_dir(channel: Any) -> Path:
    """The directory of a channel: a name under :func:`runtime_base`, or an absolute path.

    Raises ``can.CanInitializationError`` for an empty name, ``.``/``..``, or a
    relative path (what has a ``/`` must be absolute).
    """
    text = DEFAULT_CHANNEL if channel is None else str(channel)
    if not text or text in (".", ".."):
        raise can.CanInitializationError(f"bad {INTERFACE} channel {text!r}")
    if "/" not in text:
        return runtime_base() / text
    path = Path(text)
    if not path.is_absolute() or ".." in path.parts:
        raise can.CanInitializationError(
            f"{INTERFACE} channel {text!r} is a relative path: a channel is a name (a "
            f"directory under {runtime_base()}) or an absolute path whose parent exists")
    return path


def _check_private(path: Path, what: str) -> None:
    """``path`` is a directory of this user's that group and others cannot enter."""
    st = path.lstat()
    if not stat.S_ISDIR(st.st_mode):
        raise can.CanInitializationError(f"{INTERFACE} {what} {path} is not a directory")
    if st.st_uid != os.getuid():
        raise can.CanInitializationError(
            f"{INTERFACE} {what} {path} belongs to uid {st.st_uid}, not to this "
            "user: refusing a bus others control")
    if st.st_mode & 0o077:
        raise can.CanInitializationError(
            f"{INTERFACE} {what} {path} is open to group or others (mode "
            f"{stat.S_IMODE(st.st_mode):04o}); it must be 0700 (chmod 700 {path})")


def _private_dir(path: Path) -> None:
    """Create ``path`` (mode 0700; its parent must exist) or check that it is this user's
    and closed to others."""
    try:
        path.mkdir(mode=0o700)
    except FileExistsError:
        pass
    except FileNotFoundError:
        raise can.CanInitializationError(
            f"{INTERFACE} channel {path}: its parent directory {path.parent} does not exist "
            "(a channel's parent is not created)") from None
    _check_private(path, "channel directory")


def _private_parent(path: Path) -> None:
    """An absolute channel's parent: it must exist and be this user's alone."""
    try:
        _check_private(path.parent, "channel parent directory")
    except FileNotFoundError:
        raise can.CanInitializationError(
            f"{INTERFACE} channel {path}: its parent directory {path.parent} does not exist "
            "(a channel's parent is not created)") from None


def pack(msg: can.Message) -> bytes:
    """One frame as a datagram."""
    flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
             | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
    return HEADER.pack(msg.timestamp, msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)


def unpack(datagram: bytes, timestamp: float, channel: Any, is_rx: bool = True) -> can.Message:
    """A datagram back into a frame; ValueError if it is not one."""
    if len(datagram) < HEADER.size or len(datagram) > HEADER.size + MAX_DATA:
        raise ValueError(f"datagram of {len(datagram)} bytes is not a frame")
    _, arbitration_id, flags, dlc = HEADER.unpack_from(datagram)
    data = datagram[HEADER.size:]
    return can.Message(timestamp=timestamp, arbitration_id=arbitration_id,
                       is_extended_id=bool(flags & _EXTENDED),
                       is_remote_frame=bool(flags & _REMOTE),
                       is_error_frame=bool(flags & _ERROR), is_fd=bool(flags & _FD),
                       bitrate_switch=bool(flags & _BRS),
                       error_state_indicator=bool(flags & _ESI),
                       dlc=dlc, data=None if flags & _REMOTE else data, channel=channel,
                       is_rx=is_rx, check=True)


class UnixBus(can.BusABC):
    """One node's handle on a local channel of Unix-domain sequenced-packet sockets."""

    def __init__(self, channel: Any = DEFAULT_CHANNEL, *, receive_own_messages: bool = False,
                 bitrate: int | None = None, can_filters: CanFilters | None = None,
                 lockstep: bool = False, **kwargs: object) -> None:
        """``bitrate`` is recorded (``self.bitrate``), not enforced.

        ``lockstep``: frames received keep a 0.0 timestamp (simulated time) instead of
        being stamped with the time of reception.
        """
        if not hasattr(select, "epoll") or not hasattr(socket, "SOCK_SEQPACKET"):
            raise can.CanInitializationError(f"{INTERFACE} needs Linux (epoll, SOCK_SEQPACKET)")
        self.directory = channel_dir(channel)
        self.channel_id = DEFAULT_CHANNEL if channel is None else channel
        """The channel as given: every received frame's ``channel``."""
        self.lockstep = lockstep
        self.channel_info = f"{INTERFACE} channel {str(self.directory)!r}"
        self.receive_own_messages = receive_own_messages
        self.bitrate = bitrate
        self.dropped = 0
        """Frames a peer could not take (its buffer full)."""
        if channel is None or "/" not in str(channel):
            _private_dir(runtime_base())  # a named channel: the base is private too
        else:
            _private_parent(self.directory)
        _private_dir(self.directory)
        self.address = str(self.directory / f"{os.getpid()}.{next(_counter)}{SUFFIX}")
        if len(os.fsencode(self.address)) > MAX_SUN_PATH:
            raise can.CanInitializationError(
                f"{INTERFACE} socket path {self.address} is longer than the "
                f"{MAX_SUN_PATH} bytes a Unix socket allows: use a shorter channel path")
        self._epoll = select.epoll()
        self._conns: dict[int, socket.socket] = {}
        self._inbox: deque[tuple[bytes, bool]] = deque()  # (packet, is_rx)
        self._open = True
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._own_tx, self._own_rx = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._add(self._own_rx)  # own echoes wake a recv in any thread, and asyncio
        self._own_tx.setblocking(False)
        self._own_fd = self._own_rx.fileno()
        try:
            with self._join_lock():
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self.address)
                self._listener.bind(self.address)
                os.chmod(self.address, 0o600)
                self._listener.listen(64)
                for name in sorted(os.listdir(self.directory)):
                    path = str(self.directory / name)
                    if name.endswith(SUFFIX) and path != self.address:
                        self._connect(path)
        except OSError as exc:
            self._close_all()
            raise can.CanInitializationError(
                f"cannot join {self.directory}: {exc.strerror or exc}") from None
        self._listener.setblocking(False)
        self._epoll.register(self._listener.fileno(), select.EPOLLIN)
        super().__init__(channel=self.channel_id, can_filters=can_filters, **kwargs)

    @contextlib.contextmanager
    def _join_lock(self) -> Iterator[None]:
        """One bus at a time binds and connects: each pair gets exactly one connection."""
        fd = os.open(self.directory / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    # connections -------------------------------------------------------------------
    def _add(self, sock: socket.socket) -> None:
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, opt, BUFFER_BYTES)
        sock.setblocking(False)
        self._conns[sock.fileno()] = sock
        self._epoll.register(sock.fileno(), select.EPOLLIN)

    def _connect(self, path: str) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            sock.connect(path)
        except ConnectionRefusedError:  # a socket file nobody listens on: its process died
            sock.close()
            with contextlib.suppress(OSError):
                os.unlink(path)
            return
        except OSError:
            sock.close()
            return
        self._add(sock)

    def _drop(self, fd: int) -> None:
        sock = self._conns.pop(fd, None)
        if sock is not None:
            with contextlib.suppress(OSError, ValueError):
                self._epoll.unregister(fd)
            sock.close()

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._add(sock)

    def _fill(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for packets; move every waiting one to the inbox."""
        try:
            events = self._epoll.poll(timeout)
        except InterruptedError:
            return
        listener = self._listener.fileno()
        for fd, _ in events:
            if fd == listener:
                self._accept()
                continue
            sock = self._conns.get(fd)
            if sock is None:
                continue
            is_rx = fd != self._own_fd
            while True:
                try:
                    packet = sock.recv(HEADER.size + MAX_DATA + 1)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop(fd)
                    break
                if not packet:  # the peer closed
                    self._drop(fd)
                    break
                self._inbox.append((packet, is_rx))

    @property
    def peers(self) -> int:
        """Buses this one is connected to."""
        return len(self._conns) - 1  # the own-echo pair is no peer

    # python-can --------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every other bus of the channel (never blocks)."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        self._accept()  # a bus that joined since gets this frame too (one syscall, ~1 us)
        packet = pack(msg)
        own = self._own_fd
        for fd, sock in list(self._conns.items()):
            if fd == own:
                continue
            try:
                sock.send(packet)
            except (BlockingIOError, InterruptedError):
                self.dropped += 1
            except OSError:  # the peer went away
                self._drop(fd)
        if self.receive_own_messages:
            try:
                self._own_tx.send(packet)
            except (BlockingIOError, InterruptedError):  # nobody reads the echoes
                self.dropped += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        if not self._inbox:
            self._fill(0.0)
        if not self._inbox and (timeout is None or timeout > 0):
            deadline = None if timeout is None else time.monotonic() + timeout
            while not self._inbox:
                wait = -1.0 if deadline is None else deadline - time.monotonic()
                if deadline is not None and wait <= 0:
                    break
                self._fill(wait)
                if not self._open:  # shut down while waiting: nothing came
                    return None, False
        if not self._inbox:
            return None, False
        packet, is_rx = self._inbox.popleft()
        try:
            stamp = HEADER.unpack_from(packet)[0] if len(packet) >= HEADER.size else 0.0
            if not stamp and not self.lockstep:
                stamp = time.time()
            msg = unpack(packet, stamp, self.channel_id, is_rx)
        except (ValueError, TypeError, struct.error) as exc:
            raise can.CanOperationError(f"malformed {INTERFACE} packet: {exc}") from None
        return msg, False

    def fileno(self) -> int:
        """An epoll descriptor: readable when a frame (or a new peer) is waiting."""
        return self._epoll.fileno()

    def _close_all(self) -> None:
        for fd in list(self._conns):
            self._drop(fd)
        with contextlib.suppress(OSError):
            self._listener.close()
        with contextlib.suppress(OSError):
            self._own_tx.close()
        with contextlib.suppress(OSError):
            self._epoll.close()

    def shutdown(self) -> None:
        """Close every connection and leave the channel; safe to call twice."""
        if getattr(self, "_open", False):
            self._open = False
            self._close_all()
            with contextlib.suppress(OSError):
                os.unlink(self.address)
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """Named channels with at least one live bus on them (a socket file left by a
        process that died does not count)."""
        base = runtime_base()
        live = _listening_paths()
        try:
            names = sorted(p.name for p in base.iterdir() if p.is_dir() and any(
                live is None or str(sock) in live for sock in p.glob(f"*{SUFFIX}")))
        except OSError:
            return []
        return [{"interface": INTERFACE, "channel": name} for name in names]


def _listening_paths() -> set[str] | None:
    """Paths of the Unix sockets bound in this network namespace (``/proc/net/unix``);
    None where that cannot be read."""
    try:
        with open("/proc/net/unix", encoding="utf-8", errors="replace") as fh:
            next(fh, None)  # the header
            return {fields[7] for line in fh if len(fields := line.split()) >= 8}
    except OSError:
        return None
