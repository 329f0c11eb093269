"""Process priority and garbage collection for the real-time nodes (outer layer only).

A real-time run on a shared PC competes with everything else on it. Where the OS allows it
(root on Linux), the bus nodes raise their CPU weight with a negative nice value; they never ask
for SCHED_FIFO, whose starvation of the fallback bus server could stall the very run it serves.
The cyclic garbage collector is frozen for the loop (the step's objects are freed by reference
counting; a collector pause of tens of microseconds would land in the middle of a period).
"""

from __future__ import annotations

import contextlib
import gc
import os

REALTIME_NICE = -10


def raise_priority(nice: int = REALTIME_NICE) -> str:
    """Try to lower this process's nice value to ``nice``; returns what happened, in words."""
    try:
        current = os.nice(0)
        if current <= nice:
            return f"nice {current}"
        os.nice(nice - current)
        return f"nice {os.nice(0)}"
    except (OSError, AttributeError) as exc:
        return f"normal priority (cannot raise it: {exc.__class__.__name__})"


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
