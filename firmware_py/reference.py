"""Force references for the control step: sine, step sequence, ramp, CSV playback, bumpless start.

Every reference is a function of the sample index alone: ``value(k)`` computes t = k * dt afresh
(nothing is accumulated, so there is no drift and the call order does not matter) and returns
``(f_ref [N], f_ref_rate [N/s])``. The rate is analytic where the shape has one; the flow
feed-forward (Q_ff = -A_A x_p' + F_ref' / (A_A C_H), from eq 4.31) needs it. After its end
(``length`` samples) a finite reference holds its last value with rate 0.

``start_from(f_measured)`` returns a new reference that starts at the measured force and blends
into this one (a raised-cosine blend), so that switching the loop on does not kick the bench.
Pure Python floats, no clock, no I/O: the same reference runs in the firmware. A reference is
immutable, so what ``value`` needs beyond ``k`` (its length, a bumpless start's inner value at
k = 0) is computed once, on first use.
"""

from __future__ import annotations

import bisect
import csv
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

# Blend time of a bumpless start when the reference has no ramp-in of its own [s].
DEFAULT_BLEND_S = 0.2


class CsvReferenceError(ValueError):
    """A CSV time history that cannot be played back; the message names the file and line."""


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


def _positive(name: str, value: float) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


def _non_negative(name: str, value: float) -> float:
    value = _finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def _check(ref: "Reference", check, *names: str) -> None:
    """Validate fields of a frozen reference and store them as floats."""
    for name in names:
        object.__setattr__(ref, name, check(name, getattr(ref, name)))


def _samples(seconds: float, dt: float) -> int:
    """Whole samples in ``seconds`` (rounded, so 4.0 s at 1 ms is 4000, not 3999)."""
    return round(seconds / dt)


def _samples_until(seconds: float, dt: float) -> int:
    """The first sample index k with k dt >= ``seconds`` (to within rounding: 4.0 s at 1 ms is 4000)."""
    return math.ceil(seconds / dt - 1e-9)


def _raised_cosine(s: float) -> tuple[float, float]:
    """w(s) rising smoothly 0 -> 1 on s in [0, 1], and dw/ds (zero slope at both ends)."""
    if s <= 0.0:
        return 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0
    return 0.5 - 0.5 * math.cos(math.pi * s), 0.5 * math.pi * math.sin(math.pi * s)


@dataclass(frozen=True, kw_only=True)
class Reference:
    """Base of every reference: ``dt`` [s] fixed at construction, ``value(k)`` by sample index."""

    dt: float

    def __post_init__(self) -> None:
        _check(self, _positive, "dt")

    @property
    def length(self) -> int | None:
        """Number of samples, or None for an endless reference."""
        return None

    @property
    def blend_s(self) -> float:
        """Blend time [s] used by :meth:`start_from`."""
        return DEFAULT_BLEND_S

    def value(self, k: int) -> tuple[float, float]:
        """(f_ref [N], f_ref_rate [N/s]) at sample k >= 0; held after the end."""
        if (type(k) is not int and (isinstance(k, bool) or not isinstance(k, int))) or k < 0:
            raise ValueError(f"sample index must be an integer >= 0, got {k!r}")
        return self._held(k)

    def _held(self, k: int) -> tuple[float, float]:
        """:meth:`value` of a sample index already checked."""
        n = self._length
        if n is not None and k >= n:
            return self._at(max(n - 1, 0))[0], 0.0
        return self._at(k)

    @functools.cached_property
    def _length(self) -> int | None:
        """``length``, once (the reference is immutable)."""
        return self.length

    def start_from(self, f_measured: float, *, blend_s: float | None = None) -> "BumplessStart":
        """This reference, starting at ``f_measured`` [N] and blending into it over ``blend_s`` [s]."""
        blend = self.blend_s if blend_s is None else _non_negative("blend_s", blend_s)
        return BumplessStart(dt=self.dt, inner=self, f_start=_finite("f_measured", f_measured),
                             blend=blend)

    def _at(self, k: int) -> tuple[float, float]:
        raise NotImplementedError


