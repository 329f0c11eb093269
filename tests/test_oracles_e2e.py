"""AUTOSAR E2E profile 1 against oracles written here (issue 13): exhaustive where it is cheap.

- every one-byte corruption of every bench frame type (each byte, the CRC byte 0 included, each
  of the 255 non-zero error patterns) is refused by the codec's CRC check;
- the CRC is profile 1's: the SAE J1850 polynomial 0x1D over the data ID's low and high byte and
  bytes 1.. of the payload, from 0x00 and not inverted (AUTOSAR chains Crc_CalculateCRC8 from
  start value 0xFF with IsFirstCall FALSE, i.e. from 0x00, and E2E_P01 inverts the inverted
  result back), computed bit by bit here, not by the library;
- the receiver's alive-counter check, for every pair (last counter, received counter) and every
  tolerance, against its rule: delta = (received - last) mod 15; 0 is 'repeated' (state kept),
  delta - 1 > max_lost is 'skipped' (resynchronised on the received one), else accepted with
  delta - 1 frames counted as lost.
"""

from __future__ import annotations

import itertools

import can
import pytest

from dbc import BenchCodec, E2ECounterError, E2ECrcError
from dbc.e2e_protection import COUNTER_MODULO, CounterCheck, crc_is_valid, protect, protected
from dbc.frames import (FRAME_TYPES, SENSOR_FRAME_TYPES, AmplitudeControl, BenchCommand, BenchReference,
                        ControllerStatus, HydraulicCommand, LawAdaptation, LoopTiming, ProgramStatus, SupervisorStatus,
                        TransducerSample, ValveCommand)

CODEC = BenchCodec()  # one codec: building one costs 0.3 s
SAMPLE = TransducerSample(sample_index=1234, p_a=120e5, p_b=90e5, p_s=250e5, p_t=1e5, x_p=-0.075,
                          v_p=0.01, x_v=0.2, f_cell=30e3)


VALUES = (
    ValveCommand(u_v=-0.3, enable=True, sample_index=1234),
    HydraulicCommand(level="high", sample_index=4321),
    ControllerStatus(state="active", law="ff", switch="spool", feedback="pressure", saturated=False,
                     branch=1, fault_code=0, error=-12.5, f_ref=30e3),
    SupervisorStatus(hydraulic_state="high"),
    LoopTiming(median_us=310, p99_us=700, max_us=1200, deadline_misses=3),
    LawAdaptation(kv_ratio=0.6993, kv_adapting=True),
    AmplitudeControl(mode="amplitude_phase", amplitude_gain=1.042, mean_correction=-120.0, phase_lead=0.2094),
    ProgramStatus(state="paused", program_id=7, cycles=1_000_000, time_left_s=3600),
    BenchCommand(enable=True, law="ff", reference_mode="sine", hydraulic_request="high"),
    BenchReference(amplitude=30e3, frequency=1.0, offset=-5e3),
)


def one_of_each_frame() -> dict[type, can.Message]:
    """A valid message of each of the bench's frame types; counters at 2 (byte 1's nibble not 0)."""
    sender, messages = BenchCodec(), {}
    for _ in range(3):
        for value in VALUES:
            messages[type(value)] = sender.encode(value)
        for frame_type, msg in zip(SENSOR_FRAME_TYPES, sender.encode_sensors(SAMPLE)):
            messages[frame_type] = msg
    return messages


MESSAGES = one_of_each_frame()


def test_every_frame_type_is_covered_and_decodes_intact():
    assert set(MESSAGES) == set(FRAME_TYPES)
    for frame_type, msg in MESSAGES.items():
        assert type(CODEC.decode(msg, check_counter=False)) is frame_type


