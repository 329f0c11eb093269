"""Peak / valley control of cyclic tests (firmware_py/amplitude_control.py).

Goal (issue 12, part 3): for pi, comp1 and ff, the measured peaks and valleys within 0.5 % of
the amplitude after at most 10 cycles, on the seed sine (30 kN, 1 Hz) and on a 5 Hz, 20 kN sine.
The runs are the whole firmware in process playing a program with ``amplitude_control =
"peak_valley"``; the oracle is the program's own amplitude, from the file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.amplitude_control import AmplitudeControlGains, AmplitudePhaseController, PeakValleyCompensator
from firmware_py.program import ProgramFileError, load_program
from hil.in_process import run_scenario
from hil.run_arguments import with_program
from hil.scenarios import get_scenario

ROOT = Path(__file__).resolve().parent.parent
PVC_SINE = ROOT / "programs" / "seed-sine-pvc.toml"


def _program(tmp_path, *, amplitude_kn: float, frequency_hz: float, control: str = "peak_valley") -> Path:
    text = (PVC_SINE.read_text().replace("amplitude_kn = 30.0", f"amplitude_kn = {amplitude_kn}")
            .replace("frequency_hz = 1.0", f"frequency_hz = {frequency_hz}")
            .replace('amplitude_control = "peak_valley"', f'amplitude_control = "{control}"'))
    path = tmp_path / f"sine-{frequency_hz:g}hz-{control}.toml"
    path.write_text(text)
    return path


def _cycle_errors(law: str, program: Path, *, amplitude: float, frequency: float, cycles: int):
    """Per cycle of the reference: (peak - A) / A and (valley + A) / A of the measured F_L."""
    scenario, problem = with_program(get_scenario(f"{law}-sine"), str(program))
    assert problem is None
    run = run_scenario(dataclasses.replace(scenario, duration_s=cycles / frequency))
    assert run.first_out.name == "NONE", run.trips
    f, n = run.trace.f_l, round(1.0 / frequency / run.trace.dt)
    windows = [f[i * n:(i + 1) * n] for i in range(cycles)]
    return (np.array([(w.max() - amplitude) / amplitude for w in windows]),
            np.array([(w.min() + amplitude) / amplitude for w in windows]))


@pytest.mark.parametrize("law, amplitude_kn, frequency_hz", [
    ("pi", 30.0, 1.0), ("pi", 20.0, 5.0), ("comp1", 20.0, 5.0), ("ff", 20.0, 5.0),
], ids=["pi-seed-sine", "pi-5hz-20kn", "comp1-5hz-20kn", "ff-5hz-20kn"])
def test_peaks_and_valleys_reach_the_program_within_half_a_percent_in_ten_cycles(tmp_path, law, amplitude_kn,
                                                                                 frequency_hz):
    """Measured at cycle 10: within 0.05 % for every law and both sines (pi at 5 Hz the slowest:
    -0.05 % / +0.05 %); without the control the pi's peaks stay 4-5 % out at 1 Hz, 7-10 % at 5 Hz
    (the 5 Hz one is run here). comp1 and ff on the seed sine (0.01 % and 0.00 % at cycle 10) are
    in python -m hil report's table, left out here for the suite's time: at 1 Hz the pi converges
    slowest of the three."""
    amplitude = amplitude_kn * 1e3
    peaks, valleys = _cycle_errors(law, _program(tmp_path, amplitude_kn=amplitude_kn, frequency_hz=frequency_hz),
                                   amplitude=amplitude, frequency=frequency_hz, cycles=11)
    assert np.all(np.abs(peaks[9:]) <= 0.001) and np.all(np.abs(valleys[9:]) <= 0.001), (peaks, valleys)
    if law == "pi" and frequency_hz == 5.0:
        plain_peaks, plain_valleys = _cycle_errors(
            law, _program(tmp_path, amplitude_kn=amplitude_kn, frequency_hz=frequency_hz, control="off"),
            amplitude=amplitude, frequency=frequency_hz, cycles=4)
        assert max(abs(plain_peaks[-1]), abs(plain_valleys[-1])) > 0.03  # what the control corrects


# -- the compensator as a small state class -------------------------------------------------------
def _play(pvc: PeakValleyCompensator, *, cycles: int, n: int, gain: float, offset: float, amplitude: float,
          start: int = 0, hold: range | None = None):
    """A plant that answers F_cmd with gain * F_cmd + offset (quasi-static): n samples per cycle."""
    hold = hold or range(0)
    for k in range(start, start + cycles * n):
        f_ref = amplitude * np.sin(2 * np.pi * k / n)
        if k in hold:
            pvc.interrupt()
            continue
        command, _ = pvc.command(f_ref, 0.0)
        pvc.observe(k // n, f_ref, gain * command + offset)


def test_it_converges_on_a_plant_that_is_off_in_gain_and_offset_with_bounded_rate_limited_steps():
    gains = AmplitudeControlGains()
    pvc = PeakValleyCompensator(gains)
    _play(pvc, cycles=30, n=200, gain=0.9, offset=500.0, amplitude=20e3)
    assert pvc.g == pytest.approx(1 / 0.9, rel=1e-3)
    assert 0.9 * pvc.command(0.0, 0.0)[0] + 500.0 == pytest.approx(0.0, abs=20.0)  # the mean lands on 0 N
    assert pvc.corrected_cycles == 28  # every cycle but the first (the start-up's) and the open last


def test_a_hold_freezes_it_and_the_interrupted_cycle_does_not_count():
    pvc = PeakValleyCompensator(AmplitudeControlGains())
    _play(pvc, cycles=5, n=100, gain=0.95, offset=0.0, amplitude=10e3)
    assert pvc.corrected_cycles == 3  # cycles 1-3 (cycle 0: the start-up; cycle 4: open)
    # cycle 5 held from its 40th sample on, the plant wildly off meanwhile (cycle 4 closes at 500)
    _play(pvc, cycles=1, n=100, gain=0.5, offset=3e3, amplitude=10e3, start=500, hold=range(540, 600))
    before = (pvc.g, pvc.d, pvc.corrected_cycles)
    assert before[2] == 4
    _play(pvc, cycles=1, n=100, gain=0.95, offset=0.0, amplitude=10e3, start=600)
    assert (pvc.g, pvc.d, pvc.corrected_cycles) == before  # the cycle with a hold in it: not counted
    _play(pvc, cycles=1, n=100, gain=0.95, offset=0.0, amplitude=10e3, start=700)
    assert pvc.corrected_cycles == 5  # the first whole cycle after it counts


def test_a_stop_taper_still_reaches_zero_newtons():
    pvc = PeakValleyCompensator(AmplitudeControlGains())
    _play(pvc, cycles=10, n=100, gain=0.8, offset=2e3, amplitude=10e3)
    assert pvc.d != 0.0 and pvc.g != 1.0
    assert pvc.command(0.0, 0.0, scale=0.0) == (0.0, 0.0)  # STOPPED: F_ref = 0, taper scale 0
    assert pvc.command(1e3, 5e3, scale=0.5) == (pvc.g * 1e3 + 0.5 * ((1 - pvc.g) * pvc.mean + pvc.d), pvc.g * 5e3)


@settings(max_examples=80, deadline=None)
@given(responses=st.lists(st.tuples(st.floats(0.3, 3.0), st.floats(-20e3, 20e3)), min_size=2, max_size=12),
       gain=st.floats(0.05, 1.5), step=st.floats(0.001, 0.5), bound=st.floats(0.01, 1.0))
def test_every_correction_stays_within_its_bound_and_moves_at_most_its_step(responses, gain, step, bound):
    pvc = PeakValleyCompensator(AmplitudeControlGains(gain=gain, max_step=step, max_correction=bound))
    amplitude, n = 10e3, 40
    for cycle, (plant_gain, offset) in enumerate(responses):
        g_before = pvc.g
        for k in range(cycle * n, (cycle + 1) * n):
            f_ref = amplitude * np.sin(2 * np.pi * k / n)
            command, _ = pvc.command(f_ref, 0.0)
            pvc.observe(cycle, f_ref, plant_gain * command + offset)
        assert abs(pvc.g - 1.0) <= bound * (1 + 1e-12) and abs(pvc.d) <= bound * amplitude * (1 + 1e-12)
        assert abs(pvc.g - g_before) <= step * (1 + 1e-9)


def test_a_new_segment_starts_the_corrections_afresh():
    pvc = PeakValleyCompensator(AmplitudeControlGains())
    _play(pvc, cycles=6, n=100, gain=0.9, offset=0.0, amplitude=10e3)
    assert pvc.g > 1.0
    _play(pvc, cycles=2, n=100, gain=0.9, offset=0.0, amplitude=20e3, start=600)  # a block of twice the amplitude
    assert pvc.g == pytest.approx(1.0 + 0.03, abs=0.031)  # reset at the first new cycle, then one step


def test_the_program_key_is_checked_by_name(tmp_path):
    assert load_program(PVC_SINE, dt=1e-3).amplitude_control == "peak_valley"
    assert load_program(ROOT / "programs" / "seed-sine.toml", dt=1e-3).amplitude_control == "off"
    bad = tmp_path / "bad.toml"
    bad.write_text(PVC_SINE.read_text().replace('"peak_valley"', '"peak-valley"'))
    with pytest.raises(ProgramFileError) as refused:
        load_program(bad, dt=1e-3)
    assert refused.value.key == "amplitude_control"


# -- oracles of one update, from the module's formulas and the gains (not from the code) ---------
def _one_cycle(pvc, *, cycle: int, n: int, mean: float, amplitude: float, gain: float, offset: float):
    for k in range(cycle * n, (cycle + 1) * n):
        f_ref = mean + amplitude * np.sin(2 * np.pi * k / n)
        command, _ = pvc.command(f_ref, 0.0)
        pvc.observe(cycle, f_ref, gain * command + offset)


def test_the_first_correction_is_the_gain_times_the_cycles_peak_and_valley_errors():
    """Plant F = 0.98 F_cmd + 150 N about a 20 kN mean: cycle 1's peak and valley give
    e_A = A* (1 - 0.98) and e_M = M* (1 - 0.98) - 150 N; with k = 0.6 (no clamp: 1.2 % < 3 %)
    g = 1 + k e_A / A* and d = k e_M; the command is then M* + g (F_ref - M*) + d."""
    k, mean, amp, n = 0.6, 20e3, 10e3, 400
    pvc = PeakValleyCompensator(AmplitudeControlGains(gain=k))
    assert pvc.command(1234.5, 67.0) == (1234.5, 67.0)  # no correction before the first counted cycle
    for cycle in range(2):
        _one_cycle(pvc, cycle=cycle, n=n, mean=mean, amplitude=amp, gain=0.98, offset=150.0)
    pvc.observe(2, mean, 0.0)  # cycle 1 closes
    peak_star, valley_star = mean + amp, mean - amp * np.sin(2 * np.pi * 0.75)  # sampled: exact at n / 4
    e_a = (amp - 0.98 * amp)
    e_m = mean - (0.98 * mean + 150.0)
    assert pvc.corrected_cycles == 1
    assert pvc.g == pytest.approx(1.0 + k * e_a / amp, rel=1e-9)
    assert pvc.d == pytest.approx(k * e_m, rel=1e-9)
    assert pvc.command(mean + 1e3, 5e3) == (pytest.approx(mean + pvc.g * 1e3 + pvc.d), pytest.approx(pvc.g * 5e3))
    assert (pvc.last_peak, pvc.last_valley) == (pytest.approx(0.98 * peak_star + 150.0),
                                                pytest.approx(0.98 * (2 * mean - valley_star) + 150.0))


def test_a_large_error_moves_each_correction_by_its_step_only():
    mean, amp, n = 5e3, 10e3, 400
    gains = AmplitudeControlGains(gain=0.6, max_step=0.03)
    pvc = PeakValleyCompensator(gains)
    for cycle in range(2):
        _one_cycle(pvc, cycle=cycle, n=n, mean=mean, amplitude=amp, gain=0.5, offset=-4e3)
    pvc.observe(2, mean, 0.0)
    assert pvc.g == pytest.approx(1.03, rel=1e-12)  # e_A / A* = 0.5: k 0.5 = 0.3 clamped to 0.03
    assert pvc.d == pytest.approx(0.03 * amp, rel=1e-12)  # e_M = 6.5 kN: clamped to 300 N


def test_about_a_mean_the_amplitude_correction_does_not_move_the_mean():
    """With only an amplitude error (plant gain 0.9 about its own mean, no offset), the mean the
    plant sees stays the program's cycle after cycle: d takes back what g adds to M*."""
    mean, amp, n = 30e3, 10e3, 200
    pvc = PeakValleyCompensator(AmplitudeControlGains())
    for cycle in range(25):
        for k in range(cycle * n, (cycle + 1) * n):
            f_ref = mean + amp * np.sin(2 * np.pi * k / n)
            command, _ = pvc.command(f_ref, 0.0)
            pvc.observe(cycle, f_ref, mean + 0.9 * (command - mean))  # a plant whose gain acts about M*
        if cycle >= 2:
            assert pvc.command(mean, 0.0)[0] == pytest.approx(mean, abs=1e-6 * mean)  # the mean is left alone
            assert abs(pvc.d) < 1e-6 * mean
    assert pvc.g == pytest.approx(1 / 0.9, rel=1e-3)


