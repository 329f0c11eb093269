"""Bench I/O profiles (issue 10): a rig's own DBC, its units and its sampling, end to end.

The profiles: profiles/bench.toml (our bench DBC, described as a profile: it must read exactly
what the bench codec reads) and profiles/foreign_rig.toml (a CANopen-style rig: kPa, um, mA, one
transducer per frame with a status byte, no E2E, samples on the controller's SYNC, no velocity
transducer and no spool monitor).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchio.io_profile import ProfileError, load_profile
from dbc import BenchCodec, TransducerSample
from dbc.rig_codec import RigCodec
from dbc.vocabulary import FaultCode
from firmware_py.profile_frames import ProfileFrames
from hil.in_process import run_scenario
from hil.scenarios import get_scenario
from plant_sim.faults import FaultSchedule

ROOT = Path(__file__).resolve().parent.parent
FOREIGN = ROOT / "profiles" / "foreign_rig.toml"
BENCH = ROOT / "profiles" / "bench.toml"


@pytest.fixture(scope="module")
def foreign():
    return load_profile(FOREIGN)


# -- loading ---------------------------------------------------------------------------------

def test_the_foreign_profile_converts_its_units_to_si_once(foreign):
    rig = RigCodec(foreign)
    assert foreign.closed_by == "sync" and set(foreign.inputs) == {"p_a", "p_b", "p_s", "p_t", "x_p", "f_cell"}
    assert foreign.inputs["p_a"].to_si(25_000.0) == 25e6  # 25 000 kPa = 250 bar, exactly
    assert foreign.inputs["x_p"].to_si(75_000.0) == 0.075  # 75 000 um = 75 mm, exactly
    assert foreign.valve.to_si(10.0) == 1.0 and foreign.valve.from_si(-0.5) == -5.0  # 10 mA full scale
    lo, hi = rig.rails()["p_a"]
    assert lo < 0.0 < 350e5 < hi


def _write_profile(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(FOREIGN.read_text().replace('dbc = "../dbc/foreign_rig.dbc"',
                                                f'dbc = "{ROOT / "dbc" / "foreign_rig.dbc"}"') + text)
    return path


@pytest.mark.parametrize("edit, key, words", [
    (lambda s: s.replace('p_a = "PressureA_TPDO.PressureA"\n', ''), "inputs.p_a", "missing"),
    (lambda s: s.replace("PressureA_TPDO.PressureA\"", "PressureA_TPDO.Nope\""), "inputs.p_a", "no signal 'Nope'"),
    (lambda s: s.replace('x_p = "LVDT_TPDO.Position"', 'x_p = "LoadCell_TPDO.Force"'), "inputs.x_p",
     "not a unit of meter"),
    (lambda s: s.replace('full_scale = "10 mA"', 'full_scale = "10 bar"'), "valve.full_scale", "not a full scale"),
    (lambda s: s.replace('closed_by = "sync"', 'closed_by = "sometimes"'), "sample.closed_by", ""),
    (lambda s: s.replace('sync = "SYNC"', 'sync = "NoSuchFrame"'), "sample.sync", "no message"),
])
def test_a_broken_profile_names_the_key(tmp_path, edit, key, words):
    path = tmp_path / "rig.toml"
    path.write_text(edit(FOREIGN.read_text().replace('"../dbc/foreign_rig.dbc"',
                                                     f'"{ROOT / "dbc" / "foreign_rig.dbc"}"')))
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert info.value.key == key and words in str(info.value)


@pytest.mark.parametrize("frame_id, bench_id, key, bench_frame", [
    (389, 0x200, "inputs.x_p", "ControllerStatus"),  # LVDT_TPDO
    (784, 0x300, "valve.enable", "BenchCommand"),  # ServoAmp_Control
    (528, 0x180, "valve.command", "HydraulicCommand"),  # ServoAmp_RPDO
    (128, 0x301, "sample.sync", "BenchReference"),  # SYNC
])
def test_a_rig_frame_with_the_id_of_a_bench_pc_or_status_frame_is_refused_naming_the_key(
        tmp_path, frame_id, bench_id, key, bench_frame):
    """The rig's frames share the bus with the bench PC's and the firmware's statuses: an id in
    common would be taken for the other frame (the bench DBC's sensor frames and ValveCommand are
    the ones a profile replaces, and may share)."""
    dbc = (ROOT / "dbc" / "foreign_rig.dbc").read_text()
    assert f"BO_ {frame_id} " in dbc
    (tmp_path / "rig.dbc").write_text(dbc.replace(f"BO_ {frame_id} ", f"BO_ {bench_id} "))
    path = tmp_path / "rig.toml"
    path.write_text(FOREIGN.read_text().replace('"../dbc/foreign_rig.dbc"', f'"{tmp_path / "rig.dbc"}"'))
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert info.value.key == key and f"the bench DBC's {bench_frame}" in str(info.value)
    assert load_profile(BENCH).inputs  # the bench's own profile: its frames are the ones it replaces


@pytest.mark.parametrize("key, line", [
    ("status.f_cell", 'f_cell = "LoadCell_TPDO.LoadCell_Status"'),  # a status in a frame of its own
    ("valve.echo", 'enable = "ServoAmp_Control.OutputEnable"'),  # an echo frame
])
def test_a_status_or_echo_frame_of_its_own_with_a_bench_id_is_refused_too(tmp_path, key, line):
    dbc = (ROOT / "dbc" / "foreign_rig.dbc").read_text()
    dbc = dbc.replace("\nBO_ 784 ", '\nBO_ 512 Diagnostics: 2 LoadCellAmp\n SG_ Word : 0|8@1+ (1,0) [0|255] "" Master\n'
                      ' SG_ Echo : 8|8@1+ (1,0) [0|255] "" Master\n\nBO_ 784 ', 1)
    (tmp_path / "rig.dbc").write_text(dbc)
    text = FOREIGN.read_text().replace('"../dbc/foreign_rig.dbc"', f'"{tmp_path / "rig.dbc"}"')
    assert line in text
    text = (text.replace(line, 'f_cell = "Diagnostics.Word"') if key == "status.f_cell"
            else text.replace(line, line + '\necho = "Diagnostics.Echo"'))
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert info.value.key == key and "the bench DBC's ControllerStatus" in str(info.value)


def test_every_cli_refuses_a_broken_profile_with_status_2_naming_the_key(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(FOREIGN.read_text().replace('"../dbc/foreign_rig.dbc"', f'"{ROOT / "dbc" / "foreign_rig.dbc"}"')
                    .replace('full_scale = "10 mA"', 'full_scale = "ten"'))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for argv in (["firmware_py", "--bus", "local:never-opened", "--profile", str(path)],
                 ["plant_sim", "serve", "--bus", "local:never-opened", "--profile", str(path)],
                 ["hil", "sim", "pi-sine", "--profile", str(path)],
                 ["hil", "identify", "--profile", str(path), "--out", str(tmp_path / "identify")],
                 ["daq", "record", "--bus", "local:never-opened", "--out", str(tmp_path / "r.h5"), "--profile",
                  str(path)]):
        done = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, env=env, timeout=60,
                              cwd=ROOT)
        assert done.returncode == 2, (argv, done.stderr)
        assert "valve.full_scale" in done.stderr and "Traceback" not in done.stderr, argv


# -- the codecs --------------------------------------------------------------------------------

def test_the_bench_profile_reads_exactly_what_the_bench_codec_reads():
    """bench.toml describes dbc/bench.dbc: its frames, decoded through the profile, give the bench
    codec's readings bit for bit."""
    rig, codec = RigCodec(load_profile(BENCH)), BenchCodec()
    rng = np.random.default_rng(3)
    for k in range(200):
        sample = TransducerSample(sample_index=k, p_a=rng.uniform(0, 300e5), p_b=rng.uniform(0, 300e5),
                                  p_s=rng.uniform(0, 300e5), p_t=rng.uniform(0, 10e5), x_p=rng.uniform(-0.3, 0.3),
                                  v_p=rng.uniform(-1, 1), x_v=rng.uniform(-1, 1), f_cell=rng.uniform(-1e5, 1e5))
        frames = codec.encode_sensors(sample)
        expected = codec.quantise_sensors(sample)
        got = {}
        for msg in frames:
            got.update(rig.decode_inputs(msg, check_counter=False)[1])
        for name, value in got.items():
            assert value == getattr(expected, name), name


