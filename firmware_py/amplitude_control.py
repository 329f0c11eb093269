"""Amplitude control of cyclic tests: per-cycle outer loops around the force loop.

Two of them, a program's ``amplitude_control``: ``"peak_valley"`` (:class:`PeakValleyCompensator`,
any cyclic shape) and ``"amplitude_phase"`` (:class:`AmplitudePhaseController`, sines).

Peak / valley compensation
--------------------------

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

Amplitude and phase control of sines
------------------------------------
A sine played through the force loop comes back smaller or larger and late (our PI at 5 Hz:
-10 % and about 12 degrees): the peaks can be brought to the program's by a factor, but the
force still lags the reference, and every sample's error stays large. This loop (MTS "amplitude
phase control") corrects the fundamental of the response in amplitude *and* phase. Per counted
cycle (the same windows as above), with r the program's F_ref, q = r' / omega its quadrature
(omega = 2 pi / the cycle's length; for r = M + A sin(theta), q = A cos(theta)) and x the
measured force, the fundamentals against the reference's own sine are

    Z_x = sum (x - M_x) (r - M_r) + j sum (x - M_x) q,    Z_r = the same with r for x,
    H = Z_x / Z_r = (B / A) e^(j psi)        (B, psi: the response's amplitude and phase lead)

and the complex factor G = |G| e^(j phi) on the sine is corrected towards 1 / H, with the mean d
as above:

    ln|G| <- ln|G| - clamp(k ln|H|, +-s),    phi <- phi - clamp(k arg H, +-s_phi),
    d <- d + clamp(k (M_r - M_x), +-s A*)

bounded | |G| - 1 | <= ``max_correction``, |phi| <= ``max_phase``, |d| <= ``max_correction`` A*.
With a = |G| cos(phi), b = |G| sin(phi), M* the last counted cycle's M_r and omega* its omega,
the loop is given

    F_cmd = a F_ref + b F_ref' / omega* + w ((1 - a) M* + d),
    dF_cmd/dt = a F_ref' - b omega* (F_ref - w M*)

which is M* + d + |G| A sin(theta + phi) while a sine runs (w = 1), and tapers with w as above.
A cycle whose amplitude, mean or length moves by more than ``new_segment`` (of A*, of the length)
starts afresh. Sines only: a program that asks for it with another shape is refused on load
(firmware_py/program.py). Pure: no clock, no I/O.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True, slots=True)
class AmplitudeControlGains:
    """The outer loop's gains (controller.toml ``[amplitude_control]``)."""

    gain: float = 0.6  # k: the fraction of a cycle's peak / valley error corrected at its end [-]
    max_step: float = 0.03  # s: the largest correction per cycle, a fraction of the amplitude [-]
    max_correction: float = 0.3  # |g - 1| and |d| / A* at most [-]
    new_segment: float = 0.02  # targets moving by more than this fraction of A*: a new segment [-]
    max_phase_step: float = math.radians(5.0)  # s_phi: amplitude_phase, the largest phase step per cycle [rad]
    max_phase: float = math.radians(60.0)  # amplitude_phase: |phi| at most [rad]


class PeakValleyCompensator:
    """See the module docstring. ``observe`` every sample the program runs, ``command`` the
    corrected reference, ``interrupt`` when the program stops running (hold, taper, pause)."""

    mode = "peak_valley"  # a program's amplitude_control
    phase = 0.0  # no phase lead [rad]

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

    def observe(self, cycles: int, f_ref: float, f_measured: float, f_ref_rate: float = 0.0) -> None:
        """One running sample: the program's completed cycles, its F_ref (uncorrected) [N] and the
        measured force [N] (``f_ref_rate``: not needed here)."""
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