def test_a_new_segment_restarts_from_no_correction_at_all():
    pvc = PeakValleyCompensator(AmplitudeControlGains())
    for cycle in range(6):
        _one_cycle(pvc, cycle=cycle, n=100, mean=2e3, amplitude=10e3, gain=0.9, offset=300.0)
    assert pvc.d != 0.0
    _one_cycle(pvc, cycle=6, n=100, mean=2e3, amplitude=10.5e3, gain=0.9, offset=300.0)  # +5 %: a new segment
    pvc.observe(7, 0.0, 0.0)
    assert (pvc.g, pvc.d) == (1.0, 0.0)
    small = PeakValleyCompensator(AmplitudeControlGains())
    for cycle in range(6):
        _one_cycle(small, cycle=cycle, n=100, mean=0.0, amplitude=10e3, gain=0.9, offset=0.0)
    g = small.g
    _one_cycle(small, cycle=6, n=100, mean=0.0, amplitude=10.1e3, gain=0.9, offset=0.0)  # +1 %: the same one
    small.observe(7, 0.0, 0.0)
    assert small.g != 1.0 and small.g > g


# -- amplitude and phase control of sines (AmplitudePhaseController) -------------------------------
APC_SINE = ROOT / "programs" / "seed-sine-apc.toml"


def _fundamentals(law: str, program: Path, *, amplitude: float, frequency: float, cycles: int):
    """Per cycle of the program's sine: the measured F_L's fundamental against it (amplitude
    ratio - 1, phase lead [deg]) and the mean |F_L - the program's F_ref| [N]. The oracle is the
    program's own sine A sin(2 pi f t), computed here (the run starts it at its first sample)."""
    scenario, problem = with_program(get_scenario(f"{law}-sine"), str(program))
    assert problem is None
    run = run_scenario(dataclasses.replace(scenario, duration_s=cycles / frequency))
    assert run.first_out.name == "NONE", run.trips
    f, dt = run.trace.f_l, run.trace.dt
    n = round(1.0 / frequency / dt)
    theta = 2 * np.pi * frequency * np.arange(len(f)) * dt
    reference = amplitude * np.sin(theta)
    ratio, lead, error = [], [], []
    for c in range(cycles):
        w = slice(c * n, (c + 1) * n)
        z = 2.0 / n * np.sum(f[w] * np.exp(-1j * theta[w])) * 1j  # B sin(theta + psi) -> B e^(j psi)
        ratio.append(abs(z) / amplitude - 1.0)
        lead.append(np.degrees(np.angle(z)))
        error.append(np.mean(np.abs(f[w] - reference[w])))
    return np.array(ratio), np.array(lead), np.array(error)


