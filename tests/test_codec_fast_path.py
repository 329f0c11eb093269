"""The codec's hot path (dbc/frame_values.py and what is built on it) against the full codec and
cantools: bit for bit and type for type, over random frames and values; a refusal (None, then
the full path) wherever the full path refuses. Also the firmware's and the assembler's paths
built on it, which must behave exactly as the paths through the frame dataclasses."""

from __future__ import annotations

import dataclasses
import io
import math
import random
import struct

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import BenchCodec, EncodeError, FrameError, SampleAssembler, SampleMismatchError, TransducerSample
from dbc import e2e_protection as e2e
from dbc.codec import LAYOUTS, SENSOR_FIELDS
from dbc.frames import FRAME_TYPES, SensorForce, SensorHydraulic, SensorMotion, ValveCommand
from dbc.sample_assembly import KIND_OF, index_low

CODEC = BenchCodec()
FAST, SLOW = BenchCodec(), BenchCodec()  # two senders; each test sets their counters alike
TYPES = list(LAYOUTS)


def _senders() -> tuple[BenchCodec, BenchCodec]:
    FAST._tx_counter = dict(SLOW._tx_counter)
    return FAST, SLOW


def same(a, b) -> bool:
    """Equal and of the same type; floats to the bit (-0.0 is not 0.0)."""
    if type(a) is not type(b):
        return False
    return struct.pack(">d", a) == struct.pack(">d", b) if type(a) is float else a == b


def message_of(frame_type, payload: bytes, *, protect: bool, flags=(False, False, False, False),
               data_type=bytearray, length_change: int = 0) -> can.Message:
    frame = CODEC._frames[frame_type]
    data = bytes(payload)
    if protect:
        data = e2e.protect(data, frame.data_id)
    data = data[:max(0, len(data) + length_change)] if length_change < 0 else data + b"\0" * length_change
    extended, remote, error, fd = flags
    msg = can.Message(arbitration_id=frame.frame_id, is_extended_id=extended, is_remote_frame=remote,
                      is_error_frame=error, is_fd=fd, data=data)
    if data_type is bytes:
        msg.data = bytes(msg.data)
    return msg


def cantools_values(frame_type, data: bytes) -> tuple:
    """The field values as the codec maps cantools' own decode (not the compiled packer)."""
    frame = CODEC._frames[frame_type]
    signals = frame.message.decode(bytes(data), decode_choices=False, scaling=True)
    return tuple(f.decode(signals[f.signal.name]) for f in frame.value_fields)


@st.composite
def frames(draw):
    frame_type = draw(st.sampled_from(TYPES))
    frame = CODEC._frames[frame_type]
    payload = draw(st.binary(min_size=frame.message.length, max_size=frame.message.length))
    protect = draw(st.booleans()) or draw(st.booleans())  # mostly a valid CRC
    flags = draw(st.sampled_from([(False,) * 4] * 6 + [(True, False, False, False), (False, True, False, False),
                                                       (False, False, True, False), (False, False, False, True)]))
    length_change = draw(st.sampled_from([0] * 8 + [-1, 1]))
    return frame_type, message_of(frame_type, payload, protect=protect, flags=flags, length_change=length_change)


@settings(max_examples=1000)
@given(frames())
def test_values_decoder_equals_the_codec_and_cantools(case):
    frame_type, msg = case
    got = CODEC.values_decoder(frame_type)(msg)
    try:
        decoded = CODEC.decode(msg, check_counter=False)
    except FrameError:
        assert got is None
        return
    assert got is not None
    want = CODEC.field_values(decoded)
    assert len(got) == len(want) and all(map(same, got, want)), (got, want)
    assert all(map(same, got, cantools_values(frame_type, msg.data)))


@settings(max_examples=300)
@given(frames())
def test_values_decoder_refuses_a_payload_it_cannot_check_in_place(case):
    """bytes (immutable) payloads go the full way; the full way decodes them as before."""
    frame_type, msg = case
    msg.data = bytes(msg.data)
    assert CODEC.values_decoder(frame_type)(msg) is None


def _value(f) -> st.SearchStrategy:
    """Field values: in range (floats and ints), at and beyond the bounds, non-finite, odd types."""
    s = f.signal
    odd = st.sampled_from([None, "x", True, False, 1.5j, np.float64(0.5), np.int64(1)])
    if f.kind == "si":
        lo, hi = f.unit.to_si(s.minimum), f.unit.to_si(s.maximum)
        span = hi - lo
        return st.one_of(st.floats(lo, hi), st.floats(lo - 0.01 * span, hi + 0.01 * span),
                         st.sampled_from([lo, hi, -0.0, math.nan, math.inf]), st.integers(-2, 2), odd)
    if f.kind in ("int", "index"):
        return st.one_of(st.integers(int(s.minimum) - 3, int(s.maximum) + 3), odd, st.floats(0, 10))
    if f.kind == "bool":
        return st.one_of(st.booleans(), st.sampled_from([0, 1, 2, None, "1"]))
    names = [str(n) for n in s.conversion.choices.values()]
    return st.one_of(st.sampled_from(names), st.sampled_from(["nope", 1, None]))


