"""The safety supervisor through its public interface: SensorSamples and BenchCommands in, Commands out.

The samples are built here from the physics: chamber pressures at the null pressures of the
plant's steady flow (plant_sim.model.null_pressures, p_S = 250 bar) for a chosen load force, and
a load cell that agrees with them through eq 4.18 (F_cell = A_A p_A - A_B p_B + F_fric(v_p) + M a,
the datasheet friction of eq 4.14). Every threshold is taken from the controller's [safety]
section, never from the detector classes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dbc import BenchCodec, BenchCommand, BenchReference
from dbc.vocabulary import (FIRST_DETECTOR, BenchState, FaultCode, PowerLevel, ProgramState, RefusalReason, Request,
                            TripAction)
from firmware_py.bench_states import Event
from firmware_py.controller_config import load_controller_config
from firmware_py.detectors import FrozenSensor, Inputs, soft_limit
from firmware_py.force_loop import ForceController, SensorSample
from firmware_py.supervisor import Supervisor
from benchio.bench_file import load_bench
from plant_sim.model import null_pressures

BAR = 1e5
CONFIG = load_controller_config()
BENCH = load_bench()
RAILS = BenchCodec().sensor_rails()
DT = CONFIG.dt
SC = CONFIG.safety
S = BenchState
# Spool following only reports here: these synthetic samples have no spool that follows the commands.
QUIET = CONFIG.with_changes(safety=replace(SC, spool_following=replace(SC.spool_following, action=TripAction.NONE)))
# The readings law comp1 with spool switching and pressure feedback needs to close the loop (SAFETY.md).
NEEDED_COMP1 = ("p_a", "p_b", "p_s", "p_t", "x_p", "v_p", "x_v")
SENSOR_BIT = {"p_a": 0, "p_b": 1, "p_s": 2, "p_t": 3, "x_p": 4, "v_p": 5, "x_v": 6, "f_cell": 7}  # the DBC's


def sensor_mask(*names: str) -> int:
    """SupervisorStatus.InvalidSensors (and Inputs.invalid): bit SENSOR_BIT[name] per reading."""
    return sum(1 << SENSOR_BIT[n] for n in names)


def bit(code: FaultCode) -> int:
    """SupervisorStatus.ActiveDetectors: bit i is FaultCode 32 + i (the DBC's comment)."""
    return 1 << (code - FIRST_DETECTOR)


def friction(v: float) -> float:
    """Eq 4.14 with the controller file's datasheet values [N]."""
    c = CONFIG
    stribeck = c.f_c + (c.f_s - c.f_c) * math.exp(-abs(v) / c.c_s)
    return math.tanh(v / c.gamma) * stribeck + c.b_v * v


def reading(force: float = 0.0, *, p_a: float | None = None, p_b: float | None = None, p_s: float = 250 * BAR,
            p_t: float = 1 * BAR, x_p: float = 0.0, v_p: float = 0.0, x_v: float = 0.0,
            f_cell: float | None = None, residual: float = 0.0) -> SensorSample:
    """A sample whose chambers carry the load force ``force`` [N] at null flow (unless p_a, p_b are
    given) and whose load cell agrees with them (eq 4.18 at constant velocity) but for ``residual``."""
    if p_a is None:
        p_a, p_b = null_pressures(BENCH, p_l=force / CONFIG.area_a, p_s=p_s)
        if p_a < 2 * BAR:  # a large pull: chamber A near tank, B carries it
            p_a = 2 * BAR
            p_b = (CONFIG.area_a * p_a - force) / CONFIG.area_b
    if f_cell is None:
        f_cell = CONFIG.area_a * p_a - CONFIG.area_b * p_b + friction(v_p) + residual
    return SensorSample(p_a=p_a, p_b=p_b, p_s=p_s, p_t=p_t, x_p=x_p, v_p=v_p, x_v=x_v, f_cell=f_cell)


def at_rail(name: str, side: int = 1, **changes) -> SensorSample:
    """A rest sample with ``name`` at its transducer's upper (side 1) or lower (side 0) rail."""
    return replace(reading(**changes), **{name: RAILS[name][side]})


class Rig:
    """One supervisor, the bench PC's request as a level, a sample clock k dt."""

    def __init__(self, config=QUIET, **request):
        self.sup = Supervisor(config, RAILS)
        self.k = 0
        self.x = 0.0  # piston position integrated from the velocities of moving() [m]
        self.v = None
        self.cmd = dict(enable=False, law="pi", hydraulic_request="off")
        self.commands = []
        self.request()  # the bench PC's start: Enable low (the loop arms on a rise this firmware sees)
        if request:
            self.request(**request)

    @property
    def now(self) -> float:
        return self.k * DT

    def request(self, **changes) -> None:
        self.cmd.update(changes)
        self.sup.on_bench_command(BenchCommand(**self.cmd), self.now)

    def reset(self) -> None:
        """A rising and falling ResetFault, as the bench PC sends it."""
        self.request(reset_fault=True)
        self.request(reset_fault=False)

    def step(self, sample: SensorSample | Callable, n: int = 1):
        for _ in range(n):
            s = sample(self) if callable(sample) else sample
            command = self.sup.on_sample(s, self.now)
            self.commands.append(command)
            self.k += 1
        return command

    def moving(self, v: float, **changes) -> SensorSample:
        """The next sample of a piston at velocity v, x_p the trapezoidal integral of v_p."""
        if self.v is not None:
            self.x += 0.5 * (self.v + v) * DT
        self.v = v
        return reading(x_p=self.x, v_p=v, **changes)

    @property
    def state(self) -> BenchState:
        return self.sup.state


def closed(config=QUIET, first: SensorSample | Callable | None = None, *, state: BenchState = S.HOLD,
           **request) -> Rig:
    """A rig whose loop closed at the first sample: HOLD, or ACTIVE (the reference: hold 0 N); power
    high, law PI unless told."""
    rig = Rig(config, **{"enable": True, "hold": state == S.HOLD, "hydraulic_request": "high", **request})
    rig.step(reading() if first is None else first)
    assert rig.state == state
    return rig


def active(config=QUIET, first: SensorSample | Callable | None = None, **request) -> Rig:
    return closed(config, first, state=S.ACTIVE, **request)


def assert_interlocked(rig: Rig, code: FaultCode) -> None:
    """Interlock: FAULT_DISABLED, u_v = 0 with the driver off in the same sample, power off, first-out."""
    c = rig.commands[-1]
    assert (rig.state, c.u_v, c.enable, rig.sup.power) == (S.FAULT_DISABLED, 0.0, False, PowerLevel.OFF)
    assert (rig.sup.first_out, rig.sup.trip_action) == (code, TripAction.INTERLOCK)


# --- INIT and the first sample --------------------------------------------------------------------

@pytest.mark.parametrize("bad", [at_rail("p_a"), at_rail("x_p", 0), replace(reading(), v_p=math.nan)],
                         ids=["p_a at its upper rail", "x_p at its lower rail", "v_p NaN"])
def test_init_until_the_first_valid_sample(bad):
    rig = Rig()
    c = rig.step(bad, 3)
    assert (rig.state, c.u_v, c.enable) == (S.INIT, 0.0, False)
    rig.step(reading())
    assert rig.state == S.DISABLED


def test_a_request_in_init_is_pending_then_init_disabled_hold_active_in_the_first_valid_sample():
    rig = Rig(enable=True, hydraulic_request="high", law="comp1")
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.NOT_READY)
    rig.step(at_rail("p_b"))
    assert (rig.state, rig.sup.refused) == (S.INIT, (Request.ENABLE, RefusalReason.NOT_READY))
    t = rig.now
    c = rig.step(reading())
    steps = [(event, target) for when, _, event, target in rig.sup.machine.history if when == t]
    assert steps == [(Event.SENSORS_VALID, S.DISABLED), (Event.ENABLE, S.HOLD), (Event.ACTIVATE, S.ACTIVE)]
    assert (rig.sup.refused, rig.sup.power, c.enable) == ((Request.NONE, RefusalReason.NONE), PowerLevel.HIGH, True)


@pytest.mark.parametrize("law", ["pi", "comp1", "comp2", "ff"])
def test_the_first_command_is_that_of_a_reference_starting_at_the_measured_force(law):
    """The program asks for 0 N then a 30 kN step; the bench carries 12 kN: the first setpoint is
    12 kN and the command that of a fresh law at zero error (bumpless)."""
    measured = 12e3
    s = reading(measured)
    rig = Rig(CONFIG, enable=True, hydraulic_request="high", law=law, reference_mode="step")
    rig.sup.on_bench_reference(BenchReference(amplitude=30e3, frequency=1.0, offset=0.0))
    c = rig.step(s)
    fresh = ForceController(CONFIG.with_law(law)).step(s, measured, 0.0)
    assert rig.state == S.ACTIVE and c.enable
    assert c.f_ref == pytest.approx(measured, abs=1e-6)
    assert c.u_v == pytest.approx(fresh.u_v, abs=1e-12)
    assert abs(c.u_v) < 1e-9


# --- hydraulic power and the enable guards ----------------------------------------------------------

def test_power_is_off_by_default_and_enable_is_refused_without_it():
    rig = Rig(enable=True)
    c = rig.step(reading(), 5)
    assert rig.sup.power == PowerLevel.OFF
    assert (rig.state, c.u_v, c.enable) == (S.DISABLED, 0.0, False)
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.HYDRAULICS_OFF)


@pytest.mark.parametrize("name", NEEDED_COMP1)
def test_power_on_is_refused_while_a_needed_reading_is_at_its_rail(name):
    rig = Rig(law="comp1")
    rig.step(reading())
    rig.request(hydraulic_request="high")
    rig.step(at_rail(name), 3)
    assert rig.sup.power == PowerLevel.OFF
    assert rig.sup.refused == (Request.POWER_ON, RefusalReason.FEEDBACK_INVALID)
    assert rig.sup.invalid == 1 << SENSOR_BIT[name]


def test_power_on_is_granted_with_only_an_unneeded_reading_at_its_rail():
    rig = Rig(law="comp1")
    rig.step(reading())
    rig.request(hydraulic_request="low")
    rig.step(at_rail("f_cell"))
    assert rig.sup.power == PowerLevel.LOW


def test_power_on_is_refused_while_a_fault_is_latched():
    rig = Rig()
    rig.step(reading())
    rig.sup.fault(FaultCode.SENSOR_E2E, "CRC errors", rig.now)
    rig.request(hydraulic_request="high")
    rig.step(reading(), 3)
    assert (rig.state, rig.sup.power) == (S.FAULT_DISABLED, PowerLevel.OFF)
    assert rig.sup.refused == (Request.POWER_ON, RefusalReason.FAULT_LATCHED)


def _window(level: PowerLevel) -> tuple[float, float]:
    w = SC.supply_window
    if level == PowerLevel.HIGH:
        return w.high[0] * CONFIG.p_s, w.high[1] * CONFIG.p_s
    return w.low[0] * w.low_pressure, w.low[1] * w.low_pressure


@pytest.mark.parametrize("level, p_s", [(PowerLevel.HIGH, 0.99 * _window(PowerLevel.HIGH)[0]),
                                        (PowerLevel.HIGH, 1.01 * _window(PowerLevel.HIGH)[1]),
                                        (PowerLevel.LOW, 0.99 * _window(PowerLevel.LOW)[0]),
                                        (PowerLevel.LOW, CONFIG.p_s)])
def test_enable_is_refused_while_p_s_is_outside_the_window_of_the_level(level, p_s):
    rig = Rig(hydraulic_request=level.name.lower())
    rig.step(reading(p_s=p_s))
    rig.request(enable=True)
    c = rig.step(reading(p_s=p_s), 3)
    assert (rig.state, c.enable, rig.sup.power) == (S.DISABLED, False, level)
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.SUPPLY_NOT_AT_PRESSURE)


@pytest.mark.parametrize("level", [PowerLevel.HIGH, PowerLevel.LOW])
def test_enable_is_granted_inside_the_window_of_the_level(level):
    low, high = _window(level)
    rig = Rig(hydraulic_request=level.name.lower(), enable=True, hold=True)
    rig.step(reading(p_s=0.5 * (low + high)))
    assert rig.state == S.HOLD


def test_enable_is_refused_with_invalid_feedback():
    rig = Rig(hydraulic_request="high")
    rig.step(reading())
    rig.request(enable=True)
    c = rig.step(at_rail("p_a"), 3)
    assert (rig.state, c.enable) == (S.DISABLED, False)
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.FEEDBACK_INVALID)


