"""The references the bench PC selects (firmware_py/reference_programs.py, reference_from_bench),
each mode against its formula at several samples, signs and offsets included (issue 13).

BenchCommand.ReferenceMode and BenchReference's amplitude A, frequency f, offset F_0 (SI, the
bus's fields), t = k T_s:
    hold      F_0
    sine      F_0 + A w(t) sin(2 pi f t), w the raised-cosine ramp-in over RampTime (1 without),
              rate A (w' sin + w 2 pi f cos); ends after Cycles periods (0: endless), then held
    step      F_0 at k = 0, F_0 + A from k = 1 on
    ramp      F_0 + A t / RampTime up to RampTime, then F_0 + A; rate A / RampTime, then 0
    scenario  the preloaded programs by ScenarioId: 1 the seed's 30 kN 1 Hz sine (fig. 5.11),
              2 its +-20 kN and +-40 kN steps from and back to 0 (fig. 5.10), 3 a 30 kN hold
"""

from __future__ import annotations

import math

import pytest

from firmware_py.program import default_library
from firmware_py.reference_programs import (
    ReferenceSelectionError,
    hold_30kn,
    reference_from_bench,
    seed_sine,
    seed_steps,
)

DTS = [1e-3, 0.5e-3]  # 1 kHz and 2 kHz, the allowed loop rates
SAMPLE_TIMES = [0.0, 0.001, 0.037, 0.1, 0.25, 0.4, 0.5123, 0.75, 1.0, 1.999, 2.5, 7.25]  # s


def select(mode: str, dt: float, *, amplitude=0.0, frequency=0.0, offset=0.0, cycles=0.0,
           ramp_time=0.0, scenario_id=0):
    return reference_from_bench(mode, amplitude=amplitude, frequency=frequency, offset=offset,
                                cycles=cycles, ramp_time=ramp_time, scenario_id=scenario_id, dt=dt,
                                programs=default_library())


def samples(dt: float):
    return [round(t / dt) for t in SAMPLE_TIMES]


def envelope(t: float, ramp: float) -> tuple[float, float]:
    """The raised-cosine ramp-in w(t) and dw/dt."""
    if ramp <= 0.0 or t >= ramp:
        return 1.0, 0.0
    return 0.5 - 0.5 * math.cos(math.pi * t / ramp), 0.5 * math.pi / ramp * math.sin(math.pi * t / ramp)


@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("offset", [0.0, 12.5e3, -40e3])
def test_hold_is_the_offset(dt, offset):
    ref = select("hold", dt, amplitude=7e3, frequency=3.0, offset=offset, ramp_time=0.3)
    for k in samples(dt):
        assert ref.value(k) == (offset, 0.0)


@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("amplitude, frequency, offset, ramp", [
    (30e3, 1.0, 0.0, 0.0), (20e3, 2.5, -7e3, 0.0), (5e3, 0.3, 15e3, 0.0), (25e3, 1.5, -2e3, 0.4)])
def test_sine_is_offset_plus_amplitude_times_the_ramped_sine(dt, amplitude, frequency, offset, ramp):
    ref = select("sine", dt, amplitude=amplitude, frequency=frequency, offset=offset, ramp_time=ramp)
    assert ref.length is None  # cycles 0: endless
    omega = 2 * math.pi * frequency
    for k in samples(dt):
        t = k * dt
        w, dw = envelope(t, ramp)
        f, rate = ref.value(k)
        assert f == pytest.approx(offset + amplitude * w * math.sin(omega * t), abs=1e-9 * amplitude)
        assert rate == pytest.approx(amplitude * (dw * math.sin(omega * t) + w * omega * math.cos(omega * t)),
                                     abs=1e-9 * amplitude * omega)


@pytest.mark.parametrize("dt", DTS)
def test_sine_with_cycles_ends_after_them_and_holds_its_last_value(dt):
    ref = select("sine", dt, amplitude=10e3, frequency=2.0, offset=-3e3, cycles=1.75)
    end = round(1.75 / 2.0 / dt)  # the last sample of the sine: t = 0.875 s
    assert ref.length == end + 1
    last = -3e3 + 10e3 * math.sin(2 * math.pi * 2.0 * end * dt)  # -13 kN, the trough
    assert ref.value(end)[0] == pytest.approx(last, abs=1e-6)
    assert ref.value(end)[0] == pytest.approx(-13e3, abs=1e-6)
    for k in (end + 1, end + 1000, 10 * end):
        assert ref.value(k) == (ref.value(end)[0], 0.0)


@pytest.mark.parametrize("cycles", [0.5, 0.1])
def test_a_fraction_of_a_period_is_a_finite_sine(cycles):
    ref = select("sine", 1e-3, amplitude=10e3, frequency=1.0, offset=1e3, cycles=cycles)
    assert ref.length == round(cycles * 1000) + 1
    assert ref.value(5000) == (ref.value(round(cycles * 1000))[0], 0.0)


def test_sine_with_a_ramp_starts_at_the_offset_with_no_rate():
    ref = select("sine", 1e-3, amplitude=10e3, frequency=1.0, offset=4e3, ramp_time=0.5)
    assert ref.value(0) == (4e3, 0.0)
    f, rate = ref.value(250)  # t = 0.25 s: w = 1/2, w' = pi, sin = 1, cos = 0
    assert f == pytest.approx(4e3 + 0.5 * 10e3, abs=1e-9)
    assert rate == pytest.approx(10e3 * math.pi, rel=1e-12)


