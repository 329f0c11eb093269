"""The bench's I/O (plant_sim.bus_node.BenchIO) with a scripted bus: frames encoded here, the
transducer hub, valve driver and power unit observed through what they apply to the plant."""

from __future__ import annotations

import dataclasses
import io
from collections import deque

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import BenchCodec, BenchCommand, ValveCommand
from dbc.database import load_database
from dbc.frames import HydraulicCommand
from dbc.vocabulary import FaultCode
from firmware_py.frame_io import FirmwareFrames
from benchio.bench_file import load_bench
from plant_sim.bus_node import (
    DRIVER_TIMEOUT_PERIODS,
    POWER_TIMEOUT_PERIODS,
    BenchIO,
    LockstepPlantNode,
    transducer_sample,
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


def _run_with_inbox(tmp_path, text: str, at: int, n: int = 400):
    """The lockstep node against the firmware's handler; SIGUSR1 (this process) at sample ``at``."""
    import os
    import signal as signals

    inbox = tmp_path / "inbox.txt"
    inbox.write_text(text)
    b = bench_io()
    advance = b.advance

    def signalling_advance():
        advance()
        if b.k == at:
            os.kill(os.getpid(), signals.SIGUSR1)

    b.advance = signalling_advance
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