def test_enable_with_the_untuned_load_cell_feedback_is_refused_and_pressure_feedback_is_granted():
    rig = Rig(hydraulic_request="high")
    rig.step(reading())
    rig.request(enable=True, feedback="cell")
    c = rig.step(reading(), 3)
    assert (rig.state, c.enable, c.u_v) == (S.DISABLED, False, 0.0)
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.CONFIG)
    rig.request(enable=False, feedback="pressure")
    rig.request(enable=True)
    rig.step(reading())
    assert rig.state == S.ACTIVE and rig.sup.refused == (Request.NONE, RefusalReason.NONE)


def test_a_refused_enable_is_not_retried_until_the_request_changes():
    rig = Rig(enable=True, hold=True)
    rig.step(reading(), 2)
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.HYDRAULICS_OFF)
    rig.request(hydraulic_request="high")  # the guard now holds, but Enable did not change
    rig.step(reading(), 50)
    assert (rig.state, rig.sup.power) == (S.DISABLED, PowerLevel.HIGH)
    rig.request(enable=False)
    rig.step(reading())
    rig.request(enable=True)
    c = rig.step(reading())
    assert (rig.state, c.enable) == (S.HOLD, True)


def test_after_a_reset_hold_and_active_need_enable_low_once():
    rig = active()
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.HOLD)
    rig.step(reading())
    assert rig.state == S.FAULT_HOLD
    rig.reset()
    c = rig.step(reading(), 50)
    assert (rig.state, c.enable, rig.sup.power) == (S.DISABLED, False, PowerLevel.HIGH)
    rig.request(enable=False)
    rig.step(reading())
    rig.request(enable=True)
    c = rig.step(reading())
    assert (rig.state, c.enable) == (S.ACTIVE, True)


def _interlocked_with_power_requested() -> Rig:
    rig = active()
    rig.sup.fault(FaultCode.SENSOR_E2E, "CRC errors", rig.now)
    rig.step(reading(), 3)  # valid samples: the cause has cleared
    assert (rig.state, rig.sup.power) == (S.FAULT_DISABLED, PowerLevel.OFF)
    return rig


def test_after_an_interlock_power_on_needs_the_request_to_go_off_once():
    rig = _interlocked_with_power_requested()
    rig.reset()
    rig.step(reading(), 50)
    assert (rig.state, rig.sup.power) == (S.DISABLED, PowerLevel.OFF)
    rig.request(hydraulic_request="off")
    rig.step(reading())
    rig.request(hydraulic_request="high")
    rig.step(reading())
    assert rig.sup.power == PowerLevel.HIGH


def test_after_an_interlock_the_blocked_power_request_is_reported_as_fault_latched():
    rig = _interlocked_with_power_requested()
    assert rig.sup.refused == (Request.POWER_ON, RefusalReason.FAULT_LATCHED)


# --- HOLD and DISABLE -----------------------------------------------------------------------------------

def test_active_to_hold_freezes_the_setpoint_of_the_moment_with_rate_zero():
    """A 10 kN ramp over 1 s with the feed-forward law: its Q_ff carries the reference's rate."""
    rig = Rig(enable=True, hydraulic_request="high", law="ff", reference_mode="ramp", ramp_time=1.0)
    rig.sup.on_bench_reference(BenchReference(amplitude=10e3, frequency=1.0, offset=0.0))
    last = rig.step(reading(), 300)
    assert rig.state == S.ACTIVE and last.f_ref > 1e3 and last.output.q_ff > 0.0
    rig.request(hold=True)
    held = [rig.step(reading()) for _ in range(50)]
    assert rig.state == S.HOLD
    assert {c.f_ref for c in held} == {last.f_ref}
    assert {c.output.q_ff for c in held[1:]} == {0.0}  # the first one still carries the lead's memory


@pytest.mark.parametrize("start", ["hold", "active"])
def test_disable_commands_zero_with_the_driver_off_at_once(start):
    rig = closed() if start == "hold" else active()
    rig.step(reading(5e3), 20)
    rig.request(enable=False)
    c = rig.step(reading(5e3))
    assert (rig.state, c.u_v, c.enable) == (S.DISABLED, 0.0, False)


# --- detectors: every one trips with its configured action ------------------------------------------

@dataclass(frozen=True)
class Trip:
    """A detector case: ``base`` samples close the loop (or leave it open), ``bad`` samples meet the
    condition; ``n`` of them trip it (n - 1 do not)."""

    name: str
    code: FaultCode
    action: TripAction
    n: int
    bad: Callable[[Rig], SensorSample]
    base: Callable[[Rig], SensorSample] = lambda rig: reading()
    loop: str = "hold"  # "hold": the loop closed at the first sample; "open": DISABLED, power high
    config: object = QUIET


def _limit(name: str, side: str) -> tuple[FaultCode, TripAction, int]:
    lim = getattr(SC, name)
    code = FaultCode[f"{name.upper()}_{side.upper()}"]
    return code, getattr(lim, f"{side}_action"), lim.persistence


def _pressures_for(p_a: float, p_b: float) -> SensorSample:
    return reading(p_a=p_a, p_b=p_b)


_X_NEAR = SC.position.upper - 0.2e-3  # 0.2 mm inside: a step across the limit smaller than the
_X_OVER = SC.position.upper + 0.2e-3  # motion consistency's 1 mm
_V0 = 0.99 * SC.velocity.upper
_V1 = 1.03 * SC.velocity.upper  # a 3 % step: M a stays well below the load cell's tolerance
_P_OVER = SC.p_a.upper + 5 * BAR
_P_UNDER = 0.6 * SC.p_a.lower
_SW = SC.supply_window
_WINDOW = _window(PowerLevel.HIGH)

TRIPS = [
    Trip("force upper", *_limit("force", "upper"), bad=lambda r: reading(1.05 * SC.force.upper),
         base=lambda r: reading(0.5 * SC.force.upper)),
    Trip("force lower", *_limit("force", "lower"), bad=lambda r: reading(1.05 * SC.force.lower),
         base=lambda r: reading(0.5 * SC.force.lower)),
    Trip("position upper", *_limit("position", "upper"), bad=lambda r: reading(x_p=_X_OVER),
         base=lambda r: reading(x_p=_X_NEAR)),
    Trip("position lower", *_limit("position", "lower"), bad=lambda r: reading(x_p=-_X_OVER),
         base=lambda r: reading(x_p=-_X_NEAR)),
    Trip("velocity upper", *_limit("velocity", "upper"), bad=lambda r: r.moving(_V1), base=lambda r: r.moving(_V0)),
    Trip("velocity lower", *_limit("velocity", "lower"), bad=lambda r: r.moving(-_V1), base=lambda r: r.moving(-_V0)),
    Trip("p_A upper", *_limit("p_a", "upper"), bad=lambda r: _pressures_for(_P_OVER, _P_OVER - 20 * BAR)),
    Trip("p_B upper", *_limit("p_b", "upper"), bad=lambda r: _pressures_for(_P_OVER - 20 * BAR, _P_OVER)),
    Trip("p_A lower", *_limit("p_a", "lower"), bad=lambda r: _pressures_for(_P_UNDER, 30 * BAR)),
    Trip("p_B lower", *_limit("p_b", "lower"), bad=lambda r: _pressures_for(30 * BAR, _P_UNDER)),
    # p_S above its limit before it ever entered the window (above the limit, the window trips first)
    Trip("p_S upper", FaultCode.P_S_UPPER, SC.p_s.upper_action, SC.p_s.persistence,
         bad=lambda r: reading(p_s=SC.p_s.upper + 5 * BAR), base=lambda r: reading(p_s=SC.p_s.upper - 5 * BAR),
         loop="open"),
    Trip("tracking error", FaultCode.TRACKING_ERROR, SC.tracking_error.upper_action, SC.tracking_error.persistence,
         bad=lambda r: reading(1.25 * SC.tracking_error.upper)),
    Trip("load cell plausibility", FaultCode.CELL_PLAUSIBILITY, SC.cell_plausibility.action,
         SC.cell_plausibility.persistence, bad=lambda r: r.moving(0.01, residual=1.2 * SC.cell_plausibility.tolerance),
         base=lambda r: r.moving(0.01)),
    Trip("load cell plausibility, negative", FaultCode.CELL_PLAUSIBILITY, SC.cell_plausibility.action,
         SC.cell_plausibility.persistence, bad=lambda r: reading(20e3, residual=-1.2 * SC.cell_plausibility.tolerance),
         base=lambda r: reading(20e3)),
    Trip("motion consistency", FaultCode.MOTION_CONSISTENCY, SC.motion_consistency.action,
         SC.motion_consistency.persistence, bad=lambda r: reading(x_p=1.5 * SC.motion_consistency.tolerance)),
    Trip("supply window, p_S low", FaultCode.SUPPLY_WINDOW, _SW.action, _SW.persistence,
         bad=lambda r: reading(p_s=0.98 * _WINDOW[0])),
    Trip("supply window, p_S high", FaultCode.SUPPLY_WINDOW, _SW.action, _SW.persistence,
         bad=lambda r: reading(p_s=0.5 * (_WINDOW[1] + SC.p_s.upper))),
    Trip("supply window, p_T", FaultCode.SUPPLY_WINDOW, _SW.action, _SW.persistence,
         bad=lambda r: reading(p_t=CONFIG.p_t + 1.2 * _SW.tank_tolerance)),
    Trip("pressure order, p_A above p_S", FaultCode.PRESSURE_ORDER, SC.pressure_order.action,
         SC.pressure_order.persistence,
         bad=lambda r: _pressures_for(250 * BAR + 1.3 * SC.pressure_order.tolerance, 200 * BAR)),
    Trip("pressure order, p_B above p_S", FaultCode.PRESSURE_ORDER, SC.pressure_order.action,
         SC.pressure_order.persistence,
         bad=lambda r: _pressures_for(200 * BAR, 250 * BAR + 1.3 * SC.pressure_order.tolerance)),
    Trip("spool following", FaultCode.SPOOL_FOLLOWING, SC.spool_following.action, SC.spool_following.persistence,
         bad=lambda r: reading(x_v=1.5 * SC.spool_following.tolerance), config=CONFIG),
    Trip("spool following, negative", FaultCode.SPOOL_FOLLOWING, SC.spool_following.action,
         SC.spool_following.persistence, bad=lambda r: reading(x_v=-1.5 * SC.spool_following.tolerance), config=CONFIG),
]


def _armed(case: Trip) -> Rig:
    if case.loop == "hold":
        rig = closed(case.config, case.base)
    else:
        rig = Rig(case.config, hydraulic_request="high")
        rig.step(case.base)
    rig.step(case.base, 25)  # the detectors' windows fill (motion consistency: 20 samples)
    assert rig.sup.first_out == FaultCode.NONE and rig.sup.present & bit(case.code) == 0
    return rig


@pytest.mark.parametrize("case", TRIPS, ids=[c.name for c in TRIPS])
def test_every_detector_trips_after_its_persistence_with_its_configured_action(case):
    rig = _armed(case)
    state = rig.state
    if case.n > 1:
        rig.step(case.bad, case.n - 1)
        assert (rig.sup.first_out, rig.state) == (FaultCode.NONE, state)
        assert rig.sup.present & bit(case.code)
    setpoint = rig.commands[-1].f_ref
    c = rig.step(case.bad)
    assert rig.sup.present & bit(case.code)
    if case.action == TripAction.NONE:  # indicate: reported, never latched
        rig.step(case.bad, 10)
        assert (rig.sup.first_out, rig.state, rig.sup.present & bit(case.code)) == (FaultCode.NONE, state,
                                                                                   bit(case.code))
        return
    assert rig.sup.first_out == case.code
    assert rig.sup.trips[0].code == case.code and rig.sup.trips[0].action == case.action
    if case.action == TripAction.INTERLOCK:
        assert_interlocked(rig, case.code)
    elif case.action == TripAction.STOP:
        assert (rig.state, c.enable, c.f_ref) == (S.FAULT_REACTION, True, setpoint)
    else:
        assert (rig.state, c.enable, c.f_ref) == (S.FAULT_HOLD, True, setpoint)


def test_the_default_actions_are_those_of_the_controller_file():
    """The table above reads the actions from the config; pin the file's comments too."""
    assert (SC.force.upper_action, SC.position.upper_action, SC.velocity.lower_action) == (
        TripAction.STOP, TripAction.INTERLOCK, TripAction.INTERLOCK)
    assert (SC.tracking_error.upper_action, SC.specimen_break.action, SC.stop_taper_s) == (
        TripAction.STOP, TripAction.INTERLOCK, 1.0)
    assert (SC.p_a.lower_action, SC.flow_balance.action, SC.bench_pc_action) == (
        TripAction.NONE, TripAction.NONE, TripAction.STOP)