@st.composite
def field_values(draw):
    frame_type = draw(st.sampled_from(TYPES))
    frame = CODEC._frames[frame_type]
    return frame_type, tuple(draw(_value(f)) for f in frame.value_fields)


@settings(max_examples=800)
@given(field_values(), st.integers(0, 14))
def test_encode_values_equals_encode(case, counter):
    frame_type, values = case
    fast, slow = _senders()
    frame_id = CODEC.frame_id(frame_type)
    fast._tx_counter[frame_id] = slow._tx_counter[frame_id] = counter
    names = [f.name for f in CODEC._frames[frame_type].value_fields]
    try:
        want = slow.encode(frame_type(**dict(zip(names, values))))
    except (EncodeError, TypeError) as exc:
        with pytest.raises(type(exc)) as refused:
            fast.encode_values(frame_type, values)
        assert str(refused.value) == str(exc)
    else:
        got = fast.encode_values(frame_type, values)
        assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == \
               (want.arbitration_id, want.is_extended_id, bytes(want.data))
        assert type(got.data) is type(want.data) is bytearray
    assert fast._tx_counter == slow._tx_counter
    payload = CODEC._frames[frame_type].encode_values(values, counter)  # the generated function alone
    if payload is not None:
        assert e2e.protect(payload, CODEC.data_id(frame_type)) == bytes(want.data)


readings = st.one_of(st.floats(-1e9, 1e9), st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5))


@settings(max_examples=1000)
@given(st.integers(0, 70000), st.fixed_dictionaries({n: readings for n in SENSOR_FIELDS}), st.booleans())
def test_encode_sensor_readings_equals_encode_sensors(k, values, saturate):
    fast, slow = _senders()
    sample = TransducerSample(sample_index=k, **values)
    try:
        want = slow.encode_sensors(sample, saturate=saturate)
    except EncodeError as exc:
        with pytest.raises(EncodeError) as refused:
            fast.encode_sensor_readings(k, sample, saturate=saturate)
        assert str(refused.value) == str(exc)
    else:
        got = fast.encode_sensor_readings(k, sample, saturate=saturate)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in want]
    assert fast._tx_counter == slow._tx_counter


@settings(max_examples=500)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 14)), max_size=60), st.integers(0, 13))
def test_counter_accept_next_is_the_common_case_of_check(events, max_lost):
    """accept_next then check (when it declines) == check alone, state and outcome."""
    fast, full = e2e.CounterCheck(max_lost=max_lost), e2e.CounterCheck(max_lost=max_lost)
    for frame_id, counter in events:
        try:
            full.check(frame_id, "F", counter)
            want = None
        except FrameError as exc:
            want = str(exc)
        try:
            if not fast.accept_next(frame_id, counter):
                fast.check(frame_id, "F", counter)
            got = None
        except FrameError as exc:
            got = str(exc)
        assert got == want
        assert fast._last == full._last and fast.lost == full.lost


@given(st.binary(min_size=2, max_size=8), st.integers(0, 0xFFFF))
def test_protected_is_protect(payload, data_id):
    out = e2e.protected(payload, data_id)
    assert type(out) is bytearray and bytes(out) == e2e.protect(payload, data_id)


@st.composite
def sensor_frame_stream(draw):
    """Sensor frames of a few samples, shuffled, repeated and dropped: what the assembler sees."""
    out = []
    for k in draw(st.lists(st.integers(0, 600), min_size=1, max_size=12)):
        parts = [SensorHydraulic(sample_index_low=k % 256, p_a=1.0 * k, p_b=2.0, p_s=3.0),
                 SensorMotion(sample_index_low=k % 256, x_p=0.1, v_p=0.2, x_v=0.3),
                 SensorForce(sample_index=k, f_cell=4.0, p_t=5.0)]
        out += draw(st.lists(st.sampled_from(parts), max_size=4)) if draw(st.booleans()) else parts
    return out


@settings(max_examples=500)
@given(sensor_frame_stream())
def test_assembler_values_path_equals_the_frame_path(stream):
    by_frame, by_values = SampleAssembler(), SampleAssembler()
    for frame in stream:
        kind, low, values = KIND_OF[type(frame)], index_low(frame), CODEC.field_values(frame)
        assert by_frame.conflicts_with(frame) == by_values.conflicts(kind, low)
        try:
            want = by_frame.add(frame)
        except SampleMismatchError as exc:
            with pytest.raises(SampleMismatchError) as refused:
                by_values.add_values(kind, low, values)
            assert (str(refused.value), refused.value.kind) == (str(exc), exc.kind)
            continue
        got = by_values.add_values(kind, low, values)
        if want is None:
            assert got is None
        else:
            assert got == (want.sample_index, want.p_a, want.p_b, want.p_s, want.p_t, want.x_p, want.v_p, want.x_v,
                           want.f_cell)
        assert by_frame.empty == by_values.empty


