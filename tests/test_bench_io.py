"""The bench's I/O (plant_sim.bus_node.BenchIO) with a scripted bus: frames encoded here, the
transducer hub, valve driver and power unit observed through what they apply to the plant."""

from __future__ import annotations

import dataclasses
import heapq
import io
import json
import math
from collections import deque
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import BenchCodec, BenchCommand, FrameError, SensorForce, SensorHydraulic, SensorMotion, ValveCommand
from dbc.database import load_database
from dbc.frames import HydraulicCommand
from dbc.vocabulary import FaultCode
from firmware_py.frame_io import FirmwareFrames
from benchio.bench_file import load_bench
from benchio.io_profile import load_profile
from dbc.rig_codec import RigCodec
from plant_sim.profile_bench_io import ProfileBenchIO, profile_fault_injector
from plant_sim.bus_node import (
    DRIVER_TIMEOUT_PERIODS,
    POWER_TIMEOUT_PERIODS,
    BenchIO,
    LockstepPlantNode,
    PlantNodeStats,
    RealtimePlantNode,
    transducer_sample,
    write_stats,
)
from plant_sim.faults import FaultInjector, FaultSchedule
from plant_sim.hydraulic_power import HydraulicPowerUnit
from plant_sim.simulator import PlantSimulator
from test_firmware_frames import signal_handlers  # noqa: F401 - a fixture
from test_supervisor import DT, QUIET

BENCH = load_bench()
DB = load_database()
CONTROLLER = BenchCodec(database=DB)  # the controller's sending counters


def bench_io(*, realtime: bool = False, power: str = "high", faults: FaultSchedule | None = None) -> BenchIO:
    plant = PlantSimulator(BENCH, dt=DT, supply=HydraulicPowerUnit(BENCH, level=power))
    injector = None if faults is None else FaultInjector(faults, dt=DT, seed=1)
    return BenchIO(plant, codec=BenchCodec(database=DB), faults=injector, realtime=realtime, log=io.StringIO())


def command(u_v: float, index: int, enable: bool = True) -> can.Message:
    return CONTROLLER.encode(ValveCommand(u_v=u_v, enable=enable, sample_index=index % 65536))


def power(level: str, index: int) -> can.Message:
    return CONTROLLER.encode(HydraulicCommand(level=level, sample_index=index % 65536))


def q(u_v: float) -> float:
    """u_v as the driver's 16-bit DAC receives it."""
    return CONTROLLER.quantise_u_v(u_v)


def period(b: BenchIO, *messages: can.Message) -> list[bool]:
    """One period: sample k published, the frames received, the period closed."""
    b.publish()
    answered = [b.receive(m) for m in messages]
    b.advance()
    return answered


def accounted(b: BenchIO) -> bool:
    return b.stats.frames_in == b.frames_accounted()


# --- the valve driver -----------------------------------------------------------------------------

@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_a_command_answering_the_current_sample_is_applied(realtime):
    b = bench_io(realtime=realtime)
    period(b)
    assert period(b, command(0.3, b.k)) == [True]
    assert b.applied == (q(0.3), True)
    assert b.plant.sample().u_v == q(0.3)  # what the plant held over the period
    assert (b.stats.commands, b.stats.enabled_commands, b.stats.stale_commands) == (1, 1, 0)
    assert accounted(b)


@pytest.mark.parametrize("realtime, late_applied", [(False, False), (True, True)], ids=["lockstep", "realtime"])
def test_the_answer_to_the_previous_sample_is_applied_late_only_in_real_time(realtime, late_applied):
    b = bench_io(realtime=realtime)
    period(b, command(0.2, 0))
    answered = period(b, command(-0.4, b.k - 1))
    assert answered == [False]
    assert b.applied == ((q(-0.4), True) if late_applied else (q(0.2), True))
    assert (b.stats.late_commands, b.stats.stale_commands) == ((1, 0) if late_applied else (0, 1))
    assert accounted(b)


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
@pytest.mark.parametrize("age", [2, 3, 100, 65535])
def test_an_older_command_is_stale_and_ignored(realtime, age):
    b = bench_io(realtime=realtime)
    for _ in range(5):
        period(b, command(0.2, b.k))
    assert period(b, command(0.9, b.k - age)) == [False]
    assert b.applied == (q(0.2), True)
    assert b.stats.stale_commands == 1 and accounted(b)


def test_a_second_answer_to_the_same_sample_is_stale():
    b = bench_io()
    assert period(b, command(0.2, 0), command(0.7, 0)) == [True, False]
    assert b.applied == (q(0.2), True) and b.stats.stale_commands == 1


@pytest.mark.parametrize("index", [0, 3, 5, 40000], ids=["the current sample", "older", "newer", "far off"])
def test_a_disabling_command_is_applied_whatever_its_index(index):
    b = bench_io()
    for _ in range(3):
        period(b, command(0.5, b.k))
    answered = period(b, command(0.8, index, enable=False))  # sample 3 is the current one
    assert answered == [index == 3]
    assert b.applied == (0.0, False)
    assert b.plant.sample().u_v == 0.0
    assert b.stats.disabled_commands == 1 and accounted(b)


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_the_watchdog_closes_the_valve_after_3_periods_without_a_valid_command(realtime):
    b = bench_io(realtime=realtime)
    period(b, command(0.4, 0))
    held = []
    for _ in range(DRIVER_TIMEOUT_PERIODS + 2):
        period(b, command(0.9, b.k - 5))  # stale: not a valid command
        held.append(b.applied)
    assert DRIVER_TIMEOUT_PERIODS == 3
    assert held == [(q(0.4), True)] * 2 + [(0.0, False)] * 3
    assert b.stats.driver_timeouts == 1
    period(b, command(0.1, b.k))
    assert b.applied == (q(0.1), True)


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_disabling_commands_keep_the_watchdog_fed(realtime):
    """A controller that sends ValveEnable = 0 every period is alive: no watchdog timeout."""
    b = bench_io(realtime=realtime)
    for _ in range(10):
        assert period(b, command(0.4, b.k, enable=False)) == [True]
    assert b.stats.driver_timeouts == 0 and b.applied == (0.0, False)
    assert b.stats.disabled_commands == 10 and b.stats.commands == 10 and b.stats.deadline_misses == 0


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_after_a_disabling_answer_no_second_command_for_the_sample_opens_the_valve(realtime):
    b = bench_io(realtime=realtime)
    period(b, command(0.3, b.k))
    assert period(b, command(0.0, b.k, enable=False), command(0.5, b.k)) == [True, False]
    assert b.applied == (0.0, False) and b.stats.stale_commands == 1


def test_each_applied_command_is_counted_once():
    b = bench_io()
    for i in range(5):
        period(b, command(0.1 * i, b.k))
    assert (b.stats.commands, b.stats.enabled_commands, b.stats.late_commands) == (5, 5, 0)


