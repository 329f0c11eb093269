"""The firmware's frame handler through frames only: CAN messages and an explicit ``now`` in, the
frames it sends out (decoded by a codec of our own); and the node on python-can's virtual bus.

The sensor hub and the bench PC share a codec of their own here (alive counters per frame id,
advancing per frame sent, as on the bus). The readings are a 10 kN, 2 Hz load-force sine at rest (every
sample's feedback differs, so a command computed from other data shows).
"""

from __future__ import annotations

import io
import math
import os
import queue
import signal
import threading
import time
from dataclasses import replace
from types import SimpleNamespace

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import BenchCodec, BenchCommand, BenchReference, ControllerStatus, EncodeError, SensorHydraulic, ValveCommand
from dbc import e2e_protection as e2e
from dbc.database import load_database
from dbc.frames import AmplitudeControl, HydraulicCommand, LawAdaptation, LoopTiming, ProgramStatus, SupervisorStatus
from dbc.vocabulary import BenchState, FaultCode, ProgramState, TripAction
from firmware_py.controller_config import KvAdaptation
from firmware_py.frame_io import FRAME_BUCKETS, FirmwareFrames
from firmware_py.program import ProgramLibrary, default_library
from firmware_py.node import FirmwareNode
from plant_sim.bus_node import transducer_sample
from test_supervisor import BAR, DT, QUIET, SC, bit, reading

S = BenchState
DB = load_database()


def codec() -> BenchCodec:
    return BenchCodec(database=DB)


def sine(k: int):
    return reading(10e3 * math.sin(2 * math.pi * 2.0 * k * DT))


def at_rest(k: int):
    return reading()


class Link:
    """A FirmwareFrames and the nodes around it; ``sample(k)`` publishes sample k at t = k dt."""

    def __init__(self, mode: str = "realtime", readings=sine, heartbeat: bool = True, config=QUIET, **command):
        self.fw = FirmwareFrames(config, mode=mode, log=io.StringIO(), codec=codec())
        self.hub = self.pc = self.rx = codec()  # the hub's and the bench PC's counters; decoding checks none
        self.readings, self.heartbeat = readings, heartbeat
        self.command = BenchCommand(**{"enable": True, "law": "pi", "hydraulic_request": "high", **command})
        # The bench PC's start: Enable low first (the firmware arms only on a rise it has seen).
        self.deliver([self.pc.encode(replace(self.command, enable=False))], 0.0)

    @property
    def sup(self):
        return self.fw.sup

    def frames(self, k: int) -> list[can.Message]:
        """Sample k's three frames as the hub sends them (its counters advance)."""
        s = self.readings(k)
        return list(self.hub.encode_sensors(transducer_sample(k, s)))

    def decode(self, messages: list[can.Message]) -> list:
        return [self.rx.decode(m, check_counter=False) for m in messages]

    def deliver(self, messages, now: float) -> list:
        out = []
        for msg in messages:
            out += self.fw.on_message(msg, now)
        return self.decode(out)

    def bench_pc(self, now: float, command: BenchCommand | None = None) -> list:
        return self.deliver([self.pc.encode(command or self.command)], now)

    def sample(self, k: int, frames: list[can.Message] | None = None) -> list:
        now = k * DT
        out = self.bench_pc(now) if self.heartbeat and k % 100 == 0 else []
        return out + self.deliver(self.frames(k) if frames is None else frames, now)

    def run(self, ks, *, timer: bool = False) -> dict[int, list[ValveCommand]]:
        """Samples ``ks`` in turn -> the valve commands answering each."""
        out = {}
        for k in ks:
            out[k] = valve(self.sample(k))
            if timer:
                self.fw.on_timer(k * DT + 0.5 * DT)
        return out


def valve(frames: list) -> list[ValveCommand]:
    return [f for f in frames if isinstance(f, ValveCommand)]


def of(kind, frames: list) -> list:
    return [f for f in frames if isinstance(f, kind)]


def safe(frames: list) -> bool:
    """The first frame is the disabling command (u_v = 0, driver off)."""
    first = frames[0]
    return isinstance(first, ValveCommand) and (first.u_v, first.enable) == (0.0, False)


def running(mode: str = "realtime", n: int = 20, **kwargs) -> Link:
    link = Link(mode, **kwargs)
    link.run(range(n))
    assert link.fw.state == S.ACTIVE
    return link


# --- one command per sample ---------------------------------------------------------------------

@pytest.mark.parametrize("start", [0, 65530], ids=["from 0", "across the 16-bit wrap"])
def test_one_valve_command_per_complete_sample_echoing_its_index(start):
    link = Link()
    link.bench_pc(0.0)
    for k in range(start, start + 12):
        hydraulic, motion, force = link.frames(k)
        assert valve(link.deliver([hydraulic, motion], k * DT)) == []
        answer = valve(link.deliver([force], k * DT))
        assert [(c.sample_index, c.enable) for c in answer] == [(k % 65536, True)]
    assert link.fw.samples == 12


def test_a_repeated_sample_gets_the_same_answer_without_a_second_step():
    link, twin = running(), running()
    first = valve(link.sample(20))
    again = valve(link.sample(20))  # the lockstep plant re-publishes sample 20 (new counters)
    assert again == first and link.fw.samples == 21
    assert link.fw.stats["repeats"] == 1
    twin.sample(20)
    assert valve(link.sample(21)) == valve(twin.sample(21))  # the loop stepped once for sample 20


# --- replays (issue 8) ---------------------------------------------------------------------------

def test_a_hydraulic_frame_replayed_224_samples_later_changes_no_command():
    """224 samples old: the low index is 32 ahead (stale), its alive counter 224 mod 15 = 14 behind,
    i.e. one ahead of the genuine frame's: checked first, it would move the counter and the good
    sample after it would be dropped."""
    k_attack, n = 240, 260
    attacked, twin = Link(), Link()
    recorded = {}
    commands = {}
    for k in range(n):
        frames = attacked.frames(k)
        recorded[k] = frames[0]
        if k == k_attack:
            frames = [recorded[k - 224]] + frames
        commands[k] = valve(attacked.sample(k, frames))
    assert commands == twin.run(range(n))
    assert attacked.fw.stats["stale_frames"] == 1 and attacked.fw.stats["counter_errors"] == 0


@pytest.mark.parametrize("age, bucket, count", [(256 * 12, "counter_errors", 2), (256 * 15, "conflicts", 1)],
                         ids=["256*12 samples old", "256*15 samples old (same counter)"])
def test_a_replay_with_a_matching_index_refuses_the_sample_instead_of_mixing_data(age, bucket, count):
    """A replay whose low index matches sample k's, slipped in before the genuine frame: the sample
    must be refused; everything else equals a run in which sample k was simply lost.

    256*12 samples old its alive counter is 3072 mod 15 = 12 behind (4 ahead of the last one): the
    counter check refuses it and resynchronises on it, so the genuine frame fails too (2 counter
    errors). 256*15 samples old the counter matches: the replay fills the slot and the genuine
    frame conflicts with it."""
    k_attack = age + 30
    attacked, lost = Link(), Link()
    for link in (attacked, lost):  # the hub ran long before these firmwares started listening
        old = [link.frames(k) for k in range(k_attack - 40)]
    replay = old[k_attack - age][0]
    got, expected = {}, {}
    for k in range(k_attack - 40, k_attack + 20):
        frames_a, frames_l = attacked.frames(k), lost.frames(k)
        got[k] = valve(attacked.sample(k, [replay] + frames_a if k == k_attack else frames_a))
        expected[k] = valve(lost.sample(k, [] if k == k_attack else frames_l))
    assert got[k_attack] == [] and got[k_attack + 1] != []
    assert got == expected
    assert attacked.fw.stats[bucket] == count


# --- timeouts and what the fault code says -------------------------------------------------------------

def test_no_valid_sample_for_3_periods_is_a_sensor_timeout_and_2_9_are_not():
    link = running()
    last = 19 * DT
    assert valve(link.decode(link.fw.on_timer(last + 2.9 * DT))) == []
    assert (link.fw.state, link.sup.first_out) == (S.ACTIVE, FaultCode.NONE)
    out = link.decode(link.fw.on_timer(last + 3.1 * DT))
    assert safe(out)
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SENSOR_TIMEOUT)


def _flipped(msg: can.Message, bit_index: int = 30) -> can.Message:
    data = bytearray(msg.data)
    data[bit_index // 8] ^= 1 << (bit_index % 8)
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False)


def _crc_failures(link: Link) -> None:
    for k in (20, 21):
        link.deliver([_flipped(m) for m in link.frames(k)], k * DT)


def _stale(link: Link) -> None:
    for k in (5, 6):  # an old sample replayed: 15 behind
        link.deliver(link.frames(k), 20 * DT)


def _conflicting(link: Link) -> None:
    hydraulic, motion, force = link.frames(20)
    link.deliver([hydraulic, hydraulic, motion, force], 20 * DT)


def _counter_jump(link: Link) -> None:
    for _ in range(4):
        link.frames(20)  # lost on the way: the next frames' alive counters jump by 5
    link.deliver(link.frames(20), 20 * DT)


@pytest.mark.parametrize("silence, code", [(None, FaultCode.SENSOR_TIMEOUT), (_crc_failures, FaultCode.SENSOR_E2E),
                                           (_counter_jump, FaultCode.SENSOR_E2E),
                                           (_stale, FaultCode.SAMPLE_SEQUENCE),
                                           (_conflicting, FaultCode.SAMPLE_SEQUENCE)],
                         ids=["nothing", "CRC failures", "counter jump", "stale frames", "conflicting frames"])
def test_the_sensor_timeout_says_what_happened_in_the_silence(silence, code):
    link = running()
    if silence is not None:
        silence(link)
    assert link.fw.state == S.ACTIVE
    out = link.decode(link.fw.on_timer(19 * DT + 3.1 * DT))
    assert safe(out) and link.sup.first_out == code


