"""The bench PC's data acquisition (daq/): frames to rows, the HDF5 recording and its crash
safety, cycle counting by mean crossings, the log 1-2-5 pattern, rainflow counting, the CLI."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
import rainflow
from hypothesis import given, settings
from hypothesis import strategies as st

from daq.acquisition import Acquisition
from daq.channels import TABLES, column
from daq.cycle_counter import MeanCrossingCycleCounter, is_logged_cycle
from daq.hdf5_recording import RecordingError, RecordingWriter, read_recording
from daq.rainflow_count import rainflow_bins, reversals_of
from dbc import BenchCodec, ControllerStatus, TransducerSample, ValveCommand
from dbc.frames import READINGS
from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, load_controller_config

ROOT = Path(__file__).resolve().parent.parent
CONFIG = load_controller_config(DEFAULT_CONTROLLER_CONFIG)
KN = 1e3
DT = 1e-3


def sample(k: int, *, p_a=100e5, p_b=60e5, f_cell=12_345.0) -> TransducerSample:
    return TransducerSample(p_a=p_a, p_b=p_b, p_s=250e5, p_t=2e5, x_p=0.012, v_p=-0.03, x_v=0.25,
                            f_cell=f_cell, sample_index=k)


def status(state="active", *, f_ref=20e3, error=-150.0, fault_code=0, feedback="pressure") -> ControllerStatus:
    return ControllerStatus(state=state, law="ff", switch="spool", feedback=feedback, saturated=False, branch=1,
                            fault_code=fault_code, error=error, f_ref=f_ref)


def frames_of(codec: BenchCodec, k: int, t: float, **readings) -> list[can.Message]:
    msgs = list(codec.encode_sensors(sample(k, **readings)))
    for i, msg in enumerate(msgs):
        msg.timestamp = t + i * 1e-5
    return msgs


def stamped(msg: can.Message, t: float) -> can.Message:
    msg.timestamp = t
    return msg


def rows_of(acquisition: Acquisition, msgs) -> list[tuple[str, tuple]]:
    return [row for msg in msgs for row in acquisition.add(msg)]


S = {c.name: i for i, c in enumerate(TABLES["samples"])}


# --- frames to rows ------------------------------------------------------------------------------

def test_a_sample_and_the_command_answering_it_make_one_row_in_si():
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    msgs = frames_of(tx, 7, 1.0) + [stamped(tx.encode(ValveCommand(u_v=0.4, enable=True, sample_index=7)), 1.0003)]
    rows = rows_of(acq, msgs)
    assert [table for table, _ in rows] == ["samples"]
    row = rows[0][1]
    sent = sample(7)
    assert row[S["k"]] == 7 and row[S["t"]] == pytest.approx(1.00002)
    for name in READINGS:  # one DBC quantum at most (0.01 bar, 0.02 mm, 0.1 mm/s, 0.05 %, 0.5 N)
        assert row[S[name]] == pytest.approx(getattr(sent, name), abs=max(1e3, abs(getattr(sent, name))) * 1e-3)
    assert row[S["f_feedback"]] == pytest.approx(CONFIG.area_a * (row[S["p_a"]] - CONFIG.alpha * row[S["p_b"]]))
    assert row[S["u_v"]] == pytest.approx(0.4, abs=1e-4)
    assert (row[S["valve_enable"]], row[S["answered"]]) == (1, 1)
    assert (row[S["f_ref"]], row[S["f_error"]]) == (0.0, -row[S["f_feedback"]])  # no reference: 0


@pytest.mark.parametrize("enable", [True, False])
def test_every_sample_row_has_the_reference_its_command_was_computed_for_and_the_error_against_it(enable):
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    rows = []
    for k in range(1, 4):
        rows += rows_of(acq, frames_of(tx, k, k * DT) + [stamped(tx.encode(
            ValveCommand(u_v=0.1, enable=enable, sample_index=k, f_ref=1000.0 * k)), k * DT + 3e-4)])
    assert [row[S["f_ref"]] for _, row in rows] == [1000.0, 2000.0, 3000.0]  # 5 N steps: exact
    for _, row in rows:
        expected = row[S["f_ref"]] - row[S["f_feedback"]] if enable else 0.0  # 0 with the valve off, as the status
        assert row[S["f_error"]] == pytest.approx(expected) and math.isfinite(row[S["f_error"]])


def test_an_unanswered_sample_is_recorded_when_the_next_one_completes_and_a_late_answer_is_dropped():
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    assert rows_of(acq, frames_of(tx, 1, 0.001)) == []
    rows = rows_of(acq, frames_of(tx, 2, 0.002))
    assert len(rows) == 1 and rows[0][1][S["k"]] == 1
    assert math.isnan(rows[0][1][S["u_v"]]) and rows[0][1][S["answered"]] == 0
    assert math.isnan(rows[0][1][S["f_ref"]]) and math.isnan(rows[0][1][S["f_error"]])
    assert rows_of(acq, [stamped(tx.encode(ValveCommand(u_v=0.1, sample_index=1)), 0.0025)]) == []
    assert acq.unanswered == 1


def test_a_sample_published_again_before_its_answer_is_recorded_once_with_the_later_readings():
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    rows = rows_of(acq, frames_of(tx, 3, 0.003, p_a=90e5) + frames_of(tx, 3, 0.004, p_a=95e5)
                   + [stamped(tx.encode(ValveCommand(u_v=0.0, sample_index=3)), 0.0045)])
    assert len(rows) == 1 and rows[0][1][S["p_a"]] == pytest.approx(95e5, abs=1e3)
    assert rows[0][1][S["t"]] == pytest.approx(0.004, abs=1e-4)
    assert acq.repeats == 1


def test_a_frame_that_fails_its_crc_is_counted_and_not_recorded():
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    msgs = frames_of(tx, 4, 0.004)
    bad = msgs[1]
    bad.data = bytearray(bad.data)
    bad.data[3] ^= 0x10
    rows = rows_of(acq, msgs + [tx.encode(ValveCommand(u_v=0.2, sample_index=4))])
    assert rows == [] and acq.frame_errors >= 1


def test_the_feedback_force_follows_the_active_feedback_the_status_reports():
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    rows = rows_of(acq, [stamped(tx.encode(status(feedback="cell")), 0.0)] + frames_of(tx, 1, 0.001, f_cell=-7000.0)
                   + [tx.encode(ValveCommand(u_v=0.0, sample_index=1))])
    assert rows[-1][1][S["f_feedback"]] == pytest.approx(-7000.0, abs=1.0)


def test_status_frames_make_status_rows_and_an_event_only_when_the_state_or_fault_changes():
    tx = BenchCodec()
    acq = Acquisition(CONFIG)
    msgs = [stamped(tx.encode(status("active")), 0.01), stamped(tx.encode(status("active", f_ref=21e3)), 0.02),
            stamped(tx.encode(status("fault_disabled", fault_code=32)), 0.03)]
    rows = rows_of(acq, msgs)
    assert [t for t, _ in rows] == ["status", "events", "status", "status", "events"]
    assert rows[2][1][column("status", "f_ref")] == pytest.approx(21e3, abs=5.0)
    assert rows[4][1][column("events", "fault_code")] == 32


# --- the HDF5 recording ----------------------------------------------------------------------------

def test_rows_come_back_from_the_file_with_their_units_and_metadata(tmp_path):
    path = tmp_path / "r.h5"
    rows = [(k, k * DT, *range(8), 10.0 * k, 20.0 * k, 10.0 * k, 0.5, 1, 1) for k in range(2500)]
    with RecordingWriter(path, {"program": "id = 3", "configuration": "{}"}, block_rows=1000) as writer:
        for row in rows:
            writer.append("samples", row)
    rec = read_recording(path)
    assert rec.metadata["program"] == "id = 3"
    assert np.array_equal(rec["samples"]["k"], np.arange(2500))
    assert np.allclose(rec["samples"]["f_feedback"], 10.0 * np.arange(2500))
    assert np.allclose(rec["samples"]["f_ref"], 20.0 * np.arange(2500))
    assert rec.units["samples"]["f_ref"] == "newton" and rec.units["samples"]["f_error"] == "newton"
    assert rec.units["samples"]["p_a"] == "pascal" and rec.units["samples"]["x_p"] == "meter"
    assert len(rec["cycles"]["cycle"]) == 0


def test_a_reader_sees_every_flushed_row_while_the_file_is_being_written(tmp_path):
    path = tmp_path / "r.h5"
    writer = RecordingWriter(path, {}, block_rows=100)
    for k in range(250):
        writer.append("samples", (k, k * DT, *range(8), 0.0, 0.0, 0.0, 0.0, 1, 1))
    assert len(read_recording(path)["samples"]["k"]) == 200  # two whole blocks are on disk
    writer.flush()
    assert len(read_recording(path)["samples"]["k"]) == 250
    writer.close()


def test_a_row_of_the_wrong_width_is_refused_and_the_file_keeps_its_columns_in_line(tmp_path):
    path = tmp_path / "r.h5"
    with RecordingWriter(path, {}, block_rows=10) as writer:
        writer.append("samples", (0, 0.0, *range(8), 0.0, 0.0, 0.0, 0.0, 1, 1))
        with pytest.raises(ValueError, match="table 'samples' has 14 values, not the table's 16: k, t, p_a"):
            writer.append("samples", (1, DT, *range(8), 0.0, 0.0, 1, 1))
    rec = read_recording(path)
    assert {name: len(values) for name, values in rec["samples"].items()} == {c.name: 1 for c in TABLES["samples"]}


def test_a_file_that_is_not_a_recording_is_refused_by_name(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(RecordingError, match="junk.h5"):
        read_recording(junk)


def test_a_recorder_killed_by_sigkill_mid_test_leaves_a_readable_file_with_what_it_flushed(tmp_path):
    """The recorder as a process on a local bus; frames from this test; kill -9 while they still
    come; the file reads, and holds an unbroken prefix of the samples with their values."""
    channel = f"local:daq-crash-{os.getpid()}"
    out = tmp_path / "crash.h5"
    recorder = subprocess.Popen([sys.executable, "-m", "daq", "record", "--bus", channel, "--out", str(out),
                                 "--flush-every", "0.05"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    tx = BenchCodec()
    bus = can.Bus(interface="local", channel=channel.split(":", 1)[1])
    killed_at = 2000
    try:
        assert "recording" in recorder.stderr.readline()  # its bus is open
        for k in range(3000):
            if k == killed_at:
                recorder.send_signal(signal.SIGKILL)
            for msg in frames_of(tx, k, 0.0, p_a=(50 + 0.01 * k) * 1e5):
                bus.send(msg)
            bus.send(tx.encode(ValveCommand(u_v=k / 4000.0, sample_index=k)))
            time.sleep(0.0005)
        recorder.wait(timeout=10)
    finally:
        bus.shutdown()
        if recorder.poll() is None:
            recorder.kill()
    assert recorder.returncode == -signal.SIGKILL
    samples = read_recording(out)["samples"]
    m = len(samples["k"])
    assert 500 <= m <= killed_at, m  # flushed every 50 ms while 2000 samples took over a second
    assert np.array_equal(samples["k"], np.arange(m))
    assert np.allclose(samples["p_a"], (50 + 0.01 * np.arange(m)) * 1e5, atol=1e3)
    assert np.allclose(samples["u_v"], np.arange(m) / 4000.0, atol=1e-4)


# --- cycle counting --------------------------------------------------------------------------------

def _sine(mean, amplitude, freq, periods, phase=0.0, noise=0.0, seed=0):
    k = np.arange(int(round(periods / freq / DT)))
    x = mean + amplitude * np.sin(2 * np.pi * freq * k * DT + phase)
    if noise:
        x = x + np.random.default_rng(seed).uniform(-noise, noise, size=x.size)
    return k, x


def _count(counter, k, x):
    return [c for c in (counter.add(float(f), int(i), i * DT) for i, f in zip(k, x)) if c is not None]


@settings(max_examples=60, deadline=None)
@given(mean=st.floats(-50e3, 50e3), amplitude=st.floats(1e3, 100e3), freq=st.floats(0.5, 10.0),
       periods=st.integers(2, 8), noise_fraction=st.floats(0.0, 0.005))
def test_a_sine_from_its_mean_counts_one_cycle_per_period_with_its_peak_and_valley(mean, amplitude, freq, periods,
                                                                                   noise_fraction):
    k, x = _sine(mean, amplitude, freq, periods, noise=noise_fraction * amplitude)
    counter = MeanCrossingCycleCounter(mean=mean, hysteresis=0.02 * amplitude)
    cycles = _count(counter, k, x)
    # The last period's closing crossing lies at (or just past) the record's end.
    assert periods - 1 <= len(cycles) <= periods
    assert [c.cycle for c in cycles] == list(range(1, len(cycles) + 1))
    sampling = amplitude * (1.0 - math.cos(math.pi * freq * DT)) + 2 * noise_fraction * amplitude + 1e-6
    for c in cycles:
        assert abs(c.peak - (mean + amplitude)) <= sampling
        assert abs(c.valley - (mean - amplitude)) <= sampling
        assert abs(c.amplitude - amplitude) <= sampling


@settings(max_examples=40, deadline=None)
@given(mean=st.floats(-50e3, 50e3), amplitude=st.floats(2e3, 100e3), freq=st.floats(0.5, 10.0),
       periods=st.integers(3, 8), phase=st.floats(0.0, 2 * math.pi))
def test_a_found_mean_counts_every_whole_period_but_the_first(mean, amplitude, freq, periods, phase):
    k, x = _sine(mean, amplitude, freq, periods, phase=phase)
    cycles = _count(MeanCrossingCycleCounter(min_range=1e3), k, x)
    assert periods - 2 <= len(cycles) <= periods - 1
    for c in cycles:
        assert abs(c.mean - mean) <= amplitude * (1.0 - math.cos(math.pi * freq * DT)) + 1e-6


def test_noise_at_the_mean_inside_the_band_counts_no_cycle():
    counter = MeanCrossingCycleCounter(mean=0.0, hysteresis=500.0)
    x = np.random.default_rng(3).uniform(-499.0, 499.0, size=20_000)
    assert _count(counter, np.arange(x.size), x) == []


def test_a_given_mean_needs_a_positive_band():
    with pytest.raises(ValueError, match="hysteresis"):
        MeanCrossingCycleCounter(mean=0.0)


@given(st.integers(-10, 10**9))
def test_the_log_1_2_5_pattern_keeps_1_2_or_5_times_a_power_of_ten(n):
    digits = str(n)
    assert is_logged_cycle(n) == (n > 0 and digits[0] in "125" and set(digits[1:]) <= {"0"})


def test_a_test_of_a_million_cycles_keeps_19_records():
    assert sum(is_logged_cycle(n) for n in range(1, 10**6 + 1)) == 19


# --- rainflow -------------------------------------------------------------------------------------

def test_rainflow_counts_the_astm_e1049_example():
    """ASTM E1049-85 (2017), fig. 6 and table X: the series -2 1 -3 5 -1 3 -4 4 -2."""
    series = np.array([-2, 1, -3, 5, -1, 3, -4, 4, -2], dtype=float) * KN
    bins = rainflow_bins(series, bin_size=1 * KN)
    assert {round(b.low / KN): b.count for b in bins} == {3: 0.5, 4: 1.5, 6: 0.5, 8: 1.0, 9: 0.5}


@given(st.lists(st.integers(-20, 20), min_size=0, max_size=60), st.lists(st.integers(0, 60), max_size=6))
def test_reversals_found_chunk_by_chunk_are_those_of_the_whole_series(values, cuts):
    x = np.array(values, dtype=float)
    chunks = np.split(x, sorted(min(c, len(x)) for c in cuts))
    whole = [p for _, p in rainflow.reversals(x)] if len(x) else []
    assert list(reversals_of(chunks)) == whole


# --- the command line ------------------------------------------------------------------------------

def _daq(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "daq", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, says", [
    (["--cycle-mean-kn", "5"], "--cycle-mean-kn and --cycle-hysteresis-kn go together"),
    (["--cycle-mean-kn", "5", "--cycle-hysteresis-kn", "0"], "hysteresis"),
    (["--bus", "auto"], "concrete bus"),
    (["--flush-every", "0"], "--flush-every"),
])
def test_record_refuses_bad_arguments_by_name_with_status_2(tmp_path, args, says):
    base = {"--bus": f"local:daq-args-{os.getpid()}", "--out": str(tmp_path / "x.h5")}
    argv = ["record"]
    for key, value in base.items():
        if key not in args:
            argv += [key, value]
    result = _daq(*argv, *args)
    assert result.returncode == 2, result.stderr
    assert says in result.stderr and "Traceback" not in result.stderr


def test_record_refuses_a_broken_configuration_naming_the_key(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text(DEFAULT_CONTROLLER_CONFIG.read_text().replace("[loop]", "[loop]\nrate_hz = -1", 1))
    result = _daq("record", "--bus", "local:x", "--out", str(tmp_path / "x.h5"), "--config", str(bad))
    assert result.returncode == 2 and "controller config" in result.stderr and "Traceback" not in result.stderr


def test_show_and_rainflow_refuse_a_file_that_is_not_a_recording(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_text("x")
    for command in ("show", "rainflow"):
        result = _daq(command, str(junk))
        assert result.returncode == 2 and "junk.h5" in result.stderr and "Traceback" not in result.stderr


def test_a_gap_in_the_samples_abandons_the_open_cycle_instead_of_counting_a_wrong_one():
    k, x = _sine(0.0, 30e3, 1.0, 6)
    keep = (k < 2300) | (k >= 2600)  # 300 samples lost, the valley of period 3 among them
    counter = MeanCrossingCycleCounter(mean=0.0, hysteresis=600.0)
    cycles = _count(counter, k[keep], x[keep])
    assert counter.abandoned == 1
    assert len(cycles) == 4  # 6 periods: the last one's closing crossing is past the end, one abandoned
    assert all(abs(c.amplitude - 30e3) < 1.0 for c in cycles)


def test_on_a_rig_with_its_own_dbc_a_sync_sample_and_its_valve_frame_make_one_row_and_a_broken_frame_none():
    """Acquisition with a RigSampleReader (the foreign rig: SYNC, um, kPa, mA, no spool monitor):
    the readings in SI, v_p derived from x_p, x_v NaN, the answering command's u_v and enable;
    a transducer frame of the wrong length is counted, never recorded; the statuses stay the bench's."""
    from benchio.io_profile import load_profile
    from daq.rig_samples import RigSampleReader
    from dbc.rig_codec import RigCodec

    profile = load_profile(ROOT / "profiles" / "foreign_rig.toml")
    rig = RigCodec(profile)
    acquisition = Acquisition(CONFIG, rig=RigSampleReader(profile, dt=DT, lockstep=False))
    bench = BenchCodec()

    def period(k: int, x_p: float, u_v: float) -> list[can.Message]:
        readings = sample(k)
        readings = TransducerSample(**{**{f: getattr(readings, f) for f in READINGS}, "x_p": x_p, "sample_index": k})
        t = k * DT
        msgs = [stamped(rig.sync(), t)] + [stamped(m, t + 1e-4) for m in rig.encode_inputs(readings)]
        return msgs + [stamped(m, t + 3e-4) for m in rig.encode_command(u_v, True)]

    rows = rows_of(acquisition, period(0, 0.012, 0.25) + period(1, 0.0121, -0.5))
    samples = [row for table, row in rows if table == "samples"]
    assert [r[column("samples", "k")] for r in samples] == [0, 1]
    first, second = samples
    assert first[column("samples", "p_a")] == pytest.approx(100e5, abs=1e3)  # kPa on the wire
    assert second[column("samples", "x_p")] == pytest.approx(0.0121, abs=1e-6)  # um on the wire
    assert math.isnan(second[column("samples", "x_v")])
    assert first[column("samples", "v_p")] == 0.0 and second[column("samples", "v_p")] > 0.0  # x_p rose
    assert second[column("samples", "u_v")] == pytest.approx(-0.5, abs=1e-3)
    assert second[column("samples", "valve_enable")] == 1 and second[column("samples", "answered")] == 1
    assert math.isnan(second[column("samples", "f_ref")]) and math.isnan(second[column("samples", "f_error")])
    assert second[column("samples", "t")] == pytest.approx(DT + 1e-4)  # the completing frame's bus time
    broken = period(2, 0.0122, 0.1)
    broken[1] = stamped(can.Message(arbitration_id=broken[1].arbitration_id, data=bytes(broken[1].data)[:-1],
                                    is_extended_id=False), broken[1].timestamp)
    assert [table for table, _ in rows_of(acquisition, broken)] == []  # the sample never completed
    assert acquisition.frame_errors == 1
    table, row = acquisition.add(stamped(bench.encode_controller_status(status(f_ref=7e3)), 0.0025))[0]
    assert table == "status" and row[column("status", "f_ref")] == pytest.approx(7e3)
