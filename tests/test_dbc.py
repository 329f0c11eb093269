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
    st.builds(ValveCommand, u_v=si("u_v"), enable=st.booleans(), sample_index=index16, f_ref=si("f_ref")),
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
    # CRC 0x73 | counter 0, enable bit 12 | index 70000 mod 2^16 = 0x1170 | 2.5 V = 8192 = 0x2000
    # | no reference: 0
    assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data)) == (
        0x100, False, bytes.fromhex("7310701100200000"))
    msg = BenchCodec().encode(ValveCommand(u_v=0.25, enable=True, sample_index=70_000, f_ref=30e3))
    # F_ref 30 kN / 0.005 kN = 6000 = 0x1770 in bits 48-63; CRC 0xC6 (profile 1 over data ID 0xFB01)
    assert bytes(msg.data) == bytes.fromhex("c610701100207017")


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
    # four loop frames (4 x 8 bytes) at 1 kHz, two status frames at 100 Hz, the power
    # command (4 bytes), the loop timing, the program status, the two correction frames (the k_v
    # estimate, the amplitude control) and two bench frames at 10 Hz (the corrections counted
    # although they are sent only while one is on)
    assert load.total_percent == pytest.approx(4 * 13.5 + 2 * 1.35 + 0.095 + 6 * 0.135)
    assert load.total_percent <= 60.0


def test_busload_cli_prints_a_table_and_json(capsys):
    assert hil_main.main(["busload"]) == 0
    table = capsys.readouterr().out
    assert "SensorForce" in table and "57.60 %" in table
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


# -- the codec built from a DBC, pinned by hand (issue 13: mutation testing of dbc/codec.py) -----
# BenchCodec() shares the frames the process built once (at import, for these test modules): the
# tests of what is built from the DBC (the field encoders and decoders, the layout checks) build
# their codec from a database, inside the test. The frames are the DBC's, restated here: ids,
# data IDs (BA_ "E2EDataID"), start bits and scaling.
from decimal import Decimal  # noqa: E402
from fractions import Fraction  # noqa: E402

import can  # noqa: E402
import cantools  # noqa: E402
import numpy as np  # noqa: E402
from test_oracles_e2e import profile_1_crc  # noqa: E402

from dbc import codec as codec_module  # noqa: E402
from dbc.errors import (E2ECounterError, E2ECrcError, FrameLengthError, SignalRangeError,  # noqa: E402
                        UnexpectedFrameError, UnknownFrameError)

DB = load_database()  # parsed once; each codec below compiles its frames from it in its test
DBC_TEXT = DBC_PATH.read_text()
#          frame type: (CAN id, data ID, DLC)
FRAMES = {ValveCommand: (0x100, 0xFB01, 8), SensorHydraulic: (0x110, 0xFB10, 8),
          SensorMotion: (0x111, 0xFB11, 8), SensorForce: (0x112, 0xFB12, 8),
          HydraulicCommand: (0x180, 0xFB18, 4), ControllerStatus: (0x200, 0xFB20, 8),
          SupervisorStatus: (0x201, 0xFB21, 8), LoopTiming: (0x202, 0xFB22, 8),
          ProgramStatus: (0x203, 0xFB23, 8), LawAdaptation: (0x204, 0xFB24, 8),
          AmplitudeControl: (0x205, 0xFB25, 8), BenchCommand: (0x300, 0xFB30, 8),
          BenchReference: (0x301, 0xFB31, 8)}
GOLDEN_VALVE = bytes.fromhex("7310701100200000")  # test_golden_valve_command's frame (counter 0)
STATUS = ControllerStatus(state="active", law="pi", switch="spool", feedback="cell", saturated=False,
                          branch=0, fault_code=0, error=0.0, f_ref=0.0)


def _fresh(**kwargs) -> BenchCodec:
    return BenchCodec(database=DB, **kwargs)


def _db(text: str):
    return cantools.database.load_string(text, database_format="dbc", strict=True)


def _sealed_frame(frame_type, raws: dict, *, counter: int = 0) -> can.Message:
    """A frame of ``frame_type`` with the raw values {start bit: (length, raw)} (little endian, two's
    complement), the alive counter and a valid profile-1 CRC: packed here bit by bit, not by the codec."""
    cid, data_id, dlc = FRAMES[frame_type]
    word = counter << 8
    for start, (length, raw) in raws.items():
        word |= (raw % (1 << length)) << start
    data = bytearray(word.to_bytes(dlc, "little"))
    data[0] = profile_1_crc(data_id, bytes(data))
    return can.Message(arbitration_id=cid, is_extended_id=False, data=data)


def _counter(msg: can.Message) -> int:
    return msg.data[1] & 0x0F


# a valid value of each frame type the refusals below are of
_VALID = {type(v): v for v in (ValveCommand(u_v=0.0), LawAdaptation(), STATUS, HydraulicCommand(level="low"),
                               LoopTiming(median_us=1, p99_us=2, max_us=3, deadline_misses=4),
                               SensorForce(sample_index=0, f_cell=0.0, p_t=0.0),
                               SensorHydraulic(sample_index_low=0, p_a=0.0, p_b=0.0, p_s=0.0),
                               SensorMotion(sample_index_low=0, x_p=0.0, v_p=0.0, x_v=0.0))}


