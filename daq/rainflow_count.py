"""Rainflow counting (ASTM E1049-85, the `rainflow` package) of a recorded force.

The force history is reduced to its reversals (turning points) first, chunk by chunk as it is
read from the file, so a recording of 10^6 cycles is counted without holding every sample: only
the reversals, two per cycle, reach the counting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rainflow


@dataclass(frozen=True)
class RainflowBin:
    """Cycles whose range lies in [low, high) [N]; ``count`` in cycles (half cycles count 0.5)."""

    low: float
    high: float
    count: float
    mean_of_means: float  # N, the count-weighted mean level of its cycles


def reversals_of(chunks) -> np.ndarray:
    """The turning points of a series given as consecutive chunks (numpy arrays), NaN skipped:
    the same points as ``rainflow.reversals`` of the whole series.

    The last point found so far is the series' end, a reversal only provisionally; each chunk is
    searched together with the last two points, which decides it."""
    points: list[float] = []
    for chunk in chunks:
        values = np.asarray(chunk, dtype=float)
        values = values[np.isfinite(values)]
        if values.size == 0:
            continue
        combined = np.concatenate((points[-2:], values))
        found = [x for _, x in rainflow.reversals(combined)]
        points = points[:-2] + (found or list(combined))  # a lone first point waits for the next
    return np.asarray(points if len(points) > 1 else [], dtype=float)


def rainflow_bins(series, *, bin_size: float) -> list[RainflowBin]:
    """Rainflow-count ``series`` (the force [N], or its reversals) into ranges of ``bin_size`` [N]."""
    if not bin_size > 0.0:
        raise ValueError("bin_size must be > 0 N")
    counts: dict[int, list[float]] = {}
    for rng, mean, count, _i0, _i1 in rainflow.extract_cycles(np.asarray(series, dtype=float)):
        slot = counts.setdefault(int(rng // bin_size), [0.0, 0.0])
        slot[0] += count
        slot[1] += count * mean
    return [RainflowBin(i * bin_size, (i + 1) * bin_size, c, s / c) for i, (c, s) in sorted(counts.items())]
