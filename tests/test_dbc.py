"""The bench DBC and its codec: an independent parser agrees, values round-trip, strict encoding,
the in-process quantisation equals the bus, the bus load, and cantools' own decoder reads it."""

import dataclasses
import json
import math
import subprocess
import sys

import canmatrix.formats
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dbc import (
    DBC_PATH,
    BenchCodec,
    BenchCommand,
    BenchReference,
    ControllerStatus,
    EncodeError,
    SampleAssembler,
    SampleMismatchError,
    SensorForce,
    SensorHydraulic,
    SensorMotion,
    TransducerSample,
    ValveCommand,
    load_database,
)
from dbc.frames import AmplitudeControl, HydraulicCommand, LawAdaptation, LoopTiming, ProgramStatus, SupervisorStatus
from dbc.vocabulary import BenchState, ProgramState, RefusalReason, Request, TripAction, name_of
from hil import __main__ as hil_main
from hil.busload import bus_load, frame_bits_worst_case

CODEC = BenchCodec()  # quantise/saturate only: these touch no counter state

# SI range and bus resolution of every physical field (the DBC's scaling, restated in SI).
PRESSURE = (-5e5, 400e5, 1e3)  # Pa: -5..400 bar (-5 bar: the under-range rail), 0.01 bar
RANGES = {
    "p_a": PRESSURE, "p_b": PRESSURE, "p_s": (-5e5, 400e5, 1e4), "p_t": PRESSURE,  # p_S in 0.1 bar
    "x_p": (-0.36, 0.36, 2e-5),  # m: +-360 mm, 0.02 mm
    "v_p": (-3.0, 3.0, 1e-4),  # m/s: 0.1 mm/s
    "x_v": (-1.02, 1.02, 5e-4),  # normalised: 0.05 %
    "f_cell": (-150e3, 150e3, 0.5),  # N: 0.0005 kN
    "u_v": (-1.0, 1.0, 1.0 / 32767),  # normalised: 16-bit DAC, +-32767 = +-10 V
    "error": (-300e3, 300e3, 10.0),  # N
    "f_ref": (-150e3, 150e3, 5.0),  # N
    "amplitude": (0.0, 150e3, 5.0),  # N
    "frequency": (0.0, 65.535, 1e-3),  # Hz
    "offset": (-150e3, 150e3, 5.0),  # N
    "cycles": (0.0, 6553.5, 0.1),
    "ramp_time": (0.0, 25.5, 0.1),  # s
    "kv_ratio": (0.0, 6.5535, 1e-4),  # k_v / k_vC
    "amplitude_gain": (0.0, 6.5535, 1e-4),  # amplitude control's factor
    "mean_correction": (-150e3, 150e3, 5.0),  # N
    "phase_lead": (-math.pi, math.pi, math.radians(0.01)),  # rad: +-180 deg, 0.01 deg
}


def si(name):
    lo, hi, _ = RANGES[name]
    return st.floats(min_value=lo, max_value=hi, allow_nan=False)


index16 = st.integers(min_value=0, max_value=200_000)
LAWS = st.sampled_from(["pi", "comp1", "comp2", "ff"])
SWITCHES = st.sampled_from(["spool", "valve", "reference"])
FEEDBACKS = st.sampled_from(["pressure", "cell"])
POWER = st.sampled_from(["off", "low", "high"])

samples = st.builds(TransducerSample, sample_index=index16, p_a=si("p_a"), p_b=si("p_b"),
                    p_s=si("p_s"), p_t=si("p_t"), x_p=si("x_p"), v_p=si("v_p"), x_v=si("x_v"),
                    f_cell=si("f_cell"))
