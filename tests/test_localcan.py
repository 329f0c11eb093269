"""The local CAN bus (``localcan``, python-can interface ``local``) through python-can's API.

Every test uses its own base directory, so tests never share a channel. Nothing here asserts
speed: a stuck receiver is checked by counting frames, not by timing sends.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from localcan import LocalBus, sockets

RECV_S = 2.0  # generous: a frame normally arrives within microseconds
FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]


@pytest.fixture
def bus_dir(tmp_path):
    return tmp_path


@pytest.fixture
def open_bus(bus_dir):
    """open_bus(channel="ch", **kwargs) -> a LocalBus in this test's directory, shut down at the end."""
    opened = []

    def _open(channel="ch", **kwargs):
        bus = can.Bus(interface="local", channel=channel, directory=bus_dir, **kwargs)
        opened.append(bus)
        return bus

    yield _open
    for bus in opened:
        bus.shutdown()


def frame(i: int, arbitration_id: int = 0x100) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=i.to_bytes(4, "little"))


def index(msg: can.Message) -> int:
    return int.from_bytes(msg.data[:4], "little")


def drain(bus: can.BusABC, timeout: float = 0.05) -> list[can.Message]:
    """Every frame that arrives until ``timeout`` s pass without one."""
    got = []
    while (msg := bus.recv(timeout)) is not None:
        got.append(msg)
    return got


def recv_n(bus: can.BusABC, n: int) -> list[can.Message]:
    got = []
    while len(got) < n and (msg := bus.recv(RECV_S)) is not None:
        got.append(msg)
    return got