@pytest.mark.parametrize("law, amplitude_kn, frequency_hz, error_n", [
    ("pi", 30.0, 1.0, 256.0), ("pi", 20.0, 5.0, 414.0), ("comp1", 20.0, 5.0, 432.0), ("ff", 20.0, 5.0, 225.0),
], ids=["pi-seed-sine", "pi-5hz-20kn", "comp1-5hz-20kn", "ff-5hz-20kn"])
def test_the_response_reaches_the_programs_amplitude_and_phase_in_ten_cycles(tmp_path, law, amplitude_kn,
                                                                            frequency_hz, error_n):
    """Measured at cycle 10: amplitude within 0.09 %, phase within 0.02 deg (pi at 5 Hz starts
    10 % low and 21 deg late); the mean |error| against the program's sine is then its harmonics
    only (``error_n``: measured; the pi's seed sine 1852 N without the control, 256 N with it).
    Peaks and valleys are not what this control brings to the program: the harmonics (h2, h3
    0.3-0.6 kN at 5 Hz) stay, 0.1-3.6 % (peak_valley is for those)."""
    amplitude = amplitude_kn * 1e3
    ratio, lead, error = _fundamentals(
        law, _program(tmp_path, amplitude_kn=amplitude_kn, frequency_hz=frequency_hz, control="amplitude_phase"),
        amplitude=amplitude, frequency=frequency_hz, cycles=10)
    assert abs(ratio[9]) <= 0.005 and abs(lead[9]) <= 0.5, (ratio, lead)
    assert error[9] <= 1.3 * error_n, error
    if law == "pi" and frequency_hz == 1.0:
        _, plain_lead, plain_error = _fundamentals(
            law, _program(tmp_path, amplitude_kn=amplitude_kn, frequency_hz=frequency_hz, control="off"),
            amplitude=amplitude, frequency=frequency_hz, cycles=3)
        assert plain_lead[2] < -4.0 and plain_error[2] > 1800.0  # what the control corrects: 4.8 deg late, 1852 N