@dataclass(frozen=True, kw_only=True)
class SineReference(Reference):
    """offset + amplitude * env(t) * sin(2 pi f t) [N], the seed's fig. 5.11 is 30 kN at 1 Hz.

    ``ramp_in`` [s] ramps the amplitude in with a raised cosine (env = 1 without one);
    ``cycles`` ends the sine after that many periods (None: endless).
    """

    amplitude: float
    frequency: float
    offset: float = 0.0
    cycles: float | None = None
    ramp_in: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _check(self, _finite, "amplitude", "offset")
        _check(self, _positive, "frequency")
        _check(self, _non_negative, "ramp_in")
        if self.cycles is not None:
            _check(self, _positive, "cycles")

    @property
    def length(self) -> int | None:
        return None if self.cycles is None else _samples(self.cycles / self.frequency, self.dt) + 1

    @property
    def blend_s(self) -> float:
        return self.ramp_in if self.ramp_in > 0.0 else DEFAULT_BLEND_S

    def _at(self, k: int) -> tuple[float, float]:
        t = k * self.dt
        omega = 2.0 * math.pi * self.frequency
        s, c = math.sin(omega * t), math.cos(omega * t)
        if self.ramp_in > 0.0:
            env, denv_ds = _raised_cosine(t / self.ramp_in)
            denv = denv_ds / self.ramp_in
        else:
            env, denv = 1.0, 0.0
        a = self.amplitude
        return self.offset + a * env * s, a * (denv * s + env * omega * c)


@dataclass(frozen=True, kw_only=True)
class StepSequence(Reference):
    """Levels held for given durations: ``steps`` = ((duration [s], level [N]), ...) (fig. 5.10).

    A level changes at the first sample at or after the cumulative duration; the rate is 0
    (a step has no finite rate).
    """

    steps: tuple[tuple[float, float], ...]
    _ends: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        steps = tuple((float(d), float(f)) for d, f in self.steps)
        if not steps:
            raise ValueError("a step sequence needs at least one (duration, level)")
        ends, total = [], 0.0
        for i, (duration, level) in enumerate(steps):
            _positive(f"steps[{i}] duration", duration)
            _finite(f"steps[{i}] level", level)
            total += duration
            ends.append(_samples(total, self.dt))
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "_ends", tuple(ends))

    @property
    def length(self) -> int:
        return self._ends[-1]

    def _at(self, k: int) -> tuple[float, float]:
        i = bisect.bisect_right(self._ends, k)
        return self.steps[min(i, len(self.steps) - 1)][1], 0.0


@dataclass(frozen=True, kw_only=True)
class Ramp(Reference):
    """``start`` [N] for ``delay`` [s], then linear to ``end`` [N] over ``duration`` [s], then held."""

    start: float
    end: float
    duration: float
    delay: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _check(self, _finite, "start", "end")
        _check(self, _positive, "duration")
        _check(self, _non_negative, "delay")

    @property
    def length(self) -> int:
        """Up to the first sample at or after the ramp's end (its value is ``end``), inclusive."""
        return _samples_until(self.delay + self.duration, self.dt) + 1

    def _at(self, k: int) -> tuple[float, float]:
        t = k * self.dt - self.delay
        if t < 0.0:
            return self.start, 0.0
        if t >= self.duration:
            return self.end, 0.0
        slope = (self.end - self.start) / self.duration
        return self.start + slope * t, slope


@dataclass(frozen=True, kw_only=True)
class CsvPlayback(Reference):
    """A time history from a CSV file with a header and columns ``t`` [s], ``f_ref`` [N].

    Linear interpolation between rows (the rate is the slope of the segment); before the first
    row the first value is held, after the last the last one. Times must increase strictly.
    """

    path: Path | str
    _t: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _f: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        times, forces = _read_history(Path(self.path))
        object.__setattr__(self, "_t", times)
        object.__setattr__(self, "_f", forces)

    @property
    def length(self) -> int:
        return math.floor(self._t[-1] / self.dt + 1e-9) + 1

    def _at(self, k: int) -> tuple[float, float]:
        return interpolate_history(self._t, self._f, k * self.dt)


