"""``LocalBus``: a CAN bus between processes on one machine, as python-can interface ``local``.

Each participant listens on a socket file in the channel's directory and holds one connected
AF_UNIX SOCK_SEQPACKET socket per peer (a full mesh). ``send`` writes the frame to every peer
without blocking; a peer whose queue is full misses that frame (counted in :attr:`dropped`), a
peer that has gone is removed. See DESIGN.md.
"""

from __future__ import annotations

import fcntl
import heapq
import logging
import os
import secrets
import select
import socket
import struct
import termios
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
from can.typechecking import AutoDetectedConfig, CanFilters

from localcan import directory as channel_dir
from localcan import sockets, wire

LOG = logging.getLogger(__name__)

_INT = struct.Struct("@i")  # SIOCINQ (FIONREAD): the bytes queued on a socket
_INT_ZERO = bytes(_INT.size)
_SEND_FLAGS = socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL
_PEER_GONE = (BrokenPipeError, ConnectionResetError, ConnectionRefusedError)


@dataclass(eq=False)
class _Peer:
    """One connected socket: to another participant, or this bus's own loopback."""

    sock: socket.socket
    name: str
    own: bool = False  # the loopback of receive_own_messages: frames arrive with is_rx False
    dropped: int = 0  # frames not delivered to this peer because its queue was full