def test_the_load_cell_residual_below_its_tolerance_does_not_trip():
    rig = closed(first=lambda r: r.moving(0.01))
    rig.step(lambda r: r.moving(0.01, residual=0.8 * SC.cell_plausibility.tolerance), 200)
    assert rig.sup.first_out == FaultCode.NONE and rig.state == S.HOLD


def test_valve_saturation_trips_after_its_time_saturated_with_stop():
    """15 kN of error (below the tracking limit) saturates the PI once kp e + j T_s ki e > 1 (its
    integral includes the error of the step); the trip comes after 1 s of saturation."""
    rig = closed()
    error = 0.75 * SC.tracking_error.upper
    bad = reading(error)
    gains = CONFIG.force_pi
    first_saturated = math.floor((1.0 - gains.kp * error) / (DT * gains.ki * error)) + 1
    steps = [rig.step(bad).output.saturated for _ in range(first_saturated)]
    assert steps == [False] * (first_saturated - 1) + [True]
    n = round(SC.valve_saturation.upper / DT)
    rig.step(bad, n - 1)
    assert rig.state == S.HOLD and rig.sup.first_out == FaultCode.NONE
    c = rig.step(bad)
    assert (rig.sup.first_out, rig.state, rig.sup.trip_action) == (FaultCode.VALVE_SATURATION, S.FAULT_REACTION,
                                                                  SC.valve_saturation.upper_action)
    assert c.enable


def _frozen_cell(rig: Rig, frozen: int) -> SensorSample:
    """A moving piston (20 mm/s) whose load cell stops changing after 30 samples; the pressures
    wobble by a pascal, the PI opens the valve beyond min_valve on a 5 kN error."""
    wobble = (rig.k % 2) * 1.0
    s = rig.moving(0.02)
    p_a, p_b = null_pressures(BENCH, p_l=5e3 / CONFIG.area_a)
    cell = CONFIG.area_a * p_a - CONFIG.area_b * p_b + friction(0.02)
    return replace(s, p_a=p_a + wobble, p_b=p_b + wobble, f_cell=cell + (rig.k % 2 if rig.k < frozen else 0.0))


def test_a_frozen_load_cell_trips_after_its_samples_unchanged_while_the_piston_moves():
    rig = closed(first=lambda r: r.moving(0.02))
    frozen = 30
    n = SC.frozen_sensor.samples
    rig.step(lambda r: _frozen_cell(r, frozen), frozen - rig.k)  # up to the first frozen reading
    assert all(abs(c.u_v) > SC.frozen_sensor.min_valve for c in rig.commands[5:])
    rig.step(lambda r: _frozen_cell(r, frozen), n)  # n - 1 periods unchanged (n readings)
    assert rig.sup.first_out == FaultCode.NONE
    rig.step(lambda r: _frozen_cell(r, frozen))
    assert_interlocked(rig, FaultCode.FROZEN_SENSOR)
    assert "f_cell" in rig.sup.trips[0].detail


def _holding_while_moving(rig: Rig, samples: int, *, p_b_wobble: float = 0.0) -> None:
    """The PI's integrator holds the valve open (a 1 kN error first), then the loop holds its
    5 kN exactly while the piston creeps at 20 mm/s: p_A, p_B constant (p_B wobbling if asked),
    the load cell changing (the specimen's damping)."""
    rig.step(lambda r: r.moving(0.02, force=4e3), 50)
    for _ in range(samples):
        s = rig.moving(0.02, force=5e3, residual=float(rig.k % 7))
        rig.step(replace(s, p_b=s.p_b + p_b_wobble * (rig.k % 2)))


def test_pressures_the_loop_holds_constant_while_the_specimen_creeps_are_not_frozen():
    """ff-steps' 40 kN step: the loop holds the force to within a quantum while the piston still
    moves; the chamber pressures are then constant by the loop's own action."""
    rig = closed(first=lambda r: r.moving(0.02, force=5e3))
    _holding_while_moving(rig, 3 * SC.frozen_sensor.samples)
    assert abs(rig.commands[-1].u_v) > SC.frozen_sensor.min_valve
    assert rig.sup.first_out == FaultCode.NONE and rig.state == S.HOLD


def test_a_chamber_pressure_stuck_while_its_partner_changes_is_frozen():
    rig = closed(first=lambda r: r.moving(0.02, force=5e3))
    _holding_while_moving(rig, SC.frozen_sensor.samples + 1, p_b_wobble=1.0)
    assert_interlocked(rig, FaultCode.FROZEN_SENSOR)
    assert "p_a" in rig.sup.trips[0].detail


@pytest.mark.parametrize("f_ref_step, trips", [(0.0, False), (1.0, True)])
def test_regulated_pressures_constant_while_the_reference_moves_are_frozen(f_ref_step, trips):
    """The exemption is for a loop holding a constant force: with the reference moving by even
    1 N a sample (a sine at its peak) and the error settled, p_A and p_B identical for N samples
    while the piston moves are frozen, as before."""
    detector = FrozenSensor(CONFIG)
    n = SC.frozen_sensor.samples
    s = reading(5e3, v_p=0.05)
    codes = []
    for k in range(3 * n):
        x = Inputs(s=replace(s, x_p=1e-4 * k, f_cell=s.f_cell + k % 3), f_ref=5e3 + f_ref_step * k,
                   u_prev=0.3, force_control=True, tracking_error=50.0)
        codes.append(detector.update(x))
    assert (FaultCode.FROZEN_SENSOR in codes) == trips
    if trips:
        assert codes.index(FaultCode.FROZEN_SENSOR) == n and detector.frozen == "p_a"


def test_readings_identical_at_rest_are_not_frozen():
    rig = closed(first=reading(5e3))
    rig.step(reading(5e3), 3 * SC.frozen_sensor.samples)
    assert rig.sup.first_out == FaultCode.NONE


def _drop(rig: Rig, profile: list[float]):
    for f in profile:
        rig.step(reading(f))


def test_specimen_break_a_sudden_drop_of_the_load_cell_interlocks_at_once():
    """10 kN falls to 25 % of it within one sample (an intact spring loses ~0.24 kN a sample)."""
    rig = closed(first=reading(10e3))
    rig.step(reading(10e3), 5)
    rig.step(reading(0.25 * 10e3))
    assert_interlocked(rig, FaultCode.SPECIMEN_BREAK)


def test_specimen_break_a_fall_to_more_than_the_fraction_does_not_trip():
    rig = closed(first=reading(10e3))
    rig.step(reading(10e3), 5)
    rig.step(reading((SC.specimen_break.drop_fraction + 0.05) * 10e3), 20)
    assert rig.sup.first_out == FaultCode.NONE


def test_specimen_break_a_drop_from_below_the_arming_force_does_not_trip():
    rig = closed(first=reading(0.9 * SC.specimen_break.drop_arm))
    rig.step(reading(0.9 * SC.specimen_break.drop_arm), 5)
    rig.step(reading(0.0), 5)
    assert rig.sup.first_out == FaultCode.NONE


@pytest.mark.parametrize("within", range(1, SC.specimen_break.drop_window + 1))
def test_specimen_break_a_fall_within_the_drop_window_trips(within):
    """From 10 kN to 25 % of it in ``within`` samples, through 60 % of it."""
    rig = closed(first=reading(10e3))
    rig.step(reading(10e3), 5)
    _drop(rig, [6e3] * (within - 1) + [2.5e3])
    assert rig.sup.first_out == FaultCode.SPECIMEN_BREAK


def test_specimen_break_a_fall_slower_than_the_drop_window_does_not_trip():
    """10 kN, then 6 kN for drop_window samples, then 2.5 kN: within any drop_window samples the
    force falls to no less than 2.5/6 = 42 % of its peak (the 30 % criterion is not met)."""
    rig = closed(first=reading(10e3))
    rig.step(reading(10e3), 5)
    _drop(rig, [6e3] * SC.specimen_break.drop_window + [2.5e3])
    assert rig.sup.first_out == FaultCode.NONE


def _unload_then_travel(peak: float, moving: int) -> list[SensorSample]:
    """The cell at ``peak``, unloaded at rest by 0.1 kN a sample (never a sudden drop) to 0.2 kN,
    which it then keeps while the piston travels from x_p = 0 at 20 mm/s for ``moving`` samples
    (readings wobbling by a pascal and a newton: nothing is frozen)."""
    out = [reading(peak - 100.0 * j) for j in range(round((peak - 200.0) / 100.0) + 1)]
    x, v = 0.0, 0.02
    for j in range(moving):
        x += 0.5 * v * DT if j == 0 else v * DT
        s, w = reading(200.0 - friction(v), v_p=v, x_p=x), j % 2
        out.append(replace(s, p_a=s.p_a + w, p_b=s.p_b + w, f_cell=s.f_cell + w))
    return out


@pytest.mark.parametrize("loaded", [True, False], ids=["loaded beyond drop_arm before", "never loaded"])
def test_specimen_break_the_cell_unloaded_while_the_piston_travels(loaded):
    """Once the specimen carried drop_arm, an unloaded cell over ``travel`` of piston travel (from
    x_p = 0, where it unloaded) interlocks at the first sample that far; never loaded, nothing."""
    sb = SC.specimen_break
    samples = _unload_then_travel((1.2 if loaded else 0.8) * sb.drop_arm, round(1.2 * sb.travel / (0.02 * DT)))
    rig = closed(first=samples[0])
    for s in samples[1:]:
        rig.step(s)
        if rig.sup.first_out != FaultCode.NONE:
            break
    if loaded:
        assert_interlocked(rig, FaultCode.SPECIMEN_BREAK)
        assert sb.travel <= s.x_p < sb.travel + 0.02 * DT
    else:
        assert (rig.sup.first_out, s is samples[-1]) == (FaultCode.NONE, True) and s.x_p > sb.travel


def _leaking(x_v: float) -> SensorSample:
    return reading(x_v=x_v)


def _flow_residual(x_v: float) -> float:
    """The valve's flows (eqs 4.8-4.9) at spool x_v with unchanging chamber pressures at rest:
    all of it unaccounted for [m^3/s]."""
    s = _leaking(x_v)
    k_v = CONFIG.q_n / math.sqrt(CONFIG.dp_n)
    q_a = k_v * x_v * math.sqrt(s.p_s - s.p_a)
    q_b = CONFIG.sigma * k_v * x_v * math.sqrt(s.p_b - s.p_t)
    return max(abs(q_a), abs(q_b))


def test_flow_balance_indicates_unexplained_flow_without_latching():
    fb = SC.flow_balance
    x_v = 2.0 * fb.tolerance / _flow_residual(1.0)  # twice the tolerance, inside max_spool
    assert x_v <= fb.max_spool and x_v < SC.spool_following.tolerance
    assert _flow_residual(x_v) == pytest.approx(2.0 * fb.tolerance)
    rig = closed(CONFIG, first=_leaking(x_v))
    rig.step(_leaking(x_v), fb.persistence - 1)  # rows 2 .. n: the average is not yet full
    assert rig.sup.present & bit(FaultCode.FLOW_BALANCE) == 0
    rig.step(_leaking(x_v))
    assert rig.sup.present & bit(FaultCode.FLOW_BALANCE)
    rig.step(_leaking(x_v), 200)
    assert rig.sup.present & bit(FaultCode.FLOW_BALANCE)
    assert (rig.state, rig.sup.first_out) == (S.HOLD, FaultCode.NONE)


def test_flow_balance_half_the_tolerance_is_not_reported():
    x_v = 0.5 * SC.flow_balance.tolerance / _flow_residual(1.0)
    rig = closed(CONFIG, first=_leaking(x_v))
    rig.step(_leaking(x_v), 200)
    assert rig.sup.present & bit(FaultCode.FLOW_BALANCE) == 0


def test_supply_window_not_entered_within_settle_time_trips():
    """Power high but p_S stays at 100 bar: the window trips once settle_s has passed."""
    sw = SC.supply_window
    rig = Rig(hydraulic_request="high")
    settle = round(sw.settle_s / DT)  # samples after the change; outside from the next one on
    rig.step(reading(p_s=100 * BAR), settle + sw.persistence - 1)
    assert rig.sup.first_out == FaultCode.NONE
    rig.step(reading(p_s=100 * BAR))
    assert (rig.sup.first_out, rig.state, rig.sup.power) == (FaultCode.SUPPLY_WINDOW, S.FAULT_DISABLED,
                                                             PowerLevel.OFF)


# --- reactions ----------------------------------------------------------------------------------------

def _raised_cosine_taper(start: float, i: int, n: int) -> float:
    """The stop taper from ``start`` to 0 over n samples: start (1 - w(i/n)), w = (1 - cos(pi s)) / 2."""
    s = min(max(i / n, 0.0), 1.0)
    return start * (1.0 - 0.5 * (1.0 - math.cos(math.pi * s)))