def _beyond_range(msg: can.Message, signal_name: str, raw: int) -> can.Message:
    """``msg`` with one signal's raw value replaced, its CRC recomputed (the E2E check passes)."""
    message = DB.get_message_by_frame_id(msg.arbitration_id)
    values = message.decode(bytes(msg.data), decode_choices=False, scaling=False)
    values[signal_name] = raw
    payload = bytes([0]) + message.encode(values, scaling=False, strict=False)[1:]
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       data=e2e.protect(payload, int(message.dbc.attributes["E2EDataID"].value)))


def test_a_reading_beyond_its_dbc_range_with_a_valid_crc_is_sensor_range_at_once():
    link = running()
    hydraulic = _beyond_range(link.frames(20)[0], "PressureA", 0xFFFF)
    message = DB.get_message_by_name("SensorHydraulic")
    assert message.decode(bytes(hydraulic.data))["PressureA"] == pytest.approx(650.35)
    assert e2e.crc_is_valid(bytes(hydraulic.data), link.hub.data_id(SensorHydraulic))
    out = link.deliver([hydraulic], 20 * DT)  # the frame alone, before the rest of its sample
    assert safe(out)
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SENSOR_RANGE)
    assert link.fw.stats["range_errors"] == 1


def _silent_bench_pc(corrupt: bool) -> tuple[Link, int]:
    """The loop runs on (the timer every period), the bench PC's last valid frame at t = 0;
    ``corrupt``: it keeps sending every 100 ms, every frame failing its CRC."""
    link = Link(heartbeat=False)
    link.bench_pc(0.0)
    link.run([0])
    limit = round(0.5 / DT)
    for k in range(1, limit + 20):
        if corrupt and k % 100 == 0:
            link.deliver([_flipped(link.pc.encode(link.command), 20)], k * DT)
        link.run([k], timer=True)
        if link.fw.state != S.ACTIVE:
            return link, k
    return link, -1


@pytest.mark.parametrize("corrupt, code", [(False, FaultCode.BENCH_PC_TIMEOUT), (True, FaultCode.BENCH_PC_E2E)],
                         ids=["silent", "frames failing their checks"])
def test_a_silent_bench_pc_trips_after_half_a_second_with_its_configured_action(corrupt, code):
    link, k = _silent_bench_pc(corrupt)
    assert 0.5 < (k + 0.5) * DT <= 0.5 + 1.5 * DT  # the timer of the first period past 0.5 s
    assert (link.sup.first_out, link.sup.trip_action) == (code, SC.bench_pc_action)
    assert link.fw.state == S.FAULT_REACTION  # stop: the taper runs, the loop stays closed


# --- lockstep ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("gap", [1, 2])
def test_lockstep_index_gaps_of_one_and_two_keep_running(gap):
    link = running("lockstep")
    for _ in range(gap):
        link.frames(20)  # published, lost on the way
    commands = link.run(range(20 + gap, 40))
    assert all(c and c[0].enable for c in commands.values())
    assert (link.fw.state, link.sup.first_out) == (S.ACTIVE, FaultCode.NONE)


def test_lockstep_three_missing_indices_fault():
    link = running("lockstep")
    out = link.sample(23)  # samples 20, 21, 22 never published
    assert safe(valve(out))
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SENSOR_TIMEOUT)


def test_lockstep_three_samples_lost_on_the_way_fault_at_the_next_sample():
    """Three frames of each kind lost is one more than the alive counter tolerates: the sample after
    the gap is refused (counter), the next one finds four missing and faults (sensor_e2e)."""
    link = running("lockstep")
    for k in (20, 21, 22):
        link.frames(k)
    assert valve(link.sample(23)) == []
    assert safe(valve(link.sample(24)))
    assert link.sup.first_out == FaultCode.SENSOR_E2E


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_after_an_outage_of_100_samples_the_resumed_stream_is_answered_every_sample(mode):
    """The stream resumes far beyond the window of expected indices (MAX_AHEAD): its first complete
    sample is taken (the index check faults the closed loop), and every later one is answered, so
    that a lockstep bench does not wait forever and a reset can find the cause gone."""
    link = running(mode)
    for k in range(20, 120):
        link.frames(k)  # published, lost on the way (the hub's counters advance)
    commands = link.run(range(120, 140), timer=mode == "realtime")
    assert all(len(c) == 1 for c in commands.values()), commands
    assert [c[0].sample_index for c in commands.values()] == list(range(120, 140))
    assert all((c[0].u_v, c[0].enable) == (0.0, False) for c in commands.values())  # the loop is open
    assert link.sup.first_out == FaultCode.SENSOR_TIMEOUT  # what happened: the stream stopped
    assert link.fw.stats["resyncs"] == 1 and link.fw.stats["counter_errors"] == 0


def test_a_lone_frame_far_ahead_changes_nothing_and_costs_no_sample():
    link = running("lockstep")
    stray = link.frames(70)[0]  # a SensorHydraulic 50 samples ahead, CRC and counter valid
    assert link.deliver([stray], 20 * DT) == []
    commands = link.run(range(20, 40))
    assert [c[0].sample_index for c in commands.values()] == list(range(20, 40))
    assert all(c[0].enable for c in commands.values())
    assert (link.fw.state, link.sup.first_out) == (S.ACTIVE, FaultCode.NONE)
    assert (link.fw.stats["stale_frames"], link.fw.stats["resyncs"]) == (1, 0)


def test_lockstep_the_timer_does_not_time_out_a_slow_peer():
    link = running("lockstep")
    link.fw.on_timer(19 * DT + 4.0)
    assert link.fw.state == S.ACTIVE
    link.fw.on_timer(19 * DT + 5.1)
    assert link.sup.first_out == FaultCode.SENSOR_TIMEOUT


# --- status frames -------------------------------------------------------------------------------------

def test_statuses_every_10_samples_and_at_once_on_a_state_change():
    link = Link(readings=at_rest, heartbeat=False)
    link.bench_pc(0.0)
    sent = {k: link.sample(k) for k in range(100)}
    with_status = [k for k, out in sent.items() if of(ControllerStatus, out)]
    assert with_status == [0] + list(range(9, 100, 10))  # sample 0: INIT -> ACTIVE
    assert all(len(of(SupervisorStatus, sent[k])) == 1 for k in with_status)
    status = of(ControllerStatus, sent[99])[0]
    assert (status.state, status.law, status.feedback, status.fault_code) == ("active", "pi", "pressure", 0)
    out = link.sample(100, _frames_with(link, 100, x_p=SC.position.upper + 1e-3))  # a trip: at once
    status, sup = of(ControllerStatus, out)[0], of(SupervisorStatus, out)[0]
    assert (status.state, status.fault_code) == ("fault_disabled", FaultCode.POSITION_UPPER)
    assert (sup.trip_action, sup.hydraulic_state) == ("interlock", "off")
    assert sup.active_detectors & 1 << (FaultCode.POSITION_UPPER - 32)


def _frames_with(link: Link, k: int, **changes) -> list[can.Message]:
    s = replace(reading(), **changes)
    return list(link.hub.encode_sensors(transducer_sample(k, s)))


def test_supervisor_status_carries_the_present_detectors_and_the_invalid_readings():
    """p_A at 0.3 bar (cavitation: indicate) and F_cell at its rail (not needed by the PI on pressures)."""
    link = Link(readings=lambda k: reading(p_a=0.6 * SC.p_a.lower, p_b=30 * BAR, f_cell=150e3 if k else None))
    out = [link.sample(k) for k in range(10)][-1]
    sup = of(SupervisorStatus, out)[0]
    assert sup.active_detectors == bit(FaultCode.P_A_LOWER) == 1 << (FaultCode.P_A_LOWER - 32)
    assert sup.invalid_sensors == 1 << 7
    assert (sup.trip_action, sup.refused_request, sup.hydraulic_state) == ("none", "none", "high")
    assert of(ControllerStatus, out)[0].state == "active"


def test_a_refusal_is_reported_in_the_next_status():
    link = Link(readings=at_rest, enable=False)
    link.run(range(5))
    link.command = BenchCommand(enable=True, law="pi")  # no hydraulic power
    link.bench_pc(5 * DT)
    statuses = [of(SupervisorStatus, link.sample(k)) for k in range(5, 10)]
    assert statuses[:-1] == [[]] * 4
    assert [(s.refused_request, s.refusal_reason) for s in statuses[-1]] == [("enable", "hydraulics_off")]
    assert link.fw.state == S.DISABLED


def test_loop_timing_every_100_samples_from_the_answers():
    link = Link(readings=at_rest)
    rng = np.random.default_rng(7)
    times = rng.uniform(50e-6, 800e-6, 300)
    times[[30, 31, 150]] = [0.95e-3, 1.2e-3, 2.5e-3]  # late, but never 10 in a row
    timing = {}
    for k in range(300):
        out = link.sample(k)
        if of(LoopTiming, out):
            timing[k] = of(LoopTiming, out)[0]
        link.fw.answered(times[k], k * DT)
    assert list(timing) == [99, 199, 299]
    for k, t in timing.items():
        seen = times[:k]  # answered() follows the sample: the frame of sample k has k answers
        assert abs(t.median_us - np.quantile(seen, 0.5, method="inverted_cdf") * 1e6) <= 1.0
        assert abs(t.p99_us - np.quantile(seen, 0.99, method="inverted_cdf") * 1e6) <= 1.0
        assert t.max_us == round(seen.max() * 1e6)
        assert t.deadline_misses == int(np.sum(seen > SC.loop_health.deadline_fraction * DT))
    assert link.fw.state == S.ACTIVE


