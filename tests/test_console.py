"""The operator console's station model (hil/console/station.py) and its command line; the page
itself is driven in a browser by tests/test_console_browser.py."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daq.channels import TABLES
from dbc.frames import SupervisorStatus
from dbc.vocabulary import BenchState, FaultCode
from hil.console.station import RESET_PULSE_FRAMES, ConsoleRequestError, Meter, ScopeBuckets, Station

ROOT = Path(__file__).resolve().parent.parent
NAMES = [c.name for c in TABLES["samples"]]


def station() -> Station:
    return Station(law="comp1", programs={1: "seed sine", 2: "seed steps"})


def status_row(state: BenchState, fault: int = 0) -> tuple:
    return (0.0, 10, 0.0, 0.0, int(state), fault, 0)


def sample_row(k: int, f: float, **values) -> tuple:
    row = dict.fromkeys(NAMES, 0.0) | {"k": k, "t": k * 1e-3, "f_feedback": f} | values
    return tuple(row[n] for n in NAMES)


def test_nothing_moves_until_the_operator_asks_power_then_enable_holds_then_start_plays_the_program():
    s = station()
    command, _ = s.frames()
    assert (command.enable, command.hydraulic_request) == (False, "off")
    s.request("power", level="high")
    s.request("enable")
    command, _ = s.frames()
    assert command.enable and command.hold and command.hydraulic_request == "high"
    s.request("start", program_id=2)
    command, _ = s.frames()
    assert command.enable and not command.hold
    assert (command.reference_mode, command.scenario_id, command.law) == ("scenario", 2, "comp1")


def test_refused_requests_say_why_and_change_nothing():
    s = station()
    with pytest.raises(ConsoleRequestError, match="enable the loop first"):
        s.request("start", program_id=1)
    s.request("enable")
    with pytest.raises(ConsoleRequestError, match="no test program 9"):
        s.request("start", program_id=9)
    with pytest.raises(ConsoleRequestError, match="before Enable"):
        s.request("law", law="ff")
    with pytest.raises(ConsoleRequestError, match="set-up mode"):
        s.request("setpoint", kn=10.0)
    with pytest.raises(ConsoleRequestError, match="power level"):
        s.request("power", level="max")
    assert s.frames()[0].hold and s.law == "comp1"


def test_a_manual_set_point_needs_set_up_mode_entered_from_a_hold():
    s = station()
    s.request("enable")
    s.request("start", program_id=1)
    with pytest.raises(ConsoleRequestError, match="hold the test first"):
        s.request("setup_mode", on=True)
    s.request("hold")
    s.request("setup_mode", on=True)
    s.request("setpoint", kn=12.5)
    command, reference = s.frames()
    assert command.reference_mode == "hold" and not command.hold and reference.offset == 12.5e3
    with pytest.raises(ConsoleRequestError, match="150 kN"):
        s.request("setpoint", kn=200.0)


def test_reset_is_offered_only_for_a_latched_fault_whose_cause_is_gone_and_asks_for_a_new_enable():
    s = station()
    s.request("enable")
    with pytest.raises(ConsoleRequestError):
        s.request("reset")  # nothing latched
    s.take_row("status", status_row(BenchState.FAULT_DISABLED, FaultCode.SPECIMEN_BREAK))
    s.take_frame(SupervisorStatus(hydraulic_state="off", active_detectors=1 << (FaultCode.SPECIMEN_BREAK - 32)))
    assert not s.reset_allowed() and s.view()["active_detectors"] == ["specimen_break"]
    assert s.view()["first_out"] == "specimen_break" and s.view()["fault_latched"]
    s.take_frame(SupervisorStatus(hydraulic_state="off"))
    assert s.reset_allowed()
    s.request("reset")
    pulses = [s.frames()[0] for _ in range(RESET_PULSE_FRAMES + 1)]
    assert [c.reset_fault for c in pulses] == [True] * RESET_PULSE_FRAMES + [False]
    assert not pulses[-1].enable  # the firmware wants a fresh Enable edge after a reset


def test_the_program_panel_shows_the_loops_corrections_as_the_firmware_sends_them():
    from dbc.frames import AmplitudeControl, LawAdaptation

    s = station()
    assert s.view()["corrections"] == ""
    s.take_frame(AmplitudeControl(mode="peak_valley", amplitude_gain=0.9561, mean_correction=-120.0))
    assert s.view()["corrections"] == "peak / valley: gain 0.9561, mean -0.120 kN"
    s.take_frame(AmplitudeControl(mode="amplitude_phase", amplitude_gain=1.1124, mean_correction=35.0,
                                  phase_lead=0.3724))
    assert s.view()["corrections"] == "amplitude / phase: gain 1.1124, phase +21.34 deg, mean +0.035 kN"
    s.take_frame(LawAdaptation(kv_ratio=0.6995, kv_adapting=True))
    assert s.view()["corrections"] == ("amplitude / phase: gain 1.1124, phase +21.34 deg, mean +0.035 kN; "
                                       "k_v / k_vC 0.6995 (adapting)")


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=200))
def test_a_scope_bucket_is_the_envelope_of_every_sample_since_the_last_update(values):
    buckets = ScopeBuckets()
    for i, x in enumerate(values):
        buckets.add(i * 1e-3, {"f": x})
    (b,) = buckets.take()
    assert (b["min"]["f"], b["max"]["f"]) == (min(values), max(values))
    assert (b["t0"], b["t1"]) == (0.0, (len(values) - 1) * 1e-3)
    # drawn in the order the signal reached them: the trace keeps the signal's direction
    rising = values.index(min(values)) <= values.index(max(values))
    assert (b["first"]["f"], b["second"]["f"]) == ((min(values), max(values)) if rising else (max(values), min(values)))
    assert buckets.take() == []


def test_a_falling_signal_is_drawn_falling_and_a_rising_one_rising():
    """A sine drawn as min-then-max buckets showed a sawtooth on its falling half."""
    buckets = ScopeBuckets()
    for i in range(30):
        buckets.add(i * 1e-3, {"down": -100.0 * i, "up": 100.0 * i, "gap": math.nan})
    (b,) = buckets.take()
    assert (b["first"]["down"], b["second"]["down"]) == (0.0, -2900.0)
    assert (b["first"]["up"], b["second"]["up"]) == (0.0, 2900.0)
    assert "gap" not in b["first"] and "gap" not in b["min"]  # no finite value: no point (a gap in the trace)


@settings(max_examples=30, deadline=None)
@given(amplitude=st.floats(5e3, 100e3), mean=st.floats(-30e3, 30e3), freq=st.floats(0.5, 5.0))
def test_the_amplitude_meter_reads_a_sines_amplitude_and_mean(amplitude, mean, freq):
    meter = Meter("f_feedback")
    k = np.arange(int(4 / freq / 1e-3))
    for i, x in zip(k, mean + amplitude * np.sin(2 * np.pi * freq * k * 1e-3)):
        meter.add(float(x), int(i), i * 1e-3)
    view = meter.view()
    tolerance = amplitude * (1 - math.cos(math.pi * freq * 1e-3)) + 1e-6
    assert abs(view["amplitude"] - amplitude) <= tolerance and abs(view["mean"] - mean) <= tolerance
    assert view["max"] == pytest.approx(mean + amplitude, abs=tolerance) and view["cycles"] >= 2
    meter.reset()
    assert math.isnan(meter.view()["current"]) and meter.view()["amplitude"] is None


def test_the_scope_and_meter_take_samples_from_the_recorders_rows():
    s = station()
    s.take_row("status", (0.0, 0, 20e3, 100.0, int(BenchState.ACTIVE), 0, 0))
    for k in range(5):  # each sample with the reference its command carried
        s.take_row("samples", sample_row(k, 1000.0 * k, p_a=1e5 * k, f_ref=1500.0 * k, f_error=500.0 * k))
    (b,) = s.scope.take()
    assert (b["min"]["f_feedback"], b["max"]["f_feedback"]) == (0.0, 4000.0)
    assert b["max"]["p_a"] == 4e5
    assert (b["min"]["f_ref"], b["max"]["f_ref"], b["max"]["f_error"]) == (0.0, 6000.0, 2000.0)  # not the status's
    assert s.view()["meter"]["current"] == 4000.0 and s.view()["state"] == "active"


def test_lost_samples_break_the_trace_and_are_counted():
    """A console that fell behind gets no frames for a while (the local bus drops them for a
    receiver that does not keep up): the scope shows the gap, not a line across it."""
    s = station()
    for k in (*range(0, 5), *range(9, 12), 12, 20):  # 4 lost after 4, 7 after 12
        s.take_row("samples", sample_row(k, 1000.0 * k))
    buckets = s.scope.take()
    assert [(round(b["t0"] * 1e3), round(b["t1"] * 1e3), b["gap_before"]) for b in buckets] == [
        (0, 4, False), (9, 12, True), (20, 20, True)]  # ms
    assert [(b["first"]["f_feedback"], b["second"]["f_feedback"]) for b in buckets] == [
        (0.0, 4000.0), (9000.0, 12000.0), (20000.0, 20000.0)]
    assert s.view()["samples_lost"] == 4 + 7 and s.samples == 10
    s.take_row("samples", sample_row(21, 0.0))
    assert [b["gap_before"] for b in s.scope.take()] == [False]  # the next update: no gap


def test_samples_without_a_reference_of_their_own_show_the_last_status_reference():
    s = station()
    s.take_row("status", (0.0, 0, 20e3, 100.0, int(BenchState.ACTIVE), 0, 0))
    for k in range(3):  # unanswered samples, or a rig's valve frame: f_ref NaN in the recorder's row
        s.take_row("samples", sample_row(k, 1000.0 * k, f_ref=math.nan, f_error=math.nan))
    (b,) = s.scope.take()
    assert (b["min"]["f_ref"], b["max"]["f_ref"], b["max"]["f_error"]) == (20e3, 20e3, 100.0)


@pytest.mark.parametrize("args, says", [
    (["--fault", "specimen_break@1"], "--fault needs --sim"),
    (["--mode", "realtime"], "--mode needs --sim"),
    (["--port", "70000"], "--port"),
    (["--sim", "--fault", "no_such_fault@1"], "no_such_fault"),
    (["--bus", "remote:10.0.0.1:54701"], "loopback"),
])
def test_the_console_refuses_bad_arguments_in_one_line_with_status_2(args, says):
    result = subprocess.run([sys.executable, "-m", "hil", "console", *args], cwd=ROOT, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and says in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_a_program_started_with_the_operators_parameters_sends_them_in_si_and_flags_them():
    s = Station(law="ff", programs={1: "seed sine"},
                parameters={1: {"amplitude": 30e3, "frequency": 1.0, "offset": 0.0}})
    s.request("enable")
    s.request("start", program_id=1)
    command, reference = s.frames()
    assert not command.program_parameters  # the file's own values
    s.request("start", program_id=1, parameters={"amplitude": 20.0, "frequency": 2.0})
    command, reference = s.frames()
    assert command.program_parameters and command.scenario_id == 1
    assert (reference.amplitude, reference.frequency, reference.offset) == (20e3, 2.0, 0.0)
    with pytest.raises(ConsoleRequestError, match="no parameter 'mean'"):
        s.request("start", program_id=1, parameters={"mean": 3.0})
