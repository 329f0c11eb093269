"""Which CAN bus to use: ``socketcan:CHANNEL``, ``local:CHANNEL`` or ``remote:URL``, one factory.

SocketCAN (vcan0 for HIL on a Linux PC, can0 on the rig), the local bus (the ``localcan``
python-can plugin: UNIX sockets in a directory, no server, nothing leaves the machine) and
python-can-remote (a websocket server on 127.0.0.1) differ only in this configuration: the
nodes open whatever :func:`open_bus` gives them. ``auto`` (the runner's choice) is resolved in
``hil``: vcan0 when it is up, else a fresh local channel.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from pathlib import Path

import can

DEFAULT_VCAN = "vcan0"
_IFF_UP = 0x1


class BusConfigError(ValueError):
    """A bus specification that cannot be understood."""


@dataclass(frozen=True)
class BusSpec:
    """A CAN bus: ``interface`` is 'socketcan', 'local' or 'remote'; ``channel`` its name or URL."""

    interface: str
    channel: str

    def __str__(self) -> str:
        return f"{self.interface}:{self.channel}"

    @property
    def is_fallback(self) -> bool:
        """A bus that stands in for SocketCAN on a machine without it."""
        return self.interface in ("local", "remote")


def parse_bus(text: str) -> BusSpec | None:
    """Parse a ``--bus`` value; ``auto`` gives None (decided by ``hil.bus_run.resolve_bus``)."""
    if text == "auto":
        return None
    kind, sep, rest = text.partition(":")
    if not sep or not rest:
        raise BusConfigError(f"bus {text!r}: expected auto, socketcan:CHANNEL, local:CHANNEL or remote:URL")
    if kind in ("socketcan", "local"):
        return BusSpec(kind, rest)
    if kind == "remote":
        url = rest if "://" in rest else f"ws://{rest}"
        host = url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[0]
        if host not in ("127.0.0.1", "localhost", "[::1]"):
            raise BusConfigError(f"bus {text!r}: the fallback bus is loopback only (127.0.0.1)")
        return BusSpec("remote", url)
    raise BusConfigError(f"bus {text!r}: unknown kind {kind!r} (socketcan, local or remote)")


def socketcan_status(channel: str = DEFAULT_VCAN) -> tuple[bool, str]:
    """(usable, reason): is ``channel`` a SocketCAN interface that exists, is up and opens?"""
    if not hasattr(os, "uname") or os.uname().sysname != "Linux":
        return False, "SocketCAN needs Linux"
    net = Path("/sys/class/net") / channel
    if not net.exists():
        return False, f"no network interface {channel} (kernel without CAN, or `make vcan` not run)"
    try:
        flags = int((net / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        flags = 0
    if not flags & _IFF_UP:
        return False, f"{channel} exists but is down (ip link set up {channel})"
    try:
        bus = can.Bus(interface="socketcan", channel=channel)
    except (OSError, can.CanError) as exc:
        return False, f"{channel} does not open as SocketCAN: {exc}"
    bus.shutdown()
    return True, f"{channel} is up"


def open_node_bus(text: str, node: str) -> tuple[can.BusABC | None, str, int]:
    """A node's ``--bus`` opened: (bus, '', 0), or (None, the problem, exit status) where a command
    line names the problem (2: not a usable bus specification; 3: the bus does not open)."""
    try:
        spec = parse_bus(text)
        if spec is None:
            raise BusConfigError(f"the {node} needs a concrete bus (socketcan:CHANNEL, local:CHANNEL or "
                                 f"remote:URL), not auto")
        return open_bus(spec), "", 0
    except BusConfigError as exc:
        return None, str(exc), 2
    except can.CanError as exc:
        return None, str(exc), 3


SOCKETCAN_RCVBUF_BYTES = 4 << 20  # some seconds of this bench's traffic; the default holds far less
_LINUX_SO_RCVBUFFORCE = 33  # <asm-generic/socket.h>; Python's socket module does not export it


def _enlarge_receive_buffer(sock: socket.socket) -> None:
    """A CAN_RAW socket drops frames silently when its receive buffer is full: on a busy host a
    node (or the recorder) that is late by a few hundred frames would lose some. Root may exceed
    the system limit (SO_RCVBUFFORCE); others get what net.core.rmem_max allows."""
    for option in (getattr(socket, "SO_RCVBUFFORCE", _LINUX_SO_RCVBUFFORCE), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, SOCKETCAN_RCVBUF_BYTES)
            return
        except OSError:
            continue


def open_bus(spec: BusSpec, **kwargs) -> can.BusABC:
    """Open ``spec`` with python-can; raises can.CanInitializationError with the cause chained."""
    try:
        if spec.interface == "socketcan":
            bus = can.Bus(interface="socketcan", channel=spec.channel, **kwargs)
            _enlarge_receive_buffer(bus.socket)
            return bus
        if spec.interface == "local":
            return can.Bus(interface="local", channel=spec.channel, **kwargs)
        bus = can.Bus(interface="remote", channel=spec.channel, **kwargs)
        # A frame is a few dozen bytes: without TCP_NODELAY, Nagle's algorithm holds the second of
        # two back-to-back frames until the first is acknowledged (python-can-remote's client does
        # not set it; its server does).
        bus.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return bus
    except can.CanInitializationError:
        raise
    except Exception as exc:  # the remote client raises plain socket/protocol errors
        raise can.CanInitializationError(f"cannot open CAN bus {spec}: {exc}") from exc