FRAME_VALUES = st.one_of(
    st.builds(ValveCommand, u_v=si("u_v"), enable=st.booleans(), sample_index=index16),
    st.builds(SensorHydraulic, sample_index_low=index16, p_a=si("p_a"), p_b=si("p_b"),
              p_s=si("p_s")),
    st.builds(SensorMotion, sample_index_low=index16, x_p=si("x_p"), v_p=si("v_p"),
              x_v=si("x_v")),
    st.builds(SensorForce, sample_index=index16, f_cell=si("f_cell"), p_t=si("p_t")),
    st.builds(ControllerStatus, state=st.sampled_from([name_of(s) for s in BenchState]),
              law=LAWS, switch=SWITCHES, feedback=FEEDBACKS, saturated=st.booleans(),
              branch=st.sampled_from([-1, 0, 1]), fault_code=st.integers(0, 255),
              error=si("error"), f_ref=si("f_ref")),
    st.builds(BenchCommand, enable=st.booleans(), law=LAWS, switch=SWITCHES, feedback=FEEDBACKS,
              reference_mode=st.sampled_from(["hold", "sine", "step", "ramp", "scenario"]),
              reset_fault=st.booleans(), hold=st.booleans(), hydraulic_request=POWER,
              scenario_id=st.integers(0, 255), cycles=si("cycles"), ramp_time=si("ramp_time"),
              stop_program=st.booleans()),
    st.builds(ProgramStatus, state=st.sampled_from([name_of(s) for s in ProgramState]),
              program_id=st.integers(0, 255), cycles=st.integers(0, 2**24 - 1), time_left_s=st.integers(0, 65535)),
    st.builds(SupervisorStatus, hydraulic_state=POWER, refusal_reason=st.sampled_from([name_of(r) for r in RefusalReason]),
              refused_request=st.sampled_from([name_of(r) for r in Request]), soft_limit_active=st.booleans(),
              trip_action=st.sampled_from([name_of(a) for a in TripAction]),
              active_detectors=st.integers(0, 2**32 - 1), invalid_sensors=st.integers(0, 255)),
    st.builds(LoopTiming, median_us=st.integers(0, 4095), p99_us=st.integers(0, 4095), max_us=st.integers(0, 4095),
              deadline_misses=st.integers(0, 65535)),
    st.builds(HydraulicCommand, level=POWER, sample_index=st.integers(0, 65535)),
    st.builds(LawAdaptation, kv_ratio=si("kv_ratio"), kv_adapting=st.booleans()),
    st.builds(AmplitudeControl, mode=st.sampled_from(["peak_valley", "amplitude_phase"]),
              amplitude_gain=si("amplitude_gain"), mean_correction=si("mean_correction"), phase_lead=si("phase_lead")),
    st.builds(BenchReference, amplitude=si("amplitude"), frequency=si("frequency"),
              offset=si("offset")),
)


# -- the database, read by two parsers ------------------------------------------------------------
def test_canmatrix_reads_the_same_messages_and_signals_as_cantools():
    db = load_database()
    cm = canmatrix.formats.loadp_flat(str(DBC_PATH))
    cm_frames = {f.arbitration_id.id: f for f in cm.frames}
    assert sorted(cm_frames) == sorted(m.frame_id for m in db.messages)
    for m in db.messages:
        f = cm_frames[m.frame_id]
        assert (f.name, f.size, f.arbitration_id.extended, f.is_fd) == (m.name, m.length,
                                                                         False, False)
        assert int(f.cycle_time) == m.cycle_time
        for attribute in ("E2EProfile", "E2EDataID"):
            assert str(f.attributes[attribute]) == str(m.dbc.attributes[attribute].value)
        cm_signals = {s.name: s for s in f.signals}
        assert sorted(cm_signals) == sorted(s.name for s in m.signals)
        for s in m.signals:
            c = cm_signals[s.name]
            assert (c.start_bit, c.size, c.is_little_endian, c.is_signed) == (
                s.start, s.length, s.byte_order == "little_endian", s.is_signed), s.name
            assert float(c.factor) == s.scale and float(c.offset) == s.offset, s.name
            assert float(c.min) == s.minimum and float(c.max) == s.maximum, s.name
            assert (c.unit or None) == (s.unit or None), s.name
            choices = {k: str(v) for k, v in (s.choices or {}).items()}
            assert dict(c.values) == choices, s.name


def test_database_is_classic_can_at_1_mbit_with_loop_frames_at_1_ms():
    db = load_database()
    assert db.buses[0].baudrate == 1_000_000
    assert all(not m.is_fd and not m.is_extended_frame and m.length <= 8 for m in db.messages)
    cycles = {m.name: m.cycle_time for m in db.messages}
    assert cycles == {"ValveCommand": 1, "SensorHydraulic": 1, "SensorMotion": 1,
                      "SensorForce": 1, "HydraulicCommand": 100, "ControllerStatus": 10,
                      "SupervisorStatus": 10, "LoopTiming": 100, "ProgramStatus": 100, "BenchCommand": 100,
                      "BenchReference": 100, "LawAdaptation": 100, "AmplitudeControl": 100}
    data_ids = [m.dbc.attributes["E2EDataID"].value for m in db.messages]
    assert len(set(data_ids)) == len(data_ids)