REFUSALS = [  # (value, what EncodeError says after "cannot encode ")
    (ValveCommand(u_v=1.5), "ValveCommand.ValveVoltage: u_v = 1.5 (15.0 V) is outside the DBC range [-10, 10] V"),
    (ValveCommand(u_v=-1.5), "ValveCommand.ValveVoltage: u_v = -1.5 (-15.0 V) is outside the DBC range [-10, 10] V"),
    (ValveCommand(u_v=math.nan), "ValveCommand.ValveVoltage: u_v = nan is not a finite number"),
    (ValveCommand(u_v=-math.inf), "ValveCommand.ValveVoltage: u_v = -inf is not a finite number"),
    (ValveCommand(u_v="0.5"), "ValveCommand.ValveVoltage: u_v = '0.5' is not a finite number"),
    (ValveCommand(u_v=True), "ValveCommand.ValveVoltage: u_v = True is not a finite number"),
    (ValveCommand(u_v=Decimal("0.5")), "ValveCommand.ValveVoltage: u_v = Decimal('0.5') is not a finite number"),
    (ValveCommand(u_v=0.0, enable=2), "ValveCommand.ValveEnable: enable = 2 is not a bool"),
    (ValveCommand(u_v=0.0, enable=1.0), "ValveCommand.ValveEnable: enable = 1.0 is not a bool"),
    (ValveCommand(u_v=0.0, enable="1"), "ValveCommand.ValveEnable: enable = '1' is not a bool"),
    (ValveCommand(u_v=0.0, sample_index=1.0), "ValveCommand.SampleIndexEcho: sample_index = 1.0 is not an integer"),
    (ValveCommand(u_v=0.0, sample_index="3"), "ValveCommand.SampleIndexEcho: sample_index = '3' is not an integer"),
    (LawAdaptation(kv_ratio=7.0), "LawAdaptation.KvRatio: kv_ratio = 7.0 (7.0) is outside the DBC range [0, 6.5535]"),
    (LoopTiming(median_us=5000, p99_us=0, max_us=0, deadline_misses=0),
     "LoopTiming.ProcessingMedian: median_us = 5000 is outside the DBC range [0, 4095] us"),
    (LoopTiming(median_us=-1, p99_us=0, max_us=0, deadline_misses=0),
     "LoopTiming.ProcessingMedian: median_us = -1 is outside the DBC range [0, 4095] us"),
    (dataclasses.replace(STATUS, branch=2),
     "ControllerStatus.CompensatorBranch: branch = 2 is outside the DBC range [-1, 1]"),
    (dataclasses.replace(STATUS, branch=-2),
     "ControllerStatus.CompensatorBranch: branch = -2 is outside the DBC range [-1, 1]"),
    (dataclasses.replace(STATUS, fault_code=256),
     "ControllerStatus.FaultCode: fault_code = 256 is outside the DBC range [0, 255]"),
    (HydraulicCommand(level="max"), "HydraulicCommand.PowerLevel: level = 'max' is not one of ['off', 'low', 'high']"),
    (HydraulicCommand(level=1), "HydraulicCommand.PowerLevel: level = 1 is not one of ['off', 'low', 'high']"),
    (HydraulicCommand(level=["off"]),
     "HydraulicCommand.PowerLevel: level = ['off'] is not one of ['off', 'low', 'high']"),
    (SensorForce(sample_index=0, f_cell=2e5, p_t=0.0),
     "SensorForce.CellForce: f_cell = 200000.0 (200.0 kN) is outside the DBC range [-150, 150] kN"),
    (SensorHydraulic(sample_index_low=0, p_a=-6e5, p_b=0.0, p_s=0.0),
     "SensorHydraulic.PressureA: p_a = -600000.0 (-6.0 bar) is outside the DBC range [-5, 400] bar"),
    (SensorMotion(sample_index_low=0, x_p=0.4, v_p=0.0, x_v=0.0),
     "SensorMotion.PistonPosition: x_p = 0.4 (400.0 mm) is outside the DBC range [-360, 360] mm"),
]


def test_a_refused_value_is_named_with_its_frame_signal_value_and_the_dbc_range():
    codec = _fresh()
    for value, text in REFUSALS:
        with pytest.raises(EncodeError) as err:
            codec.encode(value)
        frame, _, signal = text.partition(":")[0].partition(".")
        assert str(err.value) == "cannot encode " + text
        assert (err.value.frame, err.value.signal) == (frame, signal)
        with pytest.raises(EncodeError) as again:
            codec.quantise(value)
        assert str(again.value) == str(err.value)
    for value in _VALID.values():  # the refusals consumed no counter
        assert _counter(codec.encode(value)) == 0, value