def queue_capacity_frames() -> int:
    """About how many frames one peer's queue holds on this kernel (its SO_SNDBUF / ~1 KiB)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    with a, b:
        return sockets.tune(a).getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) // 1024


# -- plugin and membership ---------------------------------------------------------------------

def test_the_entry_point_makes_python_can_find_interface_local(open_bus):
    assert "local" in can.interfaces.VALID_INTERFACES
    bus = open_bus()
    assert isinstance(bus, LocalBus)
    assert "ch" in bus.channel_info
    assert bus.protocol == can.CanProtocol.CAN_FD


def test_a_frame_reaches_every_other_participant_but_not_its_sender(open_bus):
    a, b, c = open_bus(), open_bus(), open_bus()
    a.send(frame(1))
    for other in (b, c):
        msg = other.recv(RECV_S)
        assert msg is not None and index(msg) == 1 and msg.channel == "ch" and msg.is_rx
    assert a.recv(0.05) is None
    assert b.recv(0.05) is None and c.recv(0.05) is None  # exactly once each


def test_receive_own_messages_gives_the_sender_its_own_frames_as_tx(open_bus):
    a, b = open_bus(receive_own_messages=True), open_bus()
    a.send(frame(7))
    own = a.recv(RECV_S)
    assert own is not None and index(own) == 7 and not own.is_rx
    assert index(b.recv(RECV_S)) == 7


def test_channels_do_not_see_each_other(open_bus):
    a, b = open_bus("one"), open_bus("two")
    a.send(frame(1))
    b.send(frame(2))
    assert a.recv(0.1) is None and b.recv(0.1) is None


@pytest.mark.parametrize("channel", ["a/b", "..", ".", "", "x" * 65])
def test_a_channel_must_be_a_plain_file_name(bus_dir, channel):
    with pytest.raises(can.CanInitializationError):
        LocalBus(channel, directory=bus_dir)


def test_an_unusable_directory_raises_can_initialization_error_with_the_cause(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(can.CanInitializationError) as info:
        LocalBus("ch", directory=blocker)
    assert isinstance(info.value.__cause__, OSError)


def test_localcan_dir_is_the_default_base_and_detect_lists_channels(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALCAN_DIR", str(tmp_path))
    with can.Bus(interface="local", channel="hil"):
        assert (tmp_path / "hil").is_dir()
        assert {"interface": "local", "channel": "hil"} in can.detect_available_configs(interfaces=["local"])


def test_shutdown_is_idempotent_removes_the_socket_file_and_send_then_fails(open_bus, bus_dir):
    bus = open_bus()
    assert list((bus_dir / "ch").glob("*.sock"))
    bus.shutdown()
    bus.shutdown()
    assert not list((bus_dir / "ch").glob("*.sock"))
    with pytest.raises(can.CanOperationError):
        bus.send(frame(0))


@pytest.mark.timeout(60)
def test_participants_joining_at_the_same_instant_all_find_each_other(bus_dir):
    """Joins are serialised by a lock: none is missed, no pair is connected twice (a duplicate)."""
    n = 6
    for round_ in range(4):
        start, joined = threading.Barrier(n), threading.Barrier(n)
        received: dict[int, list[int]] = {}

        def participant(i: int) -> None:
            start.wait()
            with LocalBus(f"race{round_}", directory=bus_dir) as bus:
                joined.wait()
                bus.send(frame(i))
                got = recv_n(bus, n - 1) + drain(bus, 0.1)
                received[i] = sorted(index(m) for m in got)
                joined.wait()  # stay until everyone has received

        threads = [threading.Thread(target=participant, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert received == {i: [j for j in range(n) if j != i] for i in range(n)}


def test_a_newcomer_gets_every_frame_sent_after_it_joined(open_bus):
    sender, early = open_bus(), open_bus()
    for i in range(100):
        sender.send(frame(i))
    late = open_bus()
    for i in range(100, 200):
        sender.send(frame(i))
    assert [index(m) for m in recv_n(early, 200)] == list(range(200))
    assert [index(m) for m in drain(late)] == list(range(100, 200))
    late.send(frame(999))
    assert index(sender.recv(RECV_S)) == 999 and index(early.recv(RECV_S)) == 999


# -- frames ----------------------------------------------------------------------------------

@st.composite
def messages(draw) -> can.Message:
    extended = draw(st.booleans())
    arbitration_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    kind = draw(st.sampled_from(["classic", "fd", "remote", "error"]))
    if kind == "remote":
        return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, is_remote_frame=True,
                           dlc=draw(st.integers(0, 8)))
    if kind == "error":
        return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, is_error_frame=True,
                           data=draw(st.binary(max_size=8)))
    if kind == "classic":
        return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=draw(st.binary(max_size=8)))
    data = draw(st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)))
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, is_fd=True, data=data,
                       bitrate_switch=draw(st.booleans()), error_state_indicator=draw(st.booleans()))


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    base = tmp_path_factory.mktemp("pair")
    with LocalBus("ch", directory=base) as a, LocalBus("ch", directory=base) as b:
        yield a, b


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msg=messages())
def test_every_frame_kind_round_trips_exactly(pair, msg):
    a, b = pair
    a.send(msg)
    got = b.recv(RECV_S)
    assert got is not None
    assert got.equals(msg, timestamp_delta=None, check_channel=False)
    assert (got.dlc, bytes(got.data), got.channel) == (msg.dlc, bytes(msg.data), "ch")


def test_receive_timestamps_are_the_senders_wall_clock_times_in_send_order(open_bus):
    a, b = open_bus(), open_bus()
    b.send(frame(0))  # a accepts b's connection: later frames are stamped as they are queued
    assert a.recv(RECV_S) is not None
    before = time.time()
    for i in range(50):
        a.send(frame(i))
    got = recv_n(b, 50)
    after = time.time()
    stamps = [m.timestamp for m in got]
    assert len(got) == 50 and stamps == sorted(stamps)
    assert before - 0.01 <= stamps[0] and stamps[-1] <= after + 0.01


def test_frames_longer_than_64_bytes_are_refused(open_bus):
    with pytest.raises(ValueError):
        open_bus().send(can.Message(arbitration_id=1, is_fd=True, data=bytes(65)))


# -- volume, order, loss -----------------------------------------------------------------------

def test_many_frames_reach_a_receiver_that_keeps_up_losslessly_in_order(open_bus):
    a, b = open_bus(), open_bus()
    got = []
    for start in range(0, 20_000, 250):
        for i in range(start, start + 250):
            a.send(frame(i))
        got += recv_n(b, 250)
    assert [index(m) for m in got] == list(range(20_000))
    assert a.dropped == {b.name: 0}


def test_a_receiver_may_lag_by_thousands_of_frames(open_bus):
    lag = 2000
    if queue_capacity_frames() < lag:
        pytest.skip(f"socket buffers here hold only ~{queue_capacity_frames()} frames (net.core.wmem_max)")
    a, b = open_bus(), open_bus()
    for i in range(lag):
        a.send(frame(i))
    assert [index(m) for m in recv_n(b, lag)] == list(range(lag))


def test_two_threads_may_send_on_one_bus(open_bus):
    a, b = open_bus(), open_bus()
    per_thread = 2000
    threads = [threading.Thread(target=lambda base=base: [a.send(frame(base + i)) for i in range(per_thread)])
               for base in (0, 1 << 20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = [index(m) for m in recv_n(b, 2 * per_thread)]
    assert [i for i in got if i < 1 << 20] == list(range(per_thread))
    assert [i - (1 << 20) for i in got if i >= 1 << 20] == list(range(per_thread))


@pytest.mark.timeout(60)  # a sender blocked by the stuck receiver would hang here
def test_a_stuck_receiver_loses_frames_alone_and_never_stalls_the_sender(open_bus):
    stuck = open_bus()  # never reads until the end
    sender, live = open_bus(), open_bus()
    sent, extra = 0, 1000
    while sender.dropped[stuck.name] == 0 or extra > 0:
        if sender.dropped[stuck.name]:
            extra -= 250
        for i in range(sent, sent + 250):
            sender.send(frame(i))
        sent += 250
        assert [index(m) for m in recv_n(live, 250)] == list(range(sent - 250, sent))
        assert sent < 200_000, "the stuck receiver's queue never filled"
    dropped = sender.dropped[stuck.name]
    assert sender.dropped[live.name] == 0
    assert [index(m) for m in drain(stuck)] == list(range(sent - dropped))  # a prefix, in order


def _spawn_participant(bus_dir) -> subprocess.Popen:
    code = ("import can, sys, time\n"
            f"bus = can.Bus(interface='local', channel='ch', directory={str(bus_dir)!r})\n"
            "print(bus.name, flush=True)\n"
            "time.sleep(60)\n")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def test_a_crashed_peer_is_dropped_and_its_stale_file_removed_by_the_next_joiner(open_bus, bus_dir):
    sender, live = open_bus(), open_bus()
    proc = _spawn_participant(bus_dir)
    try:
        name = proc.stdout.readline().strip()
        sender.send(frame(0))
        assert name in sender.dropped
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
    assert (bus_dir / "ch" / f"{name}.sock").exists()  # SIGKILL: no cleanup
    for i in range(1, 101):
        sender.send(frame(i))
    assert name not in sender.dropped
    assert [index(m) for m in recv_n(live, 101)] == list(range(101))
    newcomer = open_bus()
    assert not (bus_dir / "ch" / f"{name}.sock").exists()
    sender.send(frame(200))
    assert index(newcomer.recv(RECV_S)) == 200


# -- python-can's tools ------------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_can_logger_records_and_can_player_replays(open_bus, bus_dir, tmp_path):
    env = {**os.environ, "LOCALCAN_DIR": str(bus_dir)}
    log = tmp_path / "frames.log"
    # SIGINT at its default in the logger, as at a terminal (a background job inherits it ignored).
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "local", "-c", "tools", "-f", str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert "Connected to LocalBus" in logger.stdout.readline()
        sender = open_bus("tools")
        sent = [frame(i, 0x200 + i) for i in range(20)]
        sent.append(can.Message(arbitration_id=0x1ABCDEF, is_fd=True, bitrate_switch=True, data=bytes(range(32))))
        for msg in sent:
            sender.send(msg)
        time.sleep(1.0)  # the logger writes what it has read when interrupted
    finally:
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=20)
    recorded = list(can.LogReader(str(log)))
    assert [(m.arbitration_id, bytes(m.data)) for m in recorded] == [(m.arbitration_id, bytes(m.data)) for m in sent]

    receiver = open_bus("tools")
    player = subprocess.run([sys.executable, "-m", "can.player", "-i", "local", "-c", "tools", str(log)],
                            capture_output=True, text=True, env=env, timeout=30)
    assert player.returncode == 0, player.stderr
    replayed = drain(receiver, 0.2)
    assert [(m.arbitration_id, bytes(m.data), m.is_fd) for m in replayed] == \
        [(m.arbitration_id, bytes(m.data), m.is_fd) for m in sent]