def _stopped_at(force: float) -> tuple[Rig, SensorSample]:
    """HOLD at ``force``, then the stop of the force limit on its side; the reading beyond it."""
    over = reading(1.05 * (SC.force.upper if force > 0 else SC.force.lower))
    rig = closed(first=reading(force))
    rig.step(reading(force), 10)
    rig.step(over, SC.force.persistence)
    assert rig.state == S.FAULT_REACTION
    return rig, over


def _silenced_at(force: float) -> tuple[Rig, SensorSample]:
    """HOLD at ``force``, then the bench PC's silence with its configured action (stop), between samples."""
    rig = closed(first=reading(force))
    rig.step(reading(force), 10)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=SC.bench_pc_action)
    assert rig.state == S.FAULT_REACTION
    return rig, reading(force)


@pytest.mark.parametrize("start, stop", [(50e3, _stopped_at), (-30e3, _silenced_at)],
                         ids=["force limit at 50 kN", "bench PC silent at -30 kN"])
def test_stop_tapers_the_setpoint_to_zero_with_a_raised_cosine_then_holds_zero(start, stop):
    rig, reading_now = stop(start)
    n = round(SC.stop_taper_s / DT)
    taper = [rig.commands[-1]] + [rig.step(reading_now) for _ in range(n + 5)]  # [0]: the setpoint of the trip
    for i in (0, n // 4, n // 2, 3 * n // 4, n - 1):
        assert taper[i].f_ref == pytest.approx(_raised_cosine_taper(start, i, n), abs=1e-6), i
    assert taper[n // 2].f_ref == pytest.approx(start / 2, abs=1e-6)
    assert all(c.enable for c in taper)
    assert [c.f_ref for c in taper[n:]] == [0.0] * 6
    assert rig.state == S.FAULT_HOLD
    assert rig.sup.machine.history[-1][2] == Event.REACTION_HOLD


def test_hold_action_holds_the_setpoint_of_the_moment():
    """The force limit configured to hold: FAULT_HOLD at the ramp's setpoint of the trip sample."""
    config = QUIET.with_changes(safety=replace(QUIET.safety, force=replace(SC.force, upper_action=TripAction.HOLD)))
    rigs = [Rig(config, enable=True, hydraulic_request="high", reference_mode="ramp", ramp_time=1.0)
            for _ in range(2)]
    for rig in rigs:
        rig.sup.on_bench_reference(BenchReference(amplitude=20e3, frequency=1.0, offset=0.0))
        rig.step(reading(), 300)
    tripped, twin = rigs
    tripped.step(reading(1.05 * SC.force.upper), SC.force.persistence)
    twin.step(reading(), SC.force.persistence)
    assert (tripped.state, tripped.sup.first_out) == (S.FAULT_HOLD, FaultCode.FORCE_UPPER)
    setpoint = twin.commands[-1].f_ref
    assert tripped.commands[-1].f_ref == setpoint != tripped.commands[-2].f_ref
    later = [tripped.step(reading(1.05 * SC.force.upper)) for _ in range(100)]
    assert {c.f_ref for c in later} == {setpoint} and all(c.enable for c in later)


def test_a_more_severe_trip_during_a_stop_escalates_and_the_first_out_stays_the_first():
    rig, over = _stopped_at(50e3)
    rig.step(over, 100)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.HOLD)  # less severe: nothing
    rig.step(over)
    assert (rig.state, rig.sup.trip_action, len(rig.sup.trips)) == (S.FAULT_REACTION, TripAction.STOP, 1)
    rig.step(replace(over, x_p=-_X_OVER))  # position: an interlock (the loop is still closed)
    assert (rig.state, rig.commands[-1].enable, rig.sup.power) == (S.FAULT_DISABLED, False, PowerLevel.OFF)
    assert (rig.sup.first_out, rig.sup.trip_action) == (FaultCode.FORCE_UPPER, TripAction.INTERLOCK)
    assert [t.code for t in rig.sup.trips] == [FaultCode.FORCE_UPPER, FaultCode.POSITION_LOWER]


def test_reset_is_refused_while_the_cause_is_present_and_accepted_once_it_cleared():
    tol = SC.cell_plausibility.tolerance
    rig = closed(first=reading(20e3))
    rig.step(reading(20e3, residual=1.5 * tol), SC.cell_plausibility.persistence)
    assert_interlocked(rig, FaultCode.CELL_PLAUSIBILITY)
    rig.step(reading(20e3, residual=1.5 * tol))
    rig.reset()
    assert rig.state == S.FAULT_DISABLED
    assert rig.sup.refused == (Request.RESET, RefusalReason.CAUSE_PRESENT)
    assert rig.sup.first_out == FaultCode.CELL_PLAUSIBILITY
    rig.step(reading(20e3))
    rig.reset()
    assert (rig.state, rig.sup.first_out, rig.sup.refused) == (S.DISABLED, FaultCode.NONE,
                                                               (Request.NONE, RefusalReason.NONE))


@pytest.mark.parametrize("code", [FaultCode.SENSOR_TIMEOUT, FaultCode.SENSOR_RANGE])
def test_a_communication_fault_cannot_be_reset_before_a_valid_sample(code):
    rig = active()
    rig.sup.fault(code, "lost", rig.now)
    rig.reset()
    assert rig.sup.refused == (Request.RESET, RefusalReason.CAUSE_PRESENT)
    rig.step(reading())
    rig.reset()
    assert rig.state == S.DISABLED


# --- soft position limits -------------------------------------------------------------------------------

_SL = SC.soft_limits


@given(u=st.floats(-1.0, 1.0), x=st.floats(-0.36, 0.36), v=st.floats(-3.0, 3.0))
def test_soft_limit_tapers_only_the_opening_towards_the_near_end_stop(u, x, v):
    out, limiting = soft_limit(u, x, v, _SL.envelope, _SL.zone, _SL.braking_time)
    ahead = x + v * _SL.braking_time  # the position the taper is taken at
    room = ahead + _SL.envelope if u > 0 else _SL.envelope - ahead  # u > 0 drives x_p towards -L/2
    assert abs(out) <= max(0.0, min(1.0, room / _SL.zone)) or out == u == 0.0
    assert out == 0.0 or math.copysign(1.0, out) == math.copysign(1.0, u)
    assert abs(out) <= abs(u)
    assert limiting == (out != u)
    if (u > 0 and ahead >= 0) or (u < 0 and ahead <= 0) or abs(ahead) <= _SL.envelope - _SL.zone:
        assert (out, limiting) == (u, False)


def test_soft_limit_shapes_the_command_of_a_closed_loop_near_the_envelope():
    """10 mm before the envelope at rest, the PI pushing towards it: at most room/zone = 1/4 open."""
    x = -(_SL.envelope - 0.25 * _SL.zone)
    towards, away = closed(first=reading(x_p=x)), closed(first=reading(x_p=x))
    c = towards.step(reading(-8e3, x_p=x), 100)  # the force fell: the PI opens S->A (u > 0, towards -L/2)
    assert c.u_v == pytest.approx(0.25) and towards.sup.soft_limit_active
    c = away.step(reading(8e3, x_p=x), 100)  # the force rose: u < 0, away from the near stop, untouched
    assert c.u_v < -0.25 and not away.sup.soft_limit_active


# --- invalid readings -----------------------------------------------------------------------------------

@pytest.mark.parametrize("side", [0, 1], ids=["lower rail", "upper rail"])
@pytest.mark.parametrize("name", NEEDED_COMP1)
def test_a_needed_reading_at_its_rail_with_the_loop_closed_latches_sensor_range_in_the_same_sample(name, side):
    rig = closed(law="comp1")
    rig.step(reading(), 5)
    rig.step(at_rail(name, side))
    assert_interlocked(rig, FaultCode.SENSOR_RANGE)
    assert rig.sup.invalid == 1 << SENSOR_BIT[name]


@pytest.mark.parametrize("name", NEEDED_COMP1)
def test_a_needed_reading_not_finite_latches_non_finite(name):
    rig = closed(law="comp1")
    rig.step(replace(reading(), **{name: math.nan}))
    assert_interlocked(rig, FaultCode.NON_FINITE)


def test_a_reading_the_law_does_not_need_at_its_rail_only_sets_its_bit():
    rig = active()
    c = rig.step(at_rail("f_cell"), 20)
    assert (rig.state, rig.sup.first_out, c.enable) == (S.ACTIVE, FaultCode.NONE, True)
    assert rig.sup.invalid == 1 << SENSOR_BIT["f_cell"]


def test_a_non_finite_reading_the_law_does_not_need_still_interlocks_while_the_loop_is_closed():
    """A NaN cannot come from the bus (every signal decodes to a finite number): one in any reading
    is a broken data path, and the control law's own guard interlocks on it (SAFETY.md); a reading
    at its rail that the law does not need only sets its bit (the test above)."""
    rig = active()
    c = rig.step(replace(reading(), f_cell=math.nan))
    assert (rig.state, rig.sup.first_out, c.enable, c.u_v) == (S.FAULT_DISABLED, FaultCode.NON_FINITE, False, 0.0)
    assert rig.sup.invalid == 1 << SENSOR_BIT["f_cell"]


# -- what the supervisor records and says, and its edges (issue 13: mutation testing) -------------

class Logged(Rig):
    """A Rig whose supervisor logs to a string, and which checks at each step and request that
    every state transition is recorded at the time of the sample or request that caused it."""

    def __init__(self, config=QUIET, **request):
        import io

        self.out = io.StringIO()
        super().__init__(config)
        self.sup.log = self.out
        if request:
            self.request(**request)

    def _checked(self, act):
        before, now = len(self.sup.machine.history), self.now
        result = act()
        new = self.sup.machine.history[before:]
        assert [t for t, *_ in new] == [now] * len(new)
        if new:
            assert self.sup.machine.entered_at == now
        return result

    def request(self, **changes) -> None:
        self._checked(lambda: super(Logged, self).request(**changes))

    def step(self, sample, n: int = 1):
        command = None
        for _ in range(n):
            command = self._checked(lambda: super(Logged, self).step(sample))
        return command

    @property
    def said(self) -> list[str]:
        return self.out.getvalue().splitlines()


class FakeLaw:
    """A law that answers with the real law's output, changed: ``u_v`` and / or ``fault``."""

    def __init__(self, law, **changes):
        self.law, self.changes, self.adapting = law, changes, None

    def reset(self, f_measured: float) -> None:
        self.law.reset(f_measured)

    def step(self, s, f_ref, rate):
        return replace(self.law.step(s, f_ref, rate), **self.changes)


def test_the_log_says_each_step_of_a_session_with_its_figures():
    rig = Logged(hydraulic_request="high")
    rig.step(reading(12345.0), 2)
    rig.request(enable=True, hold=True)
    rig.step(reading(12345.0), 2)
    rig.request(hold=False)
    rig.step(reading(12345.0), 2)
    rig.request(enable=False)
    rig.step(reading(12345.0), 2)
    assert rig.said == [
        "firmware: hydraulic power high",
        "firmware: enabled, law pi, holding 12.34 kN",
        "firmware: active: reference hold",
        "firmware: disabled by the bench PC; valve to 0",
    ]


def test_the_first_enable_without_a_low_one_is_refused_and_said_so():
    rig = Logged()
    rig.sup = Supervisor(QUIET, RAILS, log=rig.out)  # a restarted firmware: no Enable = 0 seen
    rig.request(enable=True, hold=True, hydraulic_request="high")
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.NEEDS_ENABLE_EDGE)
    rig.step(reading(), 3)
    assert rig.state == S.DISABLED and rig.commands[-1].enable is False
    assert ("firmware: refused enable: needs_enable_edge (this firmware arms only on an Enable it has seen "
            "rise: send Enable = 0 first (a restarted firmware stays DISABLED))") in rig.said
    rig.request(enable=False)
    rig.request(enable=True)
    rig.step(reading())
    assert rig.state == S.HOLD


def test_a_pending_enable_in_init_is_reported_not_ready_while_the_readings_are_invalid():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    bad = at_rail("p_a")
    rig.step(bad, 2)
    assert rig.state == S.INIT and rig.sup.refused == (Request.ENABLE, RefusalReason.NOT_READY)
    disabled = Logged(hydraulic_request="high")  # nothing requested: nothing refused
    disabled.step(bad, 2)
    assert disabled.sup.refused == (Request.NONE, RefusalReason.NONE)
    rig.step(reading())
    assert rig.state == S.HOLD and rig.sup.refused == (Request.NONE, RefusalReason.NONE)