def test_hydraulic_command_not_before_the_first_valid_sample_then_on_change_and_every_100():
    link = Link(readings=at_rest)
    early = link.bench_pc(0.0) + link.decode(link.fw.on_timer(0.0)) + link.deliver(
        _frames_with(link, 0, p_a=-5 * BAR), 0.0)  # the idle statuses; p_A at its rail: still INIT
    assert of(ControllerStatus, early)[-1].state == "init"
    assert link.fw.state == S.INIT and of(HydraulicCommand, early) == []
    sent = {k: of(HydraulicCommand, link.sample(k)) for k in range(1, 250)}
    with_command = {k: [(c.level, c.sample_index) for c in v] for k, v in sent.items() if v}
    assert with_command == {k: [("high", k)] for k in (1, 2, 99, 199)}  # a change twice; its sample's index
    link.command = BenchCommand(enable=True, law="pi", hydraulic_request="off")
    link.bench_pc(250 * DT)
    assert [c.level for c in of(HydraulicCommand, link.sample(250))] == ["off"]


def test_shutdown_ends_with_the_safe_frames():
    link = running()
    out = link.decode(link.fw.shutdown(20 * DT))
    assert safe(out)
    assert [c.level for c in of(HydraulicCommand, out)] == ["off"]
    assert of(ControllerStatus, out)[-1].state == "stopped"
    assert isinstance(out[-1], SupervisorStatus) and out[-1].hydraulic_state == "off"


# --- the frame buckets -----------------------------------------------------------------------------------

FRAME_KINDS = ("sample", "bit_flip", "random", "short", "stale", "duplicate", "bench_pc", "bench_reference",
               "bench_pc_corrupt", "beyond_range", "ours", "odd_kind")


def _fuzz_frames(link: Link, kind: str, k: int, data: bytes, ident: int) -> list[can.Message]:
    if kind == "sample":
        return link.frames(k)
    if kind == "bit_flip":
        return [_flipped(m, data[0] % 64) for m in link.frames(k)]
    if kind == "random":
        return [can.Message(arbitration_id=ident, data=data, is_extended_id=False)]
    if kind == "short":
        return [can.Message(arbitration_id=link.frames(k)[1].arbitration_id, data=data[:5], is_extended_id=False)]
    if kind == "stale":
        return link.frames(k - 40)
    if kind == "duplicate":
        m = link.frames(k)[0]
        return [m, m]
    if kind == "bench_pc":
        return [link.pc.encode(link.command)]
    if kind == "bench_reference":
        return [link.pc.encode(BenchReference(amplitude=1e3, frequency=1.0))]
    if kind == "bench_pc_corrupt":
        return [_flipped(link.pc.encode(link.command), 17)]
    if kind == "beyond_range":
        return [_beyond_range(link.frames(k)[0], "PressureB", 0xFFFF)]
    if kind == "ours":
        return [link.rx.encode(ValveCommand(u_v=0.5, sample_index=k))]
    return [can.Message(arbitration_id=link.frames(k)[2].arbitration_id, data=data, is_extended_id=True)]


@settings(max_examples=30)
@given(st.lists(st.tuples(st.sampled_from(FRAME_KINDS), st.binary(min_size=8, max_size=8),
                          st.integers(0, 0x7FF)), max_size=25))
def test_every_frame_lands_in_exactly_one_bucket(operations):
    link = running(n=5)
    for i, (kind, data, ident) in enumerate(operations):
        link.deliver(_fuzz_frames(link, kind, 50 + i, data, ident), (50 + i) * DT)
        stats = link.fw.stats
        assert sum(stats[b] for b in FRAME_BUCKETS) == stats["frames_in"]


# --- loop health -----------------------------------------------------------------------------------------

def _answers(link: Link, late: list[bool], start: int = 20) -> list:
    deadline = SC.loop_health.deadline_fraction * DT
    out = []
    for i, is_late in enumerate(late):
        link.sample(start + i)
        out = link.decode(link.fw.answered((1.05 if is_late else 0.95) * deadline, (start + i) * DT))
    return out


def test_realtime_too_many_late_answers_in_a_row_latch_loop_overrun():
    n = SC.loop_health.late_in_a_row
    link = running()
    _answers(link, [True] * (n - 1) + [False] + [True] * (n - 1))
    assert link.fw.state == S.ACTIVE
    out = _answers(link, [True], start=40)
    assert safe(out)
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.LOOP_OVERRUN)


def test_lockstep_late_answers_are_counted_not_a_fault():
    link = running("lockstep")
    _answers(link, [True] * (5 * SC.loop_health.late_in_a_row))
    assert link.fw.state == S.ACTIVE and link.fw.timing.late == 5 * SC.loop_health.late_in_a_row


# --- the node on a virtual bus ---------------------------------------------------------------------------

@pytest.fixture
def signal_handlers():
    """FirmwareNode.run installs SIGTERM/SIGINT handlers: put pytest's back afterwards."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


class Peer(threading.Thread):
    """The bench around a node, on the same virtual channel: sends, and collects what the node sends."""

    def __init__(self, channel: str, script):
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.script, self.received, self.error = script, queue.Queue(), None
        self.codec = BenchCodec()

    def wait_for(self, predicate, timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                frame = self.codec.decode(msg, check_counter=False)
                self.received.put(frame)
                if predicate(frame):
                    return frame
        raise TimeoutError("the node did not send the expected frame")

    def run(self):
        try:
            self.script(self)
        except Exception as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def frames(self) -> list:
        out = []
        while not self.received.empty():
            out.append(self.received.get())
        return out


def _run_node(channel: str, script, patch=None) -> tuple[int, list, FirmwareNode]:
    bus = can.Bus(interface="virtual", channel=channel)
    node = FirmwareNode(bus, QUIET, mode="lockstep", log=io.StringIO())
    if patch is not None:
        patch(node)
    peer = Peer(channel, lambda p: script(p, node))
    peer.start()
    try:
        status = node.run()
        peer.join(10.0)
        peer.wait_for(lambda f: isinstance(f, ControllerStatus) and f.state == "stopped", timeout=5.0)
    finally:
        bus.shutdown()
    assert peer.error is None, peer.error
    return status, peer.frames(), node


def _loop_closed_then(stop):
    def script(peer: Peer, node: FirmwareNode):
        peer.wait_for(lambda f: isinstance(f, ControllerStatus))  # the node is up (handlers installed)
        for enable in (False, True):  # Enable rises: the firmware arms
            peer.bus.send(peer.codec.encode(BenchCommand(enable=enable, law="pi", hydraulic_request="high")))
        for m in peer.codec.encode_sensors(transducer_sample(0, reading())):
            peer.bus.send(m)
        peer.wait_for(lambda f: isinstance(f, ValveCommand) and f.enable)
        stop(node)
    return script


def _tail_is_safe(frames: list) -> None:
    """The last frames: a disabling ValveCommand, HydraulicCommand off, ControllerStatus stopped."""
    valves = of(ValveCommand, frames)
    assert (valves[-1].u_v, valves[-1].enable) == (0.0, False)
    assert of(HydraulicCommand, frames)[-1].level == "off"
    assert of(ControllerStatus, frames)[-1].state == "stopped"


@pytest.mark.parametrize("how", ["request_stop", "SIGTERM"])
def test_the_node_ends_with_the_safe_frames_on_a_stop_request(signal_handlers, how):
    def stop(node):
        if how == "SIGTERM":
            os.kill(os.getpid(), signal.SIGTERM)
        else:
            node.request_stop()

    status, frames, node = _run_node(f"firmware-stop-{how}", _loop_closed_then(stop))
    assert status == 0
    _tail_is_safe(frames)
    assert node.sup.first_out == FaultCode.NONE


def test_an_exception_in_the_handler_ends_in_the_safe_state_with_status_1(signal_handlers):
    def patch(node):
        real = node.frames.on_message

        def on_message(msg, now):
            if msg.arbitration_id == node.frames.codec.frame_id(BenchReference):
                raise RuntimeError("injected")
            return real(msg, now)
        node.frames.on_message = on_message

    def script(peer, node):
        _loop_closed_then(lambda n: None)(peer, node)
        peer.bus.send(peer.codec.encode(BenchReference(amplitude=1e3, frequency=1.0)))

    status, frames, node = _run_node("firmware-exception", script, patch)
    assert status == 1
    _tail_is_safe(frames)
    assert of(ControllerStatus, frames)[-1].fault_code == FaultCode.INTERNAL
    assert node.sup.first_out == FaultCode.INTERNAL and node.sup.trip_action == TripAction.INTERLOCK


def test_a_node_held_up_takes_the_samples_that_queued_before_it_judges_the_sensor_timeout(signal_handlers, monkeypatch):
    """Real time. The node is held up 6 ms in the handler of sample 20's first frame (descheduled,
    say) while the sample's other frames queue in time. It must take them before its due timer
    judges the sensor timeout (3 periods), not blame the sensors for its own delay: seen in CI, a
    sensor_timeout with the samples 1.1 ms apart on the bus. The node's clock is a fake one here,
    moved on by the bench, so that the test does not depend on this machine's timing."""
    import firmware_py.node as node_module

    clock = [1000.0]
    monkeypatch.setattr(node_module, "time", SimpleNamespace(monotonic=lambda: clock[0], time=time.time))
    channel = "firmware-held-up"
    bus = can.Bus(interface="virtual", channel=channel)
    node = FirmwareNode(bus, QUIET, mode="realtime", log=io.StringIO(), hot_margin_s=None)
    first_id = node.frames.codec.frame_id(SensorHydraulic)
    handler = node.frames.on_message

    def held_up(msg, now):
        if msg.arbitration_id == first_id and node.frames.last_index == 19:
            clock[0] += 0.006  # the node is away 6 ms; the bench goes on sending
            time.sleep(0.05)
        return handler(msg, now)
    node.frames.on_message = held_up

    def script(peer: Peer):
        peer.wait_for(lambda f: isinstance(f, ControllerStatus))  # the node is up
        for enable in (False, True):
            peer.bus.send(peer.codec.encode(BenchCommand(enable=enable, law="pi", hydraulic_request="high")))
        for k in range(24):
            clock[0] += 0.001  # one period per sample
            for m in peer.codec.encode_sensors(transducer_sample(k, reading())):
                peer.bus.send(m)
            peer.wait_for(lambda f, k=k: isinstance(f, ValveCommand) and f.sample_index == k)
        node.request_stop()

    peer = Peer(channel, script)
    peer.start()
    try:
        assert node.run() == 0
        peer.join(10.0)
    finally:
        bus.shutdown()
    assert peer.error is None, peer.error
    assert node.sup.first_out == FaultCode.NONE, node.frames.log.getvalue()
    assert node.frames.samples == 24 and node.frames.last_index == 23