@pytest.mark.parametrize("frame_type", FRAME_TYPES, ids=lambda t: t.__name__)
def test_every_one_byte_corruption_is_refused_by_the_crc(frame_type):
    """A CRC of degree 8 with a non-zero constant term detects every burst of up to 8 bits."""
    msg = MESSAGES[frame_type]
    name = CODEC.frame_name(msg.arbitration_id)
    data = bytes(msg.data)
    refused = 0
    for byte, pattern in itertools.product(range(len(data)), range(1, 256)):
        corrupted = bytearray(data)
        corrupted[byte] ^= pattern
        bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(corrupted))
        with pytest.raises(E2ECrcError) as err:
            CODEC.decode(bad, check_counter=False)
        assert err.value.frame == name and "E2E CRC" in str(err.value)
        assert not crc_is_valid(bytes(corrupted), CODEC.data_id(frame_type))
        refused += 1
    assert refused == 255 * len(data)  # 2040 for the 8-byte frames, 1530 and 510 for the others


# --- the CRC itself --------------------------------------------------------------------------

def crc8(data: bytes, init: int, xor_out: int) -> int:
    """MSB-first CRC-8 with the SAE J1850 polynomial x^8 + x^4 + x^3 + x^2 + 1 (0x1D)."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xor_out


def profile_1_crc(data_id: int, payload: bytes) -> int:
    return crc8(bytes([data_id & 0xFF, data_id >> 8]) + payload[1:], 0x00, 0x00)


def test_the_bit_by_bit_crc_is_sae_j1850():
    assert crc8(b"123456789", 0xFF, 0xFF) == 0x4B  # the catalogue's check value of CRC-8/SAE-J1850


@pytest.mark.parametrize("frame_type", FRAME_TYPES, ids=lambda t: t.__name__)
def test_byte_0_is_the_profile_1_crc_of_every_frame(frame_type):
    data = bytes(MESSAGES[frame_type].data)
    assert data[0] == profile_1_crc(CODEC.data_id(frame_type), data)


@pytest.mark.parametrize("counter", range(COUNTER_MODULO))
def test_protect_writes_the_crc_and_leaves_the_counter_and_payload_alone(counter):
    data_id = CODEC.data_id(ValveCommand)
    payload = bytes([0, 0x10 | counter, 0x70, 0x11, 0x00, 0x20])
    sealed = protect(payload, data_id)
    assert type(sealed) is bytes
    assert sealed[1:] == payload[1:]  # the counter nibble is the caller's: not incremented
    assert sealed[0] == profile_1_crc(data_id, payload)
    also = protected(payload, data_id)
    assert type(also) is bytearray and bytes(also) == sealed
    assert crc_is_valid(sealed, data_id) and crc_is_valid(bytes(also), data_id)
    assert not crc_is_valid(sealed, data_id ^ 0x0100)  # the high byte of the data ID counts
    assert not crc_is_valid(sealed, data_id ^ 0x0001)  # ... and the low one


def test_a_stream_counts_0_to_14_and_wraps():
    sender = BenchCodec()
    counters = [sender.encode(ValveCommand(u_v=0.0, sample_index=k)).data[1] & 0x0F for k in range(32)]
    assert counters == [k % 15 for k in range(32)]


# --- the alive counter -----------------------------------------------------------------------

FRAME_ID, NAME = 0x100, "ValveCommand"


def expected_outcome(last: int, counter: int, max_lost: int):
    delta = (counter - last) % COUNTER_MODULO
    if delta == 0:
        return "repeated", 0
    if delta - 1 > max_lost:
        return "skipped", delta - 1
    return "accepted", delta - 1


@pytest.mark.parametrize("max_lost", range(COUNTER_MODULO - 1))
def test_the_counter_check_of_every_pair_follows_the_rule(max_lost):
    for last, counter in itertools.product(range(COUNTER_MODULO), repeat=2):
        check = CounterCheck(max_lost=max_lost)
        check.check(FRAME_ID, NAME, last)  # the first frame synchronises
        kind, lost = expected_outcome(last, counter, max_lost)
        if kind == "accepted":
            check.check(FRAME_ID, NAME, counter)
            assert check.lost == ({FRAME_ID: lost} if lost else {})
        else:
            with pytest.raises(E2ECounterError) as err:
                check.check(FRAME_ID, NAME, counter)
            e = err.value
            assert (e.frame, e.kind, e.previous, e.received, e.lost, e.tolerated) == (
                NAME, kind, last, counter, lost, max_lost)
            assert check.lost == {}
        # The state afterwards: a repeat keeps the last counter, anything else takes the new one.
        now = last if kind == "repeated" else counter
        assert check.accept_next(FRAME_ID, (now + 1) % COUNTER_MODULO)
        with pytest.raises(E2ECounterError, match="repeated"):
            check.check(FRAME_ID, NAME, (now + 1) % COUNTER_MODULO)


def test_error_messages_name_the_counters():
    check = CounterCheck(max_lost=1)
    check.check(FRAME_ID, NAME, 3)
    with pytest.raises(E2ECounterError, match=r"counter 3 repeated") as err:
        check.check(FRAME_ID, NAME, 3)
    assert err.value.frame == NAME
    with pytest.raises(E2ECounterError, match=r"jumped 3 -> 7: 3 frames lost, at most 1 tolerated"):
        check.check(FRAME_ID, NAME, 7)


def test_lost_frames_add_up_per_frame_id():
    check = CounterCheck(max_lost=2)
    for counter in (0, 2, 5, 6):  # one lost, then two
        check.check(FRAME_ID, NAME, counter)
    check.check(0x110, "SensorHydraulic", 9)
    check.check(0x110, "SensorHydraulic", 11)
    assert check.lost == {FRAME_ID: 3, 0x110: 1}


@pytest.mark.parametrize("last", range(COUNTER_MODULO))
def test_accept_next_takes_exactly_the_next_counter(last):
    for counter in range(COUNTER_MODULO):
        check = CounterCheck(max_lost=3)
        assert not check.accept_next(FRAME_ID, counter)  # nothing known yet: check() decides
        check.check(FRAME_ID, NAME, last)
        taken = check.accept_next(FRAME_ID, counter)
        assert taken == (counter == (last + 1) % COUNTER_MODULO)
        if not taken:  # declined: nothing changed, the last counter is still `last`
            with pytest.raises(E2ECounterError, match="repeated"):
                check.check(FRAME_ID, NAME, last)
        else:
            with pytest.raises(E2ECounterError, match="repeated"):
                check.check(FRAME_ID, NAME, counter)
        assert check.lost == {}
    assert not CounterCheck(max_lost=0).accept_next(0x111, 1)  # another id, unknown


def test_accept_next_is_per_frame_id():
    check = CounterCheck(max_lost=0)
    check.check(FRAME_ID, NAME, 4)
    check.check(0x110, "SensorHydraulic", 9)
    assert not check.accept_next(0x110, 5)
    assert check.accept_next(FRAME_ID, 5)
    assert check.accept_next(0x110, 10)


def test_reset_forgets_one_frame_id_or_all():
    check = CounterCheck(max_lost=0)
    check.check(FRAME_ID, NAME, 4)
    check.check(0x110, "SensorHydraulic", 9)
    check.reset(FRAME_ID)
    check.check(FRAME_ID, NAME, 12)  # resynchronised: any counter is accepted
    with pytest.raises(E2ECounterError, match="repeated"):
        check.check(0x110, "SensorHydraulic", 9)  # the other id kept its state
    check.reset(0x7FF)  # an id never seen: nothing happens
    check.reset()
    check.check(FRAME_ID, NAME, 1)
    check.check(0x110, "SensorHydraulic", 1)
    assert check.lost == {}


@pytest.mark.parametrize("max_lost", [-1, COUNTER_MODULO - 1, 99])
def test_the_tolerance_must_leave_a_repeat_detectable(max_lost):
    with pytest.raises(ValueError, match=r"max_lost must be in 0\.\.13, got " + str(max_lost)):
        CounterCheck(max_lost=max_lost)


@pytest.mark.parametrize("max_lost", [0, COUNTER_MODULO - 2])
def test_the_tolerance_range_is_inclusive(max_lost):
    assert CounterCheck(max_lost=max_lost).max_lost == max_lost
