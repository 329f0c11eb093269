"""Counting the cycles of a fatigue test as they run: mean crossings, peak and valley per cycle.

A cycle runs from one upward crossing of the mean to the next. A crossing counts only once the
signal has left a band of +-``hysteresis`` around the mean on the other side, so noise at the
mean does not count cycles. The mean is the program's (``mean``), or, when not given, found from
the signal: the midpoint of the range seen so far until the first cycle closes, then that of the
last cycle (``(peak + valley) / 2``), with the band a fraction of the last cycle's amplitude.
With a given mean, a signal that starts at or below the mean's band starts cycle 1 with its first
rise (a sine program from its mean counts its first period); with a found mean the first, partial
cycle is not counted (the mean is not known before it).

A gap in the samples (``k`` not the previous plus one: frames a listener lost) abandons the open
cycle: its peak or valley may lie in the gap, so it is not counted (``abandoned`` counts them).

The counter is O(1) in memory and reads no clock: the same samples give the same cycles. Which
cycles a long test keeps is :func:`is_logged_cycle` (a log 1-2-5 pattern: 19 records for 10^6
cycles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ADAPTIVE_BAND_FRACTION = 0.1  # the band around a found mean, as a fraction of the last amplitude


@dataclass(frozen=True)
class CycleRecord:
    """One counted cycle, forces in N."""

    cycle: int  # from 1
    k_end: int  # sample index of the upward crossing that closed it
    t_end: float  # its time [s]
    peak: float
    valley: float

    @property
    def mean(self) -> float:
        return 0.5 * (self.peak + self.valley)

    @property
    def amplitude(self) -> float:
        return 0.5 * (self.peak - self.valley)

    def row(self) -> tuple:
        """The record as a row of the recording's ``cycles`` table (daq/channels.py)."""
        return (self.cycle, self.k_end, self.t_end, self.peak, self.valley, self.mean, self.amplitude)


class MeanCrossingCycleCounter:
    """Feed it the force sample by sample (:meth:`add`); it returns each cycle as it closes.

    ``mean`` [N]: the cycles' mean level, None to find it from the signal. ``hysteresis`` [N]:
    the half-width of the band the signal must leave (required with a given mean; with a found
    one, the band is ``ADAPTIVE_BAND_FRACTION`` of the amplitude, at least ``min_range / 2``).
    ``min_range`` [N]: a found mean is not used before the signal has spanned this much.
    """

    def __init__(self, *, mean: float | None = None, hysteresis: float | None = None, min_range: float = 1000.0):
        if mean is not None and (hysteresis is None or not hysteresis > 0.0):
            raise ValueError("a given mean needs a hysteresis > 0 N")
        if not min_range > 0.0:
            raise ValueError("min_range must be > 0 N")
        self.fixed_mean = mean
        self.level = mean
        self.band = hysteresis if mean is not None else 0.5 * min_range
        self.min_range = min_range
        self.cycles = 0
        self.abandoned = 0  # open cycles dropped at a gap in the samples
        self._last_k: int | None = None
        self._side = 0  # -1 below the band, +1 above it, 0 not yet known
        self._open = False  # a cycle has started (an upward crossing was seen)
        self._peak = self._valley = math.nan
        self._seen_max = -math.inf
        self._seen_min = math.inf

    def add(self, force: float, k: int, t: float) -> CycleRecord | None:
        """One sample of the force [N] at index ``k`` and time ``t`` [s]; the cycle it closes, if any."""
        if not math.isfinite(force):
            return None  # a reading that is not a number says nothing about the cycle
        if self._last_k is not None and k != self._last_k + 1:
            self.abandoned += self._open
            self._open, self._side = False, 0  # the next rise from below the band starts afresh
        self._last_k = k
        if force > self._seen_max:
            self._seen_max = force
        if force < self._seen_min:
            self._seen_min = force
        if self._open:
            if force > self._peak:
                self._peak = force
            if force < self._valley:
                self._valley = force
        level = self.level
        if self._side == 0 and self.fixed_mean is not None and force <= level + self.band:
            self._side = -1  # a test that starts at (or below) its mean: its first rise is cycle 1's start
        if level is None:
            if self._seen_max - self._seen_min < self.min_range:
                return None
            level = 0.5 * (self._seen_max + self._seen_min)
        if force < level - self.band:
            self._side = -1
            return None
        if not force > level + self.band or self._side == 1:
            return None
        rising = self._side == -1
        self._side = 1
        if not rising:
            return None
        closed = None
        if self._open:
            self.cycles += 1
            closed = CycleRecord(self.cycles, k, t, self._peak, self._valley)
            if self.fixed_mean is None:
                self.level = closed.mean
                self.band = max(ADAPTIVE_BAND_FRACTION * closed.amplitude, 0.5 * self.min_range)
        self._open = True
        self._peak = self._valley = force
        return closed


def is_logged_cycle(n: int) -> bool:
    """Cycle ``n`` is kept in a long test's log: n = 1, 2 or 5 times a power of ten."""
    if n < 1:
        return False
    while n % 10 == 0:
        n //= 10
    return n in (1, 2, 5)