@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("amplitude, offset", [(20e3, 0.0), (20e3, -5e3), (-35e3, 10e3), (0.0, 3e3)])
def test_step_is_the_offset_at_k_0_then_offset_plus_amplitude(dt, amplitude, offset):
    ref = select("step", dt, amplitude=amplitude, frequency=1.0, offset=offset)
    assert ref.value(0) == (offset, 0.0)
    for k in samples(dt)[1:] + [1, 2, 10**6]:
        assert ref.value(k) == (offset + amplitude, 0.0)


@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("amplitude, offset, ramp_time", [(30e3, 0.0, 1.0), (-20e3, 5e3, 0.4),
                                                          (10e3, -10e3, 2.0)])
def test_ramp_goes_from_the_offset_by_the_amplitude_over_the_ramp_time(dt, amplitude, offset, ramp_time):
    ref = select("ramp", dt, amplitude=amplitude, frequency=0.0, offset=offset, ramp_time=ramp_time)
    for k in samples(dt):
        t = k * dt
        f, rate = ref.value(k)
        if t < ramp_time:
            assert f == pytest.approx(offset + amplitude * t / ramp_time, abs=1e-9 * abs(amplitude))
            assert rate == pytest.approx(amplitude / ramp_time, rel=1e-12)
        else:
            assert (f, rate) == (offset + amplitude, 0.0)
    end = round(ramp_time / dt)
    assert ref.value(end) == (offset + amplitude, 0.0)  # reached exactly at t = RampTime
    assert ref.value(end - 1)[1] == pytest.approx(amplitude / ramp_time)


# --- the preloaded programs ----------------------------------------------------------------------

SEED_STEPS = [  # (from t [s], level [N]): fig. 5.10, 0.25 s at 0, then 0.5 s each
    (0.0, 0.0), (0.25, 20e3), (0.75, 0.0), (1.25, -20e3), (1.75, 0.0), (2.25, 40e3), (2.75, 0.0),
    (3.25, -40e3), (3.75, 0.0)]


def seed_step_level(t: float) -> float:
    level = 0.0
    for start, value in SEED_STEPS:
        if t >= start - 1e-12:
            level = value
    return level


@pytest.mark.parametrize("dt", DTS)
def test_scenario_1_is_the_seeds_30_kn_1_hz_sine(dt):
    ref = select("scenario", dt, amplitude=1.0, frequency=9.0, offset=-5e3, scenario_id=1)
    for k in samples(dt):
        t = k * dt
        f, rate = ref.value(k)
        assert f == pytest.approx(30e3 * math.sin(2 * math.pi * t), abs=1e-9)
        assert rate == pytest.approx(30e3 * 2 * math.pi * math.cos(2 * math.pi * t), abs=1e-6)
    assert ref.value(round(0.25 / dt))[0] == pytest.approx(30e3)
    assert ref.value(round(0.75 / dt))[0] == pytest.approx(-30e3)


@pytest.mark.parametrize("dt", DTS)
def test_scenario_2_is_the_seeds_step_sequence(dt):
    ref = select("scenario", dt, amplitude=1.0, offset=-5e3, scenario_id=2)
    assert ref.length == round(4.25 / dt)
    edges = [start for start, _ in SEED_STEPS[1:]]
    ks = sorted({round(t / dt) + d for t in edges for d in (-1, 0, 1)} | set(samples(dt)) | {10**6})
    for k in ks:
        assert ref.value(k) == (seed_step_level(k * dt), 0.0), k
    assert {ref.value(k)[0] for k in range(0, round(4.5 / dt), 7)} == {0.0, 20e3, -20e3, 40e3, -40e3}


@pytest.mark.parametrize("dt", DTS)
def test_scenario_3_holds_30_kn(dt):
    ref = select("scenario", dt, amplitude=1.0, offset=-5e3, scenario_id=3)
    for k in samples(dt) + [10**6]:
        assert ref.value(k) == (30e3, 0.0)


def test_the_scenario_ids_are_the_bus_contract():
    """The ids of programs/*.toml are the bus contract, and each file is its seed formula to the bit."""
    library = default_library()
    assert {pid: library.source(pid).path.stem for pid in library.ids} == {
        1: "seed-sine", 2: "seed-steps", 3: "hold-30kn", 11: "seed-sine-pvc", 12: "identify",
        13: "seed-sine-apc"}
    for pid, factory in ((1, seed_sine), (2, seed_steps), (3, hold_30kn), (11, seed_sine), (13, seed_sine)):
        # 11, 13: the seed sine with peak / valley and with amplitude / phase control
        program, formula = select("scenario", 1e-3, scenario_id=pid), factory(1e-3)
        assert all(program.value(k) == formula.value(k) for k in range(0, 6000, 3))


@pytest.mark.parametrize("mode, changes, message", [
    ("scenario", dict(scenario_id=0), "no test program 0 is loaded (loaded: 1, 2, 3, 11, 12, 13)"),
    ("scenario", dict(scenario_id=4), "no test program 4 is loaded (loaded: 1, 2, 3, 11, 12, 13)"),
    ("sine", dict(amplitude=1e3, frequency=0.0), "a sine reference needs a frequency > 0"),
    ("sine", dict(amplitude=1e3, frequency=-1.0), "a sine reference needs a frequency > 0"),
    ("ramp", dict(amplitude=1e3, ramp_time=0.0), "a ramp needs a ramp time > 0"),
    ("ramp", dict(amplitude=1e3, ramp_time=-0.5), "a ramp needs a ramp time > 0"),
    ("square", dict(amplitude=1e3, frequency=1.0), "unknown reference mode 'square'"),
])
def test_a_selection_the_firmware_cannot_play_is_refused(mode, changes, message):
    with pytest.raises(ReferenceSelectionError) as err:
        select(mode, 1e-3, **changes)
    assert str(err.value) == message