def test_late_commands_keep_the_valve_and_its_watchdog_and_are_counted():
    """Real time: an answer to the previous sample is applied late (the newest word on the
    valve), and a run of them keeps the watchdog fed."""
    b = bench_io(realtime=True)
    period(b, command(0.2, b.k))
    for i in range(6):
        period(b, command(0.1 + 0.01 * i, b.k - 1))
    assert b.applied == (q(0.15), True) and b.stats.driver_timeouts == 0
    assert b.stats.late_commands == 6 and b.stats.deadline_misses == 6


def test_at_the_first_sample_there_is_no_previous_one_to_answer_late():
    b = bench_io(realtime=True)
    assert period(b, command(0.5, 65535)) == [False]  # "sample -1": stale, not late
    assert b.applied == (0.0, False) and b.stats.stale_commands == 1 and b.stats.late_commands == 0


# --- the power unit ---------------------------------------------------------------------------------

def test_the_power_unit_lowers_on_one_hydraulic_command_and_raises_on_two_in_a_row():
    b = bench_io(power="off")
    for level, frames in (("low", 2), ("high", 2), ("off", 1), ("high", 2)):
        for i in range(frames):
            before = b.plant.supply.level
            period(b, power(level, b.k))
            assert b.plant.supply.level == (level if i == frames - 1 else before)
    assert b.stats.power_commands == 7 and accounted(b)


def test_a_lone_frame_asking_for_more_power_is_not_taken():
    """A replayed or stray HydraulicCommand (its counter in the window) between the controller's
    own 'off' frames never pressurises the rig."""
    b = bench_io(power="off")
    for _ in range(5):
        period(b, power("high", b.k), power("off", b.k))
        assert b.plant.supply.level == "off"
    period(b, power("low", b.k), power("high", b.k))  # two frames, but not asking for the same level
    assert b.plant.supply.level == "off"


def test_a_hydraulic_command_older_than_the_last_taken_is_ignored():
    """A replayed frame (an older sample index, its counter in the window) changes nothing, in
    either direction, and does not feed the power unit's watchdog."""
    b = bench_io(power="off")
    period(b, power("high", 1000))
    period(b, power("high", 1001))
    assert b.plant.supply.level == "high"
    period(b, power("off", 999), power("off", 1000 - 30000))  # replays: older (modulo 65536)
    assert b.plant.supply.level == "high" and b.stats.stale_power_commands == 2
    period(b, power("low", 1001))  # the same sample's index again: taken (a lower level at once)
    assert b.plant.supply.level == "low"
    for k in range(1, POWER_TIMEOUT_PERIODS + 1):
        period(b, power("low", 900 + k % 100))  # only replays: the watchdog is not fed
    assert b.plant.supply.level == "off" and b.stats.power_timeouts == 1 and accounted(b)


def test_a_raise_needs_its_confirmation_from_a_newer_sample():
    b = bench_io(power="off")
    period(b, power("high", 70), power("high", 70))  # the change replayed: the same index
    assert b.plant.supply.level == "off"
    period(b, power("high", 71))
    assert b.plant.supply.level == "high"


def test_after_its_watchdog_the_power_unit_takes_a_restarted_controllers_count():
    b = bench_io(power="off")
    period(b, power("low", 30000))
    period(b, power("low", 30001))
    period(b, power("low", 2), power("low", 3))  # a restarted controller counts from 0: older
    assert b.plant.supply.level == "low" and b.stats.stale_power_commands == 2
    for _ in range(POWER_TIMEOUT_PERIODS):
        period(b)
    assert b.plant.supply.level == "off"
    period(b, power("low", 4))
    period(b, power("low", 5))
    assert b.plant.supply.level == "low" and b.stats.stale_power_commands == 2 and accounted(b)


def test_a_hydraulic_command_is_never_the_answer_to_a_sample():
    """Only a valve command answers sample k (the lockstep plant waits for it): a power command,
    taken or stale, does not."""
    b = bench_io(power="off")
    b.publish()
    assert b.receive(power("low", 500)) is False
    assert b.receive(power("low", 400)) is False  # older: ignored
    assert b.stats.stale_power_commands == 1 and not b.answered


def test_a_command_half_the_index_range_away_counts_as_newer():
    """Less than half the range behind is older; exactly half is the far side (a restart)."""
    b = bench_io(power="off")
    period(b, power("low", 40000))
    period(b, power("low", 40000 - 32767))  # 32767 behind: older
    assert b.stats.stale_power_commands == 1
    period(b, power("off", 40000 - 32768))  # half the range: taken
    assert b.stats.stale_power_commands == 1 and b.plant.supply.level == "off"


def _silent_power_periods_until_off() -> int:
    b = bench_io(power="off")
    period(b, power("low", b.k), power("low", b.k + 1))  # a raise: the change and its confirmation
    for n in range(1, POWER_TIMEOUT_PERIODS + 10):
        period(b)
        if b.plant.supply.level != "low":
            assert b.plant.supply.level == "off" and b.stats.power_timeouts == 1
            return n
    return -1


def test_the_power_unit_goes_off_without_hydraulic_commands():
    assert POWER_TIMEOUT_PERIODS == round(0.5 / DT)
    assert POWER_TIMEOUT_PERIODS - 1 <= _silent_power_periods_until_off() <= POWER_TIMEOUT_PERIODS


def test_the_power_unit_goes_off_after_500_periods_without_a_command_not_499():
    assert _silent_power_periods_until_off() == POWER_TIMEOUT_PERIODS


# --- every frame counted once -----------------------------------------------------------------------

def _frame(b: BenchIO, kind: str, x: int, data: bytes) -> can.Message:
    k = b.k
    if kind == "current":
        return command((x % 200 - 100) / 100, k)
    if kind == "late":
        return command(0.1, k - 1)
    if kind == "stale":
        return command(0.1, k - 2 - x)
    if kind == "disable":
        return command(0.3, x, enable=False)
    if kind == "power":
        return power(("off", "low", "high")[x % 3], k - x % 2)
    if kind == "sensor":  # the hub's frames, seen again on the bus
        return CONTROLLER.encode_sensors(transducer_sample(k, b.plant.sample()), saturate=True)[x % 3]
    if kind == "garbage":
        return can.Message(arbitration_id=(0x100, 0x180, 0x300, x % 0x800)[x % 4], data=data, is_extended_id=False)
    if kind == "corrupt":
        m = command(0.2, k)
        return can.Message(arbitration_id=m.arbitration_id, data=bytes([m.data[0] ^ 1]) + bytes(m.data[1:]),
                           is_extended_id=False)
    return can.Message(arbitration_id=0x100, data=data, is_remote_frame=True, is_extended_id=False)


KINDS = ("current", "late", "stale", "disable", "power", "sensor", "garbage", "corrupt", "remote")