def test_a_trip_is_recorded_with_its_code_action_sample_and_detail_and_said():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    beyond = reading(x_p=1.01 * SC.position.upper)
    rig.step(beyond)
    trip = rig.sup.trips[-1]
    assert (trip.code, trip.action, trip.sample) == (FaultCode.POSITION_UPPER, SC.position.upper_action, 4)
    assert trip.detail.startswith("position_upper at F = ") and "x_p = 323.2 mm" in trip.detail
    assert f"firmware: FAULT position_upper ({int(FaultCode.POSITION_UPPER)}), interlock: {trip.detail}" in rig.said
    assert rig.sup.first_out == FaultCode.POSITION_UPPER and rig.sup.trip_action == TripAction.INTERLOCK


@pytest.mark.parametrize("code", [FaultCode.SENSOR_TIMEOUT, FaultCode.SENSOR_E2E, FaultCode.SENSOR_RANGE,
                                  FaultCode.NON_FINITE, FaultCode.SAMPLE_SEQUENCE, FaultCode.LOOP_OVERRUN,
                                  FaultCode.INTERNAL, FaultCode.BENCH_PC_TIMEOUT])
def test_an_outer_fault_interlocks_unless_told_its_action_and_is_recorded_at_its_time(code):
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    before = len(rig.sup.machine.history)
    rig.sup.fault(code, "the outer layer's words", 0.123)
    assert {t for t, *_ in rig.sup.machine.history[before:]} == {0.123}
    assert rig.sup.trips[-1] == type(rig.sup.trips[-1])(int(code), TripAction.INTERLOCK, 3, "the outer layer's words")
    assert rig.state == S.FAULT_DISABLED and rig.sup.power == PowerLevel.OFF
    held = Logged(enable=True, hold=True, hydraulic_request="high")
    held.step(reading(), 3)
    held.sup.fault(code, "told", 0.5, action=TripAction.HOLD)
    assert held.state == S.FAULT_HOLD and held.sup.trip_action == TripAction.HOLD


def test_a_reset_needs_a_rising_reset_and_only_one_resets():
    """A latched fault whose cause has cleared stays latched while the bench PC's commands come
    with ResetFault low, or held high after a reset."""
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    rig.step(reading(x_p=1.01 * SC.position.upper))
    rig.step(reading(), 3)
    for _ in range(5):
        rig.request(reset_fault=False)
        rig.step(reading())
    assert rig.state == S.FAULT_DISABLED
    rig.request(reset_fault=True)
    assert rig.state == S.DISABLED and "firmware: fault reset by the bench PC" in rig.said
    rig.request(enable=False)
    rig.request(enable=True)
    rig.request(hydraulic_request="off")
    rig.request(hydraulic_request="high")
    rig.step(reading(), 2)
    assert rig.state == S.HOLD
    rig.step(reading(x_p=1.01 * SC.position.upper))
    rig.step(reading(), 2)
    for _ in range(3):  # still high from the last reset: no edge
        rig.request(reset_fault=True)
        rig.step(reading())
    assert rig.state == S.FAULT_DISABLED
    rig.request(reset_fault=False)
    rig.request(reset_fault=True)
    assert rig.state == S.DISABLED


def test_a_reset_held_high_from_the_first_command_resets_a_fault_latched_before_it():
    sup = Supervisor(QUIET, RAILS)
    sup.on_sample(reading(), 0.0)
    sup.fault(FaultCode.SENSOR_TIMEOUT, "silent", 0.001)
    sup.on_sample(reading(), 0.002)  # a valid sample since: the cause has cleared
    assert sup.state == S.FAULT_DISABLED
    sup.on_bench_command(BenchCommand(enable=False, law="pi", hydraulic_request="off", reset_fault=True), 0.003)
    assert sup.state == S.DISABLED


def _logged_stop() -> Logged:
    """HOLD at 0 N, then the bench PC's silence with the stop action (a cause a reset clears)."""
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.STOP)
    assert rig.state == S.FAULT_REACTION
    return rig


def test_a_reset_during_the_stop_taper_is_refused_until_it_has_ended():
    rig = Logged(enable=True, hold=False, hydraulic_request="high")
    rig.step(reading(), 3)
    assert rig.state == S.ACTIVE
    rig.step(reading(x_p=0.0, v_p=1.01 * SC.velocity.upper), SC.velocity.persistence)  # velocity: interlock
    assert rig.state == S.FAULT_DISABLED
    stop = _logged_stop()
    stop.step(reading())
    stop.reset()
    assert stop.state == S.FAULT_REACTION
    n = max(1, round(SC.stop_taper_s / DT))
    stop.step(reading(), n - 2)
    assert stop.state == S.FAULT_REACTION
    stop.step(reading())
    assert stop.state == S.FAULT_HOLD
    stop.reset()
    assert stop.state == S.DISABLED


def test_power_off_with_the_reset_of_a_stop_turns_the_power_off():
    """A stop keeps the hydraulics on; a reset sent with the power request off must not leave them on."""
    rig = _logged_stop()
    rig.step(reading(), max(1, round(SC.stop_taper_s / DT)))
    assert rig.state == S.FAULT_HOLD and rig.sup.power == PowerLevel.HIGH
    rig.request(hydraulic_request="off", reset_fault=True)
    rig.step(reading())
    assert rig.state == S.DISABLED and rig.sup.power == PowerLevel.OFF
    assert "firmware: hydraulic power off" in rig.said


def test_an_interlock_with_power_requested_blocks_it_and_says_why_a_new_one_is_refused():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    rig.step(reading(x_p=1.01 * SC.position.upper))
    assert rig.sup.refused == (Request.POWER_ON, RefusalReason.FAULT_LATCHED)
    rig.step(reading(), 3)
    assert rig.sup.power == PowerLevel.OFF
    rig.request(hydraulic_request="low")  # another level while latched: refused
    rig.step(reading())
    assert rig.sup.power == PowerLevel.OFF
    off = Logged(enable=True, hold=True, hydraulic_request="high")  # interlocked with power off requested
    off.step(reading(), 3)
    off.request(hydraulic_request="off")
    off.step(reading())
    off.step(reading(x_p=1.01 * SC.position.upper))
    off.request(hydraulic_request="high")
    off.step(reading())
    assert off.sup.power == PowerLevel.OFF and off.sup.refused == (Request.POWER_ON, RefusalReason.FAULT_LATCHED)
    assert "firmware: refused power_on: fault_latched (reset first)" in off.said
    off.request(hydraulic_request="off")
    off.reset()
    off.request(hydraulic_request="high")
    off.step(reading())
    assert off.sup.power == PowerLevel.HIGH  # no block: the request had gone off before


def test_a_law_that_refuses_the_sample_interlocks_in_that_sample_and_says_which_fault():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    rig.sup.controller = FakeLaw(rig.sup.controller, fault=int(FaultCode.NON_FINITE))
    c = rig.step(reading())
    assert (c.u_v, c.enable, rig.state) == (0.0, False, S.FAULT_DISABLED)
    trip = rig.sup.trips[-1]
    assert (trip.code, trip.action, trip.sample) == (FaultCode.NON_FINITE, TripAction.INTERLOCK, 4)
    assert trip.detail == "the control law refused the sample (non_finite)"


@pytest.mark.parametrize("u", [1.5, -1.0000001, math.nan, math.inf])
def test_a_command_outside_the_valve_range_is_the_last_guards_internal_fault(u):
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    rig.sup.controller = FakeLaw(rig.sup.controller, u_v=u)
    c = rig.step(reading())
    assert (c.u_v, c.enable, rig.state, rig.sup.power) == (0.0, False, S.FAULT_DISABLED, PowerLevel.OFF)
    trip = rig.sup.trips[-1]
    assert (trip.code, trip.action, trip.sample, trip.detail) == (
        FaultCode.INTERNAL, TripAction.INTERLOCK, 4, f"the law gave u_v = {u!r}")
    for edge in (1.0, -1.0):
        ok = Logged(enable=True, hold=True, hydraulic_request="high")
        ok.step(reading(), 3)
        ok.sup.controller = FakeLaw(ok.sup.controller, u_v=edge)
        assert ok.step(reading()).u_v == edge and ok.state == S.HOLD


def test_the_law_adapts_only_while_active():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 2)
    rig.sup.controller = law = FakeLaw(rig.sup.controller)
    rig.step(reading())
    assert law.adapting is False
    rig.request(hold=False)
    rig.step(reading())
    assert law.adapting is True


POSITION_HOLD = QUIET.with_changes(safety=replace(QUIET.safety, hold="position"))


@pytest.mark.parametrize("dx", [0.0, 1e-3, -2e-3, 0.025, -0.025, 0.05, -0.05])  # gain 60/m: u = 1.5 at 25 mm
def test_a_position_hold_commands_its_gain_times_the_position_error_within_the_valve_range(dx):
    x0 = 0.01
    rig = Logged(POSITION_HOLD, hydraulic_request="high")
    rig.step(reading(x_p=x0))
    rig.request(enable=True, hold=True)
    rig.step(reading(x_p=x0))
    assert rig.state == S.HOLD and rig.sup.position_hold
    c = rig.step(reading(x_p=x0 + dx))
    gain = SC.position_gain
    expected = max(-1.0, min(1.0, gain * dx))
    assert c.u_v == pytest.approx(expected, rel=1e-12, abs=1e-15) and c.enable and c.output is None
    assert rig.sup._saturated_prev == (abs(expected) >= 1.0)


def test_a_saturated_position_hold_trips_valve_saturation_after_its_time():
    rig = Logged(POSITION_HOLD, hydraulic_request="high")
    rig.step(reading(x_p=0.0))
    rig.request(enable=True, hold=True)
    rig.step(reading(x_p=0.0))
    assert rig.sup.position_hold
    n = round(SC.valve_saturation.upper / DT)
    rig.step(reading(x_p=1.0 / SC.position_gain), n + 1)  # u = 1 exactly: saturated
    assert FaultCode.VALVE_SATURATION in rig.sup.latched


def test_the_open_loop_command_is_zero_disabled_with_a_zero_setpoint_and_the_spool_model_closed():
    derived = Supervisor(QUIET, RAILS, derived=sensor_mask("x_v"))
    for k in range(3):
        c = derived.on_sample(reading(x_v=0.3), k * DT)
        assert (c.u_v, c.enable, c.output, c.f_ref) == (0.0, False, None, 0.0)
        assert derived.predicted_spool() == 0.0
        assert derived.soft_limit_active is False


def test_a_fresh_supervisor_is_in_init_with_power_off_and_nothing_latched_or_requested():
    sup = Supervisor(QUIET, RAILS)
    assert (sup.state, sup.power, sup.first_out, sup.trip_action) == (S.INIT, PowerLevel.OFF, FaultCode.NONE,
                                                                      TripAction.NONE)
    assert (sup.trips, sup.latched, sup.refused) == ([], set(), (Request.NONE, RefusalReason.NONE))
    assert (sup.invalid, sup.present, sup.soft_limit_active, sup.controller) == (0, 0, False, None)
    assert (sup.hold_force, sup.f_ref, sup.position_hold, sup.program_id, sup.samples) == (0.0, 0.0, False, 0, 0)
    assert sup.bench_reference == BenchReference(amplitude=0.0, frequency=1.0, offset=0.0)
    assert sup.machine.history[-1][0] == 0.0 and sup.machine.state == S.INIT
    late = Supervisor(QUIET, RAILS, now=12.5)
    assert late.machine.entered_at == 12.5 and {t for t, *_ in late.machine.history} == {12.5}


def _with_programs(**request) -> Logged:
    from firmware_py.program import default_library

    rig = Logged()
    rig.sup = Supervisor(QUIET, RAILS, log=rig.out, programs=default_library())
    rig.request()
    rig.request(hydraulic_request="high", **request)
    return rig


@pytest.mark.parametrize("program_id, kind", [(11, "PeakValleyCompensator"), (13, "AmplitudePhaseController")])
def test_a_programs_amplitude_control_runs_in_the_supervisor_on_the_measured_force(program_id, kind):
    """A loop whose force follows the command at 95 %: after two cycles the correction has raised
    the command above the program's reference, and the program's own reference is kept apart."""
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=program_id)
    rig.step(reading(), 2)
    rig.request(hold=False)
    follow = lambda r: reading(0.95 * r.sup.f_ref)  # noqa: E731
    rig.step(follow, 2600)
    assert type(rig.sup.amplitude).__name__ == kind and rig.sup.program_id == program_id
    assert rig.state == S.ACTIVE
    assert rig.sup.amplitude.g > 1.0
    peak = max(abs(c.f_ref) for c in rig.commands[-1000:])
    assert peak > 30e3  # the command's amplitude beyond the program's 30 kN
    assert max(abs(rig.sup.f_program), abs(rig.sup.f_ref)) <= 1.1 * 30e3
    assert "firmware: active: reference scenario" in rig.said