def test_strict_encoding_takes_any_real_number_exact_bools_and_indices_modulo_their_width():
    codec = _fresh()
    golden = ValveCommand(u_v=0.25, enable=True, sample_index=70_000)
    for u_v in (Fraction(1, 4), np.float64(0.25), np.float32(0.25)):  # not a float, but a real number
        assert codec.quantise(dataclasses.replace(golden, u_v=u_v)) == codec.quantise(golden)
    assert bytes(BenchCodec().encode(dataclasses.replace(golden, u_v=Fraction(1, 4))).data) == GOLDEN_VALVE
    assert codec.quantise(ValveCommand(u_v=1)).u_v == 1.0 and codec.quantise(ValveCommand(u_v=-1)).u_v == -1.0
    for enable in (True, 1, False, 0):
        assert codec.quantise(ValveCommand(u_v=0.0, enable=enable)).enable is bool(enable)
    # sample indices modulo 2**16 (SampleIndexEcho, SampleIndex) and 2**8 (SampleIndexLow)
    assert [codec.quantise(ValveCommand(u_v=0.0, sample_index=k)).sample_index
            for k in (0, 65_535, 65_536, 70_000, -1, np.int64(70_000))] == [0, 65_535, 0, 4_464, 65_535, 4_464]
    assert [codec.quantise(SensorHydraulic(sample_index_low=k, p_a=0.0, p_b=0.0, p_s=0.0)).sample_index_low
            for k in (255, 256, 300, -1)] == [255, 0, 44, 255]
    assert codec.quantise(SensorForce(sample_index=70_000, f_cell=0.0, p_t=0.0)).sample_index == 4_464
    # integer counts at both ends of their DBC range
    for branch, fault_code in ((-1, 0), (1, 255), (0, 1)):
        got = codec.quantise(dataclasses.replace(STATUS, branch=branch, fault_code=fault_code))
        assert (got.branch, got.fault_code) == (branch, fault_code)
        assert type(got.branch) is int and type(got.fault_code) is int
    assert codec.quantise(LoopTiming(median_us=4095, p99_us=0, max_us=4095, deadline_misses=65535)) == LoopTiming(
        median_us=4095, p99_us=0, max_us=4095, deadline_misses=65535)
    assert codec.quantise(HydraulicCommand(level="high")).level == "high"


def test_the_range_check_is_cantools_own_the_dbc_range_widened_by_a_millionth_of_a_step():
    """ValveVoltage: [-10, 10] V in steps of 10 / 32767 V. The bound +-(10 + 1e-6 step) V itself is
    accepted (and encodes to the full-scale code), the next float beyond it refused."""
    codec = _fresh()
    step = 0.0003051850947599719  # V, the DBC's scale
    for sign in (1, -1):
        bound = sign * (10 + step * 1e-6)
        u_v = bound / 10
        assert u_v * 10 == bound  # the value that converts to the bound exactly
        assert codec.quantise(ValveCommand(u_v=u_v)).u_v == sign * 1.0
        beyond = math.nextafter(u_v, sign * math.inf)
        with pytest.raises(EncodeError, match="outside the DBC range"):
            codec.quantise(ValveCommand(u_v=beyond))
    # half a step beyond the range is refused, though it would round to the full-scale code
    with pytest.raises(EncodeError, match=r"u_v = 1\.0000152"):
        codec.quantise(ValveCommand(u_v=1 + step / 2 / 10))


def test_encoded_messages_are_classic_standard_data_frames_of_the_dbc_length():
    codec = _fresh()
    values = [*_VALID.values(), BenchCommand(enable=True, law="ff"), BenchReference(amplitude=1e3, frequency=1.0),
              ProgramStatus(state="idle"), SupervisorStatus(hydraulic_state="off"),
              AmplitudeControl(mode="peak_valley")]
    messages = [codec.encode(v) for v in values]
    messages += [codec.encode_values(type(v), codec.field_values(v)) for v in values]
    messages += [codec.values_encoder(type(v))(codec.field_values(v)) for v in values]
    messages += list(codec.encode_sensors(_GOOD_SAMPLE))
    messages += list(codec.encode_sensor_readings(3, _GOOD_SAMPLE))
    for msg in messages:
        cid, data_id, dlc = FRAMES[type(codec.decode(msg, check_counter=False))]
        assert (msg.arbitration_id, msg.dlc, len(msg.data), type(msg.data)) == (cid, dlc, dlc, bytearray)
        assert (msg.timestamp, msg.channel, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
                msg.is_fd) == (0.0, None, False, False, False, False)
        assert msg.data[0] == profile_1_crc(data_id, bytes(msg.data))


def test_every_way_of_encoding_a_frame_advances_its_one_counter():
    codec = _fresh()
    values = (0.25, True, 70_000, 0.0)
    odd = (Fraction(1, 4), True, 70_000, 0)  # not the fast path's plain case: the full encoding packs it
    fast = codec.values_encoder(ValveCommand)
    messages = [codec.encode_values(ValveCommand, values), codec.encode_values(ValveCommand, odd),
                fast(values), fast(odd), codec.encode(ValveCommand(u_v=0.25, enable=True, sample_index=70_000)),
                codec.encode_valve_command(ValveCommand(u_v=0.25, enable=True, sample_index=70_000))]
    assert bytes(messages[0].data) == GOLDEN_VALVE
    assert [_counter(m) for m in messages] == [0, 1, 2, 3, 4, 5]
    receiver = BenchCodec(max_lost_frames=0)
    assert {receiver.decode_valve_command(m) for m in messages} == {ValveCommand(u_v=8192 / 32767, sample_index=4_464)}
    assert bytes(BenchCodec().values_encoder(ValveCommand)(odd).data) == GOLDEN_VALVE
    assert bytes(BenchCodec().encode_values(ValveCommand, odd).data) == GOLDEN_VALVE
    for refused in ((1.5, True, 0, 0.0), (Fraction(3, 2), True, 0, 0.0), (0.0, 2, 0, 0.0), (0.0, True, 0, 151e3)):
        with pytest.raises(EncodeError, match="ValveCommand"):
            codec.encode_values(ValveCommand, refused)
        with pytest.raises(EncodeError, match="ValveCommand"):
            fast(refused)
    assert _counter(codec.encode(ValveCommand(u_v=0.0))) == 6  # the refusals consumed none
    # the typed encoders are encode()
    for encode, value in ((codec.encode_controller_status, STATUS),
                          (codec.encode_bench_command, BenchCommand(enable=True, law="pi")),
                          (codec.encode_bench_reference, BenchReference(amplitude=1e3, frequency=2.0))):
        msg = encode(value)
        assert _counter(msg) == 0 and codec.decode(msg) == codec.quantise(value)