@settings(max_examples=40)
@given(realtime=st.booleans(), lossy=st.booleans(),
       periods=st.lists(st.lists(st.tuples(st.sampled_from(KINDS), st.integers(0, 70000),
                                           st.binary(min_size=0, max_size=8)), max_size=6), max_size=12))
def test_every_frame_received_is_counted_exactly_once(realtime, lossy, periods):
    faults = FaultSchedule.from_cli(["frame_loss@0.0:frame=ValveCommand,every_n=3",
                                     "frame_loss@0.0:frame=HydraulicCommand,every_n=4"]) if lossy else None
    b = bench_io(realtime=realtime, faults=faults)
    for frames in periods:
        b.publish()
        for kind, x, data in frames:
            b.receive(_frame(b, kind, x, data))
            assert accounted(b)
        b.advance()
    assert accounted(b)
    assert b.stats.frames_in == sum(len(f) for f in periods)


# --- the lockstep node ---------------------------------------------------------------------------------

class Wire:
    """A bus with the firmware's frame handler on the other end, answering at once (no clock)."""

    def __init__(self, b: BenchIO):
        self.b = b
        self.firmware = FirmwareFrames(QUIET, mode="lockstep", log=io.StringIO(), codec=BenchCodec(database=DB))
        pc = BenchCodec(database=DB)
        sine = BenchCommand(enable=True, law="pi", hydraulic_request="high", reference_mode="scenario", scenario_id=1)
        # The firmware arms only on an Enable edge it has seen rise: Enable = 0 first, then the
        # seed's 30 kN sine (u_v moves every sample).
        self.firmware.on_message(pc.encode(dataclasses.replace(sine, enable=False)), 0.0)
        self.firmware.on_message(pc.encode(sine), 0.0)
        self.inbox: deque[can.Message] = deque()

    def send(self, msg: can.Message) -> None:
        self.inbox.extend(self.firmware.on_message(msg, self.b.k * DT))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.inbox.popleft() if self.inbox else None


def test_the_lockstep_node_does_not_wait_for_a_sample_the_fault_injector_made_unanswerable(signal_handlers):  # noqa: F811
    n, lost = 300, 150
    b = bench_io(faults=FaultSchedule.from_cli([f"frame_loss@{lost * DT}:frame=SensorMotion,until_s={(lost + 1) * DT}"]))
    held = []
    advance = b.advance

    def recording_advance():
        advance()
        held.append(b.applied)

    b.advance = recording_advance
    wire = Wire(b)
    stats = LockstepPlantNode(wire, b, samples=n, resend_s=1.0, give_up_s=5.0, log=io.StringIO()).run()
    assert (stats.samples, stats.unanswerable, stats.resends, stats.commands) == (n, 1, 0, n - 1)
    assert held[lost] == held[lost - 1] and held[lost][1]  # the driver held the last command, enabled
    assert held[lost + 1] != held[lost]  # and the next sample's answer moved it again
    assert wire.firmware.sup.first_out == 0 and wire.firmware.state.name == "ACTIVE"
    assert accounted(b)


def _signal_after_period(b: BenchIO, at: int) -> None:
    """Make b.advance send this process SIGUSR1 once period ``at`` has closed."""
    import os
    import signal as signals

    advance = b.advance

    def signalling_advance():
        advance()
        if b.k == at:
            os.kill(os.getpid(), signals.SIGUSR1)

    b.advance = signalling_advance


def _run_with_inbox(tmp_path, text: str, at: int, n: int = 400, faults: FaultSchedule | None = None):
    """The lockstep node against the firmware's handler; SIGUSR1 (this process) at sample ``at``."""
    inbox = tmp_path / "inbox.txt"
    inbox.write_text(text)
    b = bench_io(faults=faults)
    _signal_after_period(b, at)
    wire = Wire(b)
    log = io.StringIO()
    node = LockstepPlantNode(wire, b, samples=n, resend_s=1.0, give_up_s=5.0, log=log, fault_inbox=str(inbox))
    stats = node.run()
    return b, wire, stats, log.getvalue()


def test_sigusr1_injects_the_inboxs_fault_from_the_next_period_on(tmp_path, signal_handlers):  # noqa: F811
    at = 250
    b, wire, stats, log = _run_with_inbox(tmp_path, "specimen_break\n", at)
    assert stats.samples == 400
    assert [f.kind for f in b.faults.active(at)] == ["specimen_break"] and not b.faults.active(at - 1)
    assert b.faults.schedule.faults[0].at_s == at * DT
    assert f"injected at {at * DT:.3f} s: specimen_break" in log
    assert wire.firmware.sup.first_out == FaultCode.SPECIMEN_BREAK  # and the firmware saw the break


def test_a_bad_inbox_line_is_reported_and_injects_nothing(tmp_path, signal_handlers):  # noqa: F811
    b, wire, stats, log = _run_with_inbox(tmp_path, "no_such_fault\n", 100, n=200)
    assert stats.samples == 200 and b.faults is None
    assert "fault inbox" in log and "no_such_fault" in log
    assert wire.firmware.sup.first_out == 0


# --- the bench's state before the first period, its mode -------------------------------------------

def _plant(power: str = "high", dt: float = DT) -> PlantSimulator:
    return PlantSimulator(BENCH, dt=dt, supply=HydraulicPowerUnit(BENCH, level=power))


def test_a_new_bench_holds_the_valve_closed_and_nothing_answered():
    b = BenchIO(_plant(), codec=BenchCodec(database=DB), log=io.StringIO())
    assert (b.k, b.u_v, b.enabled, b.applied) == (0, 0.0, False, (0.0, False))
    assert b.answered is False and b.unanswerable is False


def test_the_stats_name_the_time_keeping_unless_a_mode_is_given():
    def mode(**kw) -> str:
        return BenchIO(_plant(), codec=BenchCodec(database=DB), log=io.StringIO(), **kw).stats.mode

    assert mode() == "lockstep" and mode(realtime=False) == "lockstep"
    assert mode(realtime=True) == "realtime"
    assert mode(mode="in-process") == "in-process" and mode(realtime=True, mode="bus") == "bus"


def test_a_bench_keeps_lockstep_time_unless_told_otherwise():
    """By default the previous sample's answer is stale (lockstep), not late, and an unanswered
    period is no deadline miss."""
    b = BenchIO(_plant(), codec=BenchCodec(database=DB), log=io.StringIO())
    period(b, command(0.2, 0))
    assert period(b, command(-0.4, 0)) == [False]
    assert b.applied == (q(0.2), True)
    assert (b.stats.stale_commands, b.stats.late_commands, b.stats.deadline_misses) == (1, 0, 0)