def test_a_program_without_amplitude_control_and_a_bench_pc_sine_have_none():
    rig = _with_programs(enable=True, hold=True, reference_mode="sine")
    rig.sup.on_bench_reference(BenchReference(amplitude=10e3, frequency=2.0, offset=1e3))
    rig.step(reading(), 2)
    rig.request(hold=False)
    rig.step(reading(), 5)
    assert rig.sup.amplitude is None and rig.sup.program_id == 0 and rig.state == S.ACTIVE
    assert rig.sup.f_program == rig.sup.f_ref


def _following(r) -> SensorSample:
    """A force that follows the setpoint exactly."""
    return reading(r.sup.f_ref)


def _playing(rig: Logged, played: int) -> None:
    """From HOLD: ACTIVE for ``played`` samples, the force following the setpoint."""
    rig.step(reading(), 2)
    rig.request(hold=False)
    rig.step(_following, played)


def _played_held_and_active_again(rig: Logged, played: int, held: int = 2, meanwhile=None):
    """From HOLD: ACTIVE for ``played`` samples, HOLD for ``held``, ``meanwhile()``, ACTIVE again
    for 2 samples, the force following; the runner that played first."""
    _playing(rig, played)
    runner = rig.sup.runner
    rig.request(hold=True)
    rig.step(_following, held)
    if meanwhile is not None:
        meanwhile()
    rig.request(hold=False)
    rig.step(_following, 2)
    return runner


def test_a_program_stop_tapers_out_and_its_clearing_tapers_back_in_and_both_are_said():
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=11)
    _playing(rig, 300)
    rig.request(stop_program=True)
    rig.step(_following, 3)
    assert rig.sup.runner.state == ProgramState.TAPER_OUT
    rig.step(_following, round(SC.stop_taper_s / DT) + 2)
    assert rig.sup.runner.state == ProgramState.STOPPED and rig.commands[-1].f_ref == 0.0
    rig.request(stop_program=False)
    rig.step(_following, 3)
    assert rig.sup.runner.state == ProgramState.TAPER_IN
    assert "firmware: program stop: tapering to 0 N" in rig.said
    assert "firmware: program resumed: tapering in" in rig.said
    held = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=11, stop_program=True)
    held.step(reading(), 5)  # a stop while not active does nothing
    assert held.state == S.HOLD and "firmware: program stop: tapering to 0 N" not in held.said


def test_hold_then_active_again_with_the_same_selection_goes_on_where_it_was():
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=11)
    runner = _played_held_and_active_again(rig, 400, held=10)
    assert rig.sup.runner is runner and "firmware: active: reference scenario (goes on)" in rig.said
    rig.request(hold=True)
    rig.step(_following, 2)
    rig.request(hold=False, scenario_id=13)  # another selection: a new runner
    rig.step(_following, 2)
    assert rig.sup.runner is not runner and rig.sup.program_id == 13


def test_an_activation_that_cannot_start_is_refused_with_its_reason_until_the_request_changes():
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=99)
    rig.step(reading(), 2)
    rig.request(hold=False)
    rig.step(reading(), 3)
    assert rig.state == S.HOLD and rig.sup.refused[:2] == (Request.ACTIVATE, RefusalReason.CONFIG)
    assert any(line.startswith("firmware: refused activate: config (") for line in rig.said)
    rig.request(scenario_id=11)  # the selection changes, the request (ACTIVE) does not: still blocked
    rig.step(reading(), 3)
    assert rig.state == S.HOLD
    rig.request(hold=True)
    rig.request(hold=False)
    rig.step(reading(), 2)
    assert rig.state == S.ACTIVE and rig.sup.program_id == 11


def test_the_stop_taper_gives_the_law_the_rate_of_the_raised_cosine():
    rig = _logged_stop()
    rates, refs = [], []

    class Recording(FakeLaw):
        def step(self, s, f_ref, rate):
            rates.append(rate)
            refs.append(f_ref)
            return super().step(s, f_ref, rate)

    rig.sup.controller = Recording(rig.sup.controller)
    start = 20e3
    rig2 = Logged(enable=True, hold=True, hydraulic_request="high")
    rig2.step(reading(start), 3)
    rig2.sup.controller = Recording(rig2.sup.controller)
    rig2.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig2.now, action=TripAction.STOP)
    n = round(SC.stop_taper_s / DT)
    rig2.step(reading(start), n // 2 + 2)
    k = n // 2  # mid-taper: the raised cosine's steepest point, rate = -start pi / (2 T)
    assert rates[k] == pytest.approx(-start * math.pi / (2 * SC.stop_taper_s), rel=1e-3)
    numeric = (refs[k + 1] - refs[k - 1]) / (2 * DT)
    assert rates[k] == pytest.approx(numeric, rel=1e-3)


def test_without_a_spool_monitor_the_spool_is_not_followed_and_without_v_p_motion_is_not_checked():
    measured = Supervisor(QUIET, RAILS)
    measured.on_sample(reading(x_v=0.3), 0.0)
    assert 0.2 < measured.predicted_spool() < 0.3  # seeded at x_v, then one period of the closed valve
    assert measured.spool in measured.detectors
    derived = Supervisor(QUIET, RAILS, derived=sensor_mask("x_v", "v_p"))
    derived.on_sample(reading(x_v=0.3), 0.0)
    assert derived.predicted_spool() == 0.0
    assert derived.spool not in derived.detectors and derived.motion not in derived.detectors
    assert measured.motion in measured.detectors


def test_with_load_cell_feedback_the_loop_force_is_the_cell():
    sup = Supervisor(QUIET.with_changes(feedback="cell"), RAILS)
    s = reading(12e3, residual=345.0)
    sup.on_sample(s, 0.0)
    assert sup.last_force == s.f_cell
    pressure = Supervisor(QUIET, RAILS)
    pressure.on_sample(s, 0.0)
    assert pressure.last_force == pytest.approx(CONFIG.area_a * (s.p_a - CONFIG.alpha * s.p_b), rel=1e-12)


def _held_at(force: float, **changes) -> Logged:
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(force, **changes), 5)
    assert rig.state == S.HOLD
    return rig


def test_each_detectors_trip_detail_gives_its_figures_in_their_units():
    rig = _held_at(10e3, x_p=0.012)
    drop = reading(2.5e3, x_p=0.012)
    rig.step(drop)
    peak = max(abs(reading(10e3, x_p=0.012).f_cell), abs(drop.f_cell))
    assert rig.sup.trips[-1].detail == (
        f"specimen_break: F_cell = {drop.f_cell / 1e3:+.2f} kN (peak {peak / 1e3:.2f} kN in the last 3 samples), "
        f"x_p = 12.0 mm, v_p = 0.000 m/s")
    cell = _held_at(0.0)
    cell.step(reading(0.0, residual=15e3), SC.cell_plausibility.persistence)
    assert cell.sup.trips[-1].detail == "cell_plausibility: F_cell - model = +15.0 kN"
    motion = _held_at(0.0)
    motion.step(reading(0.0), SC.motion_consistency.window)
    motion.step(reading(0.0, x_p=0.002), SC.motion_consistency.persistence)
    assert motion.sup.trips[-1].detail == "motion_consistency: x_p against the integral of v_p differs by +2.00 mm"
    s = reading(0.0, x_p=1.01 * SC.position.upper, v_p=0.0, x_v=0.125)
    limit = _held_at(0.0)
    limit.step(s)
    assert limit.sup.trips[-1].detail == (
        f"position_upper at F = {limit.sup.last_force / 1e3:.2f} kN, x_p = 323.2 mm, v_p = 0.000 m/s, "
        f"p_A = {s.p_a / 1e5:.1f}, p_B = {s.p_b / 1e5:.1f}, p_S = 250.0 bar, x_v = 0.125")
    assert f"p_A = {s.p_a / 1e5:.1f}" == "p_A = 74.7" and f"p_B = {s.p_b / 1e5:.1f}" == "p_B = 99.6"


def test_an_invalid_reading_with_the_loop_closed_names_the_reading_and_the_rail():
    rig = _held_at(0.0)
    rig.step(at_rail("p_a"))
    trip = rig.sup.trips[-1]
    assert (trip.code, trip.action) == (FaultCode.SENSOR_RANGE, TripAction.INTERLOCK)
    assert trip.detail == "invalid reading of p_a (at or beyond the transducer's rail)"
    assert rig.sup.machine.history[-1][0] == rig.now - DT
    unneeded = _held_at(0.0)
    unneeded.step(at_rail("f_cell"))  # PI on pressure feedback: the cell is not needed
    assert unneeded.state == S.HOLD


def test_a_more_severe_trip_escalates_and_is_recorded_and_said():
    rig = _logged_stop()
    rig.step(reading(x_p=1.01 * SC.position.upper))
    trip = rig.sup.trips[-1]
    assert (trip.code, trip.action, trip.sample) == (FaultCode.POSITION_UPPER, TripAction.INTERLOCK, 4)
    assert trip.detail.startswith("position_upper at F = ")
    assert f"firmware: escalated to interlock by position_upper: {trip.detail}" in rig.said
    assert rig.state == S.FAULT_DISABLED and rig.sup.first_out == FaultCode.BENCH_PC_TIMEOUT
    assert rig.sup.machine.history[-1][0] == rig.now - DT


def test_refusals_of_enable_and_reset_give_the_reason_and_the_figures():
    off = Logged(enable=True, hold=True)
    off.step(reading(), 2)
    assert off.sup.refused == (Request.ENABLE, RefusalReason.HYDRAULICS_OFF)
    assert "firmware: refused enable: hydraulics_off (request hydraulic power first)" in off.said
    low = Logged(enable=True, hold=True, hydraulic_request="high")
    low.step(reading(p_s=200 * BAR), 2)
    assert low.sup.refused == (Request.ENABLE, RefusalReason.SUPPLY_NOT_AT_PRESSURE)
    assert "firmware: refused enable: supply_not_at_pressure (p_S = 200.0 bar)" in low.said
    bad = Logged(enable=True, hold=True, hydraulic_request="high")
    bad.step(reading(), 1)
    bad.request(enable=False)
    bad.step(reading())
    bad.request(enable=True)
    bad.step(replace(reading(), v_p=RAILS["v_p"][1]))
    assert bad.sup.refused == (Request.ENABLE, RefusalReason.FEEDBACK_INVALID)
    assert "firmware: refused enable: feedback_invalid (invalid v_p)" in bad.said
    latched = _held_at(0.0)
    tank = reading(p_t=CONFIG.p_t + 2 * SC.supply_window.tank_tolerance)  # the tank check is armed at any level
    latched.step(tank, SC.supply_window.persistence + 1)
    assert latched.state == S.FAULT_DISABLED
    latched.reset()
    assert latched.sup.refused == (Request.RESET, RefusalReason.CAUSE_PRESENT)
    assert "firmware: refused reset: cause_present (supply_window still present)" in latched.said


# -- the supervisor's remaining edges (issue 13: its mutation run's survivors) --------------------

def _rig_with(config=QUIET, **supervisor) -> Logged:
    """A Logged rig whose supervisor is built with ``supervisor``'s arguments (Enable low seen)."""
    rig = Logged(config)
    rig.sup = Supervisor(config, RAILS, log=rig.out, **supervisor)
    rig.request()
    return rig


@pytest.mark.parametrize("names", [("p_a",), ("p_a", "p_b"), tuple(RAILS)], ids=["one rail", "two", "all"])
def test_each_reading_with_a_rail_is_checked_against_it_however_many_there_are(names):
    sup = Supervisor(QUIET, {n: RAILS[n] for n in names})
    s = reading()
    sup.on_sample(s, 0.0)
    assert sup.invalid == 0 and sup.state == S.DISABLED
    for k, name in enumerate(names, 1):
        sup.on_sample(replace(s, **{name: RAILS[name][1]}), k * DT)
        assert sup.invalid == sensor_mask(name)
    sup.on_sample(replace(s, **{n: RAILS[n][0] for n in names}), 0.5)
    assert sup.invalid == sensor_mask(*names)


def test_the_law_is_the_float_one_unless_the_fixed_point_one_is_asked_for():
    from firmware_py.fixed_point import FixedPointForceController

    for rig, law in ((_rig_with(), ForceController), (_rig_with(fixed_point=True), FixedPointForceController)):
        rig.request(enable=True, hold=True, hydraulic_request="high")
        rig.step(reading(), 2)
        assert rig.state == S.HOLD and type(rig.sup.controller) is law