def test_record_maker_builds_what_the_class_builds():
    from firmware_py.force_loop import ControlOutput, SensorSample
    from firmware_py.records import record_maker

    for cls in (SensorSample, ControlOutput, ValveCommand):
        names = [f.name for f in dataclasses.fields(cls)]
        values = [float(i) for i in range(len(names))]
        made = record_maker(cls)(*values)
        built = cls(**dict(zip(names, values)))
        assert type(made) is cls and made == built and hash(made) == hash(built) and repr(made) == repr(built)
        with pytest.raises(dataclasses.FrozenInstanceError):
            made.__setattr__(names[0], 1.0)
    with pytest.raises(TypeError):
        record_maker(object)  # not a frozen dataclass


# -- the firmware's frame handler: the hot path against the path through the frame objects -------

def _closed_loop_frames(seconds: float = 0.3) -> list[can.Message]:
    from dbc import BenchCommand, BenchReference
    from dbc.frames import SENSOR_FRAME_TYPES
    from hil.in_process import run_scenario
    from hil.scenarios import get_scenario

    run = run_scenario(get_scenario("ff-sine"), duration_s=seconds, record_frames=True)
    ids = {CODEC.frame_id(t) for t in (*SENSOR_FRAME_TYPES, BenchCommand, BenchReference)}
    return [m for m in run.frames if m.arbitration_id in ids]


RECORDED = None


def _recorded() -> list[can.Message]:
    global RECORDED
    if RECORDED is None:
        RECORDED = _closed_loop_frames()
    return RECORDED


def _mangle(msg: can.Message, how: int, rnd) -> can.Message:
    data = bytearray(msg.data)
    if how == 1:  # one bit flipped
        i = rnd.randrange(len(data) * 8)
        data[i // 8] ^= 1 << (i % 8)
    elif how == 2:  # a random payload with a valid CRC: ranges, counters, indices at random
        frame = CODEC._by_id[msg.arbitration_id]
        data = bytearray(e2e.protect(bytes(rnd.getrandbits(8) for _ in range(len(data))), frame.data_id))
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=False,
                       data=data)


@pytest.mark.parametrize("seed", range(12))
def test_firmware_hot_path_answers_as_the_frame_path(seed):
    """Two handlers fed the same frames (a recorded closed loop, some frames corrupted, dropped
    or repeated): one with the codec's hot path, one through the frame dataclasses. Same
    answers, bit for bit, same counters, same state."""
    from hil.closed_loop import controller_config_for
    from hil.scenarios import get_scenario
    from firmware_py.frame_io import FirmwareFrames

    rnd = random.Random(seed)
    bad_fraction = (0.0, 0.002, 0.02, 0.2)[seed % 4]
    config = controller_config_for(get_scenario("ff-sine"))
    fast = FirmwareFrames(config, mode="realtime", log=io.StringIO())
    slow = FirmwareFrames(config, mode="realtime", log=io.StringIO())
    slow._sensor_path = {}  # every frame through codec.decode and the frame dataclasses
    for msg in _recorded():
        copies = [msg]
        if rnd.random() < bad_fraction:
            copies = rnd.choice([[], [msg, msg], [_mangle(msg, 1, rnd)], [_mangle(msg, 2, rnd)]])
        for m in copies:
            twin = can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, is_extended_id=False,
                               data=bytearray(m.data))
            a, b = fast.on_message(m, m.timestamp), slow.on_message(twin, m.timestamp)
            assert [(x.arbitration_id, bytes(x.data)) for x in a] == [(x.arbitration_id, bytes(x.data)) for x in b]
        t = msg.timestamp + 0.0005
        a, b = fast.on_timer(t), slow.on_timer(t)
        assert [(x.arbitration_id, bytes(x.data)) for x in a] == [(x.arbitration_id, bytes(x.data)) for x in b]
    assert fast.stats == slow.stats and fast.samples == slow.samples
    assert fast.sup.state == slow.sup.state and fast.sup.trips == slow.sup.trips
    assert fast.last_command == slow.last_command


def test_firmware_deferred_follow_up_sends_the_same_frames_in_the_same_order():
    from hil.closed_loop import controller_config_for
    from hil.scenarios import get_scenario
    from firmware_py.frame_io import FirmwareFrames

    config = controller_config_for(get_scenario("ff-sine"))
    at_once = FirmwareFrames(config, mode="realtime", log=io.StringIO())
    deferred = FirmwareFrames(config, mode="realtime", log=io.StringIO())
    deferred.defer_follow_up = True
    answers = 0
    for msg in _recorded():
        a = at_once.on_message(msg, msg.timestamp)
        b = deferred.on_message(msg, msg.timestamp)
        if b and b[0].arbitration_id == CODEC.frame_id(ValveCommand):
            assert len(b) == 1
            answers += 1
        b += deferred.follow_up(msg.timestamp)
        assert [(x.arbitration_id, bytes(x.data)) for x in a] == [(x.arbitration_id, bytes(x.data)) for x in b]
    assert answers > 200 and deferred.follow_up(0.0) == []


def test_frame_types_all_have_a_hot_path():
    assert set(TYPES) == set(FRAME_TYPES)
    for frame_type in TYPES:
        frame = CODEC._frames[frame_type]
        assert [f.name for f in frame.value_fields] == [f.name for f in dataclasses.fields(frame_type)]