def test_a_babbling_bus_cannot_hold_off_the_sensor_timeout(signal_handlers, monkeypatch):
    """The sensors fall silent while other frames flood in (each 0.1 ms apart on the node's fake
    clock): the frames the node takes before a due timer are bounded, and the timeout trips."""
    import firmware_py.node as node_module

    clock = [1000.0]
    monkeypatch.setattr(node_module, "time", SimpleNamespace(monotonic=lambda: clock[0], time=time.time))
    channel = "firmware-babble"
    bus = can.Bus(interface="virtual", channel=channel)
    node = FirmwareNode(bus, QUIET, mode="realtime", log=io.StringIO(), hot_margin_s=None)
    handler = node.frames.on_message

    def timed(msg, now):
        clock[0] += 1e-4  # each frame the node takes moves its clock on
        return handler(msg, now)
    node.frames.on_message = timed

    def script(peer: Peer):
        peer.wait_for(lambda f: isinstance(f, ControllerStatus))
        for enable in (False, True):
            peer.bus.send(peer.codec.encode(BenchCommand(enable=enable, law="pi", hydraulic_request="high")))
        for k in range(20):
            clock[0] += 0.001
            for m in peer.codec.encode_sensors(transducer_sample(k, reading())):
                peer.bus.send(m)
            peer.wait_for(lambda f, k=k: isinstance(f, ValveCommand) and f.sample_index == k)
        babble = peer.codec.encode(BenchReference(amplitude=1e3, frequency=1.0))
        for _ in range(400):  # 40 ms of the node's clock, no sensor frame
            peer.bus.send(babble)
        peer.wait_for(lambda f: isinstance(f, ControllerStatus) and f.fault_code == FaultCode.SENSOR_TIMEOUT)
        node.request_stop()

    peer = Peer(channel, script)
    peer.start()
    try:
        node.run()
        peer.join(10.0)
    finally:
        bus.shutdown()
    assert peer.error is None, peer.error
    assert node.sup.first_out == FaultCode.SENSOR_TIMEOUT
    (trip,) = [t for t in node.sup.trips if t.code == FaultCode.SENSOR_TIMEOUT]
    assert "no valid sensor sample for 0.00" in trip.detail  # within a few ms of the silence, not after it


# --- issue 13: the safety paths, pinned frame by frame ------------------------------------------------

def _stamped(messages: list[can.Message], t0: float, step: float = 1e-4) -> list[can.Message]:
    """``messages`` with bus timestamps t0, t0 + step, ... (the order they arrive in)."""
    for i, m in enumerate(messages):
        m.timestamp = t0 + i * step
    return messages


def test_every_rejected_frame_counts_once_in_its_bucket_and_in_frame_errors():
    link = running()
    link.deliver([_flipped(m) for m in link.frames(20)], 20 * DT)  # 3 CRC failures
    assert (link.fw.stats["crc_errors"], link.fw.stats["frame_errors"]) == (3, 3)
    link.deliver([_flipped(link.pc.encode(link.command), 20) for _ in range(2)], 20 * DT)
    assert (link.fw.stats["bench_errors"], link.fw.stats["frame_errors"]) == (2, 5)
    link.deliver(link.frames(5), 20 * DT)  # an old sample, 3 stale frames
    assert (link.fw.stats["stale_frames"], link.fw.stats["frame_errors"]) == (3, 8)
    stats = link.fw.stats
    assert sum(stats[b] for b in FRAME_BUCKETS) == stats["frames_in"]


def test_a_range_error_adds_its_frame_readings_to_the_invalid_ones_and_trips_at_that_time():
    """F_cell at its rail (bit 7, not needed by the PI on pressures), then a SensorHydraulic with
    p_A beyond its DBC range: p_A, p_B, p_S (bits 0-2) join it in InvalidSensors at once."""
    link = running(readings=lambda k: reading(f_cell=150e3 if k else None))
    hydraulic = _beyond_range(link.frames(20)[0], "PressureA", 0xFFFF)
    out = link.deliver([hydraulic], 20 * DT)
    assert safe(out)
    assert of(SupervisorStatus, out)[-1].invalid_sensors == (1 << 7) | 0b111
    assert of(ControllerStatus, out)[-1].fault_code == FaultCode.SENSOR_RANGE
    assert link.sup.machine.history[-1][0] == 20 * DT  # the transition at the frame's time


def test_the_safe_command_echoes_the_last_sample_and_is_the_answer_to_its_repeat():
    link = running()
    out = link.decode(link.fw.on_timer(19 * DT + 3.1 * DT))
    assert out[0] == ValveCommand(u_v=0.0, enable=False, sample_index=19)
    assert link.fw.last_command == ValveCommand(u_v=0.0, enable=False, sample_index=19)
    assert link.sup.machine.history[-1][0] == 19 * DT + 3.1 * DT
    assert valve(link.sample(19)) == [ValveCommand(u_v=0.0, enable=False, sample_index=19)]  # a repeat
    # The last statuses were sample 19's (the 20th sample): the idle ones are due 0.1 s after them.
    assert link.decode(link.fw.on_timer(19 * DT + 0.099)) == []
    idle = link.decode(link.fw.on_timer(19 * DT + 0.1005))
    assert [type(f) for f in idle[:2]] == [ControllerStatus, SupervisorStatus]
    assert idle[0].state == "fault_disabled" and idle[0].fault_code == FaultCode.SENSOR_TIMEOUT


def test_shutdown_before_any_sample_sends_the_safe_frames_stamped_0():
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    out = [codec().decode(m, check_counter=False) for m in fw.shutdown(0.25)]
    assert out[0] == ValveCommand(u_v=0.0, enable=False, sample_index=0)
    assert [(c.level, c.sample_index) for c in of(HydraulicCommand, out)] == [("off", 0)]
    assert of(ControllerStatus, out)[-1].state == "stopped"
    assert fw.sup.machine.history[-1][0] == 0.25


def test_shutdown_statuses_are_the_latest_the_idle_ones_follow_0_1_s_later():
    link = running()
    t = 19 * DT + 0.05
    link.fw.shutdown(t)
    assert link.sup.machine.history[-1][0] == t
    assert link.fw.on_timer(t + 0.099) == []
    assert of(ControllerStatus, link.decode(link.fw.on_timer(t + 0.1005)))[0].state == "stopped"


def test_lockstep_a_conflict_before_an_outage_makes_the_resumed_sample_fault_sample_sequence():
    """Conflicting frames in the silence say sample_sequence, also when the stream then resumes
    far ahead (the far frames themselves are the stream going on, not out of sequence)."""
    link = running("lockstep")
    _conflicting(link)  # sample 20 refused
    for k in range(21, 120):
        link.frames(k)  # lost on the way
    out = valve(link.sample(120))
    assert out == [ValveCommand(u_v=0.0, enable=False, sample_index=120)]
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SAMPLE_SEQUENCE)


def test_lockstep_two_outages_after_a_stray_frame_are_two_resyncs_without_counter_errors():
    """A lone stray frame (never counter-checked) is kept apart; the resumed stream's first complete
    sample is taken, its frames resynchronise all three counters, and its first frame's timestamp
    is the sample's start."""
    link = running("lockstep")
    stray = codec().encode_sensors(transducer_sample(70, reading()))[0]
    assert link.deliver([stray], 20 * DT) == []
    for k in range(20, 120):
        link.frames(k)
    first = _stamped(link.frames(120), 7.0)
    assert valve(link.sample(120, first)) == [ValveCommand(u_v=0.0, enable=False, sample_index=120)]
    assert link.fw.sample_started_at == 7.0
    link.run(range(121, 130))
    for k in range(130, 230):
        link.frames(k)
    commands = link.run(range(230, 240))
    assert [c[0].sample_index for c in commands.values()] == list(range(230, 240))
    assert (link.fw.stats["resyncs"], link.fw.stats["counter_errors"]) == (2, 0)
    assert link.fw.samples == 20 + 10 + 10


def test_an_old_sample_replayed_whole_is_dropped_and_moves_no_counter():
    link = running()
    old = [link.frames(k) for k in range(2)]  # recorded; the hub goes on from there
    commands = {}
    for k in range(20, 30):
        frames = link.frames(k)
        if k == 25:
            frames = old[1] + frames
        commands[k] = valve(link.sample(k, frames))
    assert [(c[0].sample_index, c[0].enable) for c in commands.values()] == [(k, True) for k in range(20, 30)]
    assert (link.fw.stats["stale_frames"], link.fw.stats["resyncs"], link.fw.stats["counter_errors"]) == (3, 0, 0)


def test_a_resumed_stream_that_closes_the_loop_starts_its_timeouts_at_its_time():
    """Disabled (loop open) through an outage, Enable rises: the resumed sample closes the loop, and
    the sensor timeout counts from that sample's time."""
    link = Link("lockstep", readings=at_rest, enable=False)
    link.run(range(20))
    assert link.fw.state == S.DISABLED
    for k in range(20, 120):
        link.frames(k)
    link.bench_pc(120 * DT, replace(link.command, enable=True))
    assert valve(link.sample(120))[0].enable
    assert link.fw.state in (S.HOLD, S.ACTIVE)
    link.fw.on_timer(120 * DT + 4.9)
    assert link.sup.first_out == FaultCode.NONE


