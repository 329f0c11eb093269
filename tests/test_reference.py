"""The force references: values by sample index, analytic rates, bumpless start, CSV playback."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.reference import (
    CsvPlayback,
    CsvReferenceError,
    Ramp,
    SineReference,
    StepSequence,
)

DT = 1e-3


def _sine(**changes):
    args = dict(amplitude=30e3, frequency=1.0, dt=DT)
    args.update(changes)
    return SineReference(**args)


def _numeric_rate(ref, k):
    return (ref.value(k + 1)[0] - ref.value(k - 1)[0]) / (2 * DT)


# --- sine --------------------------------------------------------------------------------------

def test_sine_is_the_seeds_30_kn_1_hz_wave():
    ref = _sine()
    assert ref.value(0) == (0.0, pytest.approx(2 * math.pi * 30e3))
    assert ref.value(250)[0] == pytest.approx(30e3)
    assert ref.value(750)[0] == pytest.approx(-30e3)
    assert ref.value(250)[1] == pytest.approx(0.0, abs=1e-6)
    assert ref.length is None


def test_sine_offset_and_cycles_end_and_hold():
    ref = _sine(offset=5e3, cycles=2)
    assert ref.length == 2001
    assert ref.value(0)[0] == pytest.approx(5e3)
    assert ref.value(2000)[0] == pytest.approx(5e3, abs=1e-6)
    assert ref.value(5000) == (ref.value(2000)[0], 0.0)


def test_a_sine_shorter_than_one_sample_holds_its_only_sample():
    ref = _sine(offset=2e3, cycles=1e-4)  # 0.1 ms of a 1 Hz sine at 1 ms: one sample, k = 0
    assert ref.length == 1
    assert ref.value(0)[0] == pytest.approx(2e3)
    assert ref.value(1) == ref.value(7) == (ref.value(0)[0], 0.0)


def test_sine_ramp_in_starts_at_zero_amplitude_and_reaches_full():
    ref = _sine(ramp_in=0.5)
    assert ref.value(0) == (0.0, 0.0)
    assert abs(ref.value(100)[0]) < 30e3 * math.sin(2 * math.pi * 0.1)  # envelope < 1
    assert ref.value(1250)[0] == pytest.approx(30e3)  # t = 1.25 s, after the ramp


@pytest.mark.parametrize("k", [37, 240, 499, 500, 777, 1613])
def test_sine_rate_is_the_derivative(k):
    ref = _sine(offset=-3e3, ramp_in=0.5)
    assert ref.value(k)[1] == pytest.approx(_numeric_rate(ref, k), rel=1e-3, abs=1.0)


@pytest.mark.parametrize("bad", [dict(frequency=0.0), dict(frequency=-1.0), dict(amplitude=math.nan),
                                 dict(dt=0.0), dict(cycles=0), dict(ramp_in=-0.1)])
def test_sine_rejects_bad_parameters(bad):
    with pytest.raises(ValueError):
        _sine(**bad)


@pytest.mark.parametrize("k", [-1, 1.5, True])
def test_value_rejects_a_bad_sample_index(k):
    with pytest.raises(ValueError):
        _sine().value(k)


# --- steps and ramps ---------------------------------------------------------------------------

def test_step_sequence_switches_at_the_cumulative_durations():
    ref = StepSequence(steps=[(0.25, 0.0), (0.5, 20e3), (0.5, -40e3)], dt=DT)
    assert ref.length == 1250
    assert [ref.value(k) for k in (0, 249, 250, 749, 750, 1249)] == [
        (0.0, 0.0), (0.0, 0.0), (20e3, 0.0), (20e3, 0.0), (-40e3, 0.0), (-40e3, 0.0)]
    assert ref.value(9999) == (-40e3, 0.0)


def test_step_sequence_rejects_empty_and_non_positive_durations():
    with pytest.raises(ValueError):
        StepSequence(steps=[], dt=DT)
    with pytest.raises(ValueError, match=r"steps\[1\]"):
        StepSequence(steps=[(0.1, 0.0), (0.0, 1.0)], dt=DT)


def test_ramp_holds_rises_linearly_and_holds():
    ref = Ramp(start=-10e3, end=30e3, duration=2.0, delay=0.5, dt=DT)
    assert ref.value(0) == (-10e3, 0.0)
    assert ref.value(1500) == (pytest.approx(10e3), pytest.approx(20e3))
    assert ref.value(2500) == (30e3, 0.0)
    assert ref.length == 2501


# --- bumpless start ----------------------------------------------------------------------------

def test_start_from_begins_at_the_measured_force_and_joins_the_reference():
    ref = _sine(ramp_in=0.3)
    started = ref.start_from(4321.0)
    assert started.value(0)[0] == pytest.approx(4321.0)
    assert started.value(0)[1] == ref.value(0)[1]  # no rate kick from the blend
    for k in (300, 301, 1000, 2345):  # after the ramp-in the blend is gone
        assert started.value(k) == pytest.approx(ref.value(k))
    assert ref.value(0) == (0.0, 0.0)  # the original is unchanged


def test_start_from_is_continuous_sample_to_sample():
    started = StepSequence(steps=[(1.0, 20e3)], dt=DT).start_from(-5e3, blend_s=0.2)
    values = [started.value(k)[0] for k in range(300)]
    steps = [abs(b - a) for a, b in zip(values, values[1:])]
    assert values[0] == -5e3 and values[-1] == 20e3
    assert max(steps) < 25e3 * math.pi / 2 / 200 * 1.01  # the raised cosine's steepest slope


@pytest.mark.parametrize("k", [10, 100, 150, 199])
def test_start_from_rate_is_the_derivative(k):
    started = Ramp(start=0.0, end=10e3, duration=1.0, dt=DT).start_from(3e3, blend_s=0.2)
    assert started.value(k)[1] == pytest.approx(_numeric_rate(started, k), rel=1e-4, abs=1.0)


# --- CSV playback ------------------------------------------------------------------------------

def _write(tmp_path, text):
    path = tmp_path / "history.csv"
    path.write_text(text)
    return path


def test_csv_playback_interpolates_linearly_with_the_segment_slope(tmp_path):
    ref = CsvPlayback(path=_write(tmp_path, "t,f_ref\n0,0\n0.1,1000\n0.3,-1000\n"), dt=DT)
    assert ref.length == 301
    assert ref.value(50) == (pytest.approx(500.0), pytest.approx(1e4))
    assert ref.value(200) == (pytest.approx(0.0, abs=1e-9), pytest.approx(-1e4))
    assert ref.value(300) == (-1000.0, 0.0)
    assert ref.value(1000) == (-1000.0, 0.0)


def test_csv_playback_columns_may_come_in_any_order(tmp_path):
    ref = CsvPlayback(path=_write(tmp_path, "f_ref,comment,t\n10,a,0\n30,b,1\n"), dt=DT)
    assert ref.value(500)[0] == pytest.approx(20.0)


@pytest.mark.parametrize("text, where", [
    ("t,force\n0,1\n", ":1:"),
    ("t,f_ref\n0,1\n0.1,x\n", ":3:"),
    ("t,f_ref\n0,1\n0.2,2\n0.1,3\n", ":4:"),
    ("t,f_ref\n0,nan\n", ":2:"),
    ("t,f_ref\n", "no data"),
    ("", "empty"),
])
def test_csv_errors_name_the_file_and_line(tmp_path, text, where):
    path = _write(tmp_path, text)
    with pytest.raises(CsvReferenceError) as info:
        CsvPlayback(path=path, dt=DT)
    assert str(path) in str(info.value) and where in str(info.value)


def test_csv_error_shows_the_row_as_the_file_has_it_a_quoted_line_break_included(tmp_path):
    """The csv module reads the file's bytes (newline=""): a quoted comment with a CRLF line break
    is that cell's text, and the error shows it so (universal newlines would make it LF)."""
    path = tmp_path / "notes.csv"
    path.write_bytes(b't,f_ref,note\r\n0,nan,"first\r\nsecond"\r\n')
    with pytest.raises(CsvReferenceError) as info:
        CsvPlayback(path=path, dt=DT)
    assert str(info.value) == f"{path}:3: t and f_ref must be finite, got ['0', 'nan', 'first\\r\\nsecond']"