def _sine_cycle(apc, *, cycle: int, n: int, dt: float, mean: float, amplitude: float,
                response=None):
    """One cycle of n samples of F_ref = mean + A sin(theta); the measured force is
    ``response(k, command)`` (default: the command itself)."""
    omega = 2 * np.pi / (n * dt)
    for k in range(cycle * n, (cycle + 1) * n):
        theta = 2 * np.pi * k / n
        f_ref, rate = mean + amplitude * np.sin(theta), amplitude * omega * np.cos(theta)
        command, _ = apc.command(f_ref, rate)
        apc.observe(cycle, f_ref, command if response is None else response(k, command), rate)


def test_the_first_amplitude_phase_update_is_the_gain_times_the_cycles_response():
    """A response B sin(theta + psi) + M_x to the reference M + A sin(theta): H = (B / A) e^(j psi),
    so ln|G| = -k ln(B / A), phi = -k psi, d = k (M - M_x) (within the steps: 1.8 %, 2.4 deg, 90 N)."""
    k, mean, amp, n, dt = 0.6, 5e3, 10e3, 400, 1e-3
    ratio, psi, mean_x = 0.97, np.radians(-4.0), 5e3 - 150.0
    apc = AmplitudePhaseController(AmplitudeControlGains(gain=k), dt)
    assert apc.command(1234.5, 67.0) == (1234.5, 67.0)  # nothing before the first counted cycle

    def response(j, _command):
        return mean_x + ratio * amp * np.sin(2 * np.pi * j / n + psi)
    for cycle in range(2):
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=mean, amplitude=amp, response=response)
    apc.observe(2, mean, 0.0, 0.0)  # cycle 1 closes
    assert apc.corrected_cycles == 1
    assert apc.g == pytest.approx(ratio ** -k, rel=1e-9)
    assert apc.phase == pytest.approx(-k * psi, rel=1e-9)
    assert apc.d == pytest.approx(k * (mean - mean_x), rel=1e-9)
    assert apc.last_response == (pytest.approx(ratio, rel=1e-9), pytest.approx(psi, rel=1e-9))
    # the command: M + d + |G| A sin(theta + phi), its rate |G| A omega cos(theta + phi)
    omega, theta = 2 * np.pi / (n * dt), 0.7
    f_cmd, rate = apc.command(mean + amp * np.sin(theta), amp * omega * np.cos(theta))
    assert f_cmd == pytest.approx(mean + apc.d + apc.g * amp * np.sin(theta + apc.phase), rel=1e-12)
    assert rate == pytest.approx(apc.g * amp * omega * np.cos(theta + apc.phase), rel=1e-12)
    assert apc.command(0.0, 0.0, scale=0.0) == (0.0, 0.0)  # a stop's taper still ends at 0 N