def test_lockstep_silence_of_exactly_5_s_is_not_yet_a_timeout():
    """The peer timeouts are "silent for more than": a timer exactly 5 s after the last sample and
    the last BenchCommand trips nothing; the next one does (sensor timeout)."""
    link = running("lockstep")
    link.bench_pc(19 * DT)
    assert valve(link.decode(link.fw.on_timer(19 * DT + 5.0))) == []
    assert (link.fw.state, link.sup.first_out) == (S.ACTIVE, FaultCode.NONE)
    out = link.decode(link.fw.on_timer(19 * DT + 5.001))
    assert out[0] == ValveCommand(u_v=0.0, enable=False, sample_index=19)
    assert link.sup.first_out == FaultCode.SENSOR_TIMEOUT


def test_lockstep_a_sensor_timeout_with_idle_statuses_due_still_sends_the_safe_command_first():
    link = running("lockstep")
    out = link.decode(link.fw.on_timer(19 * DT + 5.1))  # the last statuses were 5 s ago
    assert out[0] == ValveCommand(u_v=0.0, enable=False, sample_index=19)
    assert [c.level for c in of(HydraulicCommand, out)][0] == "off"
    assert of(ControllerStatus, out)[0].state == "fault_disabled"


def test_a_bench_pc_trip_sends_its_statuses_once_and_trips_once_per_silence():
    """Lockstep, samples 0.25 s apart (the statuses with sample 19 at 4.75 s), the bench PC silent
    since 0: the timer at 5.1 s trips (stop) with one pair of statuses; the timers after it, within
    the next 5 s, trip nothing more."""
    link = Link("lockstep", heartbeat=False)
    link.bench_pc(0.0)
    for k in range(20):
        link.deliver(link.frames(k), 0.25 * k)
    assert link.fw.state == S.ACTIVE
    out = link.decode(link.fw.on_timer(5.1))
    assert [type(f) for f in out] == [ControllerStatus, SupervisorStatus]
    assert (out[0].state, out[0].fault_code) == ("fault_reaction", FaultCode.BENCH_PC_TIMEOUT)
    assert link.sup.machine.history[-1][0] == 5.1
    trips = len(link.sup.trips)
    link.deliver(link.frames(20), 5.15)
    link.fw.on_timer(5.2)
    link.fw.on_timer(9.0)
    assert len(link.sup.trips) == trips and link.sup.first_out == FaultCode.BENCH_PC_TIMEOUT


def test_idle_statuses_every_0_1_s_without_samples():
    """No samples: ControllerStatus, SupervisorStatus, LoopTiming, ProgramStatus at 0, 0.1, 0.2 s
    (the timer called every 50 ms), no HydraulicCommand (not before the first valid sample)."""
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    rx = codec()
    sent = {t: [rx.decode(m, check_counter=False) for m in fw.on_timer(t)] for t in (0.0, 0.05, 0.1, 0.15, 0.2)}
    kinds = {t: [type(f).__name__ for f in out] for t, out in sent.items()}
    idle = ["ControllerStatus", "SupervisorStatus", "LoopTiming", "ProgramStatus"]
    assert kinds == {0.0: idle, 0.05: [], 0.1: idle, 0.15: [], 0.2: idle}
    status = sent[0.1][0]
    assert (status.state, status.fault_code, status.f_ref, status.error) == ("init", 0, 0.0, 0.0)


def test_answered_ends_the_sample_started_at_its_first_frame():
    link = running()
    frames = _stamped(link.frames(20), 3.5)
    link.sample(20, frames)
    assert link.fw.sample_started_at == 3.5
    link.fw.answered(1e-4, 20 * DT)
    assert link.fw.sample_started_at is None


def test_deferred_follow_up_gives_the_same_frames_in_the_same_order_once():
    """defer_follow_up: each answer is the ValveCommand alone, follow_up() the rest (once), the same
    frames as without; the statuses it sends are the latest for the idle timer."""
    deferred, plain = Link(), Link()
    deferred.fw.defer_follow_up = True
    for k in range(30):
        now = k * DT
        answer = deferred.sample(k)
        rest = deferred.decode(deferred.fw.follow_up(now))
        assert [type(f) for f in answer if not isinstance(f, (ControllerStatus, SupervisorStatus))][-1] is ValveCommand
        assert deferred.fw.follow_up(now) == []
        assert (answer[-1:] + rest) == plain.sample(k)[-len(answer[-1:] + rest):]
    assert deferred.fw.on_timer(29 * DT + 0.5 * DT) == []


def test_deferred_a_range_trip_before_the_follow_up_sends_statuses_that_count_for_the_idle_timer():
    """Sample 0 closes the loop, its follow-up not yet sent; a range error at t = 0 trips with its
    statuses: the idle ones are then not due before 0.1 s."""
    link = Link(readings=at_rest)
    link.fw.defer_follow_up = True
    link.bench_pc(0.0)
    assert valve(link.sample(0))[0].enable
    out = link.deliver([_beyond_range(link.frames(1)[0], "PressureA", 0xFFFF)], 0.0)
    assert safe(out) and of(ControllerStatus, out)[-1].state == "fault_disabled"
    assert link.fw.on_timer(0.05) == []


def test_a_fresh_handler_has_counted_nothing_and_answered_nothing():
    fw = FirmwareFrames(QUIET, log=io.StringIO())
    assert fw.stats == dict.fromkeys(FRAME_BUCKETS + ("frames_in", "frame_errors", "incomplete_samples",
                                                      "stale_samples", "repeats", "bench_errors", "resyncs"), 0)
    assert fw.last_command == ValveCommand(u_v=0.0, enable=False, sample_index=0)
    assert (fw.sample_started_at, fw.last_index, fw.samples, fw.defer_follow_up) == (None, None, 0, False)
    assert fw.follow_up(0.0) == []
    with pytest.raises(ValueError):
        FirmwareFrames(QUIET, mode="fast", log=io.StringIO())


@pytest.mark.parametrize("frame, signal_name, raw, bits", [(1, "PistonPosition", 0x7FFF, 0b111 << 4),
                                                           (2, "CellForce", 0x7FFFF, 1 << 7 | 1 << 3)],
                         ids=["SensorMotion: x_p, v_p, x_v", "SensorForce: F_cell, p_T"])
def test_a_range_error_marks_the_readings_its_frame_carries_invalid(frame, signal_name, raw, bits):
    """The loop open (Enable low): the frame's readings are marked invalid, nothing trips."""
    link = Link(readings=at_rest, enable=False)
    link.run(range(5))
    assert link.deliver([_beyond_range(link.frames(5)[frame], signal_name, raw)], 5 * DT) == []
    assert link.sup.invalid & bits == bits and link.fw.state == S.DISABLED
    assert link.fw.stats["range_errors"] == 1


def test_loop_timing_rounds_to_the_microsecond_and_saturates_at_4095():
    """One answer: median, p99 and maximum are that time (a quantile is the upper edge of its 1 us
    bin, at most the maximum; the maximum rounded to the us); 10 ms is beyond the 12-bit fields: 4095."""
    fw = FirmwareFrames(QUIET, log=io.StringIO())
    rx = codec()
    fw.answered(1000.4996e-6, 0.0)
    timing = of(LoopTiming, [rx.decode(m, check_counter=False) for m in fw.on_timer(0.0)])
    assert timing == [LoopTiming(median_us=1000, p99_us=1000, max_us=1000, deadline_misses=1)]
    fw.answered(10e-3, 0.1)
    timing = of(LoopTiming, [rx.decode(m, check_counter=False) for m in fw.on_timer(0.1)])
    assert timing == [LoopTiming(median_us=1001, p99_us=4095, max_us=4095, deadline_misses=2)]  # its bin's upper edge
    slow = FirmwareFrames(QUIET, log=io.StringIO())
    slow.answered(10e-3, 0.0)
    timing = of(LoopTiming, [rx.decode(m, check_counter=False) for m in slow.on_timer(0.0)])
    assert timing == [LoopTiming(median_us=4095, p99_us=4095, max_us=4095, deadline_misses=1)]


# --- issue 13: the status frames' contents, decoded field by field -------------------------------------

def test_controller_status_carries_the_error_the_reference_and_the_law_output_while_closed_only():
    """ForceError = F_ref - F (F: the measured load force, here the 10 kN sine) to the DBC's 10 N,
    Saturated and Branch the law's output of that sample; with the loop open all three are 0."""
    link = Link()
    sent, law = {}, {}
    for k in range(200):
        sent[k] = link.sample(k)
        law[k] = (bool(link.sup.last_output.saturated), int(link.sup.last_output.branch))
    for k in (99, 199):
        status = of(ControllerStatus, sent[k])[0]
        force = 10e3 * math.sin(2 * math.pi * 2.0 * k * DT)
        assert abs(status.error - (status.f_ref - force)) <= 10.0
        assert (status.saturated, status.branch) == law[k]
    assert of(ControllerStatus, sent[199])[0].saturated  # the open valve cannot follow this sine
    link.command = replace(link.command, enable=False)
    link.bench_pc(200 * DT)
    status = of(ControllerStatus, link.sample(200))[0]  # the state change: at once
    assert (status.state, status.saturated, status.branch, status.error) == ("disabled", False, 0, 0.0)


def test_a_bench_command_is_answered_with_statuses_only_when_they_change():
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    pc, rx = codec(), codec()
    command = BenchCommand(enable=False, law="pi")
    first = [rx.decode(m, check_counter=False) for m in fw.on_message(pc.encode(command), 0.0)]
    assert [type(f) for f in first] == [ControllerStatus, SupervisorStatus]
    assert (first[0].state, first[0].fault_code, first[1].hydraulic_state) == ("init", 0, "off")
    assert fw.on_message(pc.encode(command), 0.1) == []  # nothing changed


@pytest.mark.parametrize("command, program_id, endless", [
    (dict(reference_mode="sine", cycles=0), 0, True), (dict(reference_mode="sine", cycles=40), 0, False),
    (dict(reference_mode="scenario", scenario_id=11), 11, True)], ids=["endless sine", "40 cycles", "program 11"])