def test_in_real_time_the_first_period_closed_without_a_command_is_a_deadline_miss():
    b = bench_io(realtime=True)
    b.advance()  # sample 0 never answered (not even published)
    assert b.stats.deadline_misses == 1
    period(b, command(0.1, b.k))
    assert b.stats.deadline_misses == 1


def test_the_bench_checks_the_alive_counters_with_the_codec_it_is_given():
    """The codec passed in is the one whose receive state sees the commands: a frame lost on the
    way shows in its lost-frame count."""
    codec = BenchCodec(database=DB)
    b = BenchIO(_plant(), codec=codec, log=io.StringIO())
    sender = BenchCodec(database=DB)
    period(b, sender.encode(ValveCommand(u_v=0.1, enable=True, sample_index=0)))
    sender.encode(ValveCommand(u_v=0.1, enable=True, sample_index=1))  # never delivered
    assert period(b, sender.encode(ValveCommand(u_v=0.2, enable=True, sample_index=1))) == [True]
    assert codec.lost_frames() == {"ValveCommand": 1} and b.stats.frame_errors == 0


# --- the watchdogs from the start, and again ----------------------------------------------------------

@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_the_valve_watchdog_counts_silent_periods_from_the_first_one(realtime):
    b = bench_io(realtime=realtime)
    timeouts = []
    for _ in range(6):
        period(b)
        timeouts.append(b.stats.driver_timeouts)
    assert timeouts == [0, 0, 1, 1, 1, 1]  # fires once, in the 3rd silent period


def test_each_valve_watchdog_timeout_is_counted():
    b = bench_io()
    for n in range(1, 4):
        period(b, command(0.3, b.k))
        for _ in range(DRIVER_TIMEOUT_PERIODS - 1):
            period(b)
        assert b.applied == (q(0.3), True) and b.stats.driver_timeouts == n - 1
        period(b)
        assert b.applied == (0.0, False) and b.stats.driver_timeouts == n


def _periods_until_power_off(b: BenchIO, limit: int = POWER_TIMEOUT_PERIODS + 10) -> int:
    for n in range(1, limit):
        period(b)
        if b.plant.supply.level == "off":
            return n
    return -1


def test_the_power_watchdog_counts_silent_periods_from_the_first_one():
    b = bench_io(power="high")
    assert _periods_until_power_off(b) == POWER_TIMEOUT_PERIODS
    assert b.stats.power_timeouts == 1 and b.stats.power_level == "off"


def test_each_power_watchdog_timeout_is_counted_and_the_level_reported():
    b = bench_io(power="off")
    for n in (1, 2):
        period(b, power("low", b.k), power("low", b.k + 1))  # a raise and its confirmation
        assert b.stats.power_level == "low"
        assert _periods_until_power_off(b) == POWER_TIMEOUT_PERIODS
        assert b.stats.power_timeouts == n and b.stats.power_level == "off"


def test_a_power_unit_that_is_off_already_has_no_watchdog_timeout():
    b = bench_io(power="off")
    for _ in range(2 * POWER_TIMEOUT_PERIODS + 1):
        period(b)
    assert b.stats.power_timeouts == 0 and b.plant.supply.level == "off" and b.stats.power_level == "off"


def test_the_watchdogs_and_dropped_frames_are_reported_on_the_log_not_stdout(capsys):
    """stdout carries the stats' JSON (write_stats without a path): the bench's diagnostics go to
    its log, each naming what happened."""
    log = io.StringIO()
    b = BenchIO(_plant("high"), codec=BenchCodec(database=DB), log=log)
    corrupt = _frame(b, "corrupt", 0, b"")
    good_power = power("low", 0)
    corrupt_power = can.Message(arbitration_id=good_power.arbitration_id, is_extended_id=False,
                                data=bytes([good_power.data[0] ^ 0x10]) + bytes(good_power.data[1:]))
    errors = []
    for m in (corrupt, corrupt_power):
        with pytest.raises(FrameError) as error:
            BenchCodec(database=DB).decode(m)
        errors.append(str(error.value))
    b.publish()
    assert b.receive(corrupt) is False and b.receive(corrupt_power) is False
    assert b.stats.frame_errors == 2 and b.stats.power_commands == 0
    b.advance()
    for _ in range(POWER_TIMEOUT_PERIODS):
        period(b)
    lines = log.getvalue().splitlines()
    assert len(lines) == 4
    for line, error in zip(lines, errors):
        assert "dropped a frame" in line and error in line
    assert "valve driver watchdog" in lines[2] and f"{DRIVER_TIMEOUT_PERIODS} periods" in lines[2]
    assert "power unit watchdog" in lines[3] and f"{POWER_TIMEOUT_PERIODS} periods" in lines[3]
    assert capsys.readouterr().out == ""


# --- frames that fail a check, lost frames, frames not for the bench ----------------------------------

def test_a_frame_that_fails_a_check_answers_nothing_and_changes_nothing():
    b = bench_io()
    period(b, command(0.3, b.k))
    b.publish()
    assert b.receive(_frame(b, "corrupt", 0, b"")) is False
    assert b.answered is False and b.stats.frame_errors == 1
    b.advance()
    assert b.applied == (q(0.3), True) and b.stats.commands == 1 and accounted(b)


def test_a_replayed_valve_command_fails_the_alive_counter_check_whatever_its_counter():
    """The same frame twice (a repeated alive counter) is a frame error, not a second answer;
    over 240 periods the counter (0..14) and the sample index meet in every combination."""
    b = bench_io()
    sender = BenchCodec(database=DB)
    log = b.log
    for i in range(240):
        m = sender.encode(ValveCommand(u_v=(i % 7 - 3) / 4, enable=i % 5 != 4, sample_index=b.k % 65536))
        assert period(b, m, m) == [True, False]
    assert b.stats.frame_errors == 240 and b.stats.stale_commands == 0 and b.stats.commands == 240
    oracle = BenchCodec(database=DB)
    oracle.decode(m)
    with pytest.raises(FrameError) as error:
        oracle.decode(m)
    assert str(error.value) in log.getvalue() and accounted(b)


def test_a_command_frame_flagged_as_error_or_remote_is_ignored():
    b = bench_io()
    period(b, command(0.3, b.k))
    good = command(0.8, b.k)
    b.publish()
    for flag in ("is_error_frame", "is_remote_frame"):
        msg = can.Message(arbitration_id=good.arbitration_id, data=good.data, is_extended_id=False, **{flag: True})
        assert b.receive(msg) is False
    assert b.receive(good) is True  # the frame itself still answers
    b.advance()
    assert b.stats.ignored == 2 and b.stats.frame_errors == 0 and b.applied == (q(0.8), True)


