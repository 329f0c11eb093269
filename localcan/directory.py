"""Where a channel lives: one directory per channel, one socket file per participant in it.

The base directory is ``$LOCALCAN_DIR`` if set, else ``/tmp/localcan-<uid>`` (mode 0700, and it
must be ours alone: another user's directory there, or one others may enter, is refused).

Joins into a channel are serialised by an ``flock`` on ``<channel>/.join.lock``, which the kernel
releases when its holder dies; the same file holds the channel's membership generation, a u64
each joiner bumps once connected, so that senders notice newcomers with one memory read instead
of a system call per frame.
"""

from __future__ import annotations

import fcntl
import mmap
import os
import stat
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LOCK_NAME = ".join.lock"
SOCKET_SUFFIX = ".sock"
MAX_CHANNEL_NAME = 64  # bytes; AF_UNIX paths are limited to 107 bytes
JOIN_LOCK_TIMEOUT_S = 5.0
_GENERATION = struct.Struct("<Q")


def base_directory() -> Path:
    """``$LOCALCAN_DIR``, else ``/tmp/localcan-<uid>``."""
    return Path(os.environ.get("LOCALCAN_DIR") or f"/tmp/localcan-{os.getuid()}")


def check_channel_name(channel: str) -> None:
    """ValueError unless ``channel`` is a plain, short file name (no '/', no leading '.')."""
    if not channel or "/" in channel or "\0" in channel or channel.startswith("."):
        raise ValueError(f"channel name {channel!r} is not a plain file name (no '/', no leading '.')")
    if len(channel.encode()) > MAX_CHANNEL_NAME:
        raise ValueError(f"channel name {channel!r} is longer than {MAX_CHANNEL_NAME} bytes")


def channel_directory(channel: str, directory: str | os.PathLike | None = None) -> Path:
    """The directory of ``channel`` under ``directory`` (default :func:`base_directory`), created
    mode 0700; OSError/ValueError if it cannot be made or the /tmp default is not ours alone
    (anyone may create a directory in /tmp: a squatter's must not receive our frames)."""
    check_channel_name(channel)
    base = Path(directory) if directory is not None else base_directory()
    base.mkdir(mode=0o700, parents=True, exist_ok=True)
    if directory is None and not os.environ.get("LOCALCAN_DIR"):
        info = base.lstat()
        if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o077:
            raise PermissionError(f"{base} must be a directory of uid {os.getuid()} with mode 0700")
    path = base / channel
    path.mkdir(mode=0o700, exist_ok=True)
    return path


@contextmanager
def join_lock(path: Path, timeout: float = JOIN_LOCK_TIMEOUT_S) -> Iterator[None]:
    """Hold the channel's join lock (TimeoutError after ``timeout`` s)."""
    fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{path / LOCK_NAME} held for more than {timeout} s") from None
                time.sleep(0.0005)
        yield
    finally:
        os.close(fd)  # releases the lock


class Generation:
    """The membership generation of the channel directory ``path``, shared through ``mmap``:
    open it while holding the join lock (it sizes the file)."""

    def __init__(self, path: Path) -> None:
        fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            if os.fstat(fd).st_size < _GENERATION.size:
                os.ftruncate(fd, _GENERATION.size)
            self._map = mmap.mmap(fd, _GENERATION.size)
        finally:
            os.close(fd)

    def token(self) -> bytes:
        """The generation as it is now: it differs from an earlier token once someone joined."""
        return self._map[:_GENERATION.size]

    def bump(self) -> None:
        """Tell the others that a participant has joined (hold the join lock)."""
        _GENERATION.pack_into(self._map, 0, (_GENERATION.unpack_from(self._map)[0] + 1) % (1 << 64))

    def close(self) -> None:
        self._map.close()


def socket_files(path: Path) -> list[Path]:
    """The participants' socket files in the channel directory ``path``, sorted."""
    return sorted(p for p in path.iterdir() if p.name.endswith(SOCKET_SUFFIX))


def channels(base: Path) -> list[str]:
    """The channels under ``base`` that have at least one socket file."""
    try:
        entries = sorted(base.iterdir())
    except OSError:
        return []
    found = []
    for entry in entries:
        try:
            if entry.is_dir() and socket_files(entry):
                found.append(entry.name)
        except OSError:
            continue
    return found
