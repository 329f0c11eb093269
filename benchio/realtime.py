"""Real-time set-up of a bus node (outer layer only): memory, scheduling, CPU, GC, deadlines.

:func:`realtime_setup` does what a real-time loop on Linux needs, each step where permitted,
and says what it got (a node prints the line): mlockall(MCL_CURRENT | MCL_FUTURE) so that no
page fault lands in a period; SCHED_FIFO at a configurable priority (root or CAP_SYS_NICE;
else a negative nice value, else normal priority); an optional CPU pin; the CPU kept awake between
periods (benchio/cpu_awake.py: cpu_dma_latency 0, and an idle poller where an idle CPU would
halt and wake late, as in a virtual machine). :func:`no_gc_pauses`
freezes and disables the cyclic garbage collector for the loop. :func:`sleep_until` sleeps to an
absolute CLOCK_MONOTONIC deadline (clock_nanosleep TIMER_ABSTIME), so periods do not drift.
:func:`die_with_parent` makes a child end when the process that started it dies (a ``kill -9``
of the runner leaves nothing behind).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import signal
import time
from dataclasses import dataclass

DEFAULT_PRIORITY = 50  # SCHED_FIFO 1..99; below the kernel's threaded IRQs (50 is their default)
FALLBACK_NICE = -10
_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_PDEATHSIG = 1
_CLOCK_MONOTONIC, _TIMER_ABSTIME = 1, 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


@dataclass(frozen=True)
class RealtimeReport:
    """What a node got; ``str()`` is the one line it prints."""

    memory_locked: bool
    policy: str  # "SCHED_FIFO 50", "nice -10", "normal"
    cpu: int | None
    notes: tuple[str, ...]
    awake: str = ""  # benchio.cpu_awake.AwakeReport, in words

    def __str__(self) -> str:
        parts = [f"memory {'locked' if self.memory_locked else 'not locked'}", self.policy,
                 f"pinned to CPU {self.cpu}" if self.cpu is not None else "not pinned"]
        if self.awake:
            parts.append(self.awake)
        return "real time: " + ", ".join(parts) + ("; " + "; ".join(self.notes) if self.notes else "")


def realtime_setup(*, priority: int = DEFAULT_PRIORITY, cpu: int | None = None, lock_memory: bool = True,
                   fifo: bool = True, idle_poller: str | None = "auto") -> RealtimeReport:
    """Lock memory, take SCHED_FIFO at ``priority`` (1..99), pin to ``cpu``, keep the CPU awake
    (``idle_poller``: auto / on / off, see benchio.cpu_awake; None: leave the CPU as it is); each
    where permitted. Never raises for a refusal: the report says what was refused and why."""
    if fifo and not 1 <= priority <= 99:
        raise ValueError(f"SCHED_FIFO priority must be 1..99, got {priority}")
    notes: list[str] = []
    awake = ""
    if idle_poller is not None:  # first: its pollers start at normal priority, not at this node's
        from benchio.cpu_awake import keep_cpu_awake

        awake = str(keep_cpu_awake({cpu} if cpu is not None else None, mode=idle_poller))
    locked = False
    if lock_memory:
        if _libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            locked = True
        else:
            notes.append(f"mlockall refused ({os.strerror(ctypes.get_errno())}; raise RLIMIT_MEMLOCK or run as root)")
    policy = "normal priority"
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            policy = f"SCHED_FIFO {priority}"
        except (PermissionError, OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO refused ({exc.__class__.__name__}: needs root or CAP_SYS_NICE)")
    if not policy.startswith("SCHED_FIFO"):
        try:
            os.nice(FALLBACK_NICE - os.nice(0))
            policy = f"nice {os.nice(0)}"
        except OSError:
            pass
    pinned = None
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            pinned = cpu
        except (OSError, ValueError) as exc:
            notes.append(f"cannot pin to CPU {cpu} ({exc})")
    return RealtimeReport(memory_locked=locked, policy=policy, cpu=pinned, notes=tuple(notes), awake=awake)


def listener_priority() -> str:
    """For a bus listener beside a real-time bench (the bench PC's recorder and console, the
    fallback bus server): a negative nice value where permitted, so that a browser or a shell
    cannot starve it into losing frames (the local bus drops the frames of a receiver that lags).
    Nothing else of :func:`realtime_setup`: a listener is not in the loop. Returns what it got,
    in words ("listener priority: nice -10")."""
    policy = realtime_setup(fifo=False, lock_memory=False, idle_poller=None).policy
    return f"listener priority: {policy}" + ("" if policy.startswith("nice") else " (a negative nice value needs root "
                                                                                 "or CAP_SYS_NICE)")


@contextlib.contextmanager
def no_gc_pauses():
    """Collect once, freeze what exists, and keep the cyclic collector off inside the block."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


def sleep_until(deadline: float) -> None:
    """Sleep until the absolute time ``deadline`` of time.monotonic() (CLOCK_MONOTONIC) [s]."""
    if deadline <= time.monotonic():
        return
    ts = _Timespec(int(deadline), int((deadline % 1.0) * 1e9))
    while _libc.clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
        pass


def die_with_parent(parent_pid: int | None = None) -> None:
    """End this process (SIGTERM) when its parent dies (PR_SET_PDEATHSIG); if the parent is
    already gone (the race before the call), end now. Linux only; elsewhere a no-op."""
    if _libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)