readings = st.fixed_dictionaries({
    "p_a": st.floats(-4e5, 390e5), "p_b": st.floats(-4e5, 390e5), "p_s": st.floats(-4e5, 390e5),
    "p_t": st.floats(-4e5, 390e5), "x_p": st.floats(-0.35, 0.35), "f_cell": st.floats(-2e5, 2e5),
    "v_p": st.just(0.0), "x_v": st.just(0.0)})


@given(readings)
@settings(max_examples=200, deadline=None)
def test_foreign_frames_round_trip_within_half_a_step_or_at_the_rail(foreign, values):
    """Within a transducer's DBC range a reading comes back within half a step (1 kPa, 1 um,
    1 N); beyond it, at the range's end (clipped, never wrapped)."""
    rig = RigCodec(foreign)

    class R:
        pass

    r = R()
    r.__dict__.update(values)
    got = {}
    for msg in rig.encode_inputs(r):
        got.update(rig.decode_inputs(msg)[1])
    ranges = {i.reading: (i.ref.to_si(i.lo), i.ref.to_si(i.hi)) for f in rig.inputs.values() for i in f.inputs}
    steps = {"p_a": 1e3, "p_b": 1e3, "p_s": 1e3, "p_t": 1e3, "x_p": 1e-6, "f_cell": 1.0}
    for name, step in steps.items():
        lo, hi = ranges[name]
        expected = min(max(values[name], lo), hi)
        assert abs(got[name] - expected) <= step / 2 * (1 + 1e-9), name