def test_field_values_are_in_the_dataclass_order():
    codec = _fresh()
    command = BenchCommand(enable=True, law="comp2", switch="valve", feedback="cell", reference_mode="sine",
                           reset_fault=True, hold=False, hydraulic_request="high", scenario_id=7, cycles=12.5,
                           ramp_time=2.0, stop_program=True, program_parameters=False)
    assert codec.field_values(command) == (True, "comp2", "valve", "cell", "sine", True, False, "high", 7, 12.5,
                                           2.0, True, False)
    msg = codec.encode_values(BenchCommand, codec.field_values(command))
    assert codec.decode(msg) == command
    assert codec.values_decoder(BenchCommand)(msg) == codec.field_values(command)
    assert codec.values_decoder(SensorForce)(codec.encode_sensors(_GOOD_SAMPLE)[2]) == (1, 0.0, 1e5)
    with pytest.raises(TypeError, match="^not a bench frame value: int$"):
        codec.field_values(3)
    with pytest.raises(TypeError, match="^not a bench frame value: TransducerSample$"):
        codec.encode(_GOOD_SAMPLE)
    with pytest.raises(TypeError, match="^not a bench frame value: NoneType$"):
        codec.quantise(None)


def test_a_sensor_sample_is_sent_as_three_frames_of_its_index():
    codec, reference = _fresh(), BenchCodec()
    readings = _PlantLike(t=0.0, p_a=100e5, p_b=80.123456e5, p_s=250e5, p_t=1e5, x_p=-0.075, v_p=0.1234567,
                          x_v=0.5, f_cell=30_000.12)
    golden = ["fd5040900214629f", "1550a0153f4d803e", "5900a60e05005802"]  # test_golden_sensor_frames
    assert [bytes(m.data).hex() for m in codec.encode_sensor_readings(5, readings)] == golden
    # a reading of an unusual type takes the full encoding: the same frames
    odd = dataclasses.replace(readings, x_v=Fraction(1, 2))
    assert [bytes(m.data).hex() for m in reference.encode_sensor_readings(5, odd)] == golden
    sample = TransducerSample(sample_index=9, **{n: getattr(odd, n) for n in codec_module.SENSOR_FIELDS})
    assert [bytes(m.data).hex() for m in BenchCodec().encode_sensor_readings(5, sample)] == golden  # k, not 9
    five = dataclasses.replace(sample, sample_index=5)
    assert [bytes(m.data).hex() for m in BenchCodec().encode_sensors(five)] == golden
    # both counters advanced once per frame
    assert [_counter(m) for m in codec.encode_sensor_readings(6, readings)] == [1, 1, 1]
    assert [_counter(m) for m in reference.encode_sensor_readings(6, odd)] == [1, 1, 1]
    assert [m.arbitration_id for m in reference.encode_sensors(sample)] == [0x110, 0x111, 0x112]


@pytest.mark.parametrize("odd", [False, True])
def test_sensor_readings_beyond_the_range_are_refused_or_clipped_and_all_three_frames_are_checked_first(odd):
    codec = _fresh()
    high = _PlantLike(t=0.0, p_a=450e5, p_b=-7e5, p_s=250e5, p_t=1e5, x_p=0.0, v_p=0.0,
                      x_v=Fraction(1, 2) if odd else 0.5, f_cell=-200e3)
    with pytest.raises(EncodeError, match=r"^cannot encode SensorHydraulic\.PressureA: "):
        codec.encode_sensor_readings(1, high)
    with pytest.raises(EncodeError, match=r"^cannot encode SensorForce\.CellForce: "):
        codec.encode_sensor_readings(1, dataclasses.replace(high, p_a=1e5, p_b=1e5))  # the last frame refused
    clipped = codec.encode_sensor_readings(1, high, saturate=True)
    assert [_counter(m) for m in clipped] == [0, 0, 0]  # the refusals advanced no counter
    clip = TransducerSample(sample_index=1, p_a=400e5, p_b=-5e5, p_s=250e5, p_t=1e5, x_p=0.0, v_p=0.0, x_v=0.5,
                            f_cell=-150e3)
    assert [bytes(m.data) for m in clipped] == [bytes(m.data) for m in BenchCodec().encode_sensors(clip)]
    assert [bytes(m.data) for m in BenchCodec().encode_sensors(
        TransducerSample(sample_index=1, **{n: getattr(high, n) for n in codec_module.SENSOR_FIELDS}),
        saturate=True)] == [bytes(m.data) for m in clipped]
    within = dataclasses.replace(high, p_a=399e5, p_b=-4e5, f_cell=149e3)  # clipping leaves these alone
    assert ([bytes(m.data) for m in BenchCodec().encode_sensor_readings(1, within, saturate=True)]
            == [bytes(m.data) for m in BenchCodec().encode_sensor_readings(1, within)])
    with pytest.raises(EncodeError, match=r"PressureA: p_a = nan is not a finite number"):
        codec.encode_sensor_readings(1, dataclasses.replace(within, p_a=math.nan), saturate=True)  # NaN stays NaN