def test_a_large_amplitude_phase_error_moves_each_correction_by_its_step_only():
    mean, amp, n, dt = 5e3, 10e3, 200, 1e-3
    gains = AmplitudeControlGains(gain=0.6, max_step=0.03, max_phase_step=np.radians(5.0))
    apc = AmplitudePhaseController(gains, dt)

    def response(j, _command):
        return mean - 4e3 + 0.5 * amp * np.sin(2 * np.pi * j / n - np.radians(40.0))
    for cycle in range(2):
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=mean, amplitude=amp, response=response)
    apc.observe(2, mean, 0.0, 0.0)
    assert apc.g == pytest.approx(np.exp(0.03), rel=1e-12)  # -k ln 0.5 = 0.42 clamped to 0.03
    assert apc.phase == pytest.approx(np.radians(5.0), rel=1e-12)  # k 40 deg = 24 deg clamped to 5 deg
    assert apc.d == pytest.approx(0.03 * amp, rel=1e-12)


def test_amplitude_phase_control_converges_on_a_late_plant_that_is_off_in_gain_and_mean():
    """The plant answers 0.85 F_cmd(k - 12) + 400 N: at n = 200 samples a cycle, 21.6 deg late.
    G converges to the plant's inverse: |G| = 1 / 0.85, phi = +21.6 deg; the mean to the program's."""
    n, dt, amp, mean, delay = 200, 1e-3, 10e3, 2e3, 12
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)
    history: list[float] = []

    def plant(_j, command):
        history.append(command)
        return 0.85 * (history[-1 - delay] if len(history) > delay else history[0]) + 400.0
    for cycle in range(40):
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=mean, amplitude=amp, response=plant)
    assert apc.g == pytest.approx(1 / 0.85, rel=1e-4)
    assert np.degrees(apc.phase) == pytest.approx(360.0 * delay / n, abs=0.01)
    assert 0.85 * (mean + apc.d) + 400.0 == pytest.approx(mean, abs=1.0)