def test_a_law_the_firmware_cannot_build_is_refused_with_the_configurations_words():
    rig = _rig_with(QUIET.with_changes(kv_adaptation=replace(QUIET.kv_adaptation, enabled=True)), fixed_point=True)
    rig.request(enable=True, hold=True, hydraulic_request="high", law="ff")
    rig.step(reading(), 3)
    assert rig.state == S.DISABLED and rig.sup.refused == (Request.ENABLE, RefusalReason.CONFIG)
    refusal = [line for line in rig.said if line.startswith("firmware: refused enable: config (")]
    assert len(refusal) == 1 and "gains.ff.kv_adaptation.enabled" in refusal[0]
    assert "the fixed-point law has no k_v adaptation yet" in refusal[0]


def test_enable_takes_the_law_switch_and_feedback_of_the_request():
    rig = _rig_with(QUIET.with_changes(feedback="cell", switch="valve"))
    rig.request(enable=True, hold=True, hydraulic_request="high", law="comp2", switch="reference",
                feedback="pressure")
    s = reading(12e3, residual=4e3)  # the cell reads 4 kN more than the chambers carry
    rig.step(s, 2)
    assert rig.state == S.HOLD
    assert (rig.sup.config.law, rig.sup.config.switch, rig.sup.config.feedback) == ("comp2", "reference", "pressure")
    assert rig.sup.last_force == pytest.approx(CONFIG.area_a * (s.p_a - CONFIG.alpha * s.p_b), rel=1e-12)


def test_re_enabling_with_the_same_law_keeps_the_detectors_and_a_new_law_gets_new_ones():
    rig = closed()
    before = list(rig.sup.detectors)
    rig.request(enable=False)
    rig.step(reading())
    rig.request(enable=True)
    rig.step(reading())
    assert rig.state == S.HOLD and all(a is b for a, b in zip(rig.sup.detectors, before, strict=True))
    rig.request(enable=False)
    rig.step(reading())
    rig.request(enable=True, law="comp1")
    rig.step(reading())
    assert rig.state == S.HOLD and not any(a is b for a, b in zip(rig.sup.detectors, before))


def test_the_detectors_rebuilt_by_a_law_change_find_the_supply_still_armed():
    """A pressure order broken from the very sample of an enable that changes the law is counted
    from that sample: the rebuilt supply window keeps the power level it had entered."""
    rig = Rig(hydraulic_request="high")
    rig.step(reading(), 5)
    assert rig.sup.supply.armed
    broken = reading(p_a=250 * BAR + 2 * SC.pressure_order.tolerance, p_b=100 * BAR)
    assert QUIET.law == "comp1"
    detectors = rig.sup.detectors
    rig.request(enable=True, hold=True, law="pi")  # a law change: the detectors are built anew
    rig.step(broken)
    assert rig.state == S.HOLD and rig.sup.detectors is not detectors
    assert rig.sup.present & bit(FaultCode.PRESSURE_ORDER)


def test_the_sample_that_closes_the_loop_starts_from_a_closed_unsaturated_valve():
    rig = closed()  # the first sample of the supervisor closes the loop
    assert rig.sup.present & bit(FaultCode.VALVE_SATURATION) == 0
    rig.request(enable=False)
    rig.step(reading(), 2)
    rig.request(enable=True)
    rig.step(reading())
    assert rig.state == S.HOLD and rig.sup.present & bit(FaultCode.VALVE_SATURATION) == 0


def test_a_piston_moving_while_the_valve_is_closed_does_not_make_its_readings_frozen():
    """The specimen pushes the piston of a disabled actuator: p_A, p_B and F_cell stay the same
    sample after sample, but nothing the valve did moved it."""
    rig = Rig(hydraulic_request="high")
    rig.step(reading())
    rig.step(lambda r: r.moving(2 * SC.frozen_sensor.min_velocity), 3 * SC.frozen_sensor.samples)
    assert (rig.state, rig.sup.first_out, rig.sup.present) == (S.DISABLED, FaultCode.NONE, 0)


def test_a_saturated_law_counts_as_valve_saturation_where_the_soft_limit_narrows_its_command():
    sl = SC.soft_limits
    x_p = -sl.envelope + 0.5 * sl.zone  # half the zone left towards -L/2: at most half the opening
    rig = closed(first=reading(x_p=x_p))
    rig.sup.controller = FakeLaw(rig.sup.controller, u_v=1.0, saturated=True)
    n = round(SC.valve_saturation.upper / DT)
    c = rig.step(reading(x_p=x_p))
    assert c.u_v == pytest.approx(0.5) and rig.sup.soft_limit_active and rig.sup.last_output is c.output
    rig.step(reading(x_p=x_p), n + 1)
    assert FaultCode.VALVE_SATURATION in rig.sup.latched


def test_without_a_spool_monitor_the_spool_model_follows_the_commands():
    rig = _rig_with(derived=sensor_mask("x_v"))
    rig.request(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading())
    rig.sup.controller = FakeLaw(rig.sup.controller, u_v=0.5)
    rig.step(reading(), 50)  # 50 ms: several time constants of the valve
    assert rig.sup.predicted_spool() == pytest.approx(0.5, abs=0.01)


def test_the_supply_window_stays_quiet_while_off_and_arms_once_p_s_entered_the_window():
    settle = round(SC.supply_window.settle_s / DT) + SC.supply_window.persistence + 5
    off = Rig()
    off.step(reading(), settle)
    assert (off.state, off.sup.first_out, off.sup.supply.armed) == (S.DISABLED, FaultCode.NONE, False)
    for level, p_s in (("high", 250 * BAR), ("low", SC.supply_window.low_pressure)):
        rig = Rig(hydraulic_request=level)
        rig.step(reading(p_s=p_s), settle)
        assert (rig.sup.first_out, rig.sup.power.name.lower(), rig.sup.supply.armed) == (FaultCode.NONE, level, True)


def test_a_refused_power_request_names_the_invalid_readings_and_waits_for_a_new_request():
    rig = Logged()
    rig.step(reading())
    rig.request(hydraulic_request="high")
    rig.step(replace(reading(), p_a=RAILS["p_a"][1], p_b=RAILS["p_b"][0]))
    assert rig.sup.refused == (Request.POWER_ON, RefusalReason.FEEDBACK_INVALID)
    assert "firmware: refused power_on: feedback_invalid (invalid p_a, p_b)" in rig.said
    rig.step(reading(), 5)  # the readings are back, the request has not changed
    assert rig.sup.power == PowerLevel.OFF
    rig.request(hydraulic_request="off")
    rig.request(hydraulic_request="high")
    rig.step(reading())
    assert rig.sup.power == PowerLevel.HIGH


@pytest.mark.parametrize("law, granted", [("pi", True), ("comp1", False)])
def test_the_readings_power_on_needs_are_those_of_the_requested_law(law, granted):
    """p_T is read by the compensating laws only (the configuration's own law is comp1)."""
    rig = Rig(law=law)
    rig.step(reading())
    rig.request(hydraulic_request="high")
    rig.step(at_rail("p_t"))
    assert rig.sup.power == (PowerLevel.HIGH if granted else PowerLevel.OFF)


def test_a_request_withdrawn_during_init_leaves_nothing_refused():
    rig = Rig(enable=True, hold=True, hydraulic_request="high")
    assert rig.sup.refused == (Request.ENABLE, RefusalReason.NOT_READY)
    rig.request(enable=False)
    rig.step(reading())
    assert (rig.state, rig.sup.refused) == (S.DISABLED, (Request.NONE, RefusalReason.NONE))


def test_a_restarted_firmware_keeps_reporting_the_missing_enable_edge_after_init():
    rig = Logged()
    rig.sup = Supervisor(QUIET, RAILS, log=rig.out)  # no Enable = 0 seen
    rig.request(enable=True, hold=True, hydraulic_request="high")
    rig.step(at_rail("p_a"))
    rig.step(reading(), 2)
    assert (rig.state, rig.sup.refused) == (S.DISABLED, (Request.ENABLE, RefusalReason.NEEDS_ENABLE_EDGE))


def test_two_needed_readings_at_their_rails_with_the_loop_closed_are_both_named():
    rig = _held_at(0.0)
    rig.step(replace(reading(), p_a=RAILS["p_a"][1], v_p=RAILS["v_p"][0]))
    assert rig.sup.trips[-1].detail == "invalid reading of p_a, v_p (at or beyond the transducer's rail)"


def test_an_activation_with_a_needed_reading_invalid_is_refused_before_the_interlock_of_that_sample():
    rig = _held_at(0.0)
    rig.request(hold=False)
    rig.step(at_rail("p_a"))
    assert "firmware: refused activate: feedback_invalid (invalid p_a)" in rig.said
    assert S.ACTIVE not in [target for *_, target in rig.sup.machine.history]
    assert rig.state == S.FAULT_DISABLED and rig.sup.first_out == FaultCode.SENSOR_RANGE


def test_an_unknown_program_is_refused_with_the_programs_that_are_loaded():
    from firmware_py.program import default_library

    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=99)
    rig.step(reading(), 2)
    rig.request(hold=False)
    rig.step(reading())
    loaded = ", ".join(map(str, default_library().ids))
    assert f"firmware: refused activate: config (no test program 99 is loaded (loaded: {loaded}))" in rig.said


def _played(rig: Logged, n: int) -> list[float]:
    """The setpoints of n samples of a loop whose force follows them exactly [N]."""
    rig.step(_following, n)
    return [c.f_ref for c in rig.commands[-n:]]


def test_a_program_with_the_bench_pcs_parameters_plays_them_and_starts_afresh_when_they_change():
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=1, program_parameters=True)
    rig.sup.on_bench_reference(BenchReference(amplitude=10e3, frequency=2.0, offset=2e3))
    rig.step(reading(), 2)
    rig.request(hold=False)
    played = _played(rig, 1000)  # two periods of the bench PC's 2 Hz
    assert max(played) == pytest.approx(12e3, rel=1e-3) and min(played) == pytest.approx(-8e3, rel=1e-3)
    runner = rig.sup.runner
    rig.request(hold=True)
    rig.step(_following, 2)
    rig.sup.on_bench_reference(BenchReference(amplitude=5e3, frequency=2.0, offset=2e3))
    rig.request(hold=False)
    rig.step(_following, 2)  # (the helper below cannot: this rig's first ACTIVE is measured above)
    assert rig.sup.runner is not runner and "firmware: active: reference scenario (goes on)" not in rig.said


def test_a_held_program_goes_on_after_a_change_of_the_bench_pc_parameters_it_does_not_use():
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=1)
    runner = _played_held_and_active_again(rig, 300, meanwhile=lambda: rig.sup.on_bench_reference(
        BenchReference(amplitude=5e3, frequency=3.0, offset=1e3)))
    assert rig.sup.runner is runner and "firmware: active: reference scenario (goes on)" in rig.said


def test_a_bench_pc_sine_goes_on_with_the_same_parameters_and_starts_afresh_with_others():
    rig = _with_programs(enable=True, hold=True, reference_mode="sine", scenario_id=11)
    rig.sup.on_bench_reference(BenchReference(amplitude=10e3, frequency=2.0, offset=0.0))
    first = _played_held_and_active_again(rig, 300)
    assert rig.sup.program_id == 0 and rig.sup.amplitude is None  # a sine the bench PC shaped, not program 11
    assert rig.sup.runner is first
    rig.request(hold=True)
    rig.step(_following, 2)
    rig.sup.on_bench_reference(BenchReference(amplitude=12e3, frequency=2.0, offset=0.0))
    rig.request(hold=False)
    rig.step(_following, 2)
    assert rig.sup.runner is not first


def test_active_again_after_a_block_ends_pause_resumes_the_program(tmp_path):
    from firmware_py.program import ProgramLibrary

    (tmp_path / "pause.toml").write_text("""id = 21
[[segment]]
type = "block"
repeat = 1
end = "hold"
[[segment.segment]]
type = "ramp"
to_kn = 5.0
time_s = 0.1
[[segment]]
type = "ramp"
to_kn = 0.0
time_s = 0.1
""")
    rig = _rig_with(programs=ProgramLibrary.from_paths([tmp_path]))
    rig.request(enable=True, hold=True, hydraulic_request="high", reference_mode="scenario", scenario_id=21)
    rig.step(reading(), 2)
    rig.request(hold=False)
    rig.step(_following, 150)
    assert rig.sup.runner.state == ProgramState.PAUSED  # at the last value of the ramp (4.95 kN)
    assert [c.f_ref for c in rig.commands[-20:]] == [pytest.approx(4.95e3)] * 20
    rig.request(hold=True)
    rig.step(_following, 3)
    rig.request(hold=False)
    played = _played(rig, 50)
    assert rig.sup.runner.state == ProgramState.RUNNING and played[-1] == pytest.approx(2.5e3, rel=0.05)


