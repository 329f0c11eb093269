"""AUTOSAR E2E profile 1 in the codec: corrupted, repeated, lost, stale, masqueraded and
mis-sized frames are refused with the FrameError that names frame and check."""

import dataclasses

import can
import pytest
from e2e.crc import calculate_crc8
from hypothesis import given
from hypothesis import strategies as st

from dbc import (
    COUNTER_MODULO,
    BenchCodec,
    BenchReference,
    E2ECounterError,
    E2ECrcError,
    EncodeError,
    FrameError,
    FrameLengthError,
    SensorForce,
    SensorHydraulic,
    SignalRangeError,
    TransducerSample,
    UnknownFrameError,
    ValveCommand,
    load_database,
)

SAMPLE = TransducerSample(sample_index=3, p_a=120e5, p_b=90e5, p_s=250e5, p_t=1e5, x_p=-0.075,
                          v_p=0.01, x_v=0.2, f_cell=30e3)


def _command(k: int) -> ValveCommand:
    return ValveCommand(u_v=0.1, enable=True, sample_index=k)


def _stream(n: int) -> list[can.Message]:
    sender = BenchCodec()
    return [sender.encode(_command(k)) for k in range(n)]


def _with_data(msg: can.Message, data: bytes, arbitration_id: int | None = None) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id if arbitration_id is None
                       else arbitration_id, is_extended_id=False, data=data)


def test_crc_is_profile_1_over_data_id_and_payload():
    """Byte 0 = CRC-8 SAE J1850 over data ID (low, high) and bytes 1.., as the DBC states."""
    codec = BenchCodec()
    data_id = codec.data_id(ValveCommand)
    data = bytes(codec.encode(_command(1)).data)
    crc = calculate_crc8(bytes([data_id & 0xFF, data_id >> 8]) + data[1:], start_value=0xFF,
                         first_call=False) ^ 0xFF
    assert data[0] == crc


def test_a_long_stream_with_counter_wrap_is_accepted():
    receiver = BenchCodec()
    got = [receiver.decode(m).sample_index for m in _stream(3 * COUNTER_MODULO + 2)]
    assert got == list(range(3 * COUNTER_MODULO + 2))
    assert receiver.lost_frames() == {}


# Every one-byte corruption of every frame type, exhaustively: tests/test_oracles_e2e.py.


def test_a_corrupted_frame_leaves_the_counter_state_alone():
    receiver = BenchCodec()
    first, second, third = _stream(3)
    receiver.decode(first)
    bad = bytearray(second.data)
    bad[3] ^= 0x01
    with pytest.raises(E2ECrcError):
        receiver.decode(_with_data(second, bytes(bad)))
    receiver.decode(second)  # the genuine frame still follows in sequence
    receiver.decode(third)


def test_a_repeated_frame_is_refused():
    receiver = BenchCodec()
    first, second = _stream(2)
    receiver.decode(first)
    receiver.decode(second)
    with pytest.raises(E2ECounterError) as err:
        receiver.decode(second)
    assert (err.value.kind, err.value.frame) == ("repeated", "ValveCommand")


@given(max_lost=st.integers(0, 4), lost=st.integers(0, 8))
def test_lost_frames_are_tolerated_up_to_the_configured_number(max_lost, lost):
    stream = _stream(lost + 2)
    receiver = BenchCodec(max_lost_frames=max_lost)
    receiver.decode(stream[0])
    if lost <= max_lost:
        assert receiver.decode(stream[-1]).sample_index == lost + 1
        assert receiver.lost_frames() == ({"ValveCommand": lost} if lost else {})
    else:
        with pytest.raises(E2ECounterError) as err:
            receiver.decode(stream[-1])
        assert (err.value.kind, err.value.lost, err.value.tolerated) == ("skipped", lost, max_lost)


def test_a_stale_frame_replayed_later_is_refused_and_the_stream_resynchronises():
    stream = _stream(8)
    receiver = BenchCodec(max_lost_frames=2)
    for msg in stream[:6]:
        receiver.decode(msg)
    with pytest.raises(E2ECounterError, match="stale") as err:
        receiver.decode(stream[2])  # replay of an old frame: the counter went backwards
    assert err.value.kind == "skipped"
    receiver.resync(ValveCommand)
    assert [receiver.decode(m).sample_index for m in stream[6:]] == [6, 7]


def test_counters_are_per_frame_id():
    """Four ids interleaved: each id's counter advances by one, so none is seen as lost."""
    sender, receiver = BenchCodec(), BenchCodec()
    echoes = []
    for k in range(20):  # more than the counter's 15 values: it wraps on every id
        for msg in sender.encode_sensors(SAMPLE):
            receiver.decode(msg)
        echoes.append(receiver.decode(sender.encode(_command(k))).sample_index)
    assert echoes == list(range(20))
    assert receiver.lost_frames() == {}


def test_a_frame_under_another_identifier_is_a_masquerade():
    """SensorForce's payload sent as SensorHydraulic (same DLC): the data IDs differ."""
    codec = BenchCodec()
    force = codec.encode_sensors(SAMPLE)[2]
    fake = _with_data(force, bytes(force.data), arbitration_id=codec.frame_id(SensorHydraulic))
    with pytest.raises(E2ECrcError, match="SensorHydraulic"):
        BenchCodec().decode(fake)


def test_a_sender_with_the_wrong_data_id_is_refused():
    wrong = load_database()
    wrong.get_message_by_name("ValveCommand").dbc.attributes["E2EDataID"].value = 0x1234
    msg = BenchCodec(database=wrong).encode(_command(0))
    with pytest.raises(E2ECrcError, match="ValveCommand"):
        BenchCodec().decode(msg)


@pytest.mark.parametrize("length", [0, 5, 6, 7])
def test_a_frame_of_the_wrong_length_is_refused(length):
    msg = _stream(1)[0]  # DLC 8
    data = bytes(msg.data)[:length]
    with pytest.raises(FrameLengthError) as err:
        BenchCodec().decode(_with_data(msg, data))
    assert (err.value.frame, err.value.expected, err.value.received) == ("ValveCommand", 8,
                                                                         length)


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)),
    can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)),
    can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8),
])
def test_frames_the_dbc_does_not_define_are_refused(msg):
    with pytest.raises(UnknownFrameError):
        BenchCodec().decode(msg)


def test_a_well_protected_value_outside_the_dbc_range_is_refused():
    """A sender whose DBC allows 655 bar: its frames pass E2E but fail our range check."""
    loose = load_database()
    loose.get_message_by_name("SensorHydraulic").get_signal_by_name("PressureA").maximum = 655.0
    sample = dataclasses.replace(SAMPLE, p_a=500e5)
    msg = BenchCodec(database=loose).encode_sensors(sample)[0]
    with pytest.raises(SignalRangeError, match="PressureA"):
        BenchCodec().decode(msg)


def test_a_refused_encoding_consumes_no_counter():
    sender, receiver = BenchCodec(max_lost_frames=0), BenchCodec(max_lost_frames=0)
    receiver.decode(sender.encode(BenchReference(amplitude=30e3, frequency=1.0)))
    with pytest.raises(EncodeError):
        sender.encode(BenchReference(amplitude=300e3, frequency=1.0))
    receiver.decode(sender.encode(BenchReference(amplitude=30e3, frequency=1.0)))


def test_typed_decoders_refuse_other_frames():
    msg = BenchCodec().encode(SensorForce(sample_index=1, f_cell=0.0, p_t=1e5))
    with pytest.raises(FrameError, match="expected ValveCommand"):
        BenchCodec().decode_valve_command(msg)