def _loss(frame: str) -> FaultSchedule:
    return FaultSchedule.from_cli([f"frame_loss@0.0:frame={frame}"])


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_a_valve_command_lost_on_the_way_is_counted_and_leaves_the_valve(realtime):
    b = bench_io(realtime=realtime, faults=_loss("ValveCommand"))
    b.publish()
    assert b.receive(command(0.6, b.k)) is False
    assert (b.stats.lost, b.stats.commands, b.answered) == (1, 0, False)
    assert b.unanswerable is (not realtime)  # lockstep: nothing will answer this sample now
    b.advance()
    assert b.applied == (0.0, False) and accounted(b)


def test_a_lost_hydraulic_command_does_not_make_the_sample_unanswerable():
    b = bench_io(power="off", faults=_loss("HydraulicCommand"))
    b.publish()
    assert b.receive(power("low", 0)) is False
    assert b.stats.lost == 1 and b.stats.power_commands == 0 and b.unanswerable is False
    assert b.receive(command(0.2, 0)) is True


def test_a_valve_command_lost_after_the_answer_leaves_the_sample_answered():
    b = bench_io()
    b.publish()
    assert b.receive(command(0.2, 0)) is True
    b.faults = FaultInjector(_loss("ValveCommand"), dt=DT, seed=1)  # the loss starts now
    assert b.receive(command(0.7, 0)) is False
    assert b.stats.lost == 1 and b.answered is True and b.unanswerable is False
    b.advance()
    assert b.applied == (q(0.2), True)


# --- the transducer hub -----------------------------------------------------------------------------

class _Reading:
    """The plant with some readings replaced (beyond a transducer's range, say)."""

    def __init__(self, plant: PlantSimulator, **readings: float):
        self._plant, self._readings = plant, readings

    def sample(self):
        return dataclasses.replace(self._plant.sample(), **self._readings)

    def __getattr__(self, name):
        return getattr(self._plant, name)


def _published(msgs) -> dict[str, float]:
    codec = BenchCodec(database=DB)
    out = {}
    for m in msgs:
        frame = codec.decode(m, check_counter=False)
        out.update({f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)})
    return out


@pytest.mark.parametrize("with_injector", [False, True], ids=["no faults", "fault injector"])
def test_the_hub_clips_a_reading_beyond_its_transducers_range_at_the_rail(with_injector):
    lo, hi = CONTROLLER.sensor_range("f_cell")
    p_lo, _ = CONTROLLER.sensor_range("p_a")
    plant = _Reading(_plant(), f_cell=10 * hi, p_a=p_lo - 1e7)
    injector = FaultInjector(FaultSchedule(()), dt=DT, seed=1) if with_injector else None
    b = BenchIO(plant, codec=BenchCodec(database=DB), faults=injector, log=io.StringIO())
    got = _published(b.publish())
    expected = CONTROLLER.quantise_sensors(transducer_sample(0, plant.sample()), saturate=True)
    assert got["f_cell"] == expected.f_cell == CONTROLLER.quantise_sensors(
        dataclasses.replace(expected, f_cell=hi)).f_cell
    assert got["p_a"] == expected.p_a and got["p_b"] == expected.p_b and got["sample_index"] == 0
    assert b.unanswerable is False


def test_the_hub_publishes_the_readings_with_the_sensor_faults_of_sample_k():
    at = 3
    b = bench_io(faults=FaultSchedule.from_cli([f"sensor_offset@{at * DT}:sensor=f_cell,offset_kn=5"]))
    for k in range(at + 2):
        s = b.plant.sample()
        got = _published(b.publish())
        offset = 5e3 if k >= at else 0.0
        expected = CONTROLLER.quantise_sensors(transducer_sample(k, dataclasses.replace(s, f_cell=s.f_cell + offset)),
                                               saturate=True)
        assert got["f_cell"] == expected.f_cell and got["sample_index"] == k
        b.advance()


# --- a rig profile's frames in the accounting ------------------------------------------------------

FOREIGN_RIG = Path(__file__).resolve().parent.parent / "profiles" / "foreign_rig.toml"


def _rig_bench(*, realtime: bool = False, power_level: str = "off"):
    profile = load_profile(FOREIGN_RIG)
    return ProfileBenchIO(_plant(power_level), profile, realtime=realtime, log=io.StringIO()), RigCodec(profile)


def test_a_rig_profiles_sync_and_enable_frames_are_counted_once():
    b, rig = _rig_bench()
    b.publish()
    enable, valve = rig.encode_command(0.25, True)
    frames = [rig.sync(), rig.sync(), enable, power("low", 0), valve, enable]
    answered = [b.receive(m) for m in frames]
    assert answered == [False, False, False, False, True, False]
    s = b.stats
    assert (s.sync_frames, s.enable_frames, s.power_commands, s.enabled_commands) == (2, 2, 1, 1)
    assert s.frames_in == len(frames) == b.frames_accounted()


def test_a_rig_profiles_bench_reports_a_hydraulic_command_that_fails_a_check():
    b, rig = _rig_bench()
    good = power("low", 0)
    corrupt = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                          data=bytes([good.data[0] ^ 0x10]) + bytes(good.data[1:]))
    with pytest.raises(FrameError) as error:
        BenchCodec(database=DB).decode(corrupt)
    b.publish()
    assert b.receive(corrupt) is False
    assert b.stats.frame_errors == 1 and b.stats.power_commands == 0 and str(error.value) in b.log.getvalue()


# --- the node loops on a fake clock ------------------------------------------------------------------

RT_DT = 2.0 ** -10  # a period whose multiples are exact in binary: deadlines compare exactly
POLL_S = 2.0 ** -16  # what one poll of the bus (recv(timeout=0)) costs on the fake clock
T0 = 64.0


class FakeClock:
    """time.monotonic() and sleep_until of plant_sim.bus_node: time moves only when the bus waits
    or the node sleeps."""

    def __init__(self, t: float = T0):
        self.t = t
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.sleeps.append(deadline)
        self.t = max(self.t, deadline)


@pytest.fixture
def clock(monkeypatch, signal_handlers):  # noqa: F811 - the nodes install SIGTERM/SIGINT handlers
    from plant_sim import bus_node

    fake = FakeClock()
    monkeypatch.setattr(bus_node, "time", fake)
    monkeypatch.setattr(bus_node, "sleep_until", fake.sleep_until)
    return fake