# -- golden frames (bytes checked by hand against the DBC layout) ---------------------------------
def test_golden_valve_command():
    msg = BenchCodec().encode(ValveCommand(u_v=0.25, enable=True, sample_index=70_000))
    # CRC 0x54 | counter 0, enable bit 12 | index 70000 mod 2^16 = 0x1170 | 2.5 V = 8192 = 0x2000
    assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data)) == (
        0x100, False, bytes.fromhex("541070110020"))


def test_golden_sensor_frames():
    sample = TransducerSample(sample_index=5, p_a=100e5, p_b=80.123456e5, p_s=250e5, p_t=1e5,
                              x_p=-0.075, v_p=0.1234567, x_v=0.5, f_cell=30_000.12)
    frames = BenchCodec().encode_sensors(sample)
    assert [(m.arbitration_id, bytes(m.data).hex()) for m in frames] == [
        # index 5 in bits 12-19; (100 + 5) / 0.01 = 10500 and 8512 in bits 20-35 and 36-51,
        # (250 + 5) / 0.1 = 2550 in bits 52-63 (offset -5 bar: the under-range rail)
        (0x110, "fd5040900214629f"),
        # index 5; -3750 x 0.02 mm in 20-35, 1235 x 0.1 mm/s in 36-51, 1000 x 0.05 % in 52-63
        (0x111, "1550a0153f4d803e"),
        # 60000 x 0.0005 kN in bits 12-31, index 5 in 32-47, (1 + 5) / 0.01 = 600 in 48-63
        (0x112, "5900a60e05005802"),
    ]


def test_sensor_frames_decode_to_the_sample_in_si():
    codec = BenchCodec()
    sample = TransducerSample(sample_index=5, p_a=100e5, p_b=80.123456e5, p_s=250e5, p_t=1e5,
                              x_p=-0.075, v_p=0.1234567, x_v=0.5, f_cell=30_000.12)
    assembler = SampleAssembler()
    got = [assembler.add(codec.decode(m)) for m in codec.encode_sensors(sample)]
    assert got[:2] == [None, None]
    assert got[2] == TransducerSample(sample_index=5, p_a=100e5, p_b=80.12e5, p_s=250e5,
                                      p_t=1e5, x_p=-0.075, v_p=0.1235, x_v=0.5, f_cell=30_000.0)


# -- round trips ----------------------------------------------------------------------------------
@given(FRAME_VALUES)
def test_decode_of_encode_is_the_quantised_value_within_half_a_step(value):
    codec = BenchCodec()
    decoded = codec.decode(codec.encode(value))
    quantised = codec.quantise(value)
    assert decoded == quantised
    assert codec.quantise(quantised) == quantised  # idempotent: quantised values are on the grid
    for field in dataclasses.fields(value):
        sent, got = getattr(value, field.name), getattr(decoded, field.name)
        if field.name in RANGES:
            step = RANGES[field.name][2]
            assert abs(got - sent) <= step / 2 * (1 + 1e-9) + 1e-12 * abs(sent), field.name
        elif field.name.startswith("sample_index"):
            modulo = 256 if field.name.endswith("low") else 1 << 16
            assert got == sent % modulo
        else:
            assert got == sent, field.name


def test_full_scale_valve_commands_are_exact():
    assert [CODEC.quantise_u_v(u) for u in (-1.0, 0.0, 1.0)] == [-1.0, 0.0, 1.0]


@dataclasses.dataclass(frozen=True, slots=True)
class _PlantLike:
    t: float
    p_a: float
    p_b: float
    p_s: float
    p_t: float
    x_p: float
    v_p: float
    x_v: float
    f_cell: float


def _wide(name):
    lo, hi, _ = RANGES[name]
    return st.floats(min_value=lo - (hi - lo), max_value=hi + (hi - lo), allow_nan=False)


@given(st.builds(_PlantLike, t=st.floats(0, 10), p_a=_wide("p_a"), p_b=_wide("p_b"),
                 p_s=_wide("p_s"), p_t=_wide("p_t"), x_p=_wide("x_p"), v_p=_wide("v_p"),
                 x_v=_wide("x_v"), f_cell=_wide("f_cell")), index16)
