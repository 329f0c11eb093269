"""CompiledMessage against cantools 45.1, on the bench DBC and on random messages: the same decoded
values (and Python types), the same payload bytes, and a refusal wherever cantools refuses."""

import math
import re
import struct

import cantools
import pytest
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion
from cantools.database.errors import DecodeError
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.compiled_message import CompiledMessage
from dbc.database import load_database
from dbc.errors import EncodeError

BENCH = load_database().messages
COMPILED = {m.name: CompiledMessage(m) for m in BENCH}


def same(a, b) -> bool:
    """Equal and of the same type; floats to the bit (-0.0 is not 0.0, NaN is NaN)."""
    if type(a) is not type(b):
        return False
    return struct.pack(">d", a) == struct.pack(">d", b) if type(a) is float else a == b


def assert_same_decode(message: Message, compiled: CompiledMessage, data: bytes) -> None:
    expected = message.decode(data, decode_choices=False, scaling=True)
    got = compiled.decode(data)
    assert list(got) == list(expected)
    assert all(same(got[k], expected[k]) for k in expected), (got, expected)
    raw = message.decode(data, decode_choices=False, scaling=False)
    assert all(map(same, compiled.decode_raw(data), raw.values()))


def assert_same_encode(message: Message, compiled: CompiledMessage, values: dict) -> bytes | None:
    """The payload of both, or both refuse: ours with an EncodeError naming a signal, the same
    one as cantools' range check when that refused."""
    try:
        expected = message.encode(values, strict=True, padding=False)
    except Exception as e:  # noqa: BLE001 (EncodeError, KeyError, OverflowError, ...)
        with pytest.raises(EncodeError) as refused:
            compiled.encode(values)
        assert refused.value.signal in {*values, *compiled.signal_names}
        if named := re.match(r'Expected signal "([^"]+)"', str(e)):
            assert refused.value.signal == named[1]
        return None
    assert compiled.encode(values) == expected
    return expected


def payloads(message: Message) -> st.SearchStrategy:
    return st.binary(min_size=message.length, max_size=message.length)


# -- the bench DBC --------------------------------------------------------------------------------

def integer_valued(signal: Signal) -> bool:
    return signal.conversion.scale == 1 and not signal.conversion.is_float


def bench_values(message: Message) -> st.SearchStrategy:
    """Physical values cantools accepts: within [minimum, maximum], ints too for integer signals."""
    def value(s: Signal) -> st.SearchStrategy:
        floats = st.floats(s.minimum, s.maximum)
        if integer_valued(s):
            return st.integers(math.ceil(s.minimum), math.floor(s.maximum)) | floats
        return floats
    return st.fixed_dictionaries({s.name: value(s) for s in message.signals})


@settings(max_examples=1000)
@given(st.sampled_from(BENCH), st.data())
def test_bench_decode_equals_cantools(message, data):
    assert_same_decode(message, COMPILED[message.name], data.draw(payloads(message)))


@settings(max_examples=300)
@given(st.sampled_from(BENCH), st.data())
def test_bench_encode_equals_cantools(message, data):
    values = data.draw(bench_values(message))
    assert assert_same_encode(message, COMPILED[message.name], values) is not None


@settings(max_examples=200)
@given(st.sampled_from(BENCH), st.data())
def test_bench_round_trip(message, data):
    compiled, values = COMPILED[message.name], data.draw(bench_values(message))
    payload = compiled.encode(values)
    decoded = compiled.decode(payload)
    for s in message.signals:  # within half a step
        assert abs(decoded[s.name] - values[s.name]) <= abs(s.conversion.scale) * (0.5 + 1e-9)
    assert compiled.encode_raw(compiled.decode_raw(payload)) == payload


@pytest.mark.parametrize("message", BENCH, ids=lambda m: m.name)
def test_bench_refusals_name_the_signal(message):
    compiled = COMPILED[message.name]
    middles = [(s, (s.minimum + s.maximum) / 2) for s in message.signals]
    good = {s.name: round(v) if integer_valued(s) else v for s, v in middles}
    assert compiled.encode(good) == message.encode(good)
    for s in message.signals:
        step = 2 * abs(s.conversion.scale)
        for bad in (s.maximum + step, s.minimum - step, math.nan, math.inf, None, "x", 1j):
            values = {**good, s.name: bad}
            assert assert_same_encode(message, compiled, values) is None, (s.name, bad)
            with pytest.raises(EncodeError, match=rf"\.{s.name}:"):
                compiled.encode(values)
        missing = {k: v for k, v in good.items() if k != s.name}
        with pytest.raises(EncodeError, match=rf"\.{s.name}: required"):
            compiled.encode(missing)
    assert assert_same_encode(message, compiled, {**good, "NoSuchSignal": 1}) is None


