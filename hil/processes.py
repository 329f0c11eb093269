"""Child processes of a HIL run, supervised so that none is ever left behind.

Each child runs in its own process group; :class:`ProcessGroup` stops them in reverse start order
(SIGTERM, then SIGKILL after a grace period) on normal exit, on an exception, and on SIGINT/SIGTERM
to the runner. A child that dies on its own is reported by name. A child also ends by itself when
the runner dies without cleaning up (``kill -9``): it is started with the parent-death signal
(PR_SET_PDEATHSIG = SIGTERM, set between fork and exec) and knows the runner's pid
(FORCE_BENCH_PARENT_PID), which the nodes check again at start.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

from benchio.realtime import die_with_parent

PARENT_PID_ENV = "FORCE_BENCH_PARENT_PID"


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    stderr_path: str
    expected_exit: bool = False  # True once we asked it to stop (or it may finish by itself)

    def stderr_tail(self, lines: int = 15) -> str:
        try:
            with open(self.stderr_path, encoding="utf-8", errors="replace") as handle:
                return "".join(handle.readlines()[-lines:]).rstrip()
        except OSError:
            return ""


class RunError(RuntimeError):
    """A HIL run that could not be completed; the message says which part failed and why."""


class ChildDied(RuntimeError):
    """A child process of the run exited when it should not have."""

    def __init__(self, child: Child):
        self.child = child
        tail = child.stderr_tail()
        super().__init__(
            f"{child.name} (pid {child.proc.pid}) exited with status {child.proc.returncode}"
            + (f":\n{tail}" if tail else "")
        )


@dataclass
class ProcessGroup:
    """Start, watch and stop the run's children."""

    grace_s: float = 5.0
    children: list[Child] = field(default_factory=list)
    _tmpdir: tempfile.TemporaryDirectory = field(default_factory=lambda: tempfile.TemporaryDirectory(prefix="hil-"))

    def path(self, name: str) -> str:
        """A file name in the run's private folder (removed with the group)."""
        return os.path.join(self._tmpdir.name, name)

    def start(self, name: str, argv: list[str], *, stdout=subprocess.DEVNULL) -> Child:
        stderr_path = self.path(f"{name}.stderr")
        parent = os.getpid()
        env = {**os.environ, PARENT_PID_ENV: str(parent)}
        with open(stderr_path, "w") as stderr:
            proc = subprocess.Popen(
                argv, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, start_new_session=True,
                env=env, preexec_fn=lambda: die_with_parent(parent),
            )
        child = Child(name, proc, stderr_path)
        self.children.append(child)
        return child

    def python(self, name: str, module: str, *args: str, **kwargs) -> Child:
        return self.start(name, [sys.executable, "-m", module, *args], **kwargs)

    def check(self) -> None:
        """Raise :class:`ChildDied` if a child exited unexpectedly (or with an error)."""
        for child in self.children:
            code = child.proc.poll()
            if code is None:
                continue
            if not child.expected_exit or code != 0:
                raise ChildDied(child)

    def wait(self, child: Child, timeout: float, *, poll_s: float = 0.05, also=None) -> None:
        """Wait for ``child`` to finish by itself, watching the others (and ``also()``) meanwhile."""
        child.expected_exit = True
        deadline = time.monotonic() + timeout
        while child.proc.poll() is None:
            self.check()
            if also is not None:
                also()
            if time.monotonic() > deadline:
                raise TimeoutError(f"{child.name} did not finish within {timeout:.0f} s")
            time.sleep(poll_s)
        if child.proc.returncode != 0:
            raise ChildDied(child)

    def stop(self, child: Child) -> int | None:
        """SIGTERM, then SIGKILL after the grace period; returns the exit status."""
        child.expected_exit = True
        if child.proc.poll() is None:
            try:
                os.killpg(child.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                child.proc.wait(self.grace_s)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(child.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                child.proc.wait()
        if child.proc.stdout is not None:
            child.proc.stdout.close()
        return child.proc.returncode

    def stop_all(self) -> None:
        for child in reversed(self.children):
            self.stop(child)

    def close(self) -> None:
        self.stop_all()
        self._tmpdir.cleanup()

    def __enter__(self) -> "ProcessGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
