"""AF_UNIX SOCK_SEQPACKET sockets of one participant: its listener and one per peer.

Every socket is non-blocking, has large buffers (a connected unix datagram pair is limited by
the sender's SO_SNDBUF, not by net.unix.max_dgram_qlen). Frames carry their sender's time.time() (localcan/wire.py).
"""

from __future__ import annotations

import errno
import logging
import socket
from pathlib import Path

LOG = logging.getLogger(__name__)

BUFFER_BYTES = 4 << 20  # the kernel doubles it: ~10 000 queued frames of ~768 bytes truesize each
SO_SNDBUFFORCE = getattr(socket, "SO_SNDBUFFORCE", 32)  # <asm-generic/socket.h>
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
MAX_SUN_PATH = 107


def tune(sock: socket.socket) -> socket.socket:
    """Make ``sock`` non-blocking with big buffers (root may exceed net.core.*mem_max: the FORCE
    options; others get what those limits allow)."""
    sock.setblocking(False)
    for forced, plain in ((SO_SNDBUFFORCE, socket.SO_SNDBUF), (SO_RCVBUFFORCE, socket.SO_RCVBUF)):
        for option in (forced, plain):
            try:
                sock.setsockopt(socket.SOL_SOCKET, option, BUFFER_BYTES)
                break
            except OSError:
                continue
    return sock


def _check_path(path: Path) -> None:
    if len(bytes(path)) > MAX_SUN_PATH:
        raise OSError(errno.ENAMETOOLONG, f"socket path longer than {MAX_SUN_PATH} bytes "
                      f"(AF_UNIX limit), use a shorter directory: {path}")


def listen(path: Path) -> socket.socket:
    """A non-blocking listener bound to the new socket file ``path``."""
    _check_path(path)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
    try:
        sock.bind(str(path))
        sock.listen(socket.SOMAXCONN)
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock


def connect(path: Path) -> socket.socket | None:
    """A tuned socket connected to the listener at ``path``; None if that participant is gone
    (its stale file is removed) or cannot take a connection now (its backlog is full)."""
    _check_path(path)
    sock = tune(socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC))
    try:
        sock.connect(str(path))
        return sock
    except ConnectionRefusedError:  # no listener: a participant that died without cleaning up
        sock.close()
        LOG.debug("removing stale socket file %s", path)
        path.unlink(missing_ok=True)
    except (FileNotFoundError, BlockingIOError) as exc:  # gone meanwhile / backlog full (stuck)
        sock.close()
        LOG.debug("cannot connect to %s: %s", path, exc)
    except OSError:
        sock.close()
        raise
    return None
