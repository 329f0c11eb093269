"""Peak / valley compensation of cyclic tests: a per-cycle outer loop around the force loop.

A test controller's amplitude control (MTS "peak/valley compensation", Instron "amplitude
control"): the force loop tracks a sine with an amplitude error and an offset that depend on
the frequency, the law and the specimen (our PI: peaks 4 % high at 1 Hz, 8-10 % low at 5 Hz).
Cycle by cycle, the command given to the force loop is corrected until the measured peaks and
valleys are the program's.

Per cycle of the program (a period of a cyclic or sweep segment, as the runner counts them), the
reference's own largest and smallest values are the targets P*, V*; the measured force's are
P, V. With the target amplitude A* = (P* - V*) / 2, at the cycle's end

    e_A = ((P* - V*) - (P - V)) / 2,    e_M = ((P* + V*) - (P + V)) / 2     [N]
    g <- g + clamp(k e_A / A*, +-s),    d <- d + clamp(k e_M, +-s A*)

(k: ``gain``; s: ``max_step`` per cycle), bounded |g - 1| <= ``max_correction``,
|d| <= ``max_correction`` A*; and the loop is given

    F_cmd = g F_ref + w ((1 - g) M* + d),    dF_cmd/dt = g dF_ref/dt

that is M* + g (F_ref - M*) + d while the program runs (w = 1): g scales the swing about the
target mean M* and d alone moves the mean; w is the runner's taper scale, so that a stop still
tapers to 0 N (F_ref and w both go to 0). A cycle counts only if the
program ran through all of it from its start (no hold, taper or pause: the corrections are
frozen then; the partial cycle of a start-up or a resume never counts); a cycle whose targets differ
from the last one's by more than ``new_segment`` A* starts the corrections afresh (g = 1, d = 0):
a new segment. Pure: no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True, slots=True)
class AmplitudeControlGains:
    """The outer loop's gains (controller.toml ``[amplitude_control]``)."""

    gain: float = 0.6  # k: the fraction of a cycle's peak / valley error corrected at its end [-]
    max_step: float = 0.03  # s: the largest correction per cycle, a fraction of the amplitude [-]
    max_correction: float = 0.3  # |g - 1| and |d| / A* at most [-]
    new_segment: float = 0.02  # targets moving by more than this fraction of A*: a new segment [-]


class PeakValleyCompensator:
    """See the module docstring. ``observe`` every sample the program runs, ``command`` the
    corrected reference, ``interrupt`` when the program stops running (hold, taper, pause)."""

    def __init__(self, gains: AmplitudeControlGains):
        self.gains = gains
        self.g = 1.0  # amplitude correction: the factor on F_ref [-]
        self.d = 0.0  # mean correction [N]
        self.mean = 0.0  # M*: the target mean the factor acts about [N] (the last counted cycle's)
        self.corrected_cycles = 0  # cycles whose peak and valley updated the corrections
        self.last_peak = self.last_valley = None  # the last counted cycle's measured extremes [N]
        self._targets: tuple[float, float] | None = None  # the last counted cycle's (P*, V*)
        self._cycle = None  # the program's cycle count the current window belongs to
        self._clean = False  # the current window began at a cycle's start and has run throughout
        self._ref_hi = self._ref_lo = self._hi = self._lo = 0.0

    def interrupt(self) -> None:
        """The program stopped running (hold, pause, taper): the cycle under way does not count,
        and the next whole one is the first to count."""
        self._clean = False

    def observe(self, cycles: int, f_ref: float, f_measured: float) -> None:
        """One running sample: the program's completed cycles, its F_ref (uncorrected) [N] and the
        measured force [N]."""
        if cycles != self._cycle:
            if self._clean and cycles == self._cycle + 1:
                self._update(self._ref_hi, self._ref_lo, self._hi, self._lo)
            self._cycle, self._clean = cycles, self._cycle is not None  # the first window: a start-up
            self._ref_hi = self._ref_lo = f_ref
            self._hi = self._lo = f_measured
            return
        if f_ref > self._ref_hi:
            self._ref_hi = f_ref
        elif f_ref < self._ref_lo:
            self._ref_lo = f_ref
        if f_measured > self._hi:
            self._hi = f_measured
        elif f_measured < self._lo:
            self._lo = f_measured

    def command(self, f_ref: float, f_ref_rate: float, scale: float = 1.0) -> tuple[float, float]:
        """(F_cmd [N], dF_cmd/dt [N/s]) for the force loop; ``scale``: the runner's taper (1 running)."""
        g = self.g
        return g * f_ref + scale * ((1.0 - g) * self.mean + self.d), g * f_ref_rate

    def _update(self, p_star: float, v_star: float, peak: float, valley: float) -> None:
        k, step, bound = self.gains.gain, self.gains.max_step, self.gains.max_correction
        a_star, m_star = (p_star - v_star) / 2.0, (p_star + v_star) / 2.0
        self.last_peak, self.last_valley = peak, valley
        if a_star <= 0.0:
            return
        last = self._targets
        self._targets = (p_star, v_star)
        if last is not None and max(abs(p_star - last[0]), abs(v_star - last[1])) > self.gains.new_segment * a_star:
            self.g, self.d, self.mean = 1.0, 0.0, m_star  # a new segment: its own corrections
            return
        e_a = ((p_star - v_star) - (peak - valley)) / 2.0
        e_m = ((p_star + v_star) - (peak + valley)) / 2.0
        self.mean = m_star
        self.g = _clamp(self.g + _clamp(k * e_a / a_star, step), bound, centre=1.0)
        self.d = _clamp(self.d + _clamp(k * e_m, step * a_star), bound * a_star)
        self.corrected_cycles += 1


def _clamp(x: float, limit: float, centre: float = 0.0) -> float:
    lo, hi = centre - limit, centre + limit
    return hi if x > hi else (lo if x < lo else x)