def test_csv_missing_file_is_a_reference_error(tmp_path):
    with pytest.raises(CsvReferenceError, match="cannot read"):
        CsvPlayback(path=tmp_path / "nope.csv", dt=DT)


# --- determinism: a value is a function of k alone ---------------------------------------------

_REFERENCES = {
    "sine": lambda: _sine(offset=2e3, cycles=3.5, ramp_in=0.25),
    "steps": lambda: StepSequence(steps=[(0.3, 1e3), (0.7, -2e4), (0.2, 4e4)], dt=DT),
    "ramp": lambda: Ramp(start=0.0, end=5e4, duration=0.9, delay=0.1, dt=DT),
    "bumpless": lambda: _sine(ramp_in=0.5).start_from(-777.0),
}


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(_REFERENCES)),
       order=st.lists(st.integers(min_value=0, max_value=5000), min_size=1, max_size=40))
def test_value_depends_on_the_sample_index_only(name, order):
    fresh = _REFERENCES[name]()
    used = _REFERENCES[name]()
    for k in reversed(order):  # a history of calls in another order
        used.value(k)
    assert [used.value(k) for k in order] == [fresh.value(k) for k in order]


@settings(max_examples=30, deadline=None)
@given(k=st.integers(min_value=0, max_value=10_000_000))
def test_sine_has_no_drift_far_out(k):
    ref = _sine(dt=1e-3)
    assert ref.value(k)[0] == 30e3 * math.sin(2.0 * math.pi * 1.0 * (k * 1e-3))


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(_REFERENCES)),
       f_measured=st.floats(min_value=-2e5, max_value=2e5, allow_nan=False),
       blend_s=st.floats(min_value=0.01, max_value=1.0),
       k=st.integers(min_value=0, max_value=3000))