@settings(max_examples=60, deadline=None)
@given(responses=st.lists(st.tuples(st.floats(0.3, 3.0), st.floats(-170.0, 170.0), st.floats(-20e3, 20e3)),
                          min_size=2, max_size=10),
       gain=st.floats(0.05, 1.5), step=st.floats(0.001, 0.5), phase_step=st.floats(0.001, 1.0),
       bound=st.floats(0.01, 0.9), phase_bound=st.floats(0.01, 3.0))
def test_every_amplitude_phase_correction_stays_within_its_bound_and_moves_at_most_its_step(
        responses, gain, step, phase_step, bound, phase_bound):
    gains = AmplitudeControlGains(gain=gain, max_step=step, max_correction=bound, max_phase_step=phase_step,
                                  max_phase=phase_bound)
    apc, amp, n, dt = AmplitudePhaseController(gains, 1e-3), 10e3, 40, 1e-3
    for cycle, (ratio, lead_deg, offset) in enumerate(responses):
        g, phase = apc.g, apc.phase

        def response(j, command, ratio=ratio, lead=np.radians(lead_deg), offset=offset):
            return offset + ratio * amp * np.sin(2 * np.pi * j / n + lead)
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=0.0, amplitude=amp, response=response)
        assert abs(apc.g - 1.0) <= bound * (1 + 1e-12) and abs(apc.phase) <= phase_bound * (1 + 1e-12)
        assert abs(apc.d) <= bound * amp * (1 + 1e-12)
        assert abs(np.log(apc.g / g)) <= step * (1 + 1e-9) and abs(apc.phase - phase) <= phase_step * (1 + 1e-9)


def test_a_hold_freezes_the_amplitude_phase_control_and_its_interrupted_cycle_does_not_count():
    n, dt, amp = 100, 1e-3, 10e3
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)

    def late(j, _command):
        return 0.9 * amp * np.sin(2 * np.pi * j / n - 0.2)
    for cycle in range(4):
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=0.0, amplitude=amp, response=late)
    before = (apc.g, apc.phase, apc.d, apc.corrected_cycles)
    assert before[3] == 2  # cycles 1, 2 (0: the start-up; 3: open)
    apc.interrupt()  # a hold in cycle 3
    _sine_cycle(apc, cycle=4, n=n, dt=dt, mean=0.0, amplitude=amp, response=late)
    assert (apc.g, apc.phase, apc.d, apc.corrected_cycles) == before
    _sine_cycle(apc, cycle=5, n=n, dt=dt, mean=0.0, amplitude=amp, response=late)
    assert apc.corrected_cycles == 3  # cycle 4, whole after the hold, counts