class TimedBus:
    """A bus on the fake clock. ``answer(msg)`` gives, for each frame the bench sends, what comes
    back: (delay, frame), a frame or a function deciding at delivery (None: nothing). recv waits
    up to its timeout for the next frame due (the clock moves to it, or by the timeout); a poll
    (timeout 0) costs POLL_S, but never past the next period boundary of ``grid`` (start, dt)."""

    def __init__(self, clock: FakeClock, answer=None, *, grid: tuple[float, float] | None = None,
                 max_calls: int = 100_000):
        self.clock, self.answer, self.grid, self.max_calls = clock, answer, grid, max_calls
        self.due: list = []
        self.sent: list[tuple[float, can.Message]] = []
        self.timeouts: list[float | None] = []
        self.stalls: list[tuple[float, float]] = []  # (from t, to t): the process is not scheduled
        self._n = 0

    def deliver(self, t: float, item) -> None:
        heapq.heappush(self.due, (t, self._n, item))
        self._n += 1

    def send(self, msg: can.Message) -> None:
        self.sent.append((self.clock.t, msg))
        for delay, item in (self.answer(msg) if self.answer else ()):
            self.deliver(self.clock.t + delay, item)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(timeout)
        if len(self.timeouts) > self.max_calls:
            raise RuntimeError("the loop does not end")
        c = self.clock
        for stall in self.stalls:
            if c.t >= stall[0]:
                self.stalls.remove(stall)
                c.t = max(c.t, stall[1])
                return None
        if timeout is None and not self.due:
            raise RuntimeError("recv(timeout=None) on a silent bus blocks for ever")
        horizon = c.t + (math.inf if timeout is None else timeout)
        while self.due and self.due[0][0] <= horizon:
            t, _, item = heapq.heappop(self.due)
            c.t = max(c.t, t)
            msg = item() if callable(item) else item
            if msg is not None:
                return msg
        if timeout is None:
            raise RuntimeError("recv(timeout=None) on a silent bus blocks for ever")
        if timeout > 0.0:
            c.t = horizon if horizon > c.t else math.nextafter(c.t, math.inf)  # a wait takes some time
        elif self.grid is not None:
            start, dt = self.grid
            boundary = start + math.ceil((c.t - start) / dt) * dt
            c.t = min(c.t + POLL_S, boundary) if boundary > c.t else c.t
        else:
            c.t += POLL_S
        return None

    def publications(self) -> list[float]:
        """The times at which the bench sent a sample's frames (one group per time)."""
        return sorted({t for t, _ in self.sent})


FORCE_ID = CONTROLLER.frame_id(SensorForce)
SENSOR_IDS = {CONTROLLER.frame_id(t) for t in (SensorHydraulic, SensorMotion, SensorForce)}


def controller(latency_of, u_of=lambda k: (k % 5) / 10):
    """The controller on the bench DBC: answers each sample whose three frames it got (the first
    time only) with ValveCommand(u_of(k), k) after latency_of(k) seconds (None: never)."""
    sender, reader = BenchCodec(database=DB), BenchCodec(database=DB)
    seen: dict[int, set[int]] = {}

    def answer(msg):
        if msg.arbitration_id not in SENSOR_IDS:
            return []
        frame = reader.decode(msg, check_counter=False)
        k = getattr(frame, "sample_index", None)
        k = frame.sample_index_low if k is None else k  # the runs here are shorter than 256 samples
        got = seen.setdefault(k, set())
        first = len(got) < 3
        got.add(msg.arbitration_id)
        if not (first and len(got) == 3) or latency_of(k) is None:
            return []
        return [(latency_of(k), sender.encode(ValveCommand(u_v=u_of(k), enable=True, sample_index=k)))]
    return answer


def test_the_lockstep_node_by_default_resends_every_second_and_gives_up_after_a_minute(clock):
    b = bench_io()
    bus = TimedBus(clock)
    node = LockstepPlantNode(bus, b, samples=10, log=io.StringIO())
    with pytest.raises(TimeoutError, match="no command answered sample 0 for 60 s"):
        node.run()
    assert clock.t == T0 + 61.0 and set(bus.timeouts) == {1.0}
    assert b.stats.resends == 60 and bus.publications() == [T0 + n for n in range(61)]
    assert len(bus.sent) == 3 * 61 and b.k == 0


def test_the_lockstep_node_waits_for_each_answer_resends_and_skips_unanswerable_samples(clock):
    """Sample 3's answer comes 0.75 s after its frames: re-published once at 0.5 s; samples 5
    and 7 lost a frame on the bus: not waited for."""
    n, resend = 10, 0.5
    lost = [5, 7]
    faults = FaultSchedule.from_cli([f"frame_loss@{k * DT}:frame=SensorMotion,until_s={(k + 1) * DT}" for k in lost])
    b = bench_io(faults=faults)
    bus = TimedBus(clock, controller(lambda k: 0.75 if k == 3 else 0.125))
    stats = LockstepPlantNode(bus, b, samples=n, resend_s=resend, give_up_s=5.0, log=io.StringIO()).run()
    assert (stats.samples, stats.commands, stats.unanswerable, stats.resends) == (n, n - 2, 2, 1)
    answered = [k for k in range(n) if k not in lost]
    assert stats.latencies_s == [0.25 if k == 3 else 0.125 for k in answered]  # from the last sending
    assert set(bus.timeouts) == {resend}
    assert stats.wall_s == clock.t - T0 == 0.125 * (n - 3) + 0.75
    assert stats.loop_rate_hz == n / stats.wall_s and accounted(b)


def test_a_lockstep_node_whose_clock_did_not_move_reports_no_loop_rate(clock):
    b = bench_io()
    stats = LockstepPlantNode(TimedBus(clock, controller(lambda k: 0.0)), b, samples=3, log=io.StringIO()).run()
    assert (stats.samples, stats.commands, stats.wall_s, stats.loop_rate_hz) == (3, 3, 0.0, 0.0)


def test_a_stop_request_ends_the_lockstep_run_without_waiting_for_the_sample_in_flight(clock):
    b = bench_io()
    node = LockstepPlantNode(None, b, samples=None, log=io.StringIO())
    answer = controller(lambda k: 0.125)

    def answer_and_stop(msg):
        if b.k == 4:
            node.request_stop()  # what SIGTERM / SIGINT call, here as sample 4 goes out
        return answer(msg)

    node.bus = TimedBus(clock, answer_and_stop)
    stats = node.run()
    assert stats.samples == 4 and stats.commands == 4


# --- the real-time node ------------------------------------------------------------------------------

def _rt_bench(**kw) -> BenchIO:
    return BenchIO(_plant(dt=RT_DT), codec=BenchCodec(database=DB), realtime=True, log=io.StringIO(), **kw)


def test_the_realtime_node_keeps_absolute_deadlines_and_counts_late_answers_and_misses(clock):
    """Sample 3 is answered a period late (applied late), sample 6 never (a miss); the others
    a quarter period after their frames went out."""
    n, q_dt = 10, RT_DT / 4
    b = _rt_bench()
    latency = {3: RT_DT + q_dt, 6: None}
    bus = TimedBus(clock, controller(lambda k: latency.get(k, q_dt)), grid=(T0, RT_DT))
    stats = RealtimePlantNode(bus, b, samples=n, hot_margin_s=RT_DT / 8, log=io.StringIO()).run()
    assert clock.sleeps == [T0 + (k + 1) * RT_DT for k in range(n - 1)]
    assert bus.publications() == [T0 + k * RT_DT for k in range(n)]
    assert (stats.samples, stats.commands, stats.late_commands, stats.deadline_misses, stats.overruns) == (n, 8, 1, 2, 0)
    assert stats.latencies_s == [q_dt] * 8
    assert stats.wall_s == n * RT_DT and stats.loop_rate_hz == n / (n * RT_DT)
    assert accounted(b)