def test_quantised_sensors_keep_the_sample_type_and_refuse_what_the_bus_refuses():
    codec = _fresh()
    plant = _PlantLike(t=1.5, p_a=100.004e5, p_b=450e5, p_s=250.04e5, p_t=1e5, x_p=-0.07501, v_p=0.12344,
                       x_v=0.50024, f_cell=30_000.2)
    with pytest.raises(EncodeError, match="PressureB"):
        codec.quantise_sensors(plant)  # not saturated unless asked
    got = codec.quantise_sensors(plant, saturate=True)
    assert got == _PlantLike(t=1.5, p_a=100e5, p_b=400e5, p_s=250e5, p_t=1e5, x_p=-0.075, v_p=1234 * 0.1 / 1000,
                             x_v=0.5, f_cell=30_000.0)  # v_p: 1234 steps of 0.1 mm/s
    assert codec.saturate_sensors(plant) == dataclasses.replace(plant, p_b=400e5)
    nan = codec.saturate_sensors(dataclasses.replace(plant, x_p=math.nan, v_p=-9.0))
    assert math.isnan(nan.x_p) and nan.v_p == -3.0 and nan.p_b == 400e5 and nan.p_a == plant.p_a

    @dataclasses.dataclass(frozen=True)
    class Indexed(_PlantLike):
        sample_index: object = 0

    with pytest.raises(EncodeError, match="SampleIndex"):  # an index the sensor frames cannot carry
        codec.quantise_sensors(Indexed(**dataclasses.asdict(got), sample_index=1.5))
    assert codec.quantise_sensors(Indexed(**dataclasses.asdict(got), sample_index=3)) == Indexed(
        **dataclasses.asdict(got), sample_index=3)


def test_sensor_ranges_and_rails_are_the_dbc_ranges_in_si():
    codec = _fresh()
    # DBC [min|max] and step, in SI: the rails are half a step inside
    bar, mm = 1e5, 1e-3
    table = {"p_a": (-5, 400, 0.01, bar), "p_b": (-5, 400, 0.01, bar), "p_s": (-5, 400, 0.1, bar),
             "p_t": (-5, 400, 0.01, bar), "x_p": (-360, 360, 0.02, mm), "v_p": (-3000, 3000, 0.1, mm),
             "x_v": (-102, 102, 0.05, 0.01), "f_cell": (-150, 150, 0.0005, 1e3)}
    rails = codec.sensor_rails()
    assert sorted(rails) == sorted(table)
    for name, (lo, hi, step, si_per) in table.items():
        assert codec.sensor_range(name) == pytest.approx((lo * si_per, hi * si_per), rel=1e-15), name
        assert rails[name] == pytest.approx(((lo + step / 2) * si_per, (hi - step / 2) * si_per), rel=1e-12), name
    assert codec.sensor_range("p_s") == (-5e5, 400e5)


def test_identifiers_names_cycle_times_and_data_ids_are_the_dbc_ones():
    codec = _fresh()
    assert codec.frame_ids() == {cid for cid, _, _ in FRAMES.values()}
    for frame_type, (cid, data_id, _) in FRAMES.items():
        assert (codec.frame_id(frame_type), codec.data_id(frame_type), codec.frame_name(cid)) == (
            cid, data_id, frame_type.__name__)
    assert (codec.frame_name(0x7FF), codec.frame_name(0x5)) == ("0x7FF", "0x005")
    assert [codec.cycle_time_s(t) for t in (ValveCommand, ControllerStatus, BenchCommand)] == [0.001, 0.01, 0.1]


def test_frames_of_another_kind_are_refused_by_name():
    codec = BenchCodec()
    genuine = codec.encode(ValveCommand(u_v=0.25))
    data = bytes(genuine.data)
    for kind, msg in (("error", can.Message(arbitration_id=0x100, is_extended_id=False, is_error_frame=True,
                                            data=data)),
                      ("remote", can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8)),
                      ("extended-id", can.Message(arbitration_id=0x100, is_extended_id=True, data=data)),
                      ("CAN FD", can.Message(arbitration_id=0x100, is_extended_id=False, is_fd=True, data=data))):
        for decode in (codec.decode, codec.decode_valve_command):
            with pytest.raises(UnknownFrameError) as err:
                decode(msg)
            assert str(err.value) == (f"frame 0x100: identifier check failed: a {kind} frame; the bench uses "
                                      f"classic standard data frames")
            assert err.value.frame == "0x100"
    for cid in (0x7FF, 0x5):
        stray = can.Message(arbitration_id=cid, is_extended_id=False, data=data)
        for call in (codec.decode, codec.check_counter):
            with pytest.raises(UnknownFrameError) as err:
                call(stray)
            assert str(err.value) == f"frame 0x{cid:03X}: identifier check failed: identifier not in the DBC"
    assert codec.decode(genuine) == ValveCommand(u_v=8192 / 32767)  # none of them touched the counter state