def test_a_new_sine_starts_the_amplitude_phase_control_afresh():
    n, dt = 100, 1e-3
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)

    def late(j, _command, amp=10e3):
        return 0.9 * amp * np.sin(2 * np.pi * j / n - 0.2)
    for cycle in range(5):
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=0.0, amplitude=10e3, response=late)
    assert apc.phase > 0.0 and apc.g > 1.0
    _sine_cycle(apc, cycle=5, n=n, dt=dt, mean=0.0, amplitude=15e3, response=lambda j, c: late(j, c, 15e3))
    apc.observe(6, 0.0, 0.0, 0.0)
    assert (apc.g, apc.phase, apc.d) == (1.0, 0.0, 0.0)
    assert apc.command(500.0, 3e3) == (500.0, 3e3)  # the new sine's first cycle plays uncorrected


def test_amplitude_phase_control_takes_sines_only_and_names_the_segment(tmp_path):
    assert load_program(APC_SINE, dt=1e-3).amplitude_control == "amplitude_phase"
    triangle = tmp_path / "triangle.toml"
    triangle.write_text(APC_SINE.read_text().replace('shape = "sine"', 'shape = "triangle"'))
    with pytest.raises(ProgramFileError) as refused:
        load_program(triangle, dt=1e-3)
    assert refused.value.key == "segment[0].shape" and "sines only" in str(refused.value)
    triangle.write_text(triangle.read_text().replace('"amplitude_phase"', '"peak_valley"'))
    assert load_program(triangle, dt=1e-3).amplitude_control == "peak_valley"


def _play_sine(apc, *, k0: int, k1: int, dt: float, frequency: float, mean: float, amplitude: float, response):
    """Samples k0..k1 of the program's sine as the runner counts its cycles (a cycle's window
    need not be a whole number of samples); the measured force is ``response(command)``."""
    omega = 2 * np.pi * frequency
    for k in range(k0, k1):
        f_ref, rate = mean + amplitude * np.sin(omega * k * dt), amplitude * omega * np.cos(omega * k * dt)
        command, _ = apc.command(f_ref, rate)
        apc.observe(int(np.floor(frequency * k * dt + 1e-9)), f_ref, response(command), rate)


def test_a_mean_far_above_the_amplitude_with_cycles_of_no_whole_samples_is_brought_to_the_program():
    """3 Hz at 1 kHz: windows of 333 and 334 samples, so the sums over a cycle are not whole
    periods; about a 50 kN mean, a 5 kN sine through a plant 0.9 (F_cmd - M) + M - 300 N. The centring of
    the fundamentals (M_x, M_r) is what keeps the mean's 50 kN out of the phase: the response
    lands on the program's sine (measured: within 7e-7 of the amplitude, phase 2e-9 rad)."""
    dt, f, mean, amp = 1e-3, 3.0, 50e3, 5e3
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)
    seen = []

    def plant(command):
        seen.append(mean + 0.9 * (command - mean) - 300.0)
        return seen[-1]
    n = round(40 / f / dt)
    _play_sine(apc, k0=0, k1=n, dt=dt, frequency=f, mean=mean, amplitude=amp, response=plant)
    k = np.arange(n - 334, n)
    reference = mean + amp * np.sin(2 * np.pi * f * k * dt)
    assert np.max(np.abs(np.array(seen[-334:]) - reference)) < 2e-6 * amp
    assert apc.g == pytest.approx(1 / 0.9, rel=1e-9) and abs(apc.phase) < 1e-8


def test_a_cycle_with_nothing_to_measure_updates_nothing_and_a_one_newton_sine_is_still_controlled():
    dt, n = 1e-3, 100
    for control in (AmplitudePhaseController(AmplitudeControlGains(), dt), PeakValleyCompensator(AmplitudeControlGains())):
        for cycle in range(3):  # a dwell at 0 N: no sine to measure against
            for k in range(n):
                control.observe(cycle, 0.0, 100.0 * np.sin(2 * np.pi * k / n), 0.0)
        assert control.corrected_cycles == 0 and control.command(0.0, 0.0) == (0.0, 0.0)
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)
    for cycle in range(3):  # a sine the force never follows (the valve shut): nothing to correct towards
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=0.0, amplitude=10e3, response=lambda j, c: 0.0)
    assert apc.corrected_cycles == 0 and (apc.g, apc.phase, apc.d) == (1.0, 0.0, 0.0)
    for control in (AmplitudePhaseController(AmplitudeControlGains(), dt), PeakValleyCompensator(AmplitudeControlGains())):
        for cycle in range(3):  # 1 N: small, and still a sine to bring to the program
            for k in range(cycle * n, (cycle + 1) * n):
                theta = 2 * np.pi * k / n
                f_ref, rate = np.sin(theta), 2 * np.pi / (n * dt) * np.cos(theta)
                command, _ = control.command(f_ref, rate)
                control.observe(cycle, f_ref, 0.9 * command, rate)
        assert control.corrected_cycles == 1 and control.g > 1.0


