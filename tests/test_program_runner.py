"""Playing a program (firmware_py/program_runner.py): the position advances only while it runs,
stop and resume taper (raised cosine, in the test from its formula), the tapers' cycles are
counted apart, block ends pause or stop, and the end holds."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.program import load_program
from firmware_py.program_runner import ProgramRunner, ProgramState
from firmware_py.reference import SineReference

DT = 1e-3
S = ProgramState
SINE = """id = 7
[[segment]]
type = "cyclic"
mean_kn = 5.0
amplitude_kn = 20.0
frequency_hz = 2.0
cycles = 10
"""
BLOCKS = """id = 8
[[segment]]
type = "block"
repeat = 2
end = "{end}"
[[segment.segment]]
type = "ramp"
to_kn = 10.0
time_s = 0.1
[[segment.segment]]
type = "ramp"
to_kn = 0.0
time_s = 0.1
[[segment]]
type = "step"
level_kn = 3.0
time_s = 0.2
"""


def program(tmp_path, text: str):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return load_program(path, dt=DT)


def w(s: float) -> float:
    """The raised cosine from its formula."""
    return 0.5 - 0.5 * math.cos(math.pi * min(max(s, 0.0), 1.0))


def play(runner: ProgramRunner, n: int) -> list[float]:
    return [runner.step()[0] for _ in range(n)]


def test_running_plays_the_program_sample_by_sample(tmp_path):
    p = program(tmp_path, SINE)
    r = ProgramRunner(p, f_start=p.value(0)[0])  # no offset to blend away
    assert play(r, 3000) == [p.value(k)[0] for k in range(3000)]
    assert r.p == 3000 and r.cycles == 6 and r.time_left_s == pytest.approx(2.0)


def test_a_stop_tapers_the_program_to_zero_and_holds_its_position(tmp_path):
    p = program(tmp_path, SINE)
    r = ProgramRunner(p, f_start=p.value(0)[0], taper_s=0.5)
    play(r, 1000)
    r.stop()
    out = play(r, 600)
    n = 500
    assert out[:n] == pytest.approx([p.value(1000 + t)[0] * (1.0 - w(t / n)) for t in range(n)], abs=1e-6)
    assert out[n:] == [0.0] * 100 and r.state == S.STOPPED
    assert r.p == 1000 and r.cycles == 2  # the program's count is where the stop came
    assert r.taper_cycles == 1  # 0.5 s at 2 Hz played during the taper, counted apart


def test_resume_tapers_back_in_and_goes_on_where_the_program_stopped(tmp_path):
    p = program(tmp_path, SINE)
    r = ProgramRunner(p, f_start=p.value(0)[0], taper_s=0.25)
    play(r, 1000)
    r.stop()
    play(r, 400)
    assert r.resume()
    out = play(r, 250 + 1000)
    n = 250
    assert out[:n] == pytest.approx([p.value(750 + t)[0] * w(t / n) for t in range(n)], abs=1e-6)
    assert out[n:] == [p.value(1000 + k)[0] for k in range(1000)]  # the program continues, to the bit
    assert r.cycles == 4 and r.taper_cycles == 1  # 0.5 + 0.5 cycles in the tapers


def test_a_stop_during_the_taper_in_tapers_out_from_where_it_had_got(tmp_path):
    p = program(tmp_path, SINE)
    r = ProgramRunner(p, f_start=p.value(0)[0], taper_s=0.2)
    play(r, 500)
    r.stop()
    play(r, 300)
    r.resume()
    play(r, 100)  # half way in: positions 300..399 at a scale rising to 0.5
    r.stop()
    out = play(r, 201)
    n = 200
    assert out[:n] == pytest.approx([p.value(400 + t)[0] * 0.5 * (1 - w(t / n)) for t in range(n)], abs=1e-6)
    assert out[n] == 0.0 and r.state == S.STOPPED and r.p == 500 and play(r, 5) == [0.0] * 5


def test_a_resume_near_the_start_holds_the_first_value_while_it_rises(tmp_path):
    p = program(tmp_path, SINE)
    r = ProgramRunner(p, f_start=p.value(0)[0], taper_s=0.1)
    play(r, 30)
    r.stop()
    play(r, 150)
    r.resume()
    out = play(r, 100)
    assert out == pytest.approx([p.value(max(0, 30 - 100 + t))[0] * w(t / 100) for t in range(100)], abs=1e-6)
    assert play(r, 3) == [p.value(30 + k)[0] for k in range(3)]


@pytest.mark.parametrize("end", ["hold", "stop"])
def test_a_block_end_pauses_or_ends_the_program(tmp_path, end):
    p = program(tmp_path, BLOCKS.format(end=end))
    r = ProgramRunner(p, f_start=0.0, taper_s=0.05)
    out = play(r, 400)
    assert out == pytest.approx([p.value(k)[0] for k in range(400)], abs=1e-9)  # two ramps up and down
    tail = play(r, 100)
    if end == "hold":
        assert r.state == S.PAUSED and tail == [out[-1]] * 100 and r.p == 400
        assert r.resume()
        assert play(r, 200) == [3e3] * 200
        assert r.state == S.RUNNING
        r.step()
        assert r.state == S.DONE and r.step() == (3e3, 0.0)  # the end holds
    else:
        assert tail[:50] == pytest.approx([out[-1] * (1 - w(t / 50)) for t in range(50)], abs=1e-9)
        assert tail[50:] == [0.0] * 50 and r.state == S.DONE
        assert not r.resume() and r.step() == (0.0, 0.0)


def test_a_reference_plays_as_well_without_cycles():
    ref = SineReference(amplitude=10e3, frequency=1.0, dt=DT)
    r = ProgramRunner(ref, f_start=0.0)
    assert play(r, 100) == [ref.value(k)[0] for k in range(100)] and r.cycles == 0 and r.time_left_s is None


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["stop", "resume", "run"]), st.integers(1, 300)), max_size=16))
def test_under_any_stops_and_resumes_the_program_is_never_skipped_nor_exceeded(tmp_path_factory, actions):
    """Whatever the operator does, running samples are the program's next ones (p counts up by
    one each), no taper goes beyond the program's own peak, and the value never jumps."""
    p = program(tmp_path_factory.mktemp("p"), SINE)
    r = ProgramRunner(p, f_start=p.value(0)[0], taper_s=0.1)
    peak = 25e3
    # a sample's step at most the program's (2 pi 2 Hz 20 kN dt) plus the taper's (pi/2 25 kN / 100)
    most = 2 * math.pi * 2.0 * 20e3 * DT + math.pi / 2 * peak / 100 + 1.0
    f_prev = p.value(0)[0]
    for action, n in actions:
        if action == "stop":
            r.stop()
        elif action == "resume":
            r.resume()
        for _ in range(n):
            before, state = r.p, r.state
            f, rate = r.step()
            assert abs(f) <= peak + 1e-6 and math.isfinite(rate)
            assert abs(f - f_prev) <= most, (state, r.state)  # no jump, whatever the order
            f_prev = f
            if r.state == S.RUNNING and state == S.RUNNING:
                assert r.p == before + 1 and f == p.value(before)[0]
            elif state in (S.TAPER_OUT, S.STOPPED):
                assert r.p == before