@given(st.floats(-1.0, 1.0), st.booleans())
@settings(max_examples=200, deadline=None)
def test_a_valve_command_reaches_the_amplifier_as_sent_and_is_zero_when_disabled(foreign, u_v, enable):
    rig = RigCodec(foreign)
    values = {}
    for msg in rig.encode_command(u_v, enable, with_enable=True):
        values.update(rig.decode_command(msg))
    assert values["enable"] is enable
    if enable:
        assert abs(values["u_v"] - u_v) <= 0.5e-3 / 10.0 + 1e-12  # 1 uA steps of a 10 mA full scale
    else:
        assert values["u_v"] == 0.0


# -- the firmware on the rig's frames ----------------------------------------------------------

def test_a_transducer_status_other_than_zero_makes_its_reading_invalid_and_trips_a_closed_loop(foreign):
    """The LVDT reports itself broken (status 1) while the loop is active: the reading is at its
    rail, the loop trips on the invalid reading and the valve command goes to 0 disabled."""
    scenario = get_scenario("pi-sine")
    run = run_scenario(scenario, duration_s=0.3, profile=foreign)
    assert run.first_out == FaultCode.NONE  # the clean run holds
    from hil.in_process import InProcessBench  # the same rig, driven frame by frame
    from hil.bus_run import bench_frames
    from hil.closed_loop import controller_config_for
    from benchio.bench_file import load_bench

    config = controller_config_for(scenario)
    command, reference = bench_frames(scenario, config)
    rig = InProcessBench(config, load_bench(scenario.bench_file), command=command, reference=reference,
                         profile=foreign)
    for _ in range(200):
        rig.step()
    assert rig.firmware.sup.machine.loop_closed
    codec = RigCodec(foreign)
    broken = [m for m in codec.encode_inputs(rig.bench.plant.sample()) if m.arbitration_id in codec.frames_of("x_p")]
    data = bytearray(broken[0].data)
    data[4] = 1  # LVDT_Status (byte 4)
    broken[0].data = data
    now = rig.k * rig.dt
    rig.firmware.sync(now)
    out = rig.firmware.on_message(broken[0], now)
    for msg in codec.encode_inputs(rig.bench.plant.sample()):
        if msg.arbitration_id not in codec.frames_of("x_p"):
            out += rig.firmware.on_message(msg, now)
    assert rig.firmware.sup.first_out != FaultCode.NONE
    valve = [codec.decode_command(m) for m in out if m.arbitration_id == codec.valve_id]
    assert valve and valve[-1]["u_v"] == 0.0