class LocalBus(can.BusABC):
    """A lossless-while-you-keep-up, never-blocking CAN (FD) bus on ``channel``.

    :param channel: the channel name, a plain file name.
    :param directory: the base directory of the channels (default ``$LOCALCAN_DIR``, else
        ``/tmp/localcan-<uid>``).
    :param receive_own_messages: also receive the frames this bus sends (``is_rx`` False).
    :param fd: accepted for python-can's tools; the bus always carries classic and FD frames.
    """

    def __init__(
        self,
        channel: can.typechecking.Channel = "default",
        can_filters: CanFilters | None = None,
        *,
        directory: str | os.PathLike | None = None,
        receive_own_messages: bool = False,
        fd: bool | None = True,
        **kwargs: object,
    ) -> None:
        self.channel = str(channel)
        self._lock = threading.Lock()  # guards the peer set; serialises send
        self._peers: tuple[_Peer, ...] = ()  # where send writes
        self._readers: dict[int, _Peer] = {}  # fd -> the peer recv reads from there
        self._pending: list[tuple[float, int, can.Message]] = []  # a heap: (sender timestamp, seq, frame)
        self._seq = 0  # ties of equal timestamps keep their reading order
        self._polled_at = float("-inf")  # time.time() when the last look for readable peers began
        self._listener: socket.socket | None = None
        self._listener_fd = -1
        self._path: Path | None = None
        self.name = ""  # this participant: its socket file's stem, "<pid>-<hex>"
        self._poller = select.epoll()
        self._generation: channel_dir.Generation | None = None
        self._seen_generation = b""  # the membership generation when send last accepted newcomers
        try:
            self._open(directory, receive_own_messages)
        except (OSError, ValueError) as exc:
            self._close_all()
            raise can.CanInitializationError(f"cannot open local CAN channel {self.channel!r}: {exc}") from exc
        self.channel_info = f"localcan channel {self.channel!r} in {self._path.parent}"
        self._can_protocol = can.CanProtocol.CAN_FD
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    def _open(self, base: str | os.PathLike | None, receive_own_messages: bool) -> None:
        """Join the channel: listen, then connect to every participant already there."""
        path = channel_dir.channel_directory(self.channel, base)
        self.name = name = f"{os.getpid()}-{secrets.token_hex(3)}"
        if receive_own_messages:
            reader, writer = (sockets.tune(s) for s in socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET))
            self._add_locked(_Peer(writer, "self"), _Peer(reader, "self", own=True))
        with channel_dir.join_lock(path):
            self._generation = channel_dir.Generation(path)
            self._path = path / f"{name}{channel_dir.SOCKET_SUFFIX}"
            self._listener = sockets.listen(self._path)
            self._listener_fd = self._listener.fileno()
            self._poller.register(self._listener, select.EPOLLIN)
            for other in channel_dir.socket_files(path):
                sock = None if other == self._path else sockets.connect(other)
                if sock is None:
                    continue
                try:
                    sock.send(wire.hello(name), _SEND_FLAGS)
                except (BlockingIOError, *_PEER_GONE):  # it went away meanwhile
                    sock.close()
                    continue
                self._add_locked(_Peer(sock, other.stem))
            self._generation.bump()

    # -- peers --------------------------------------------------------------------------------

    def _add_locked(self, peer: _Peer, reader: _Peer | None = None) -> None:
        """Send to ``peer``; receive from ``reader`` (default: the same socket)."""
        reader = reader or peer
        self._peers += (peer,)
        self._readers[reader.sock.fileno()] = reader
        self._poller.register(reader.sock, select.EPOLLIN)

    def _remove_locked(self, peer: _Peer) -> None:
        LOG.debug("%s: peer %s has gone", self.channel, peer.name)
        self._peers = tuple(p for p in self._peers if p is not peer)
        fd = peer.sock.fileno()
        if self._readers.get(fd) is peer:
            del self._readers[fd]
        peer.sock.close()  # closing removes it from the epoll set

    def _stop_sending_locked(self, peer: _Peer) -> None:
        """A peer that has gone (a send failed): no more frames to it. What it sent before it left
        is still queued here and is read as usual; the receive path removes it at its end of
        file (closing the socket now would lose those frames: a node's last status, say)."""
        LOG.debug("%s: peer %s has gone (send)", self.channel, peer.name)
        self._peers = tuple(p for p in self._peers if p is not peer)
        if self._readers.get(peer.sock.fileno()) is not peer:  # not read through this socket
            peer.sock.close()

    def _accept_locked(self) -> None:
        """Take every newcomer waiting on the listener."""
        while self._listener is not None:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                raise can.CanOperationError(f"accepting on {self._path}: {exc}", exc.errno) from exc
            self._add_locked(_Peer(sockets.tune(sock), _read_hello(sock) or "?"))

    @property
    def dropped(self) -> dict[str, int]:
        """Frames not delivered because the receiver's queue was full, per connected peer name
        (peers that have gone are not listed; "self" is the own-message loopback)."""
        return {p.name: p.dropped for p in self._peers}

    # -- python-can API -------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Write ``msg`` to every peer without ever blocking (``timeout`` is not needed)."""
        packet = wire.encode(msg, time.time())
        with self._lock:
            if self._listener is None:
                raise can.CanOperationError("the local CAN bus is shut down")
            generation = self._generation.token()
            if generation != self._seen_generation:  # someone joined: take the connection
                self._seen_generation = generation
                self._accept_locked()
            gone = []
            for peer in self._peers:
                try:
                    peer.sock.send(packet, _SEND_FLAGS)
                except BlockingIOError:
                    peer.dropped += 1
                    if peer.dropped == 1:
                        LOG.warning("%s: peer %s does not keep up; dropping frames for it", self.channel, peer.name)
                except _PEER_GONE:
                    gone.append(peer)
                except OSError as exc:
                    raise can.CanOperationError(f"sending to {peer.name}: {exc}", exc.errno) from exc
            for peer in gone:
                self._stop_sending_locked(peer)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The oldest frame waiting (by its sender's timestamp), so that frames of different
        senders come in the order they were sent, as on a CAN bus: a command after the sample
        it answers.

        Every look for readable peers drains all of them, so once it has begun, a frame still
        unread was queued after it: later than every frame read then that was queued before it
        (stamped no later than the look's start). Such a frame is delivered at once; a frame
        stamped after the look began (it came while peers were drained) waits for one more look,
        which may find an older one on another peer. One system call per frame fewer, the same
        order as a look before every frame."""
        pending = self._pending
        if pending:
            if pending[0][0] > self._polled_at:
                self._collect(0.0)
            return heapq.heappop(pending)[2], False
        if timeout is not None and timeout <= 0.0:  # a poll: look once
            self._collect(0.0)
            return (heapq.heappop(pending)[2], False) if pending else (None, False)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = -1.0 if deadline is None else max(0.0, deadline - time.monotonic())
            if self._collect(wait) and pending:
                if pending[0][0] > self._polled_at:
                    self._collect(0.0)
                return heapq.heappop(pending)[2], False
            if wait == 0.0 and not pending:
                return None, False
            if pending:
                return heapq.heappop(pending)[2], False

    def _collect(self, wait: float) -> bool:
        """Wait up to ``wait`` s for readable peers (or newcomers) and read all they hold.

        epoll's own timeout has millisecond resolution (rounded up): a node waiting for the end
        of a 1 ms period would oversleep by up to a period. A positive wait is therefore done
        with select() on the epoll descriptor (microseconds), then epoll is read without waiting.
        """
        try:
            if wait > 0.0:
                readable, _, _ = select.select([self._poller.fileno()], [], [], wait)
                if not readable:
                    return False
                wait = 0.0
            self._polled_at = time.time()
            events = self._poller.poll(wait)
        except InterruptedError:
            return False
        except (OSError, ValueError) as exc:  # ValueError: the poller was closed
            raise can.CanOperationError(f"waiting on the local CAN bus: {exc}") from exc
        for fd, _ in events:
            if fd == self._listener_fd:
                with self._lock:
                    self._accept_locked()
            else:
                self._drain(fd)
        return bool(events)

    def _drain(self, fd: int) -> None:
        """Read every packet ``fd`` holds into the pending heap: the bytes queued when it starts
        (SIOCINQ), so that it neither chases frames that come meanwhile (the next look reads
        them; the frames read so far are delivered at once) nor ends on a failed read."""
        peer = self._readers.get(fd)
        if peer is None:
            return
        recv, pending, channel, is_rx = peer.sock.recv, self._pending, self.channel, not peer.own
        try:
            queued = _INT.unpack(fcntl.ioctl(fd, termios.FIONREAD, _INT_ZERO))[0]
        except OSError:
            queued = -1
        if queued <= 0:
            queued = -1  # nothing queued, or unknown: read until the socket says so (EOF, EAGAIN)
        while queued:
            try:
                packet = recv(wire.MAX_PACKET, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except _PEER_GONE:
                packet = b""
            except OSError as exc:
                if peer.sock.fileno() == -1:  # closed by a sender meanwhile
                    return
                raise can.CanOperationError(f"receiving from {peer.name}: {exc}", exc.errno) from exc
            if not packet:  # end of file: the peer closed or died
                with self._lock:
                    self._remove_locked(peer)
                return
            if queued > 0:
                queued = max(0, queued - len(packet))
            msg = wire.decode(packet, channel, is_rx)
            if msg is None:
                peer.name = wire.hello_name(packet) or peer.name
                continue
            self._seq += 1
            heapq.heappush(pending, (msg.timestamp, self._seq, msg))

    def fileno(self) -> int:
        """An epoll descriptor that is readable while a frame (or a newcomer) waits."""
        return self._poller.fileno()

    def shutdown(self) -> None:
        """Leave the channel: remove the socket file, close every socket. Idempotent."""
        if self._is_shutdown:
            return
        with self._lock:
            self._close_all()
        super().shutdown()

    def _close_all(self) -> None:
        if self._path is not None and self._listener is not None:
            self._path.unlink(missing_ok=True)
        for sock in [self._listener, *(p.sock for p in self._peers), *(p.sock for p in self._readers.values())]:
            if sock is not None:
                if sock is not self._listener:
                    _discard_queued(sock)
                sock.close()
        self._listener, self._peers, self._readers = None, (), {}
        self._pending.clear()
        self._poller.close()
        if self._generation is not None:
            self._generation.close()
            self._generation = None

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """The channels with participants in the default base directory."""
        return [{"interface": "local", "channel": name} for name in channel_dir.channels(channel_dir.base_directory())]


def _discard_queued(sock: socket.socket) -> None:
    """Read away what ``sock`` still holds: a unix socket closed with unread data resets its peer
    (ECONNRESET), and the peer would lose the frames we sent it last (a node's final status)."""
    try:
        while sock.recv(wire.MAX_PACKET, socket.MSG_DONTWAIT):
            pass
    except OSError:  # drained (EAGAIN), or already closed or reset
        pass


def _read_hello(sock: socket.socket) -> str | None:
    """The joiner's name if its hello (its first packet) is already there; else None, and the
    hello is read later by recv."""
    try:
        name = wire.hello_name(sock.recv(wire.MAX_PACKET, socket.MSG_PEEK | socket.MSG_DONTWAIT))
        if name is not None:
            sock.recv(wire.MAX_PACKET, socket.MSG_DONTWAIT)
        return name
    except OSError:
        return None