def test_length_and_crc_failures_say_what_was_received():
    codec = _fresh()
    data = bytes(codec.encode(ValveCommand(u_v=0.25)).data)
    with pytest.raises(FrameLengthError) as err:
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, data=data[:5]))
    assert str(err.value) == "frame ValveCommand: length check failed: 5 data bytes, the DBC defines 8"
    assert (err.value.frame, err.value.expected, err.value.received) == ("ValveCommand", 8, 5)
    bad = bytes([data[0] ^ 0x01]) + data[1:]
    with pytest.raises(E2ECrcError) as err:
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, data=bad))
    assert str(err.value) == (f"frame ValveCommand: E2E CRC check failed: CRC 0x{bad[0]:02X} is not that of the "
                              f"payload under data ID 0xFB01 (corrupted, or masquerade)")
    assert err.value.frame == "ValveCommand"


def test_decoded_values_outside_the_dbc_range_or_value_table_are_refused():
    codec = _fresh()
    # PressureA 20|16 (0.01, -5) [-5|400] bar: raw 0 is -5 bar, 40500 is 400 bar, 40501 a step beyond
    ends = codec.decode(_sealed_frame(SensorHydraulic, {20: (16, 0), 36: (16, 40_500), 52: (12, 4_050)}))
    assert (ends.p_a, ends.p_b, ends.p_s) == (-5e5, 400e5, 400e5) and type(ends.p_a) is float
    cases = [
        (SensorHydraulic, {20: (16, 40_501)}, f"PressureA = {40_501 * 0.01 - 5} is outside the DBC range [-5, 400]"),
        (SensorHydraulic, {36: (16, 65_535)}, f"PressureB = {65_535 * 0.01 - 5} is outside the DBC range [-5, 400]"),
        (SensorMotion, {20: (16, -18_001)}, f"PistonPosition = {-18_001 * 0.02} is outside the DBC range [-360, 360]"),
        (SensorMotion, {36: (16, 30_001)}, f"PistonVelocity = {30_001 * 0.1} is outside the DBC range [-3000, 3000]"),
        (ControllerStatus, {22: (2, -2)}, "CompensatorBranch = -2 is outside the DBC range [-1, 1]"),
        (ControllerStatus, {12: (4, 9)}, "ControllerState = 9 is not in its value table"),
        (HydraulicCommand, {12: (2, 3)}, "PowerLevel = 3 is not in its value table"),
        (SupervisorStatus, {14: (4, 9)}, "RefusalReason = 9 is not in its value table"),
        (ValveCommand, {32: (16, -32_768)}, f"ValveVoltage = {-32_768 * 0.0003051850947599719} is outside the DBC "
                                            f"range [-10, 10]"),
        (ValveCommand, {48: (16, 30_001)}, f"ForceReference = {30_001 * 0.005} is outside the DBC range [-150, 150]"),
    ]
    for frame_type, raws, problem in cases:
        with pytest.raises(SignalRangeError) as err:
            codec.decode(_sealed_frame(frame_type, raws))
        assert str(err.value) == f"frame {frame_type.__name__}: signal range check failed: {problem}"
        assert err.value.frame == frame_type.__name__
        assert codec.values_decoder(frame_type)(_sealed_frame(frame_type, raws)) is None
    # the alive counter: 0..14; 15 is not a profile-1 counter, and autosar-e2e's check refuses it
    # with its CRC correct (so the codec's own counter-range check after it is never reached)
    assert codec.decode(_sealed_frame(HydraulicCommand, {}, counter=14)) == HydraulicCommand(level="off")
    with pytest.raises(E2ECrcError, match="HydraulicCommand"):
        codec.decode(_sealed_frame(HydraulicCommand, {}, counter=15))
    status = codec.decode(_sealed_frame(ControllerStatus, {12: (4, 4), 22: (2, -1), 24: (8, 9), 32: (16, -150)}))
    assert (status.state, status.branch, status.fault_code, status.error) == ("active", -1, 9, -1500.0)
    assert type(status.branch) is int and type(status.fault_code) is int and type(status.error) is float
    assert codec.lost_frames() == {}


def test_a_dbc_range_between_two_steps_decodes_what_the_sender_rounded_to():
    """PressureA's range moved off its 0.01 bar grid, to [-4.996, 400.006] bar: the sender rounds
    400.006 bar to 400.01 (a step beyond the maximum) and -4.996 to -5.0, and the receiver, which
    accepts half a step beyond the range, takes both."""
    db = _db(DBC_TEXT.replace('SG_ PressureA : 20|16@1+ (0.01,-5) [-5|400]', 'SG_ PressureA : 20|16@1+ (0.01,-5) '
                                                                           '[-4.996|400.006]'))
    codec = BenchCodec(database=db)
    for p_a, received in ((400.006e5, 400.01e5), (-4.996e5, -5e5)):
        msg = codec.encode(SensorHydraulic(sample_index_low=0, p_a=p_a, p_b=0.0, p_s=0.0))
        assert codec.decode(msg, check_counter=False).p_a == pytest.approx(received, abs=1e-6)
    with pytest.raises(SignalRangeError, match="PressureA"):
        codec.decode(_sealed_frame(SensorHydraulic, {20: (16, 40_502)}))  # 400.02 bar: beyond half a step