def test_bench_payload_length():
    message = BENCH[0]
    compiled, payload = COMPILED[message.name], bytes(range(message.length + 3))
    assert compiled.decode(payload) == message.decode(payload, decode_choices=False)
    with pytest.raises(DecodeError):
        compiled.decode(payload[:message.length - 1])


def test_multiplexed_refused():
    db = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_: A\nBO_ 1 Mux: 8 A\n'
        ' SG_ Selector M : 0|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ Low m0 : 8|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ High m1 : 8|16@1+ (1,0) [0|65535] "" A\n', database_format="dbc")
    with pytest.raises(ValueError, match="multiplexed messages are not supported"):
        CompiledMessage(db.get_message_by_name("Mux"))


@pytest.mark.parametrize("layout, value", [
    (dict(length=32, conversion=BaseConversion.factory(1, 0, None, True)), 1e39),  # float32: inf
    (dict(length=32, conversion=BaseConversion.factory(1, 0, None, True)), -3.4028235677973366e38),
    (dict(length=64, conversion=BaseConversion.factory(2, 0)), 2 * (2**60 + 1)),  # exact divmod
    (dict(length=64, conversion=BaseConversion.factory(3, -7)), 3 * (2**62 + 5) - 7),
    (dict(length=8, conversion=BaseConversion.factory(1, 0, {300: "x"}), minimum=0, maximum=255),
     300),  # a value-table entry out of range is accepted, then does not fit its 8 bits
    (dict(length=16, conversion=BaseConversion.factory(-0.25, 0, None, True)), -0.0),
    (dict(length=16, is_signed=True, conversion=BaseConversion.factory(-0.25, 0)), 0.0),  # -0.0
    (dict(length=16, conversion=BaseConversion.factory(0.5, 0.0)), 2.25),  # half to even
])
def test_cantools_corners(layout, value):
    message = Message(1, "Corner", 8, [Signal("S", 0, **layout)])
    compiled = CompiledMessage(message)
    assert_same_encode(message, compiled, {"S": value})
    assert_same_decode(message, compiled, bytes([0x80] * 8))


# -- random messages ------------------------------------------------------------------------------

SCALES = (1, 1.0, 2, 2.0, -1, 10, 0.5, 0.1, 0.01, 0.005, 0.0003051850947599719, -0.25, 1e-9, 3)
OFFSETS = (0, 0.0, -0.0, -40, 100, -0.5, 1.5, -273.15, 1e3, -2**40)
CHOICES = (None, None, None, {0: "off", 1: "on"}, {-1: "low", 3: "high"}, {255: "other", 300: "x"})
SPECIAL = (0, 0.0, -0.0, 0.5, -1, 2**53 + 1, 1e39, -1e39, 3.4028235677973366e38, math.inf, math.nan)