def test_in_process_quantisation_is_bit_identical_to_the_bus(plant, k):
    """quantise_sensors(saturate=True) == what the firmware decodes from the saturated frames."""
    codec = BenchCodec()
    expected = codec.quantise_sensors(plant, saturate=True)
    readings = TransducerSample(sample_index=k, **{n: getattr(plant, n) for n in
                                                   ("p_a", "p_b", "p_s", "p_t", "x_p", "v_p",
                                                    "x_v", "f_cell")})
    assembler = SampleAssembler()
    received = [assembler.add(codec.decode(m)) for m in codec.encode_sensors(readings,
                                                                            saturate=True)][-1]
    assert type(expected) is _PlantLike and expected.t == plant.t
    for name in ("p_a", "p_b", "p_s", "p_t", "x_p", "v_p", "x_v", "f_cell"):
        assert getattr(expected, name) == getattr(received, name), name
        lo, hi, _ = RANGES[name]
        assert lo <= getattr(received, name) <= hi
    assert received.sample_index == k % (1 << 16)


def test_saturation_clips_to_the_transducer_ranges():
    sample = TransducerSample(sample_index=0, p_a=-7e5, p_b=450e5, p_s=250e5, p_t=1e5, x_p=0.4,
                              v_p=-4.0, x_v=1.2, f_cell=-200e3)
    clipped = CODEC.saturate_sensors(sample)
    assert (clipped.p_a, clipped.p_b, clipped.x_p, clipped.v_p, clipped.x_v, clipped.f_cell) == (
        -5e5, 400e5, 0.36, -3.0, 1.02, -150e3)
    assert CODEC.sensor_range("x_p") == (-0.36, 0.36)


def test_readings_at_a_rail_are_outside_the_valid_interval_and_the_next_step_inside_is_not():
    rails = CODEC.sensor_rails()
    for name, (lo, hi, step) in RANGES.items():
        if name not in rails:
            continue
        low, high = rails[name]
        on_low, on_high = CODEC.sensor_range(name)
        assert not low < on_low and not on_high < high, name  # a clipped reading is at the rail: invalid
        inside = CODEC.quantise_sensors(dataclasses.replace(_GOOD_SAMPLE, **{name: on_high - step}))
        assert low < getattr(inside, name) < high, name  # one quantisation step inside: valid


# -- strict encoding ------------------------------------------------------------------------------
_GOOD_SAMPLE = TransducerSample(sample_index=1, p_a=1e7, p_b=1e7, p_s=2.5e7, p_t=1e5, x_p=0.0,
                                v_p=0.0, x_v=0.0, f_cell=0.0)


@pytest.mark.parametrize("value, signal", [
    (ValveCommand(u_v=1.001), "ValveVoltage"),
    (ValveCommand(u_v=-1.001), "ValveVoltage"),
    (ValveCommand(u_v=math.nan), "ValveVoltage"),
    (ValveCommand(u_v=0.1, sample_index=1.0), "SampleIndexEcho"),
    (ValveCommand(u_v=0.1, enable=2), "ValveEnable"),
    (BenchReference(amplitude=-5.0, frequency=1.0), "ReferenceAmplitude"),
    (BenchReference(amplitude=1e3, frequency=70.0), "ReferenceFrequency"),
    (BenchCommand(enable=True, law="lqr"), "ControllerLaw"),
    (BenchCommand(enable=True, law="pi", reference_mode="chirp"), "ReferenceMode"),
    (ControllerStatus(state="active", law="pi", switch="spool", feedback="cell", saturated=False,
                      branch=2, fault_code=0, error=0.0, f_ref=0.0), "CompensatorBranch"),
])
def test_strict_encoding_refuses_and_names_the_signal(value, signal):
    with pytest.raises(EncodeError) as err:
        BenchCodec().encode(value)
    assert err.value.signal == signal and signal in str(err.value)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("field, value, signal", [
    ("p_a", 400.02e5, "PressureA"), ("p_t", -5.02e5, "PressureTank"),
    ("x_p", 0.3601, "PistonPosition"), ("v_p", -3.001, "PistonVelocity"),
    ("x_v", 1.0201, "SpoolPosition"), ("f_cell", 150_001.0, "CellForce"),
    ("f_cell", math.inf, "CellForce"),
])
def test_sensor_values_out_of_range_are_refused_unless_saturated(field, value, signal):
    sample = dataclasses.replace(_GOOD_SAMPLE, **{field: value})
    codec = BenchCodec()
    with pytest.raises(EncodeError, match=signal):
        codec.encode_sensors(sample)
    with pytest.raises(EncodeError, match=signal):
        codec.quantise_sensors(sample)
    if math.isfinite(value):
        assert len(codec.encode_sensors(sample, saturate=True)) == 3


