"""Test programs as files (firmware_py/program.py): every segment against its formula, blocks,
parameters, cycle counting, and errors that name the key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_py.program import ProgramFileError, load_program
from firmware_py.reference_programs import hold_30kn, seed_sine, seed_steps

ROOT = Path(__file__).resolve().parent.parent
DT = 1e-3


def _program(tmp_path, text: str, **kwargs):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return load_program(path, dt=DT, **kwargs)


@pytest.mark.parametrize("name, factory, n", [("seed-sine", seed_sine, 8000), ("seed-steps", seed_steps, 6000),
                                              ("hold-30kn", hold_30kn, 3000)])
def test_the_built_in_programs_are_the_seed_references_to_the_bit(name, factory, n):
    program, reference = load_program(ROOT / "programs" / f"{name}.toml", dt=DT), factory(DT)
    assert all(program.value(k) == reference.value(k) for k in range(n))


def test_ramp_dwell_step_follow_their_formulas(tmp_path):
    p = _program(tmp_path, """id = 9
[[segment]]
type = "ramp"
to_kn = 10.0
time_s = 0.5
[[segment]]
type = "dwell"
time_s = 0.25
[[segment]]
type = "step"
level_kn = -5.0
time_s = 0.25
""")
    assert p.length == 1000
    assert p.value(0) == (0.0, 20e3)  # from 0 N at 20 kN/s
    assert p.value(250)[0] == pytest.approx(5e3) and p.value(250)[1] == pytest.approx(20e3)
    assert p.value(500) == (10e3, 0.0) and p.value(749) == (10e3, 0.0)
    assert p.value(750) == (-5e3, 0.0) and p.value(999) == (-5e3, 0.0)
    assert p.value(5000) == (-5e3, 0.0)  # held after the end
    assert p.time_left_s(400) == pytest.approx(0.6)


@given(st.sampled_from(["sine", "triangle", "square"]), st.floats(-50, 50), st.floats(0.1, 50),
       st.floats(0.2, 20.0), st.integers(0, 5000))
def test_cyclic_shapes_against_their_formulas(shape, mean_kn, amplitude_kn, frequency, k):
    p = load_program_text(f"""id = 9
[[segment]]
type = "cyclic"
shape = "{shape}"
mean_kn = {mean_kn!r}
amplitude_kn = {amplitude_kn!r}
frequency_hz = {frequency!r}
cycles = 0
""")
    t, mean, a = k * DT, mean_kn * 1e3, amplitude_kn * 1e3
    value, _ = p.value(k)
    phase = (frequency * t) % 1.0
    if shape == "sine":
        expected = mean + a * math.sin(2 * math.pi * frequency * t)
    elif shape == "square":
        expected = mean + (a if phase < 0.5 else -a)
    else:
        expected = mean + a * (4 * phase if phase < 0.25 else 2 - 4 * phase if phase < 0.75 else 4 * phase - 4)
    if shape == "square" and min(abs(phase - 0.5), phase, 1 - phase) < 1e-6:
        return  # at the switching instant either level is right
    assert value == pytest.approx(expected, abs=1e-6 * (abs(mean) + a) + 1e-6)
    assert abs(value - mean) <= a * (1 + 1e-12)


def load_program_text(text: str):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.toml"
        path.write_text(text)
        return load_program(path, dt=DT)


def test_a_linear_sweep_has_the_chirp_phase_and_counts_its_cycles(tmp_path):
    p = _program(tmp_path, """id = 9
[[segment]]
type = "sweep"
amplitude_kn = 10.0
start_hz = 1.0
end_hz = 5.0
time_s = 2.0
""")
    # phase(t) = f0 t + (f1 - f0) t^2 / (2 T): 1 * 2 + 4 * 4 / 4 = 6 cycles over the sweep
    assert p.cycles_done(2000) == 6
    t = 0.7
    phase = 1.0 * t + 4.0 * t * t / 4.0
    assert p.value(700)[0] == pytest.approx(10e3 * math.sin(2 * math.pi * phase), abs=1e-6)


def test_a_block_of_a_million_cycles_costs_nothing_and_counts_them(tmp_path):
    p = _program(tmp_path, """id = 9
[[segment]]
type = "ramp"
to_kn = 5.0
time_s = 0.1
[[segment]]
type = "block"
repeat = 1000000
end = "hold"
[[segment.segment]]
type = "cyclic"
mean_kn = 5.0
amplitude_kn = 2.0
frequency_hz = 10.0
cycles = 1
""")
    assert p.length == 100 + 100 * 1_000_000
    late = 100 + 100 * 500_000 + 25  # a quarter period into repetition 500001
    assert p.value(late)[0] == pytest.approx(7e3)
    assert p.cycles_done(late) == 500_000
    assert p.cycles_done(p.length) == 1_000_000
    assert p.pauses() == [(p.length, "hold")]


def test_parameters_come_from_the_bench_pc_when_given(tmp_path):
    text = ROOT.joinpath("programs", "seed-sine.toml").read_text()
    default = _program(tmp_path, text)
    changed = _program(tmp_path, text, overrides={"amplitude": 20e3, "frequency": 5.0, "offset": 1e3})
    assert default.parameters == {"amplitude": 30e3, "frequency": 1.0, "offset": 0.0}
    assert changed.value(50)[0] == pytest.approx(1e3 + 20e3 * math.sin(2 * math.pi * 5.0 * 0.05))


def test_a_profile_plays_its_csv_linearly(tmp_path):
    (tmp_path / "h.csv").write_text("t,f_ref\n0,0\n0.5,1000\n1.0,-1000\n")
    p = _program(tmp_path, 'id = 9\n[[segment]]\ntype = "profile"\nfile = "h.csv"\n')
    assert p.value(250) == (500.0, 2000.0)
    assert p.value(750) == (0.0, -4000.0)
    assert p.length == 1001


@pytest.mark.parametrize("text, key", [
    ('[[segment]]\ntype = "dwell"\ntime_s = 1\n', "id"),
    ('id = 1\n[[segment]]\ntype = "spline"\n', "segment[0].type"),
    ('id = 1\n[[segment]]\ntype = "ramp"\nto_kn = 1\n', "segment[0].time_s"),
    ('id = 1\n[[segment]]\ntype = "ramp"\nto_kn = 1\ntime_s = 1\nspeed = 2\n', "segment[0].speed"),
    ('id = 1\n[[segment]]\ntype = "cyclic"\namplitude_kn = "amplitude"\nfrequency_hz = 1\n', "segment[0].amplitude_kn"),
    ('id = 1\n[[segment]]\ntype = "cyclic"\namplitude_kn = 1\nfrequency_hz = -1\n', "segment[0].frequency_hz"),
    ('id = 1\n[[segment]]\ntype = "cyclic"\namplitude_kn = 1\nfrequency_hz = 1\n'
     '[[segment]]\ntype = "dwell"\ntime_s = 1\n', "segment[0]"),
    ('id = 1\n[[segment]]\ntype = "block"\nrepeat = 2\nend = "pause"\n[[segment.segment]]\ntype = "dwell"\n'
     'time_s = 1\n', "segment[0].end"),
    ('id = 1\n[[segment]]\ntype = "profile"\nfile = "missing.csv"\n', "segment[0].file"),
    ('id = 1\n', "segment"),
])
def test_a_broken_program_is_refused_naming_the_key(tmp_path, text, key):
    with pytest.raises(ProgramFileError) as err:
        _program(tmp_path, text)
    assert err.value.key == key and key in str(err.value)