def test_a_slow_sine_is_controlled_too():
    """0.1 Hz (omega 0.63 rad/s), a plant 30 deg late: the lead is given from the first counted cycle."""
    dt, n = 0.01, 1000
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)
    late = lambda j, _c: 1e4 * np.sin(2 * np.pi * j / n - np.radians(30.0))  # noqa: E731
    for cycle in range(4):
        _sine_cycle(apc, cycle=cycle, n=n, dt=dt, mean=0.0, amplitude=1e4, response=late)
    assert apc.phase == pytest.approx(2 * np.radians(5.0))  # cycles 1 and 2 counted, 5 deg each
    assert apc.command(0.0, 1e4 * 2 * np.pi / (n * dt))[0] == pytest.approx(1e4 * np.sin(apc.phase))


@pytest.mark.parametrize("change, resets", [
    (dict(amplitude=10.1e3), False), (dict(amplitude=10.5e3), True),
    (dict(mean=100.0), False), (dict(mean=500.0), True),
    (dict(n=101), False), (dict(n=105), True),
], ids=["amplitude+1%", "amplitude+5%", "mean+1%", "mean+5%", "period+1%", "period+5%"])
def test_the_sine_is_new_when_its_amplitude_mean_or_period_moves_by_more_than_two_percent(change, resets):
    dt = 1e-3
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)

    def late(j, _command, n=100, amp=10e3, mean=0.0):
        return mean + 0.9 * amp * np.sin(2 * np.pi * j / n - 0.2)
    for cycle in range(5):
        _sine_cycle(apc, cycle=cycle, n=100, dt=dt, mean=0.0, amplitude=10e3, response=late)
    before = (apc.g, apc.phase)
    n, amp, mean = change.get("n", 100), change.get("amplitude", 10e3), change.get("mean", 0.0)
    omega = 2 * np.pi / (n * dt)
    for j in range(n):  # cycle 5 with the new sine, then cycle 6 opens
        theta = 2 * np.pi * j / n
        f_ref, rate = mean + amp * np.sin(theta), amp * omega * np.cos(theta)
        command, _ = apc.command(f_ref, rate)
        apc.observe(5, f_ref, mean + 0.9 * (command - mean), rate)
    apc.observe(6, mean, mean, 0.0)
    if resets:
        assert (apc.g, apc.phase, apc.d) == (1.0, 0.0, 0.0)
    else:
        assert apc.g > before[0] and apc.corrected_cycles == 5  # cycles 1-4, then the changed one


def test_an_affine_plant_about_a_large_mean_gives_exactly_its_gain_even_on_cycles_of_no_whole_samples():
    """F = M + 0.97 (F_cmd - M): F - M_F = 0.97 (F_ref - M_ref) in every sample of any window, so H
    is 0.97 with no phase whatever the window; 3 Hz at 1 kHz (333 and 334 samples), M = 50 kN."""
    dt, f, mean, amp = 1e-3, 3.0, 50e3, 5e3
    apc = AmplitudePhaseController(AmplitudeControlGains(), dt)
    first = round(2 / f / dt) + 1  # cycle 1 closes at the first sample of cycle 2
    _play_sine(apc, k0=0, k1=first, dt=dt, frequency=f, mean=mean, amplitude=amp,
               response=lambda command: mean + 0.97 * (command - mean))
    assert apc.corrected_cycles == 1
    assert apc.last_response[0] == pytest.approx(0.97, rel=1e-12) and abs(apc.last_response[1]) < 1e-12
    assert apc.g == pytest.approx(0.97 ** -0.6, rel=1e-12) and abs(apc.phase) < 1e-12
