"""SocketCAN smoke test: python-can's socketcan interface on vcan0, two buses on one channel.

Skipped, with the reason, where vcan0 is not up; ``make test-vcan`` runs it in a small VM
(hil/vcan_vm.py). The ping-pong latency is reported, not checked: it is a figure, not a law.
"""

from __future__ import annotations

import statistics
import time

import can
import pytest

from hil.vcan_vm import host_vcan_problem

CHANNEL = "vcan0"
_PROBLEM = host_vcan_problem(CHANNEL)

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(_PROBLEM is not None, reason=f"SocketCAN: {_PROBLEM}"),
]

# This module's frames, so that other traffic on vcan0 cannot disturb it.
STD_BASE, STD_MASK = 0x6A0, 0x7F0
EXT_BASE, EXT_MASK = 0x1ABCDE00, 0x1FFFFF00
OWN_FILTERS = [
    {"can_id": STD_BASE, "can_mask": STD_MASK, "extended": False},
    {"can_id": EXT_BASE, "can_mask": EXT_MASK, "extended": True},
]
RECV_TIMEOUT_S = 5.0  # generous: Python in the TCG VM runs ~16x slower than on the host


def _open(filters=OWN_FILTERS) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, can_filters=filters)


@pytest.fixture
def buses():
    a, b = _open(), _open()
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize(("arbitration_id", "is_extended_id", "data"), [
    (STD_BASE + 1, False, b"\x01\x02"),
    (EXT_BASE + 5, True, bytes(range(8))),
    (STD_BASE + 2, False, b""),
])
def test_a_frame_sent_on_one_bus_arrives_on_the_other_unchanged(buses, arbitration_id,
                                                               is_extended_id, data):
    a, b = buses
    a.send(can.Message(arbitration_id=arbitration_id, is_extended_id=is_extended_id, data=data))
    got = b.recv(timeout=RECV_TIMEOUT_S)
    assert got is not None
    assert (got.arbitration_id, got.is_extended_id, bytes(got.data), got.dlc) == (
        arbitration_id, is_extended_id, data, len(data))
    assert got.channel == CHANNEL


def test_the_sender_does_not_receive_its_own_frame(buses):
    a, b = buses
    a.send(can.Message(arbitration_id=STD_BASE + 3, is_extended_id=False, data=b"\xaa"))
    assert b.recv(timeout=RECV_TIMEOUT_S) is not None
    assert a.recv(timeout=0.2) is None


def test_kernel_filters_pass_only_the_matching_id(buses):
    a, _ = buses
    only_6a5 = _open([{"can_id": STD_BASE + 5, "can_mask": 0x7FF, "extended": False}])
    try:
        for offset in (4, 5, 6):
            a.send(can.Message(arbitration_id=STD_BASE + offset, is_extended_id=False,
                               data=[offset]))
        got = only_6a5.recv(timeout=RECV_TIMEOUT_S)
        assert (got.arbitration_id, bytes(got.data)) == (STD_BASE + 5, b"\x05")
        assert only_6a5.recv(timeout=0.2) is None
    finally:
        only_6a5.shutdown()


def test_a_burst_of_frames_arrives_complete_and_in_order(buses):
    a, b = buses
    count = 200
    for i in range(count):
        a.send(can.Message(arbitration_id=STD_BASE + 7, is_extended_id=False,
                           data=i.to_bytes(2, "big")))
    received = []
    while len(received) < count and (msg := b.recv(timeout=RECV_TIMEOUT_S)) is not None:
        received.append(int.from_bytes(msg.data, "big"))
    assert received == list(range(count))


def test_ping_pong_round_trip_latency_is_reported(buses, capsys, record_property):
    a, b = buses
    rounds = 200
    round_trips_s = []
    for i in range(rounds):
        payload = i.to_bytes(4, "big")
        t0 = time.perf_counter()
        a.send(can.Message(arbitration_id=STD_BASE + 8, is_extended_id=False, data=payload))
        ping = b.recv(timeout=RECV_TIMEOUT_S)
        b.send(can.Message(arbitration_id=STD_BASE + 9, is_extended_id=False, data=ping.data))
        pong = a.recv(timeout=RECV_TIMEOUT_S)
        round_trips_s.append(time.perf_counter() - t0)
        assert (pong.arbitration_id, bytes(pong.data)) == (STD_BASE + 9, payload)
    ms = sorted(1e3 * t for t in round_trips_s)
    median, p99 = statistics.median(ms), ms[int(0.99 * (len(ms) - 1))]
    record_property("ping_pong_ms_median", median)
    record_property("ping_pong_ms_p99", p99)
    with capsys.disabled():
        print(f"\n{CHANNEL} ping-pong round trip over {rounds} rounds: median {median:.3f} ms, "
              f"p99 {p99:.3f} ms, max {ms[-1]:.3f} ms")
