"""firmware_py/reference.py's contract at its edges (issue 13): what is refused and how it says so,
what is held, blended and played back exactly at the boundaries.

The firmware builds references from what the bench PC sends: every parameter is checked and a
bad one is named in the refusal; values are held after the end, a blend ends exactly on the
reference, a CSV history is read row by row with its errors located.
"""

from __future__ import annotations

import enum
import math

import pytest

from firmware_py.reference import BumplessStart, CsvPlayback, CsvReferenceError, Ramp, SineReference, StepSequence

DT = 1e-3
NAN, INF = math.nan, math.inf


def sine(**changes):
    return SineReference(**{**dict(amplitude=30e3, frequency=1.0, dt=DT), **changes})


def ramp(**changes):
    return Ramp(**{**dict(start=0.0, end=10e3, duration=1.0, dt=DT), **changes})


@pytest.mark.parametrize("make, message", [
    (lambda: sine(amplitude=NAN), "amplitude must be a finite number, got nan"),
    (lambda: sine(offset=INF), "offset must be a finite number, got inf"),
    (lambda: sine(frequency=0.0), "frequency must be > 0, got 0.0"),
    (lambda: sine(frequency=NAN), "frequency must be a finite number, got nan"),
    (lambda: sine(ramp_in=-0.1), "ramp_in must be >= 0, got -0.1"),
    (lambda: sine(ramp_in=INF), "ramp_in must be a finite number, got inf"),
    (lambda: sine(cycles=0), "cycles must be > 0, got 0.0"),
    (lambda: sine(dt=0.0), "dt must be > 0, got 0.0"),
    (lambda: sine(dt=-INF), "dt must be a finite number, got -inf"),
    (lambda: StepSequence(steps=(), dt=DT), "a step sequence needs at least one (duration, level)"),
    (lambda: StepSequence(steps=((0.5, 1.0), (0.0, 2.0)), dt=DT), "steps[1] duration must be > 0, got 0.0"),
    (lambda: StepSequence(steps=((0.5, NAN),), dt=DT), "steps[0] level must be a finite number, got nan"),
    (lambda: ramp(start=NAN), "start must be a finite number, got nan"),
    (lambda: ramp(end=-INF), "end must be a finite number, got -inf"),
    (lambda: ramp(duration=0.0), "duration must be > 0, got 0.0"),
    (lambda: ramp(delay=-1.0), "delay must be >= 0, got -1.0"),
    (lambda: BumplessStart(dt=DT, inner=sine(), f_start=NAN, blend=0.2), "f_start must be a finite number, got nan"),
    (lambda: BumplessStart(dt=DT, inner=sine(), f_start=0.0, blend=-0.2), "blend must be >= 0, got -0.2"),
    (lambda: BumplessStart(dt=2e-3, inner=sine(), f_start=0.0, blend=0.2),
     "dt 0.002 differs from the inner reference's 0.001"),
    (lambda: sine().start_from(NAN), "f_measured must be a finite number, got nan"),
    (lambda: sine().start_from(0.0, blend_s=-0.5), "blend_s must be >= 0, got -0.5"),
    (lambda: sine().value(-1), "sample index must be an integer >= 0, got -1"),
    (lambda: sine().value(2.0), "sample index must be an integer >= 0, got 2.0"),
    (lambda: sine().value(False), "sample index must be an integer >= 0, got False"),
])
def test_a_bad_parameter_is_refused_and_named(make, message):
    with pytest.raises(ValueError) as err:
        make()
    assert str(err.value) == message


def test_parameters_are_stored_as_floats():
    s = sine(amplitude=3, frequency=2, offset=-1, ramp_in=0, cycles=4)
    assert all(type(getattr(s, n)) is float for n in ("amplitude", "frequency", "offset", "ramp_in", "cycles", "dt"))
    r = ramp(start=1, end=2, duration=3, delay=0)
    assert all(type(getattr(r, n)) is float for n in ("start", "end", "duration", "delay"))
    b = BumplessStart(dt=DT, inner=r, f_start=5, blend=1)
    assert type(b.f_start) is float and type(b.blend) is float
    steps = StepSequence(steps=[[1, 2], (0.5, -3)], dt=DT).steps
    assert steps == ((1.0, 2.0), (0.5, -3.0)) and all(type(x) is float for step in steps for x in step)


class Index(enum.IntEnum):
    K = 7


def test_an_integer_subclass_is_a_sample_index():
    assert sine().value(Index.K) == sine().value(7)