def interpolate_history(ts: tuple[float, ...], fs: tuple[float, ...], t: float) -> tuple[float, float]:
    """(f [N], df/dt [N/s]) of the time history (ts [s] ascending, fs [N]) at t: linear between
    rows (the slope of the segment t lies in, that of the next one on a row), held outside."""
    if t <= ts[0]:
        return fs[0], 0.0
    if t >= ts[-1]:
        return fs[-1], 0.0
    i = bisect.bisect_right(ts, t) - 1
    slope = (fs[i + 1] - fs[i]) / (ts[i + 1] - ts[i])
    return fs[i] + slope * (t - ts[i]), slope


def _read_history(path: Path) -> tuple[tuple[float, ...], tuple[float, ...]]:
    try:
        handle = open(path, newline="")
    except OSError as exc:
        raise CsvReferenceError(f"{path}: cannot read the reference file ({exc.strerror})") from exc
    with handle:
        rows = csv.reader(handle)
        header = next(rows, None)
        if header is None:
            raise CsvReferenceError(f"{path}: empty file, expected a header with columns t,f_ref")
        names = [h.strip() for h in header]
        missing = [c for c in ("t", "f_ref") if c not in names]
        if missing:
            raise CsvReferenceError(f"{path}:1: header {names} lacks column(s) {', '.join(missing)}")
        i_t, i_f = names.index("t"), names.index("f_ref")
        times: list[float] = []
        forces: list[float] = []
        for row in rows:
            line = rows.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            try:
                t, f = float(row[i_t]), float(row[i_f])
            except (IndexError, ValueError) as exc:
                raise CsvReferenceError(f"{path}:{line}: expected numbers in t and f_ref, got {row}") from exc
            if not (math.isfinite(t) and math.isfinite(f)):
                raise CsvReferenceError(f"{path}:{line}: t and f_ref must be finite, got {row}")
            if t < 0.0:
                raise CsvReferenceError(f"{path}:{line}: t must be >= 0 s, got {t!r}")
            if times and t <= times[-1]:
                raise CsvReferenceError(
                    f"{path}:{line}: t must increase strictly ({t!r} after {times[-1]!r})")
            times.append(t)
            forces.append(f)
    if not times:
        raise CsvReferenceError(f"{path}: no data rows after the header")
    return tuple(times), tuple(forces)


@dataclass(frozen=True, kw_only=True)
class BumplessStart(Reference):
    """``inner`` shifted so that it starts at ``f_start`` [N]; the shift fades over ``blend`` [s].

    f(k) = f_inner(k) + (f_start - f_inner(0)) * (1 - w(k dt / blend)), w a raised cosine, so the
    value starts at the measured force with the inner reference's own rate at k = 0.
    """

    inner: Reference
    f_start: float
    blend: float

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.inner.dt != self.dt:
            raise ValueError(f"dt {self.dt!r} differs from the inner reference's {self.inner.dt!r}")
        _check(self, _finite, "f_start")
        _check(self, _non_negative, "blend")

    @property
    def length(self) -> int | None:
        n = self.inner.length
        return None if n is None else max(n, _samples(self.blend, self.dt) + 1)

    @property
    def blend_s(self) -> float:
        return self.blend

    @functools.cached_property
    def _inner_start(self) -> float:
        """The inner reference's value at k = 0, once."""
        return self.inner.value(0)[0]

    def _at(self, k: int) -> tuple[float, float]:
        f, rate = self.inner._held(k)  # inner.value(k); k is checked
        shift = self.f_start - self._inner_start
        if self.blend <= 0.0:
            return (f + shift, rate) if k == 0 else (f, rate)
        w, dw_ds = _raised_cosine(k * self.dt / self.blend)
        return f + shift * (1.0 - w), rate - shift * dw_ds / self.blend