def test_the_foreign_rig_tracks_as_the_bench_does_in_process(foreign):
    """The same scenario on the foreign rig (its quantisation, v_p derived, x_v modelled) and on the
    bench DBC: no fault, and the tracking error within 1 % (PI) / 40 % (FF: derived velocity)."""
    for name, tolerance in (("pi-sine", 0.01), ("ff-sine", 0.40)):
        scenario = get_scenario(name)
        ours = run_scenario(scenario, duration_s=1.5)
        theirs = run_scenario(scenario, duration_s=1.5, profile=foreign)
        assert theirs.first_out == FaultCode.NONE, (name, theirs.log)
        assert theirs.firmware_stats["frame_errors"] == 0 and theirs.firmware_stats["incomplete_samples"] == 0
        e_ours = float(np.mean(np.abs(ours.trace.error[500:])))
        e_theirs = float(np.mean(np.abs(theirs.trace.error[500:])))
        assert math.isfinite(e_theirs) and abs(e_theirs - e_ours) <= tolerance * e_ours, (name, e_ours, e_theirs)
        assert np.all(np.isnan(theirs.received["x_v"]) == False)  # noqa: E712 - the model's x_v, never NaN


@pytest.mark.parametrize("fault, cause", [
    ("specimen_break@0.5", "specimen_break"),
    ("sensor_dropout@0.5:sensor=x_p", "sensor_timeout"),
    ("frame_loss@0.5:frame=SensorForce,until_s=0.55", "sensor_timeout"),
    ("supply_loss@0.5", "supply_window"),
])
def test_faults_on_the_foreign_rig_trip_to_a_closed_valve(foreign, fault, cause):
    run = run_scenario(get_scenario("ff-sine"), duration_s=0.8, faults=FaultSchedule.from_cli([fault]),
                       profile=foreign)
    assert run.first_out.name.lower() == cause, run.log
    k = run.trips[0].sample
    assert 500 <= k <= 520
    # the valve command is 0 from the period after the trip on (a timeout trips between samples)
    assert np.all(run.commanded[k + 2:] == 0.0) and not np.any(run.enabled[k + 2:])


# -- on the bus ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_a_lockstep_bus_run_on_the_foreign_rig_equals_the_in_process_run(foreign):
    """Firmware and plant as processes speaking the rig's DBC (SYNC master and transducers)."""
    from hil.bus_run import run_on_bus, run_problems

    scenario = get_scenario("comp1-sine")
    result = run_on_bus(scenario, bus=f"local:profile-{os.getpid()}", mode="lockstep", duration_s=0.4,
                        announce=lambda _: None, profile=str(FOREIGN))
    local = run_scenario(scenario, duration_s=0.4, profile=foreign)
    assert len(result.trace.t) == len(local.trace.t) == 400
    np.testing.assert_array_equal(result.trace.u_v, local.trace.u_v)
    for field in ("p_a", "p_b", "p_s", "x_p", "f_cell"):
        np.testing.assert_array_equal(getattr(result.trace, field), local.received[field], err_msg=field)
    m = result.metrics
    assert m["first_out"] == "none" and m["frame_errors"] == 0 and run_problems(m) == []
    assert result.plant_stats["sync_frames"] >= 400


@pytest.mark.slow
def test_the_bench_pcs_recorder_reads_the_foreign_rigs_own_frames_as_the_run_saw_them(foreign, tmp_path):
    """hil run --record --profile: daq record decodes the rig's samples and valve frames (its DBC,
    counted as the firmware counts SYNC samples) and the firmware's statuses (the bench DBC)."""
    from daq.hdf5_recording import read_recording
    from hil.bus_run import run_on_bus, run_problems

    out = tmp_path / "rig.h5"
    result = run_on_bus(get_scenario("comp1-sine"), bus=f"local:profile-rec-{os.getpid()}", mode="lockstep",
                        duration_s=0.4, announce=lambda _: None, profile=str(FOREIGN), record_path=out)
    assert run_problems(result.metrics) == []
    rec = read_recording(out)
    samples, trace = rec["samples"], result.trace
    n = len(trace.t)
    first = int(np.flatnonzero(samples["valve_enable"])[0])  # the trace starts at the loop's first sample
    assert n == 400 and np.array_equal(samples["k"], np.arange(first + n))
    for field in ("p_a", "p_b", "p_s", "x_p", "v_p", "f_cell"):  # v_p: derived from x_p as the firmware does
        np.testing.assert_array_equal(samples[field][first:], getattr(trace, field), err_msg=field)
    assert np.isnan(samples["x_v"]).all()  # the rig has no spool monitor
    np.testing.assert_array_equal(samples["u_v"][first:], trace.u_v)
    assert samples["answered"].all()
    assert [int(x) for x in rec["events"]["state"]][-1] == 8  # the firmware's last status (STOPPED)
    assert rec.metadata["rig_dbc"] == "foreign_rig.dbc" and rec.metadata["profile"] == FOREIGN.read_text()