def test_program_status_every_100_samples_names_the_program_its_cycles_and_time_left(command, program_id, endless):
    """ProgramId: 0 for a reference the bench PC shaped, else the program's id; TimeLeft whole
    seconds, 65535 when endless; ProgramCycles the runner's completed cycles."""
    link = Link(readings=at_rest, **command)
    link.deliver([link.pc.encode(BenchReference(amplitude=1e3, frequency=20.0))], 0.0)
    sent = {k: of(ProgramStatus, link.sample(k)) for k in range(300)}
    assert [k for k, v in sent.items() if v] == [99, 199, 299]
    runner = link.sup.runner
    status = sent[299][0]
    left = 65535 if endless else round(runner.time_left_s)
    assert status == ProgramStatus(state="running", program_id=program_id, cycles=runner.cycles, time_left_s=left)
    assert endless or 0 < status.time_left_s < 65535


def test_program_status_idle_without_a_program():
    link = Link(readings=at_rest, enable=False)
    sent = [of(ProgramStatus, link.sample(k)) for k in range(100)]
    assert sent[99] == [ProgramStatus(state="idle", program_id=0, cycles=0, time_left_s=0)]


def test_amplitude_control_is_sent_with_its_program_only():
    link = Link(readings=at_rest, reference_mode="scenario", scenario_id=11)
    frames = [link.sample(k) for k in range(100)][-1]
    amplitude = link.sup.amplitude
    assert of(AmplitudeControl, frames) == [AmplitudeControl(mode="peak_valley", amplitude_gain=amplitude.g,
                                                             mean_correction=amplitude.d, phase_lead=amplitude.phase)]
    plain = Link(readings=at_rest)
    assert of(AmplitudeControl, [plain.sample(k) for k in range(100)][-1]) == []


KV_CONFIG = QUIET.with_changes(law="ff", kv_adaptation=KvAdaptation(enabled=True))


def _moving(k: int):
    """The 10 kN sine with the piston and the spool moving (consistent x_p, v_p): k_v adapts."""
    w, t = 2 * math.pi * 2.0, k * DT
    return reading(10e3 * math.sin(w * t), v_p=0.05 * math.cos(w * t), x_p=0.05 / w * math.sin(w * t),
                   x_v=0.3 * math.cos(w * t))


@pytest.mark.parametrize("law, sent", [("ff", True), ("pi", False)])
def test_law_adaptation_every_100_samples_with_the_ff_law_and_kv_adaptation_only(law, sent):
    """LawAdaptation: the ff law's k_v ratio (to the DBC's 1e-4) and whether it adapted in that
    sample (only while the loop is closed)."""
    link = Link(config=KV_CONFIG, law=law, readings=_moving)
    frames, law_state = {}, {}
    for k in range(200):
        out = of(LawAdaptation, link.sample(k))
        if out:
            frames[k] = out
            law_state[k] = (link.sup.controller.kv_ratio, bool(link.sup.controller.kv_updated))
    if not sent:
        assert frames == {}
        return
    assert list(frames) == [99, 199]
    for k, (kv_ratio, updated) in law_state.items():
        assert abs(frames[k][0].kv_ratio - kv_ratio) <= 0.5e-4 and frames[k][0].kv_adapting == updated
    assert frames[99][0].kv_ratio < 0.95 and [f[0].kv_adapting for f in frames.values()] == [False, True]
    assert link.fw.state == S.ACTIVE


def test_loop_timing_deadline_misses_saturate_at_65535():
    fw = FirmwareFrames(QUIET, log=io.StringIO())  # the loop open: late answers are counted only
    for _ in range(65536):
        fw.answered(2e-3, 0.0)
    timing = of(LoopTiming, [codec().decode(m, check_counter=False) for m in fw.on_timer(0.0)])
    assert [t.deadline_misses for t in timing] == [65535] and fw.state == S.INIT



def test_the_constructor_hands_its_arguments_to_the_supervisor_and_keeps_its_codec():
    log, c, programs = io.StringIO(), codec(), ProgramLibrary()
    rails = dict(c.sensor_rails(), p_a=(0.0, 100 * BAR))  # a rig whose p_A transducer ends at 100 bar
    fw = FirmwareFrames(QUIET, mode="lockstep", fixed_point=True, codec=c, log=log, now=2.5, rails=rails,
                        derived=bit_of_v_p(), programs=programs)
    assert fw.codec is c and fw.sup.log is log and fw.sup.programs is programs
    assert (fw.sup.fixed_point, fw.sup.derived, fw.sup.machine.entered_at) == (True, bit_of_v_p(), 2.5)
    default = FirmwareFrames(QUIET, log=log)
    assert (default.sup.fixed_point, default.sup.derived, default.sup.machine.entered_at) == (False, 0, 0.0)
    assert default.sup.programs.ids == default_library().ids
    s = reading(p_a=150 * BAR, p_b=100 * BAR)  # beyond the given rail, inside the codec's
    fw.sup.on_sample(s, 2.5)
    default.sup.on_sample(s, 0.0)
    assert (fw.sup.invalid, default.sup.invalid) == (1 << 0, 0)  # bit 0: p_A
    default.sup.on_sample(replace(s, p_a=c.sensor_rails()["p_a"][1]), DT)
    assert default.sup.invalid == 1 << 0


def bit_of_v_p() -> int:
    return 1 << 5  # InvalidSensors / Inputs.invalid: bit 5 is v_p (the DBC's comment)


def test_loop_overrun_trips_at_the_time_of_the_late_answer():
    n = SC.loop_health.late_in_a_row
    link = running()
    out = _answers(link, [True] * n)
    assert safe(out) and link.sup.first_out == FaultCode.LOOP_OVERRUN
    assert link.sup.machine.history[-1][0] == (20 + n - 1) * DT


def test_law_adaptation_before_the_law_is_built_is_the_datasheet_k_v_not_adapting():
    """The idle statuses of an ff firmware with kv_adaptation, before any law exists: ratio 1 (the
    datasheet's k_v, no estimate yet), not adapting."""
    fw = FirmwareFrames(KV_CONFIG, log=io.StringIO())
    out = [codec().decode(m, check_counter=False) for m in fw.on_timer(0.0)]
    assert of(LawAdaptation, out) == [LawAdaptation(kv_ratio=1.0, kv_adapting=False)]


@pytest.mark.parametrize("lost", [7, 8])
def test_lockstep_a_sample_up_to_8_ahead_is_in_the_window_not_a_far_frame(lost):
    """MAX_AHEAD: frames up to 8 samples ahead of the expected one belong to the current window, so
    they go on to their alive-counter check (which refuses a jump of that many lost frames): no
    stale frame, no resync."""
    link = running("lockstep")
    for k in range(20, 20 + lost):
        link.frames(k)
    assert valve(link.sample(20 + lost)) == []
    stats = link.fw.stats
    assert (stats["stale_frames"], stats["resyncs"], stats["counter_errors"]) == (0, 0, 3)


def test_conflicting_frames_count_once_each_and_refuse_their_samples():
    link = running()
    for k in (20, 21):
        hydraulic, motion, force = link.frames(k)
        assert valve(link.deliver([hydraulic, hydraulic, motion, force], k * DT)) == []
    stats = link.fw.stats
    assert (stats["conflicts"], stats["frame_errors"], stats["incomplete_samples"]) == (2, 2, 2)
    assert valve(link.sample(22))[0].sample_index == 22


def test_a_sample_left_incomplete_by_a_lost_frame_is_a_timeout_not_a_sequence_fault():
    """Sample 20's SensorHydraulic lost, sample 21's first frame ends it (incomplete), then nothing:
    what happened is a timeout."""
    link = running()
    hydraulic, motion, force = link.frames(20)
    link.deliver([motion, force], 20 * DT)
    link.deliver([link.frames(21)[0]], 21 * DT)
    assert link.fw.stats["incomplete_samples"] == 1
    out = link.decode(link.fw.on_timer(19 * DT + 3.1 * DT))
    assert safe(out) and link.sup.first_out == FaultCode.SENSOR_TIMEOUT


def test_a_reset_from_the_bench_pc_is_decided_at_the_time_of_its_frame():
    link = running()
    link.fw.on_timer(19 * DT + 3.1 * DT)
    assert link.fw.state == S.FAULT_DISABLED
    link.run(range(20, 30))  # the stream is back: the cause is gone
    link.bench_pc(30 * DT, replace(link.command, enable=False, reset_fault=True))
    assert link.fw.state == S.DISABLED and link.sup.machine.history[-1][0] == 30 * DT


# --- issue 13: the frame handler's survivors, pinned (logs, fault texts, counts, status fields) ----------

def _log_lines(link_or_fw, prefix: str) -> list[str]:
    fw = getattr(link_or_fw, "fw", link_or_fw)
    return [line for line in fw.log.getvalue().splitlines() if line.startswith(prefix)]


def test_the_mode_error_names_the_mode_given():
    with pytest.raises(ValueError, match=r"^mode must be 'realtime' or 'lockstep', got 'fast'$"):
        FirmwareFrames(QUIET, mode="fast", log=io.StringIO())


def test_dropped_frames_are_logged_the_first_20_then_every_1000th():
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    unknown = can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)
    lines = {}
    for n in range(1, 1001):
        assert fw.on_message(unknown, 0.0) == []
        lines[n] = len(_log_lines(fw, "firmware: dropped a frame"))
    assert (lines[19], lines[20], lines[21], lines[999], lines[1000]) == (19, 20, 20, 20, 21)
    logged = _log_lines(fw, "firmware: dropped a frame")
    assert logged[0] == ("firmware: dropped a frame (1 so far): frame 0x7FF: identifier check failed: "
                         "identifier not in the DBC")
    assert logged[19].startswith("firmware: dropped a frame (20 so far): ")
    assert logged[20] == ("firmware: dropped a frame (1000 so far): frame 0x7FF: identifier check failed: "
                          "identifier not in the DBC")
    assert (fw.stats["unknown_frames"], fw.stats["frame_errors"]) == (1000, 1000)