# --- holds and blends at their boundaries --------------------------------------------------------

def test_a_blend_ends_exactly_on_the_reference():
    inner = ramp(start=0.0, end=10e3, duration=1.0)
    started = inner.start_from(3e3, blend_s=0.2)
    assert started.value(200) == inner.value(200)  # s = 1 exactly: w = 1, w' = 0
    assert started.value(199) != inner.value(199)


def test_without_a_blend_only_the_first_sample_starts_at_the_measured_force():
    inner = ramp(start=1e3, end=10e3, duration=1.0)
    started = inner.start_from(-4e3, blend_s=0.0)
    assert started.value(0) == (-4e3, inner.value(0)[1])
    for k in (1, 2, 500):
        assert started.value(k) == inner.value(k)
    assert started.length == inner.length


def test_a_bumpless_start_lasts_as_long_as_the_longer_of_blend_and_reference():
    assert ramp(duration=0.1).start_from(0.0, blend_s=0.5).length == 501
    assert ramp(duration=0.9).start_from(0.0, blend_s=0.5).length == 901
    assert sine().start_from(0.0).length is None


@pytest.mark.parametrize("duration", [0.0004, 0.0014, 0.0025])
def test_a_ramp_that_ends_between_samples_holds_its_end(duration):
    """Its first sample at or after the end is the end, and so is every later one."""
    r = ramp(start=0.0, end=10e3, duration=duration)
    first_after = math.ceil(duration / DT)
    assert r.value(first_after) == r.value(first_after + 5) == (10e3, 0.0)
    assert r.value(first_after - 1)[0] == pytest.approx(10e3 * (first_after - 1) * DT / duration)


# --- CSV playback ----------------------------------------------------------------------------

def play(tmp_path, text):
    path = tmp_path / "history.csv"
    path.write_text(text)
    return CsvPlayback(path=path, dt=DT), path


def test_blank_and_whitespace_rows_are_skipped_wherever_they_are(tmp_path):
    ref, _ = play(tmp_path, "t,f_ref\n0,0\n\n  ,  \n0.1,1000\n\n0.2,3000\n")
    assert ref.value(50) == (pytest.approx(500.0), pytest.approx(1e4))
    assert ref.value(100) == (1000.0, pytest.approx(2e4))  # on a row: the next segment's slope
    assert ref.value(150) == (pytest.approx(2000.0), pytest.approx(2e4))
    assert ref.value(200) == (3000.0, 0.0) and ref.length == 201


def test_before_the_first_row_and_on_it_its_value_is_held(tmp_path):
    ref, _ = play(tmp_path, "t,f_ref\n0.05,500\n0.15,1500\n")
    for k in (0, 20, 50):
        assert ref.value(k) == (500.0, 0.0)
    assert ref.value(100) == (pytest.approx(1000.0), pytest.approx(1e4))


@pytest.mark.parametrize("text, message", [
    ("a,b\n0,1\n", ":1: header ['a', 'b'] lacks column(s) t, f_ref"),
    ("t,f_ref\n0,1\n-0.1,2\n", ":3: t must be >= 0 s, got -0.1"),
    ("t,f_ref\n-0.5,1\n", ":2: t must be >= 0 s, got -0.5"),
    ("t,f_ref\n0,1\n0.2,2\n0.1,3\n", ":4: t must increase strictly (0.1 after 0.2)"),
    ("t,f_ref\n0,1\n0.2,2\n0.2,3\n", ":4: t must increase strictly (0.2 after 0.2)"),
    ("t,f_ref\n0,1\n0.1,inf\n", ":3: t and f_ref must be finite, got ['0.1', 'inf']"),
])
def test_csv_errors_say_what_and_where(tmp_path, text, message):
    path = tmp_path / "history.csv"
    path.write_text(text)
    with pytest.raises(CsvReferenceError) as err:
        CsvPlayback(path=path, dt=DT)
    assert str(err.value) == f"{path}{message}"


def test_a_csv_with_crlf_line_ends_reads_the_same(tmp_path):
    unix, _ = play(tmp_path, "t,f_ref\n0,0\n0.1,1000\n")
    path = tmp_path / "dos.csv"
    path.write_bytes(b"t,f_ref\r\n0,0\r\n0.1,1000\r\n")
    dos = CsvPlayback(path=path, dt=DT)
    assert [dos.value(k) for k in (0, 50, 100, 200)] == [unix.value(k) for k in (0, 50, 100, 200)]