class AmplitudePhaseController:
    """Amplitude and phase control of a sine: see the module docstring. The same calls as
    :class:`PeakValleyCompensator`: ``observe`` every running sample, ``command``, ``interrupt``."""

    mode = "amplitude_phase"

    def __init__(self, gains: AmplitudeControlGains, dt: float):
        self.gains = gains
        self.dt = dt  # the control period [s]
        self.g = 1.0  # |G|: the factor on the sine [-]
        self.phase = 0.0  # phi: the phase lead given to the sine [rad]
        self.d = 0.0  # mean correction [N]
        self.mean = 0.0  # M*: the last counted cycle's reference mean [N]
        self.omega = 0.0  # omega*: the last counted cycle's angular frequency [rad/s] (0: none yet)
        self.corrected_cycles = 0
        self.last_response: tuple[float, float] | None = None  # the last counted cycle's (|H|, arg H [rad])
        self._last: tuple[float, float, int] | None = None  # that cycle's (A, M_r, samples)
        self._cycle = None
        self._clean = False
        self._sums = [0.0] * 8

    def interrupt(self) -> None:
        """The program stopped running: the cycle under way does not count."""
        self._clean = False

    def observe(self, cycles: int, f_ref: float, f_measured: float, f_ref_rate: float) -> None:
        """One running sample: the program's completed cycles, its F_ref [N] and dF_ref/dt [N/s]
        (uncorrected) and the measured force [N]."""
        if cycles != self._cycle:
            if self._clean and cycles == self._cycle + 1:
                self._update()
            self._cycle, self._clean = cycles, self._cycle is not None  # the first window: a start-up
            self._sums = [0.0] * 8
        s = self._sums
        s[0] += 1.0
        s[1] += f_ref
        s[2] += f_measured
        s[3] += f_ref * f_ref
        s[4] += f_measured * f_ref
        s[5] += f_ref_rate
        s[6] += f_ref * f_ref_rate
        s[7] += f_measured * f_ref_rate

    def command(self, f_ref: float, f_ref_rate: float, scale: float = 1.0) -> tuple[float, float]:
        """(F_cmd [N], dF_cmd/dt [N/s]) for the force loop; ``scale``: the runner's taper (1 running)."""
        if self.omega <= 0.0:
            return f_ref + scale * self.d, f_ref_rate
        a, b = self.g * math.cos(self.phase), self.g * math.sin(self.phase)
        f = a * f_ref + b * f_ref_rate / self.omega + scale * ((1.0 - a) * self.mean + self.d)
        return f, a * f_ref_rate - b * self.omega * (f_ref - scale * self.mean)

    def _update(self) -> None:
        n, s_r, s_x, s_rr, s_xr, s_dr, s_rdr, s_xdr = self._sums
        samples = round(n)
        m_r, m_x = s_r / n, s_x / n
        omega = 2.0 * math.pi / (n * self.dt)  # the cycle's [rad/s]
        z_r = complex(s_rr - n * m_r * m_r, (s_rdr - m_r * s_dr) / omega)
        z_x = complex(s_xr - n * m_x * m_r, (s_xdr - m_x * s_dr) / omega)
        variance = (s_rr - n * m_r * m_r) / n
        if variance <= 0.0 or z_x == 0.0:
            return
        amplitude = math.sqrt(2.0 * variance)  # A* of the reference's sine [N]
        k, step, bound, new = self.gains.gain, self.gains.max_step, self.gains.max_correction, self.gains.new_segment
        last, self._last = self._last, (amplitude, m_r, samples)
        h = z_x / z_r
        self.last_response = (abs(h), cmath.phase(h))
        if last is not None and (abs(amplitude - last[0]) > new * amplitude or abs(m_r - last[1]) > new * amplitude
                                 or abs(samples - last[2]) > new * samples):
            self.g, self.phase, self.d = 1.0, 0.0, 0.0  # a new segment: its own corrections
            self.mean, self.omega = m_r, 0.0
            return
        self.mean, self.omega = m_r, omega
        self.g = _clamp(math.exp(math.log(self.g) - _clamp(k * math.log(abs(h)), step)), bound, centre=1.0)
        self.phase = _clamp(self.phase - _clamp(k * cmath.phase(h), self.gains.max_phase_step), self.gains.max_phase)
        self.d = _clamp(self.d + _clamp(k * (m_r - m_x), step * amplitude), bound * amplitude)
        self.corrected_cycles += 1


def _clamp(x: float, limit: float, centre: float = 0.0) -> float:
    lo, hi = centre - limit, centre + limit
    return hi if x > hi else (lo if x < lo else x)
