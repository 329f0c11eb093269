"""Per-sample timing of the firmware: processing time (sensor frames in -> command out) and
late answers, in a fixed-bin histogram (constant memory, constant time per sample).

The outer loop measures; this module only counts. Bins are 1 us wide up to 16.384 ms (a longer
time lands in the last bin; its maximum is kept exactly), grouped 128 to a coarse bin, so that a
quantile scans at most 128 + 128 counts: it is asked for in the loop (LoopTiming, 10 Hz) and
must not stall it.
"""

from __future__ import annotations

BIN_S = 1e-6
FINE_PER_COARSE = 128
COARSE_BINS = 128
BINS = FINE_PER_COARSE * COARSE_BINS  # 16.384 ms


class LoopTimingHistogram:
    """Counts of processing times [s]; quantiles to the bin (1 us)."""

    __slots__ = ("fine", "coarse", "n", "max_s", "late", "late_in_a_row", "deadline_s")

    def __init__(self, deadline_s: float):
        self.fine = [0] * BINS
        self.coarse = [0] * COARSE_BINS
        self.n = 0
        self.max_s = 0.0
        self.late = 0  # answers later than deadline_s
        self.late_in_a_row = 0
        self.deadline_s = deadline_s

    def add(self, seconds: float) -> bool:
        """Record one sample's processing time; True if it was late."""
        i = int(seconds / BIN_S)
        i = 0 if i < 0 else (BINS - 1 if i >= BINS else i)
        self.fine[i] += 1
        self.coarse[i // FINE_PER_COARSE] += 1
        self.n += 1
        if seconds > self.max_s:
            self.max_s = seconds
        late = seconds > self.deadline_s
        self.late += late
        self.late_in_a_row = self.late_in_a_row + 1 if late else 0
        return late

    def quantile(self, q: float) -> float:
        """The q-quantile [s] (upper edge of its bin, at most the maximum); 0 without samples."""
        if self.n == 0:
            return 0.0
        target = max(1, q * self.n)
        seen = 0
        for c, count in enumerate(self.coarse):
            if seen + count >= target:
                start = c * FINE_PER_COARSE
                for i in range(start, start + FINE_PER_COARSE):
                    seen += self.fine[i]
                    if seen >= target:
                        return min((i + 1) * BIN_S, self.max_s)
            seen += count
        return self.max_s

    def summary(self) -> dict:
        """median, p99, p99.9, max [us], samples and late answers (the run's JSON)."""
        return {"samples": self.n, "median_us": round(self.quantile(0.5) * 1e6, 1),
                "p99_us": round(self.quantile(0.99) * 1e6, 1), "p999_us": round(self.quantile(0.999) * 1e6, 1),
                "max_us": round(self.max_s * 1e6, 1), "late": self.late,
                "deadline_us": round(self.deadline_s * 1e6, 1)}