def test_the_realtime_node_sleeps_in_the_bus_until_the_hot_margin_then_polls(clock):
    margin = RT_DT / 8  # 8 polls of POLL_S
    bus = TimedBus(clock, grid=(T0, RT_DT))
    RealtimePlantNode(bus, _rt_bench(), samples=2, hot_margin_s=margin, log=io.StringIO()).run()
    one_period = [RT_DT - margin] + [0.0] * 9  # the last poll at the deadline itself
    assert bus.timeouts == one_period * 2


@pytest.mark.parametrize("margin", [0.0, -1.0])
def test_without_a_hot_margin_the_realtime_node_waits_in_the_bus_up_to_the_deadline(clock, margin):
    bus = TimedBus(clock, grid=(T0, RT_DT), max_calls=100)
    stats = RealtimePlantNode(bus, _rt_bench(), samples=3, hot_margin_s=margin, log=io.StringIO()).run()
    assert bus.timeouts == [RT_DT, 0.0] * 3 and stats.samples == 3


def test_the_default_hot_margin_is_150_us(clock):
    bus = TimedBus(clock, grid=(T0, RT_DT))
    RealtimePlantNode(bus, _rt_bench(), samples=1, log=io.StringIO()).run()
    assert bus.timeouts[0] == RT_DT - 150e-6  # then polls (a rounding's worth of a wait at most)
    assert bus.timeouts[-1] == 0.0 and all(t < 1e-12 for t in bus.timeouts[1:])


def test_a_period_the_plant_itself_starts_more_than_a_period_late_is_an_overrun(clock):
    """Stalls (the process not scheduled) in period 2 to exactly one period past its deadline
    (not an overrun) and in periods 5 and 9 to a bit more (overruns)."""
    b = _rt_bench()
    bus = TimedBus(clock, controller(lambda k: 0.0), grid=(T0, RT_DT))
    due = [T0 + (k + 1) * RT_DT for k in range(12)]
    bus.stalls = [(due[2] - RT_DT / 2, due[2] + RT_DT), (due[5] - RT_DT / 2, due[5] + RT_DT + POLL_S),
                  (due[9] - RT_DT / 2, due[9] + RT_DT + POLL_S)]
    stats = RealtimePlantNode(bus, b, samples=12, hot_margin_s=RT_DT / 8, log=io.StringIO()).run()
    assert stats.overruns == 2 and stats.samples == 12


def test_a_stop_request_ends_the_realtime_run_without_closing_the_sample_in_flight(clock):
    b = _rt_bench()
    node = RealtimePlantNode(None, b, samples=None, hot_margin_s=RT_DT / 8, log=io.StringIO())
    answer = controller(lambda k: 0.0)

    def answer_and_stop(msg):
        if b.k == 3:
            node.request_stop()
        return answer(msg)

    node.bus = TimedBus(clock, answer_and_stop, grid=(T0, RT_DT))
    stats = node.run()
    assert stats.samples == 3 and stats.commands == 3


# --- a rig profile's SYNC paces the bench -------------------------------------------------------------

def rig_controller(clock: FakeClock, rig: RigCodec, *, latency: float, sync_after: float | None,
                   early: frozenset[int] = frozenset()):
    """The controller of a SYNC rig: for each sample the bench publishes, the servo amplifier's
    frames ``latency`` after them if all the transducer frames came (decided at delivery), and
    the next SYNC ``sync_after`` after them (None: the SYNCs are scheduled by the test); for the
    samples in ``early`` another SYNC already at latency / 2 (before the answer)."""
    groups: dict[float, int] = {}
    n_inputs = len(rig.inputs)

    def answer(msg):
        t = clock.t
        groups[t] = groups.get(t, 0) + 1
        if groups[t] > 1:
            return []
        k = len(groups) - 1
        enable, valve = rig.encode_command((k % 4) / 8, True)
        complete = lambda: groups[t] == n_inputs  # noqa: E731
        items = [(latency, lambda: enable if complete() else None), (latency, lambda: valve if complete() else None)]
        if k in early:
            items.append((latency / 2, rig.sync()))
        if sync_after is not None:
            items.append((sync_after, rig.sync()))
        return items
    return answer


def _sync_rig(*, realtime: bool = False, dt: float = DT, faults: FaultSchedule | None = None):
    profile = load_profile(FOREIGN_RIG)
    injector = None if faults is None else profile_fault_injector(faults, profile, dt=dt, seed=1)
    b = ProfileBenchIO(_plant("off", dt=dt), profile, faults=injector, realtime=realtime, log=io.StringIO())
    assert b.on_sync
    return b, RigCodec(profile)


def test_in_lockstep_the_rigs_sync_closes_each_period_and_opens_the_next(clock):
    """Samples 2 and 4 get a SYNC before their answer (ignored: one sample in flight); sample 5
    lost its load cell frame (the controller gives it up and SYNCs: not an early SYNC)."""
    n, latency, gap = 8, 0.125, 0.25
    b, rig = _sync_rig(faults=FaultSchedule.from_cli([f"frame_loss@{5 * DT}:frame=SensorForce,until_s={6 * DT}"]))
    bus = TimedBus(clock, rig_controller(clock, rig, latency=latency, sync_after=gap, early=frozenset({2, 4})))
    bus.deliver(T0 + 0.5, rig.sync())  # the controller's first SYNC
    stats = LockstepPlantNode(bus, b, samples=n, resend_s=0.1, give_up_s=5.0, log=io.StringIO()).run()
    assert bus.publications() == [T0 + 0.5 + k * gap for k in range(n)]
    assert (stats.samples, stats.commands, stats.early_syncs, stats.sync_frames) == (n, n - 1, 2, n + 1 + 2)
    assert stats.latencies_s == [latency] * (n - 1) and stats.resends == 0
    assert set(bus.timeouts) == {0.1}
    assert stats.wall_s == 0.5 + n * gap and accounted(b)


def test_in_lockstep_a_rig_that_stops_sending_sync_is_given_up(clock):
    b, rig = _sync_rig()
    bus = TimedBus(clock, rig_controller(clock, rig, latency=0.0, sync_after=None))  # answers at once
    bus.deliver(T0 + 0.5, rig.sync())
    node = LockstepPlantNode(bus, b, samples=10, resend_s=1.0, give_up_s=5.0, log=io.StringIO())
    with pytest.raises(TimeoutError, match="no SYNC for 5 s after sample 0"):
        node.run()
    assert clock.t == T0 + 0.5 + 6.0 and b.stats.commands == 1 and bus.publications() == [T0 + 0.5]