def test_a_range_trip_names_the_reading_and_its_range_in_the_trip_record():
    link = running()
    link.deliver([_beyond_range(link.frames(20)[0], "PressureA", 0xFFFF)], 20 * DT)
    assert link.sup.trips[-1].detail == ("frame SensorHydraulic: signal range check failed: PressureA = 650.35 "
                                         "is outside the DBC range [-5, 400]")


@pytest.mark.parametrize("u_v, why", [(float("nan"), "u_v = nan is not a finite number"),
                                      (2.0, "u_v = 2.0 (20.0 V) is outside the DBC range [-10, 10] V")],
                         ids=["NaN", "2.0"])
def test_a_command_the_encoder_refuses_goes_out_as_valve_0_disabled_echoing_its_index(u_v, why):
    """A supervisor whose command the DBC's strict encoding refuses (forced in: the real one
    guards u_v): the frame sent is u_v = 0 with the driver off, still answering its sample."""
    link = running()
    real = link.sup.on_sample
    link.sup.on_sample = lambda s, now: replace(real(s, now), u_v=u_v)
    assert valve(link.sample(20)) == [ValveCommand(u_v=0.0, enable=False, sample_index=20)]
    assert _log_lines(link, "firmware: cannot encode") == [f"firmware: cannot encode ValveCommand: cannot encode "
                                                           f"ValveCommand.ValveVoltage: {why}"]


def test_a_status_value_the_encoder_refuses_is_logged_then_raised():
    """No status frame with a wrong value: the encoding error is logged (the frame's type and why)
    and raised (the node then ends in the safe state)."""
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    fw.sup.amplitude = SimpleNamespace(mode="peak_valley", g=10.0, d=0.0, phase=0.0)  # gain beyond 6.5535
    with pytest.raises(EncodeError):
        fw.on_timer(0.0)
    assert _log_lines(fw, "firmware: cannot encode") == [
        "firmware: cannot encode AmplitudeControl: cannot encode AmplitudeControl.AmplitudeGain: amplitude_gain = "
        "10.0 (10.0) is outside the DBC range [0, 6.5535]"]


def test_amplitude_control_carries_gain_mean_correction_clipped_at_150_kn_and_phase_lead():
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    rx = codec()
    sent = []
    for t, d in ((0.0, 200e3), (0.1, -200e3), (0.2, 12.5e3)):
        fw.sup.amplitude = SimpleNamespace(mode="amplitude_phase", g=1.25, d=d, phase=0.5)
        sent += of(AmplitudeControl, [rx.decode(m, check_counter=False) for m in fw.on_timer(t)])
    assert [(a.mode, a.amplitude_gain, a.mean_correction) for a in sent] == [
        ("amplitude_phase", 1.25, 150e3), ("amplitude_phase", 1.25, -150e3), ("amplitude_phase", 1.25, 12.5e3)]
    assert all(a.phase_lead == pytest.approx(0.5, abs=1e-4) for a in sent)  # 0.01 deg steps


@pytest.mark.parametrize("cycles, expected", [(7, 7), ((1 << 24) + 5, (1 << 24) - 1)], ids=["7", "saturated"])
def test_program_status_carries_the_runner_cycles_saturating_at_24_bits(cycles, expected):
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    fw.sup.runner = SimpleNamespace(state=ProgramState.RUNNING, cycles=cycles, time_left_s=12.4)
    fw.sup.program_id = 11
    out = of(ProgramStatus, [codec().decode(m, check_counter=False) for m in fw.on_timer(0.0)])
    assert out == [ProgramStatus(state="running", program_id=11, cycles=expected, time_left_s=12)]


def test_controller_status_clips_the_error_at_300_kn_and_the_reference_at_150_kn():
    """Lockstep, the loop closed, idle statuses 0.1 s after the last: a reference and a force
    beyond the DBC's ranges (forced in) show as the range's ends."""
    link = running("lockstep")
    sent = []
    for t, f_ref, force in ((19 * DT + 0.1005, 400e3, -100e3), (19 * DT + 0.201, -400e3, 100e3),
                            (19 * DT + 0.302, 120e3, -100e3)):
        link.sup.f_ref, link.sup.last_force = f_ref, force
        sent += of(ControllerStatus, link.decode(link.fw.on_timer(t)))
    assert [(s.state, s.error, s.f_ref) for s in sent] == [("active", 300e3, 150e3), ("active", -300e3, -150e3),
                                                          ("active", 220e3, 120e3)]


def test_every_valve_command_carries_the_reference_of_its_step_0_with_the_loop_open_clipped_at_150_kn():
    """The bench PC sees every sample's reference (and so its error) in the ValveCommand."""
    link = Link(reference_mode="sine", cycles=0, enable=False)
    link.deliver([link.pc.encode(BenchReference(amplitude=1e3, frequency=20.0))], 0.0)
    opened = link.run(range(3))  # not enabled: the loop is open
    assert [c.f_ref for k in opened for c in opened[k]] == [0.0, 0.0, 0.0]
    link.command = replace(link.command, enable=True)
    link.bench_pc(3 * DT)
    link.run(range(3, 20))
    assert link.fw.state == S.ACTIVE
    seen = []
    for k in range(20, 60):
        (command,) = valve(link.sample(k))
        assert command.f_ref == pytest.approx(link.sup.f_ref, abs=2.5)  # the DBC's 5 N steps
        seen.append(command.f_ref)
    assert len(set(seen)) > 20  # the program's reference moves: not a constant
    step = link.sup.on_sample
    forced = ((400e3, 150e3), (-400e3, -150e3), (149e3, 149e3), (math.nan, 0.0))
    for k, (f_ref, shown) in enumerate(forced, start=60):
        link.sup.on_sample = lambda sample, now, f_ref=f_ref: replace(step(sample, now), f_ref=f_ref)
        (command,) = valve(link.sample(k))
        assert (command.f_ref, command.sample_index) == (shown, k) and command.enable
        assert command.u_v == pytest.approx(link.fw.last_command.u_v, abs=2e-4) and command.u_v != 0.0  # not the safe one


def test_controller_status_branch_is_the_laws_while_closed_and_0_once_open():
    """comp1 (spool switching) on the sine: the supply branch, +1; after a sensor timeout (the loop
    open, the last output still the law's) Saturated and Branch are 0."""
    link = Link(law="comp1")
    sent = {k: link.sample(k) for k in range(100)}
    status = of(ControllerStatus, sent[99])[0]
    assert (status.state, status.branch) == ("active", 1) and link.sup.last_output.branch == 1
    out = link.decode(link.fw.on_timer(99 * DT + 3.1 * DT))
    status = of(ControllerStatus, out)[0]
    assert (status.state, status.saturated, status.branch, status.error) == ("fault_disabled", False, 0, 0.0)


def test_supervisor_status_says_when_the_soft_limit_tapers_the_command():
    """The piston at 0.29 m, inside the 0.3 m envelope's 0.04 m zone: the sine's commands towards
    the near end are tapered from sample 59 on (SoftLimitActive in the statuses of 59, 69, 79)."""
    link = Link(readings=lambda k: replace(sine(k), x_p=0.29))
    active = {}
    for k in range(80):
        out = of(SupervisorStatus, link.sample(k))
        if out:
            active[k] = out[0].soft_limit_active
    assert active == {0: False, 9: False, 19: False, 29: False, 39: False, 49: False, 59: True, 69: True, 79: True}


def test_a_bench_command_that_changes_only_the_refusal_is_answered_with_statuses():
    fw = FirmwareFrames(QUIET, log=io.StringIO(), codec=codec())
    pc, rx = codec(), codec()
    fw.on_timer(0.0)  # the idle statuses: init, nothing refused
    assert fw.on_message(pc.encode(BenchCommand(enable=False, law="pi")), 0.01) == []
    answer = fw.on_message(pc.encode(BenchCommand(enable=True, law="pi")), 0.02)
    out = [rx.decode(m, check_counter=False) for m in answer]
    assert [type(f) for f in out] == [ControllerStatus, SupervisorStatus]
    assert (out[0].state, out[1].refused_request, out[1].refusal_reason) == ("init", "enable", "not_ready")


def test_deferred_a_bench_command_before_the_follow_up_sends_the_changed_state():
    """Sample 20 opens the loop (Enable low), its follow-up not yet sent: a BenchCommand then is
    answered with the statuses of the new state (nothing else changed)."""
    link = Link(readings=at_rest)
    link.fw.defer_follow_up = True
    link.bench_pc(0.0)
    for k in range(20):
        link.sample(k)
        link.fw.follow_up(k * DT)
    link.command = replace(link.command, enable=False)
    assert link.bench_pc(19.5 * DT) == []
    assert link.sample(20) == [ValveCommand(u_v=0.0, enable=False, sample_index=20)]  # the command alone
    assert link.fw.state == S.DISABLED
    out = link.bench_pc(20.5 * DT)
    assert [(type(f), getattr(f, "state", None)) for f in out] == [(ControllerStatus, "disabled"),
                                                                  (SupervisorStatus, None)]


def test_each_repeat_of_the_last_sample_counts_and_ends_its_sample():
    link = running()
    link.sample(20)
    for n in (1, 2):
        again = _stamped(link.frames(20), 4.0 + n)  # re-published
        assert valve(link.sample(20, again))[0].sample_index == 20
        assert link.fw.stats["repeats"] == n and link.fw.sample_started_at is None