def layout_bits(big_endian: bool, position: int, length: int) -> set[int]:
    """Bits (8 * byte + bit, bit 0 = LSB) of a signal from ``position``: its LSB (Intel) or its MSB
    in network order (Motorola), where bit 0 is the MSB of byte 0."""
    if not big_endian:
        return set(range(position, position + length))
    return {8 * (q // 8) + 7 - q % 8 for q in range(position, position + length)}


def raw_range(signal: Signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


@st.composite
def signals(draw, name: str, position: int, room: int, big_endian: bool) -> Signal:
    """A signal of random length (<= room bits), signedness, float-ness, scaling and range."""
    floats = [n for n in (32, 64) if n <= room]
    is_float = bool(floats) and draw(st.integers(0, 4)) == 0
    edges = [n for n in (1, 8, 16, 32, 53, 54, 63, 64) if n <= room]  # float and int precision
    length = draw(st.sampled_from(floats) if is_float
                  else st.integers(1, min(64, room)) | st.sampled_from(edges))
    sign = -1 if length % 2 else 1
    scale = draw(st.sampled_from(SCALES) | st.floats(1e-9, 1e3).map(lambda x: sign * x))
    offset = draw(st.sampled_from(OFFSETS) | st.floats(-1e6, 1e6))
    choices = None if is_float else draw(st.sampled_from(CHOICES))
    conversion = BaseConversion.factory(scale, offset, choices, is_float)
    start = 8 * (position // 8) + 7 - position % 8 if big_endian else position
    signal = Signal(name, start, length, "big_endian" if big_endian else "little_endian",
                    is_signed=draw(st.booleans()), conversion=conversion)
    bounds = draw(st.sampled_from(["none", "raw", "random"]))
    if bounds == "raw" and not is_float:
        ends = [conversion.raw_to_scaled(r, decode_choices=False) for r in raw_range(signal)]
        signal.minimum, signal.maximum = min(ends), max(ends)
    elif bounds == "random":
        ends = draw(st.tuples(st.floats(-1e6, 1e6), st.integers(-10**6, 10**6)))
        signal.minimum, signal.maximum = sorted(ends)
    return signal


@st.composite
def messages(draw, most: int = 6) -> Message:
    """A message of 1..8 bytes (or 64, CAN FD) with up to ``most`` random signals that do not
    overlap."""
    length = 64 if draw(st.integers(0, 9)) == 0 else draw(st.integers(1, 8))
    used, found = set(), []
    for i in range(draw(st.integers(0, most))):
        big_endian, position = draw(st.booleans()), draw(st.integers(0, 8 * length - 1))
        signal = draw(signals(f"S{i}", position, 8 * length - position, big_endian))
        bits = layout_bits(big_endian, position, signal.length)
        if not bits & used:
            used |= bits
            found.append(signal)
    return Message(0x123, "Random", length, found, is_fd=length > 8, strict=True)


def raw_value(signal: Signal) -> st.SearchStrategy:
    if signal.conversion.is_float:
        return st.floats(width=signal.length)
    return st.integers(*raw_range(signal))


def scaled(signal: Signal, raw: int | float) -> int | float:
    return signal.conversion.raw_to_scaled(raw, decode_choices=False)


def physical_value(signal: Signal) -> st.SearchStrategy:
    """Values about the signal's range and beyond (of its raws and its value table), of both
    types, non-finite ones and float32 overflows included."""
    raws = raw_value(signal) | st.sampled_from([*(signal.conversion.choices or {0: ""})])
    return (raws.map(lambda r: scaled(signal, r)) | st.floats() | st.integers(-2**70, 2**70)
            | st.sampled_from(SPECIAL))


def physical_values(message: Message) -> st.SearchStrategy:
    return st.fixed_dictionaries({s.name: physical_value(s) for s in message.signals})


@settings(max_examples=150)
@given(messages(), st.data())
def test_random_decode_equals_cantools(message, data):
    compiled = CompiledMessage(message)
    for _ in range(3):
        assert_same_decode(message, compiled, data.draw(payloads(message)))


@pytest.mark.parametrize("most", [6, 1])  # one signal alone: its corner values are not refused
@settings(max_examples=150)                # for another signal's sake
@given(data=st.data())
def test_random_encode_equals_cantools(most, data):
    """Physical values of raws in range (refused by both when out of [minimum, maximum]), and
    values about and beyond the range, of both types."""
    message = data.draw(messages(most))
    compiled = CompiledMessage(message)
    raws = data.draw(st.tuples(*map(raw_value, message.signals)))
    in_range = {s.name: scaled(s, r) for s, r in zip(message.signals, raws)}
    assert_same_encode(message, compiled, in_range)
    for _ in range(2):
        assert_same_encode(message, compiled, data.draw(physical_values(message)))


@settings(max_examples=150)
@given(messages(), st.data())
def test_random_round_trip(message, data):
    compiled, payload = CompiledMessage(message), data.draw(payloads(message))
    raws = message.decode(payload, decode_choices=False, scaling=False)
    expected = message.encode(raws, scaling=False, strict=False)
    assert compiled.encode_raw(compiled.decode_raw(payload)) == expected
    payload = compiled.encode_raw(data.draw(st.tuples(*map(raw_value, message.signals))))
    assert compiled.encode_raw(compiled.decode_raw(payload)) == payload
    assert_same_encode(message, compiled, compiled.decode(payload))


@settings(max_examples=100)
@given(messages(), st.data())
def test_random_out_of_range_refused(message, data):
    bounded = [s for s in message.signals if s.maximum is not None]
    if not bounded:
        return
    compiled, signal = CompiledMessage(message), data.draw(st.sampled_from(bounded))
    values = data.draw(physical_values(message))
    too_big = signal.maximum + 2 * abs(signal.conversion.scale) + 1 + abs(signal.maximum) * 1e-9
    values[signal.name] = too_big
    try:
        raw = signal.conversion.numeric_scaled_to_raw(too_big)
    except ArithmeticError:
        raw = None
    if raw not in (signal.conversion.choices or {}):  # a value-table entry skips the range check
        with pytest.raises(Exception):  # noqa: B017 (whichever cantools raises first)
            message.encode(values, strict=True)
        assert assert_same_encode(message, compiled, values) is None