@pytest.mark.parametrize("sync", [False, True], ids=["bench DBC", "SYNC rig"])
def test_a_lockstep_run_of_0_samples_publishes_sample_0_once_and_closes_no_period(clock, sync):
    if sync:
        b, rig = _sync_rig()
        bus = TimedBus(clock, rig_controller(clock, rig, latency=0.125, sync_after=0.25))
        bus.deliver(T0 + 0.5, rig.sync())
    else:
        b = bench_io()
        bus = TimedBus(clock, controller(lambda k: 0.125))
    stats = LockstepPlantNode(bus, b, samples=0, resend_s=1.0, give_up_s=5.0, log=io.StringIO()).run()
    assert stats.samples == 0 and len(bus.publications()) == 1 and stats.commands == 0


def test_a_stop_request_ends_a_sync_paced_lockstep_run(clock):
    b, rig = _sync_rig()
    node = LockstepPlantNode(None, b, samples=None, resend_s=0.1, give_up_s=5.0, log=io.StringIO())
    answer = rig_controller(clock, rig, latency=0.125, sync_after=0.25)

    def answer_and_stop(msg):
        if b.k == 3:
            node.request_stop()
        return answer(msg)

    node.bus = TimedBus(clock, answer_and_stop)
    node.bus.deliver(T0 + 0.5, rig.sync())
    stats = node.run()
    assert stats.samples == 3 and len(node.bus.publications()) == 4


def test_in_real_time_the_rigs_transducers_answer_each_sync_and_the_clock_closes_the_periods(clock):
    n, sync_at, latency = 6, RT_DT / 16, RT_DT / 4
    b, rig = _sync_rig(realtime=True, dt=RT_DT)
    bus = TimedBus(clock, rig_controller(clock, rig, latency=latency, sync_after=None), grid=(T0, RT_DT))
    for k in range(n):
        bus.deliver(T0 + k * RT_DT + sync_at, rig.sync())
    stats = RealtimePlantNode(bus, b, samples=n, hot_margin_s=RT_DT / 8, log=io.StringIO()).run()
    assert bus.publications() == [T0 + k * RT_DT + sync_at for k in range(n)]
    assert clock.sleeps == []  # nothing published on the bench's own clock
    assert (stats.samples, stats.commands, stats.deadline_misses, stats.sync_frames) == (n, n, 0, n)
    assert stats.latencies_s == [latency] * n and stats.wall_s == n * RT_DT and accounted(b)


# --- the stats file ------------------------------------------------------------------------------------

def test_write_stats_gives_every_figure_with_the_latencies_in_ms(tmp_path, capsys):
    stats = PlantNodeStats(mode="realtime", samples=3, commands=2, deadline_misses=1, power_level="low",
                           wall_s=0.5, latencies_s=[0.00123456789, 0.002, 1.23456e-4])
    expected = {f.name: getattr(stats, f.name) for f in dataclasses.fields(stats) if f.name != "latencies_s"}
    expected["latencies_ms"] = [1.2346, 2.0, 0.1235]
    write_stats(stats, None)
    assert json.loads(capsys.readouterr().out) == expected
    path = tmp_path / "stats.json"
    write_stats(stats, str(path))
    assert json.loads(path.read_text()) == expected and capsys.readouterr().out == ""
    assert stats.latencies_s == [0.00123456789, 0.002, 1.23456e-4]


# --- the fault inbox ------------------------------------------------------------------------------------

def test_the_inbox_adds_its_faults_with_their_parameters_to_the_schedule(tmp_path, signal_handlers):  # noqa: F811
    at = 100
    first = FaultSchedule.from_cli([f"sensor_drift@{300 * DT}:sensor=p_a,rate_bar_per_s=1"])
    b, wire, stats, log = _run_with_inbox(tmp_path, "specimen_break\nsensor_offset:sensor=f_cell,offset_kn=5\n",
                                          at, n=200, faults=first)
    kinds = [(f.kind, f.at_s) for f in b.faults.schedule.faults]
    assert kinds == [("sensor_drift", 300 * DT), ("specimen_break", at * DT), ("sensor_offset", at * DT)]
    assert b.faults.schedule.faults[2].params == FaultSchedule.from_cli(
        ["sensor_offset@0:sensor=f_cell,offset_kn=5"]).faults[0].params
    assert b.faults.seed == 1  # the run's seed is kept
    assert f"injected at {at * DT:.3f} s: specimen_break, sensor_offset:sensor=f_cell,offset_kn=5" in log


def test_faults_from_the_inbox_of_a_run_without_faults_get_seed_0(tmp_path, signal_handlers):  # noqa: F811
    b, wire, stats, log = _run_with_inbox(tmp_path, "specimen_break\n", 100, n=150)
    assert b.faults.seed == 0 and [f.kind for f in b.faults.schedule.faults] == ["specimen_break"]


def test_the_inbox_is_read_as_utf_8_whatever_the_locale(tmp_path, signal_handlers, monkeypatch):  # noqa: F811
    """A Latin-1 locale (open() without an encoding, emulated) must not garble the report of a
    line with a non-ASCII character."""
    import builtins

    from plant_sim import bus_node

    def latin_1_locale_open(file, mode="r", *args, encoding=None, **kw):
        return builtins.open(file, mode, *args, encoding=encoding or "latin-1", **kw)

    monkeypatch.setattr(bus_node, "open", latin_1_locale_open, raising=False)
    b, wire, stats, log = _run_with_inbox(tmp_path, "spécimen_break\n", 100, n=150)
    assert b.faults is None and "spécimen_break" in log


def test_sigusr1_injects_the_inboxs_fault_in_a_realtime_run_and_reports_it_on_the_nodes_log(
        clock, tmp_path, capsys):
    import signal as signals

    at, n = 5, 10
    inbox = tmp_path / "inbox.txt"
    inbox.write_text("specimen_break\n")
    b = _rt_bench()
    _signal_after_period(b, at)
    log = io.StringIO()
    saved = signals.signal(signals.SIGUSR1, signals.SIG_IGN)  # only the node's own handler may act on it
    try:
        bus = TimedBus(clock, controller(lambda k: 0.0), grid=(T0, RT_DT))
        stats = RealtimePlantNode(bus, b, samples=n, hot_margin_s=RT_DT / 8, log=log, fault_inbox=str(inbox)).run()
    finally:
        signals.signal(signals.SIGUSR1, saved)
    assert stats.samples == n
    assert [f.kind for f in b.faults.active(at)] == ["specimen_break"] and not b.faults.active(at - 1)
    assert f"injected at {at * RT_DT:.3f} s: specimen_break" in log.getvalue()
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