def test_check_counter_reads_the_alive_counter_nibble():
    sender, receiver = BenchCodec(), BenchCodec(max_lost_frames=0)
    stream = [sender.encode(ValveCommand(u_v=0.0, enable=True, sample_index=7)) for _ in range(17)]
    for msg in stream:  # 17 frames: the counter wraps
        assert receiver.decode(msg, check_counter=False) == ValveCommand(u_v=0.0, sample_index=7)
        receiver.check_counter(msg)
    with pytest.raises(E2ECounterError) as err:
        receiver.check_counter(stream[-1])
    assert (err.value.frame, err.value.kind, err.value.received) == ("ValveCommand", "repeated", 1)
    assert receiver.counter_is_next(0x100, 2) and not receiver.counter_is_next(0x100, 2)
    assert receiver.counter_check_fast(0x100, 3) and not receiver.counter_is_next(0x110, 0)


def test_lost_frames_and_resynchronisation_per_frame():
    sender, receiver = BenchCodec(), BenchCodec()  # the default tolerance: 2 frames lost
    valve = [sender.encode(ValveCommand(u_v=0.0)) for _ in range(8)]
    force = [sender.encode_sensors(_GOOD_SAMPLE)[2] for _ in range(8)]
    receiver.decode(valve[0])
    receiver.decode_sensor_force(force[0])
    receiver.decode_valve_command(valve[3])  # 2 lost: tolerated
    receiver.decode(force[2])
    assert receiver.lost_frames() == {"ValveCommand": 2, "SensorForce": 1}
    with pytest.raises(E2ECounterError) as err:
        receiver.decode(valve[7])  # 3 lost
    assert (err.value.kind, err.value.lost, err.value.tolerated) == ("skipped", 3, 2)
    receiver.resync(SensorForce)
    receiver.decode(force[0])  # SensorForce resynchronises on any counter ...
    with pytest.raises(E2ECounterError, match="repeated"):
        receiver.decode(valve[7])  # ... ValveCommand kept its state
    receiver.resync()
    receiver.decode(valve[0])
    receiver.decode(force[6])


@pytest.mark.parametrize("frame_type, decode", [
    (ValveCommand, "decode_valve_command"), (SensorHydraulic, "decode_sensor_hydraulic"),
    (SensorMotion, "decode_sensor_motion"), (SensorForce, "decode_sensor_force"),
    (ControllerStatus, "decode_controller_status"), (BenchCommand, "decode_bench_command"),
    (BenchReference, "decode_bench_reference"),
])
def test_typed_decoders_decode_their_frame_check_its_counter_and_refuse_others(frame_type, decode):
    sender, receiver = BenchCodec(), BenchCodec()
    value = {ValveCommand: ValveCommand(u_v=0.5), ControllerStatus: STATUS,
             BenchCommand: BenchCommand(enable=False, law="ff"),
             BenchReference: BenchReference(amplitude=5.0, frequency=1.0),
             SensorHydraulic: SensorHydraulic(sample_index_low=1, p_a=1e5, p_b=2e5, p_s=3e5),
             SensorMotion: SensorMotion(sample_index_low=1, x_p=0.01, v_p=0.02, x_v=0.03),
             SensorForce: SensorForce(sample_index=1, f_cell=1.0, p_t=1e5)}[frame_type]
    msg = sender.encode(value)
    assert getattr(receiver, decode)(msg) == receiver.quantise(value)
    with pytest.raises(E2ECounterError, match="repeated"):
        getattr(receiver, decode)(msg)
    other = sender.encode(HydraulicCommand(level="low"))
    stray = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))
    for wrong, name in ((other, "HydraulicCommand"), (stray, "0x7FF")):
        with pytest.raises(UnexpectedFrameError) as err:
            getattr(receiver, decode)(wrong)
        assert str(err.value) == f"frame {name}: frame type check failed: expected {frame_type.__name__}"
    receiver.decode(other)  # the refusal did not count HydraulicCommand's frame as received