def test_start_from_starts_at_the_measurement_and_ends_on_the_reference(name, f_measured, blend_s, k):
    ref = _REFERENCES[name]()
    started = ref.start_from(f_measured, blend_s=blend_s)
    assert started.value(0)[0] == pytest.approx(f_measured, abs=1e-6)
    if k * DT >= blend_s:
        assert started.value(k) == ref.value(k)
    else:  # in between, the value lies between the measured start and the reference
        f, f_inner = started.value(k)[0], ref.value(k)[0]
        shift = f_measured - ref.value(0)[0]
        assert min(f_inner, f_inner + shift) - 1e-6 <= f <= max(f_inner, f_inner + shift) + 1e-6


# --- the bench PC's selection of a test program (firmware_py/reference_programs.py) -----------------

def _seed_library():
    from firmware_py.program import DEFAULT_PROGRAMS_DIR, ProgramLibrary, read_program

    return ProgramLibrary([read_program(DEFAULT_PROGRAMS_DIR / "seed-sine.toml"),
                           read_program(DEFAULT_PROGRAMS_DIR / "seed-steps.toml")])


def _selected(program_parameters: bool, *, programs=None, scenario_id: int = 1):
    from firmware_py.reference_programs import reference_from_bench

    return reference_from_bench("scenario", amplitude=12e3, frequency=4.0, offset=-3e3, cycles=0.0, ramp_time=0.0,
                                scenario_id=scenario_id, dt=1e-3,
                                programs=_seed_library() if programs is None else programs,
                                program_parameters=program_parameters)


def test_a_program_selected_with_its_parameters_from_the_bench_pc_plays_them():
    program = _selected(True)
    assert program.parameters == {"amplitude": 12e3, "frequency": 4.0, "offset": -3e3}
    for k in (0, 13, 250, 1234):
        assert program.value(k)[0] == pytest.approx(-3e3 + 12e3 * math.sin(2 * math.pi * 4.0 * k * 1e-3), abs=1e-6)


def test_a_program_selected_without_them_plays_the_files_own():
    program = _selected(False)
    assert program.parameters == {"amplitude": 30e3, "frequency": 1.0, "offset": 0.0}
    assert program.value(250)[0] == pytest.approx(30e3, abs=1e-6)


@pytest.mark.parametrize("library, loaded", [("none", "none"), ("empty", "none"), ("seed", "1, 2")])
def test_a_program_id_not_loaded_is_refused_naming_those_that_are(library, loaded):
    from firmware_py.program import ProgramLibrary
    from firmware_py.reference_programs import ReferenceSelectionError, reference_from_bench

    programs = {"none": None, "empty": ProgramLibrary(), "seed": _seed_library()}[library]
    with pytest.raises(ReferenceSelectionError) as refused:
        reference_from_bench("scenario", amplitude=0.0, frequency=1.0, offset=0.0, cycles=0.0, ramp_time=0.0,
                             scenario_id=7, dt=1e-3, programs=programs)
    assert str(refused.value) == f"no test program 7 is loaded (loaded: {loaded})"


def test_a_history_whose_time_goes_back_names_both_times(tmp_path):
    path = tmp_path / "h.csv"
    path.write_text("t,f_ref\n0.0,0\n1.0,5\n2.0,6\n1.5,7\n")  # the last time before it, not another
    with pytest.raises(CsvReferenceError, match=r"h\.csv:5: t must increase strictly \(1\.5 after 2\.0\)"):
        CsvPlayback(path=path, dt=DT)