def test_sample_assembler_refuses_frames_of_another_sample():
    codec = BenchCodec()
    first = codec.encode_sensors(dataclasses.replace(_GOOD_SAMPLE, sample_index=7))
    second = codec.encode_sensors(dataclasses.replace(_GOOD_SAMPLE, sample_index=8))
    assembler = SampleAssembler()
    assert assembler.add(codec.decode(first[0])) is None  # SensorHydraulic of sample 7
    assert assembler.add(codec.decode(first[1])) is None
    codec.decode(first[2])  # SensorForce of sample 7 lost on the way to the assembler
    with pytest.raises(SampleMismatchError, match="while sample ...7 was incomplete") as err:
        assembler.add(codec.decode(second[0]))  # sample 8 interrupts the incomplete sample 7
    assert err.value.kind == "interrupted"
    codec.decode(second[1])  # SensorMotion of sample 8 lost
    with pytest.raises(SampleMismatchError, match="sample 8: no SensorMotion") as err:
        assembler.add(codec.decode(second[2]))
    assert err.value.kind == "missing"
    with pytest.raises(SampleMismatchError, match="no SensorHydraulic and SensorMotion"):
        assembler.add(SensorForce(sample_index=9, f_cell=0.0, p_t=0.0))


def test_a_second_frame_for_a_filled_slot_refuses_the_sample():
    """A replayed SensorHydraulic with the sample's index fills the slot first; the genuine one
    then conflicts, and the sample is refused instead of computed from mixed data."""
    codec = BenchCodec()
    old = codec.encode_sensors(dataclasses.replace(_GOOD_SAMPLE, sample_index=7, p_a=300e5))
    new = codec.encode_sensors(dataclasses.replace(_GOOD_SAMPLE, sample_index=7 + 256))
    assembler = SampleAssembler()
    assembler.add(codec.decode(old[0], check_counter=False))  # the replay slips in first
    assert assembler.conflicts_with(codec.decode(new[0], check_counter=False))
    for msg in new[:2]:
        assembler.add(codec.decode(msg, check_counter=False))
    with pytest.raises(SampleMismatchError, match="two SensorHydraulic frames") as err:
        assembler.add(codec.decode(new[2], check_counter=False))
    assert err.value.kind == "conflict"


# -- bus load -------------------------------------------------------------------------------------
def test_worst_case_frame_lengths_from_the_literature():
    # Davis et al. 2007: 8 data bytes = 135 bit times (standard id), 160 (extended id)
    assert [frame_bits_worst_case(n) for n in (0, 6, 8)] == [55, 115, 135]
    assert frame_bits_worst_case(8, extended=True) == 160


def test_bus_load_at_the_nominal_loop_rate_is_at_most_60_percent():
    load = bus_load()
    assert load.loop_rate_hz == 1000.0 and load.bitrate == 1_000_000
    # four loop frames (6 + 3 x 8 bytes) at 1 kHz, two status frames at 100 Hz, the power
    # command (4 bytes), the loop timing, the program status, the two correction frames (the k_v
    # estimate, the amplitude control) and two bench frames at 10 Hz (the corrections counted
    # although they are sent only while one is on)
    assert load.total_percent == pytest.approx(4 * 13.5 - 2.0 + 2 * 1.35 + 0.095 + 6 * 0.135)
    assert load.total_percent <= 60.0


def test_busload_cli_prints_a_table_and_json(capsys):
    assert hil_main.main(["busload"]) == 0
    table = capsys.readouterr().out
    assert "SensorForce" in table and "55.60 %" in table
    assert hil_main.main(["busload", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["within_limit"] is True
    assert {f["name"] for f in report["frames"]} >= {"ValveCommand", "SensorForce"}
    assert hil_main.main(["busload", "--loop-rate", "2000"]) == 1  # 2 kHz does not fit


# -- cantools' own decoder reads our frames -------------------------------------------------------
def test_cantools_decode_cli_reads_a_candump_line_of_our_frame():
    codec = BenchCodec()
    sample = dataclasses.replace(_GOOD_SAMPLE, sample_index=5, f_cell=30e3)
    msg = codec.encode_sensors(sample)[2]
    line = f"(1700000000.000100) vcan0 {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}\n"
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                          str(DBC_PATH)], input=line, capture_output=True, text=True, timeout=60,
                         check=True).stdout
    assert "SensorForce(" in out and "CellForce: 30.0 kN" in out and "SampleIndex: 5" in out