def test_a_dbc_that_does_not_fit_the_codec_is_refused_with_the_reason():
    def refused(text: str) -> str:
        with pytest.raises(ValueError) as err:
            BenchCodec(database=_db(text))
        return str(err.value)

    needs = 'DBC message ValveCommand: needs E2EProfile "P01" and E2EDataID'
    assert refused(DBC_TEXT.replace('BA_ "E2EProfile" BO_ 256 "P01";\n', "")) == needs
    assert refused(DBC_TEXT.replace('BA_ "E2EProfile" BO_ 256 "P01";', 'BA_ "E2EProfile" BO_ 256 "P02";')) == needs
    assert refused(DBC_TEXT.replace('BA_ "E2EDataID" BO_ 256 64257;\n', "")) == needs
    detached = load_database()
    detached.get_message_by_name("ValveCommand").dbc = None  # no DBC attributes at all
    with pytest.raises(ValueError, match=needs):
        BenchCodec(database=detached)
    counter = 'SG_ E2E_Counter : 8|4@1+ (1,0) [0|14] "" ValveDriver,BenchPC'
    assert refused(DBC_TEXT.replace(counter, counter.replace("8|4@1+ (1,0) [0|14]", "8|4@1- (1,0) [-8|7]"))) == (
        "DBC message ValveCommand: E2E_Counter must be unsigned 8|4@1")
    assert refused(DBC_TEXT.replace(counter, counter.replace("8|4@1+", "8|3@1+").replace("[0|14]", "[0|7]"))) == (
        "DBC message ValveCommand: E2E_Counter must be unsigned 8|4@1")
    crc = 'SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" ValveDriver,BenchPC'
    assert refused(DBC_TEXT.replace(crc, crc.replace("0|8@1+", "7|8@0+"))) == (
        "DBC message ValveCommand: E2E_CRC must be unsigned 0|8@1")
    last = ' SG_ ProgramParameters : 61|1@1+ (1,0) [0|1] "" Controller'
    assert refused(DBC_TEXT.replace(last, last + '\n SG_ Spare : 62|2@1+ (1,0) [0|3] "" Controller')) == (
        "DBC message BenchCommand: signals ['Spare'] have no codec field")
    assert refused(DBC_TEXT.replace("BenchReference", "BenchRef")) == "DBC has no message BenchReference"
    assert refused(DBC_TEXT.replace('BA_ "E2EDataID" BO_ 769 64305;', 'BA_ "E2EDataID" BO_ 769 64304;')) == (
        "DBC: E2E data IDs are not unique: [64257, 64272, 64273, 64274, 64280, 64288, 64289, 64291, 64290, "
        "64292, 64293, 64304, 64304]")
    assert refused(DBC_TEXT.replace('0 "off" 1 "low" 2 "high" ;', '0 "off" 1 "low" 2 "full" ;', 1)).startswith(
        "DBC value table HydraulicCommand.PowerLevel differs")


def test_a_codec_layout_without_a_dataclass_field_is_refused(monkeypatch):
    monkeypatch.setitem(codec_module.LAYOUTS, ValveCommand, ("ValveCommand", (
        ("u_v", "ValveVoltage", codec_module.SI), ("sample_index", "SampleIndexEcho", codec_module.INDEX))))
    with pytest.raises(ValueError) as err:
        BenchCodec(database=DB)
    assert str(err.value) == "codec layout of ValveCommand: no signal for field 'enable'"


def test_integer_counts_are_refused_exactly_where_cantools_refuses_them():
    """A DBC whose ProcessingMedian range is [1e-6, 4095 - 1e-6]: widened by cantools' slack of 1e-6
    of a step, 0 and 4095 are in it, -1 and 4096 are not; the codec agrees with cantools' strict
    encoding at each."""
    db = _db(DBC_TEXT.replace("SG_ ProcessingMedian : 12|12@1+ (1,0) [0|4095]",
                              "SG_ ProcessingMedian : 12|12@1+ (1,0) [1e-06|4094.999999]"))
    codec, message = BenchCodec(database=db), db.get_message_by_name("LoopTiming")
    for median, accepted in ((0, True), (4095, True), (-1, False), (4096, False)):
        signals = {"E2E_CRC": 0, "E2E_Counter": 0, "ProcessingMedian": median, "ProcessingP99": 0,
                   "ProcessingMax": 0, "DeadlineMisses": 0}
        value = LoopTiming(median_us=median, p99_us=0, max_us=0, deadline_misses=0)
        if accepted:
            message.encode(signals, strict=True)
            assert codec.quantise(value) == value
        else:
            with pytest.raises(cantools.database.EncodeError):
                message.encode(signals, strict=True)
            with pytest.raises(EncodeError, match=f"median_us = {median} is outside the DBC range "
                                                  r"\[1e-06, 4094.999999\] us"):
                codec.quantise(value)


def test_a_value_exactly_half_a_step_beyond_the_dbc_range_is_received():
    """PressureA's range [-4.995, 399.995] bar ends half a 0.01 bar step inside the codes -5.0 and
    400.0 bar: a sender rounding half up sends those for its range's ends, and the receiver takes
    them (half a step beyond the range, inclusive); one step further is refused."""
    db = _db(DBC_TEXT.replace("SG_ PressureA : 20|16@1+ (0.01,-5) [-5|400]",
                              "SG_ PressureA : 20|16@1+ (0.01,-5) [-4.995|399.995]"))
    codec = BenchCodec(database=db)
    for raw, p_a in ((0, -5e5), (40_500, 400e5)):
        assert codec.decode(_sealed_frame(SensorHydraulic, {20: (16, raw)}), check_counter=False).p_a == p_a
    with pytest.raises(SignalRangeError, match=r"PressureA = 400\.01\d* is outside the DBC range \[-4.995, 399.995\]"):
        codec.decode(_sealed_frame(SensorHydraulic, {20: (16, 40_501)}))


def test_the_generated_hot_path_functions_are_named_after_their_frame():
    codec = _fresh()  # the names show in tracebacks and profiles
    for frame_type in FRAMES:
        assert codec.values_decoder(frame_type).__name__ == f"decode_{frame_type.__name__}"