def test_lockstep_old_samples_in_the_window_are_stale_counted_and_say_sample_sequence_after_an_outage():
    """Last sample 19. Samples 65300 and 65301 are 20 and 21 mod 256 (in the window) but 255 and
    254 behind: two stale samples, not answered. Then a stray far frame and an outage of 100: the
    resumed sample 120 trips, naming the gap, at its time, with sample_sequence (the stale samples
    are out of sequence; the far frames themselves are not)."""
    link = running("lockstep")
    stray = codec().encode_sensors(transducer_sample(70, reading()))[0]
    assert link.deliver([stray], 19 * DT) == []
    for n, k in enumerate((65300, 65301), 1):
        assert valve(link.sample(k, _stamped(link.frames(k), 3.0))) == []
        assert link.fw.stats["stale_samples"] == n and link.fw.sample_started_at is None
    assert (link.fw.samples, link.fw.state) == (20, S.ACTIVE)
    for k in range(20, 120):
        link.frames(k)
    assert valve(link.sample(120)) == [ValveCommand(u_v=0.0, enable=False, sample_index=120)]
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SAMPLE_SEQUENCE)
    assert link.sup.trips[-1].detail == "100 sensor samples missing before sample 120"
    assert link.sup.machine.history[-1][0] == 120 * DT
    assert (link.fw.stats["stale_samples"], link.fw.stats["resyncs"]) == (2, 1)


def test_a_detector_trip_in_a_sample_is_at_that_sample_time():
    link = running()
    link.sample(20, _frames_with(link, 20, x_p=SC.position.upper + 1e-3))
    assert link.sup.first_out == FaultCode.POSITION_UPPER
    assert link.sup.machine.history[-1][0] == 20 * DT


def test_incomplete_samples_are_logged_the_first_20_and_end_their_sample():
    """Every other sample's SensorHydraulic lost from sample 20 on: each of those samples is
    dropped at its SensorForce (the one after it is complete)."""
    link = running()
    for n in range(1, 22):
        k = 18 + 2 * n
        hydraulic, motion, force = _stamped(link.frames(k), 5.0)
        assert link.deliver([motion, force], k * DT) == []
        assert link.fw.sample_started_at is None
        assert link.fw.stats["incomplete_samples"] == n
        assert len(_log_lines(link, "firmware: dropped a sample")) == min(n, 20)
        assert valve(link.sample(k + 1))[0].sample_index == k + 1
    assert _log_lines(link, "firmware: dropped a sample")[0] == (
        "firmware: dropped a sample: frame SensorForce: sample assembly check failed: sample 20: no SensorHydraulic")


def test_lockstep_resyncs_are_logged_the_first_20():
    link = running("lockstep")
    for n in range(1, 22):
        k = 19 + 20 * n  # 19 ahead of the expected sample each time: far frames, then a resync
        assert valve(link.sample(k))[0].sample_index == k
        assert link.fw.stats["resyncs"] == n
        assert len(_log_lines(link, "firmware: the sensor stream resumed")) == min(n, 20)
    assert _log_lines(link, "firmware: the sensor stream resumed")[:2] == [
        "firmware: the sensor stream resumed at sample 39 after sample 19",
        "firmware: the sensor stream resumed at sample 59 after sample 39"]


def test_the_fast_counter_check_reads_the_counter_nibble_only():
    """Samples 0-14 (alive counters 0-14), then sample 15 and three frames of each kind lost: the
    frames of sample 16 carry counter 4, five after 14 (4 lost, 2 tolerated): all three refused.
    Byte 1's high nibble is the index's low nibble (0 for sample 16); the counter is the low one."""
    link = Link()
    link.run(range(15))
    link.frames(15)
    for _ in range(3):
        link.frames(16)
    frames = link.frames(16)
    assert [m.data[1] & 0x0F for m in frames] == [4, 4, 4] and frames[0].data[1] >> 4 == 0
    accepted = link.fw.stats["accepted"]
    assert valve(link.sample(16, frames)) == []
    assert (link.fw.stats["counter_errors"], link.fw.stats["accepted"]) == (3, accepted)


def test_sensor_frames_the_fast_decoder_refuses_take_the_full_decode():
    """A message whose data is bytes (not python-can's bytearray): the generated decoder refuses
    it, the full decode takes it; the sample is answered as from the usual frames."""
    link, twin = running(), running()
    frames = link.frames(20)
    for m in frames:
        m.data = bytes(m.data)
        assert link.fw.codec.values_decoder(type(link.rx.decode(m, check_counter=False)))(m) is None
    assert valve(link.sample(20, frames)) == valve(twin.sample(20))
    assert link.fw.stats == twin.fw.stats
    # the sample's time is the one it arrived at, as from the usual frames: the timers agree
    for now in (20 * DT + 0.5 * DT, 20 * DT + 0.5):  # half a period on; then a silence: the sensor timeout
        assert link.decode(link.fw.on_timer(now)) == twin.decode(twin.fw.on_timer(now))
    assert link.fw.state == twin.fw.state == S.FAULT_DISABLED


@pytest.mark.parametrize("delta, answered, resyncs, stale", [
    (21845, True, 1, 0), (21846, True, 1, 0), (32767, True, 1, 0), (32768, True, 0, 0), (32769, False, 0, 1)])
def test_a_sample_index_up_to_half_the_16_bit_range_ahead_is_ahead_beyond_it_behind(delta, answered, resyncs, stale):
    """Last sample 19; sample 19 + delta (mod 65536) arrives: up to 32768 ahead it is the stream
    going on (answered, far frames resync), 32769 ahead is 32767 behind (stale)."""
    link = running("lockstep")
    k = (19 + delta) % 65536
    out = valve(link.sample(k))
    assert out == ([ValveCommand(u_v=0.0, enable=False, sample_index=k)] if answered else [])
    assert (link.fw.stats["resyncs"], link.fw.stats["stale_samples"]) == (resyncs, stale)
    assert link.fw.last_index == (19 + delta if answered else 19)


def test_the_loop_overrun_trip_says_how_many_answers_were_late_and_the_deadline():
    """The deadline in ms to 0.01 ms: 0.9049 ms shows as 0.90."""
    config = QUIET.with_changes(safety=replace(SC, loop_health=replace(SC.loop_health, deadline_fraction=0.9049)))
    link = running(config=config)
    n = SC.loop_health.late_in_a_row
    out = _answers(link, [True] * n)  # 1.05 x 0.9 ms: later than 0.9049 ms
    assert safe(out) and link.sup.first_out == FaultCode.LOOP_OVERRUN
    assert link.sup.trips[-1].detail == f"{n} answers in a row later than 0.90 ms"


def test_the_timeout_trips_say_how_long_the_silence_was():
    link = running()
    link.fw.on_timer(19 * DT + 3.1 * DT)
    assert link.sup.trips[-1].detail == "no valid sensor sample for 0.003 s"
    bench = Link("lockstep", heartbeat=False)
    bench.bench_pc(0.0)
    for k in range(25):  # samples 0.25 s apart, the bench PC's last valid frame at 1 s
        if k == 4:
            bench.bench_pc(1.0)
        bench.deliver(bench.frames(k), 0.25 * k)
    bench.fw.on_timer(6.2)
    assert bench.sup.first_out == FaultCode.BENCH_PC_TIMEOUT
    assert bench.sup.trips[-1].detail == "no valid BenchCommand for 5.200 s"
    assert bench.sup.machine.history[-1][0] == 6.2


def test_lockstep_a_conflict_after_a_stray_frame_then_an_outage_says_sample_sequence():
    """A stray far frame, then sample 20's SensorHydraulic twice (a conflict; the rest of sample 20
    lost), then an outage of 100: the conflict was out of sequence (the stray frame was not)."""
    link = running("lockstep")
    assert link.deliver([codec().encode_sensors(transducer_sample(70, reading()))[0]], 19 * DT) == []
    hydraulic, motion, force = link.frames(20)
    assert link.deliver([hydraulic, hydraulic], 20 * DT) == []
    for k in range(21, 120):
        link.frames(k)
    assert valve(link.sample(120)) == [ValveCommand(u_v=0.0, enable=False, sample_index=120)]
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SAMPLE_SEQUENCE)
    assert (link.fw.stats["conflicts"], link.fw.stats["stale_frames"], link.fw.stats["resyncs"]) == (1, 4, 1)


def test_lockstep_a_conflicted_sample_completed_after_a_stray_frame_then_an_outage_says_sample_sequence():
    """As above, but the rest of sample 20 arrives: the conflicted sample is refused when it
    completes, and that refusal counts as out of sequence too, also after the stray frame."""
    link = running("lockstep")
    assert link.deliver([codec().encode_sensors(transducer_sample(70, reading()))[0]], 19 * DT) == []
    hydraulic, motion, force = link.frames(20)
    assert link.deliver([hydraulic, hydraulic, motion, force], 20 * DT) == []
    for k in range(21, 120):
        link.frames(k)
    assert valve(link.sample(120)) == [ValveCommand(u_v=0.0, enable=False, sample_index=120)]
    assert (link.fw.state, link.sup.first_out) == (S.FAULT_DISABLED, FaultCode.SAMPLE_SEQUENCE)
    assert (link.fw.stats["conflicts"], link.fw.stats["incomplete_samples"]) == (1, 1)


def test_counter_errors_are_logged_with_what_the_check_found():
    """Sample 20's SensorForce delivered twice (alive counter 20 mod 15 = 5), then the same
    BenchCommand frame twice (counter 2: the third the bench PC sent)."""
    link = running()
    frames = link.frames(20)
    assert valve(link.deliver(frames + frames[2:], 20 * DT))[0].sample_index == 20
    bench = link.pc.encode(link.command)
    link.deliver([bench, bench], 20 * DT)
    assert (link.fw.stats["counter_errors"], link.fw.stats["bench_errors"]) == (2, 1)
    assert _log_lines(link, "firmware: dropped a frame") == [
        "firmware: dropped a frame (1 so far): frame SensorForce: E2E counter check failed: counter 5 repeated "
        "(a repeated or stuck frame)",
        "firmware: dropped a frame (2 so far): frame BenchCommand: E2E counter check failed: counter 2 repeated "
        "(a repeated or stuck frame)"]