def test_a_program_stop_tapers_over_the_configured_stop_time():
    taper = 0.25
    config = QUIET.with_changes(safety=replace(QUIET.safety, stop_taper_s=taper))
    from firmware_py.program import default_library

    rig = _rig_with(config, programs=default_library())
    rig.request(enable=True, hold=True, hydraulic_request="high", reference_mode="scenario", scenario_id=1)
    _playing(rig, 300)
    rig.request(stop_program=True)
    rig.step(_following, round(taper / DT) - 2)
    assert rig.sup.runner.state == ProgramState.TAPER_OUT
    rig.step(_following, 3)
    assert rig.sup.runner.state == ProgramState.STOPPED and rig.commands[-1].f_ref == 0.0


def test_a_program_stop_while_held_does_nothing_to_the_program():
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=1)
    _playing(rig, 300)
    rig.request(hold=True)
    rig.step(_following, 2)
    rig.request(stop_program=True)
    rig.step(_following, 5)
    assert rig.sup.runner.state == ProgramState.RUNNING and "firmware: program stop: tapering to 0 N" not in rig.said


def test_amplitude_control_gives_the_law_its_corrected_rate_keeps_the_programs_own_and_stops_at_zero():
    """A loop whose force follows at 95 % and 500 N high: the correction raises the command's
    amplitude and offsets it; the law gets the corrected command and its rate, the record the
    program's own sine (30 kN); a program stop tapers the corrections too, to exactly 0 N."""
    rig = _with_programs(enable=True, hold=True, reference_mode="scenario", scenario_id=11)
    given = []

    class Recording(FakeLaw):
        def step(self, s, f_ref, rate):
            given.append((f_ref, rate))
            return super().step(s, f_ref, rate)

    rig.step(reading(), 2)
    rig.sup.controller = Recording(rig.sup.controller)
    rig.request(hold=False)
    programs = []
    for _ in range(4000):
        rig.step(lambda r: reading(0.95 * r.sup.f_ref + 500.0))
        programs.append(rig.sup.f_program)
    assert rig.sup.amplitude.g > 1.0 and rig.sup.amplitude.d != 0.0
    assert max(programs[-1000:]) == pytest.approx(30e3, rel=1e-4)
    assert max(c.f_ref for c in rig.commands[-1000:]) > 30.5e3
    k = len(given) - 300
    numeric = (given[k + 1][0] - given[k - 1][0]) / (2 * DT)
    assert given[k][1] == pytest.approx(numeric, rel=1e-3, abs=1.0)
    rig.request(stop_program=True)
    rig.step(lambda r: reading(0.95 * r.sup.f_ref + 500.0), round(SC.stop_taper_s / DT) + 5)
    assert rig.sup.runner.state == ProgramState.STOPPED and rig.commands[-1].f_ref == 0.0


def test_active_from_a_position_hold_goes_back_to_force_control_bumplessly_at_the_measured_force():
    rig = Logged(POSITION_HOLD, enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(12e3, x_p=0.01), 3)
    assert rig.sup.position_hold and rig.sup.hold_position == 0.01  # the position of the sample that closed it
    resets = []

    class Resetting(FakeLaw):
        def reset(self, f_measured: float) -> None:
            resets.append(f_measured)
            super().reset(f_measured)

    rig.sup.controller = Resetting(rig.sup.controller)
    rig.request(hold=False)
    c = rig.step(reading(15e3, x_p=0.01))
    assert rig.state == S.ACTIVE and not rig.sup.position_hold and c.output is not None
    assert resets == [rig.sup.last_force] and rig.sup.last_force == pytest.approx(15e3, rel=1e-3)
    assert rig.sup.hold_force == rig.sup.last_force and c.f_ref == pytest.approx(rig.sup.last_force, abs=1e-6)


def test_a_stop_from_a_position_hold_tapers_from_the_measured_force():
    """The specimen crept from 12 to 15 kN while the position was held: the stop starts at 15 kN."""
    rig = Logged(POSITION_HOLD, enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(12e3), 3)
    rig.step(reading(15e3), 3)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.STOP)
    c = rig.step(reading(15e3))
    n = round(SC.stop_taper_s / DT)
    assert not rig.sup.position_hold
    assert c.f_ref == pytest.approx(_raised_cosine_taper(rig.sup.last_force, 1, n), rel=1e-9)
    assert c.f_ref == pytest.approx(15e3, rel=2e-3)


def test_a_stop_taper_shorter_than_a_period_ends_in_the_next_sample():
    config = QUIET.with_changes(safety=replace(QUIET.safety, stop_taper_s=0.4 * DT))
    rig = Logged(config, enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(10e3), 3)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.STOP)
    c = rig.step(reading(10e3))
    assert (rig.state, c.f_ref, c.enable) == (S.FAULT_HOLD, 0.0, True)


def test_a_hold_reaction_is_recorded_at_the_time_of_the_fault():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    before = len(rig.sup.machine.history)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", 0.75, action=TripAction.HOLD)
    assert [(t, target) for t, _, _, target in rig.sup.machine.history[before:]] == [
        (0.75, S.FAULT_REACTION), (0.75, S.FAULT_HOLD)]


def test_enable_low_in_fault_hold_disables_the_valve_in_that_sample():
    rig = Logged(enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(), 3)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.HOLD)
    rig.step(reading())
    assert rig.state == S.FAULT_HOLD
    rig.request(enable=False)
    c = rig.step(reading())
    assert (rig.state, c.u_v, c.enable) == (S.FAULT_DISABLED, 0.0, False)


def test_a_reset_with_nothing_latched_or_during_a_stop_taper_changes_nothing():
    held = _held_at(0.0)
    held.reset()
    c = held.step(reading())
    assert held.state == S.HOLD and c.enable and "firmware: fault reset by the bench PC" not in held.said
    stop = _logged_stop()
    stop.step(reading())
    stop.reset()
    c = stop.step(reading())
    assert (stop.state, stop.sup.first_out, c.enable) == (S.FAULT_REACTION, FaultCode.BENCH_PC_TIMEOUT, True)
    assert stop.sup.latched == {int(FaultCode.BENCH_PC_TIMEOUT)}
    assert "firmware: fault reset by the bench PC" not in stop.said


def test_a_reset_is_refused_while_the_first_detectors_cause_persists():
    """FaultCode 32 (force upper, the stop action): the loop holds 0 N but the force stays beyond."""
    assert FaultCode.FORCE_UPPER == FIRST_DETECTOR and SC.force.upper_action == TripAction.STOP
    rig = _held_at(0.0)
    beyond = reading(1.05 * SC.force.upper)
    rig.step(beyond, round(SC.stop_taper_s / DT) + 2)
    assert rig.state == S.FAULT_HOLD and rig.sup.first_out == FaultCode.FORCE_UPPER
    rig.reset()
    rig.step(beyond)
    assert rig.state == S.FAULT_HOLD and rig.sup.refused == (Request.RESET, RefusalReason.CAUSE_PRESENT)
    assert "firmware: refused reset: cause_present (force_upper still present)" in rig.said


def test_a_range_fault_is_present_again_when_its_reading_goes_back_to_the_rail():
    rig = _held_at(0.0)
    rig.step(at_rail("p_a"))
    rig.step(reading())  # a valid sample: the cause had cleared ...
    rig.step(at_rail("p_a"))  # ... and is back
    rig.reset()
    assert rig.state == S.FAULT_DISABLED and rig.sup.refused == (Request.RESET, RefusalReason.CAUSE_PRESENT)


def test_a_refused_reset_names_every_cause_still_present():
    rig = _held_at(0.0)
    tank = reading(p_t=CONFIG.p_t + 2 * SC.supply_window.tank_tolerance)
    rig.step(tank, SC.supply_window.persistence + 1)
    assert rig.sup.first_out == FaultCode.SUPPLY_WINDOW
    rig.sup.fault(FaultCode.SENSOR_RANGE, "p_A out of its range", rig.now)
    rig.step(replace(tank, p_a=RAILS["p_a"][1]))
    rig.reset()
    assert "firmware: refused reset: cause_present (sensor_range, supply_window still present)" in rig.said


def test_trip_details_give_their_figures_to_the_last_digit_shown():
    """Values chosen where a scale off by 0.1 % (kN, mm) or 0.001 % (bar) changes the digits."""
    cell = _held_at(0.0)
    cell.step(reading(0.0, residual=120e3), SC.cell_plausibility.persistence)
    assert cell.sup.trips[-1].detail == "cell_plausibility: F_cell - model = +120.0 kN"
    brk = _held_at(60e3, x_p=0.2)
    drop = reading(15e3, x_p=0.2)
    brk.step(drop)
    assert brk.sup.trips[-1].detail.startswith(f"specimen_break: F_cell = +{drop.f_cell / 1e3:.2f} kN (peak ")
    assert brk.sup.trips[-1].detail.endswith("x_p = 200.0 mm, v_p = 0.000 m/s")
    assert f"{drop.f_cell / 1e3:.2f}" != f"{drop.f_cell / 1001:.2f}"
    motion = _held_at(0.0)
    motion.step(reading(0.0), SC.motion_consistency.window)
    motion.step(reading(0.0, x_p=0.012), SC.motion_consistency.persistence)
    assert motion.sup.trips[-1].detail == "motion_consistency: x_p against the integral of v_p differs by +12.00 mm"
    limit = _held_at(0.0)
    s = reading(p_a=150.05005 * BAR, p_b=100.05005 * BAR, p_s=250.05005 * BAR, x_p=1.01 * SC.position.upper)
    limit.step(s)
    force = CONFIG.area_a * (s.p_a - CONFIG.alpha * s.p_b)
    assert f"{force / 1e3:.2f}" == "37.71"
    assert limit.sup.trips[-1].detail == ("position_upper at F = 37.71 kN, x_p = 323.2 mm, v_p = 0.000 m/s, "
                                          "p_A = 150.1, p_B = 100.1, p_S = 250.1 bar, x_v = 0.000")
    low = Logged(enable=True, hold=True, hydraulic_request="high")
    low.step(reading(p_s=200.05005 * BAR), 2)
    assert "firmware: refused enable: supply_not_at_pressure (p_S = 200.1 bar)" in low.said


def test_with_the_loop_open_the_setpoint_and_the_programs_reference_are_zero():
    fresh = Supervisor(QUIET, RAILS)
    fresh.on_sample(at_rail("p_a"), 0.0)  # INIT: no setpoint computed yet
    assert (fresh.f_ref, fresh.f_program, fresh.f_program_rate) == (0.0, 0.0, 0.0)
    rig = _held_at(12e3)
    assert rig.sup.f_ref == pytest.approx(12e3, rel=1e-3)
    rig.request(enable=False)
    rig.step(reading(12e3))
    assert rig.state == S.DISABLED
    assert (rig.sup.f_ref, rig.sup.f_program, rig.sup.f_program_rate) == (0.0, 0.0, 0.0)


def test_a_load_cell_drop_with_the_loop_open_is_no_specimen_break():
    """The operator unloads a specimen by hand with the actuator disabled."""
    rig = Rig(hydraulic_request="high")
    rig.step(reading(60e3), 5)
    rig.step(reading(10e3), 5)
    assert (rig.state, rig.sup.first_out, rig.sup.present) == (S.DISABLED, FaultCode.NONE, 0)


def test_power_on_with_load_cell_feedback_requested_needs_the_load_cell():
    rig = Rig(law="pi", feedback="cell")
    rig.step(reading())
    rig.request(hydraulic_request="high")
    rig.step(at_rail("f_cell"))
    assert rig.sup.power == PowerLevel.OFF and rig.sup.refused == (Request.POWER_ON, RefusalReason.FEEDBACK_INVALID)


def test_the_stop_taper_rate_scales_with_the_configured_taper_time():
    taper = 0.5
    config = QUIET.with_changes(safety=replace(QUIET.safety, stop_taper_s=taper))
    rates = []

    class Recording(FakeLaw):
        def step(self, s, f_ref, rate):
            rates.append(rate)
            return super().step(s, f_ref, rate)

    start = 20e3
    rig = Logged(config, enable=True, hold=True, hydraulic_request="high")
    rig.step(reading(start), 3)
    rig.sup.controller = Recording(rig.sup.controller)
    rig.sup.fault(FaultCode.BENCH_PC_TIMEOUT, "silent", rig.now, action=TripAction.STOP)
    n = round(taper / DT)
    rig.step(reading(start), n // 2 + 1)
    assert rates[n // 2 - 1] == pytest.approx(-start * math.pi / (2 * taper), rel=1e-3)
