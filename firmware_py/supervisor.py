"""The supervisor: bench states, requests, detectors and reactions between the force loop and
the valve. Pure: samples and bench PC requests in (with the time passed in), the valve command
out; no I/O, no clock.

Per sample, in this order (firmware_py/SAFETY.md has the whole story):
1. validity: every reading finite and strictly inside its transducer's rails (the DBC's range);
2. the bench PC's request (DISABLED / HOLD / ACTIVE, power, reset) moves the state machine where
   its guards allow; a refused request is reported with its reason and needs a new request;
3. the setpoint of the state: the reference (ACTIVE), the held force or position (HOLD,
   FAULT_HOLD), the stop taper (FAULT_REACTION);
4. every detector sees the sample; a trip latches, the first-out cause is kept, and the
   action's reaction starts at once (so the command of *this* sample is already the safe one);
5. the command: the force law (or the position hold) at the setpoint, shaped by the soft position
   limits, guarded; u_v = 0 with the driver disabled whenever the loop is open.

The per-sample path reads the state machine's state directly, checks the readings against their
rails in one pass, keeps the required-readings masks cached and builds one Inputs (reused) and
one Command per sample.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from operator import attrgetter, lt

from dbc.frames import BenchCommand, BenchReference
from dbc.vocabulary import BenchState, FaultCode, PowerLevel, ProgramState, RefusalReason, Request, TripAction
from firmware_py import detectors as det
from firmware_py.amplitude_control import AmplitudePhaseController, PeakValleyCompensator
from firmware_py.bench_states import BenchStateMachine, Event
from firmware_py.controller_config import UNTUNED_FEEDBACK, ControllerConfig
from firmware_py.force_loop import FAULT_NONE, ControlOutput, SensorSample, feedback_force
from firmware_py.laws import make_controller
from firmware_py.records import record_maker
from firmware_py.program import ProgramLibrary
from firmware_py.program_runner import ProgramRunner
from firmware_py.reference import _raised_cosine
from firmware_py.reference_programs import ReferenceSelectionError, reference_from_bench

_POWER = {"off": PowerLevel.OFF, "low": PowerLevel.LOW, "high": PowerLevel.HIGH}
S = BenchState
_LOOP_CLOSED = (S.HOLD, S.ACTIVE, S.FAULT_REACTION, S.FAULT_HOLD)
_TRACKING = (S.HOLD, S.ACTIVE)


@functools.cache
def required_readings(law: str, switch: str, feedback: str) -> int:
    """Inputs.invalid bits of the readings the law and the safety functions need to close the
    loop: the feedback, what the compensator and the feed-forward read, x_p and v_p (soft limits,
    position and velocity limits)."""
    names = ["x_p", "v_p"] + (["f_cell"] if feedback == "cell" else ["p_a", "p_b"])
    if law != "pi":
        names += ["p_a", "p_s", "p_t"] + (["p_b"] if law == "comp2" or law == "ff" else [])
        if switch == "spool":
            names.append("x_v")
    return det.mask(*names)


def _amplitude_control(kind: str, config: ControllerConfig) -> PeakValleyCompensator | AmplitudePhaseController | None:
    """A program's amplitude control (firmware_py/program.py AMPLITUDE_CONTROLS), None for "off"."""
    if kind == "peak_valley":
        return PeakValleyCompensator(config.amplitude_control)
    if kind == "amplitude_phase":
        return AmplitudePhaseController(config.amplitude_control, config.dt)
    return None


@dataclass(frozen=True, slots=True)
class Command:
    """What goes to the valve driver for one sample, and why."""

    u_v: float  # [-1, 1]
    enable: bool
    output: ControlOutput | None  # the law's info record (None with the loop open)
    f_ref: float  # the setpoint of this sample [N] (0 with the loop open)


_command = record_maker(Command)  # Command(u_v, enable, output, f_ref), built 2-3x faster


@dataclass(frozen=True, slots=True)
class TripRecord:
    code: int
    action: TripAction
    sample: int  # the supervisor's sample count at the trip
    detail: str


class Supervisor:
    """The firmware's pure core; see the module docstring. ``config``: the controller file
    (safety included); ``rails``: per reading (SI) the values at or beyond which it is invalid."""

    def __init__(self, config: ControllerConfig, rails: dict[str, tuple[float, float]], *,
                 fixed_point: bool = False, now: float = 0.0, log=None, derived: int = 0,
                 programs: ProgramLibrary | None = None):
        self.base_config = config
        self.derived = derived  # readings the rig has no transducer for (v_p from x_p, x_v from the model)
        self._use_config(config)
        names = tuple(rails)  # the readings checked against their rails, in one pass
        self._readings = attrgetter(*names) if len(names) > 1 else (lambda s: (getattr(s, names[0]),))
        self._rail_lo = tuple(lo for lo, _ in rails.values())
        self._rail_hi = tuple(hi for _, hi in rails.values())
        self._rail_bits = tuple(1 << det.SENSOR_BITS[name] for name in names)
        self.fixed_point = fixed_point
        self.log = log
        self.machine = BenchStateMachine(now)
        self.machine.fire(Event.INITIALISED, now)
        self.samples = 0
        self.power = PowerLevel.OFF
        self.first_out = FaultCode.NONE
        self.trip_action = TripAction.NONE
        self.trips: list[TripRecord] = []
        self.latched: set[int] = set()
        self.refused = (Request.NONE, RefusalReason.NONE)
        self.invalid = 0
        self.present = 0
        self.soft_limit_active = False
        self.controller = None
        self.programs = programs  # the test programs, by id (None: none loaded)
        self.runner: ProgramRunner | None = None  # what ACTIVE plays
        self.amplitude: PeakValleyCompensator | AmplitudePhaseController | None = None  # the program's amplitude control
        self.program_id = 0  # the runner's program file id (0: a reference the bench PC shaped)
        self._selection: tuple | None = None  # the bench PC's selection the runner plays
        self.bench_reference = BenchReference(amplitude=0.0, frequency=1.0, offset=0.0)
        self.hold_force = 0.0
        self.hold_position = 0.0
        self.position_hold = False
        self._taper: tuple[float, int, int] | None = None  # (from [N], start sample, length): set by the STOP
        # trip that enters FAULT_REACTION, read only in that state (every other trip leaves it at once)
        self._u_prev = 0.0
        self._saturated_prev = False
        self.last_output: ControlOutput | None = None
        self.last_force = 0.0
        self.f_ref = 0.0  # what the force loop is given [N] (the program's, amplitude-controlled)
        self._f_ref_rate = 0.0
        self.f_program = 0.0  # the program's own F_ref [N] (before the amplitude control): the one to track
        self.f_program_rate = 0.0  # its rate [N/s]
        self._uncorrected: tuple[float, float] | None = None
        self._requested = S.DISABLED
        self._request_cmd: BenchCommand | None = None
        self._blocked = False  # the request was refused (or a reset consumed it): not retried until it changes
        self._power_request = PowerLevel.OFF
        self._power_blocked = False  # the same for the power request
        self._reset_prev = False
        self._seen_enable_low = False  # the loop arms only on a rising Enable this process has seen
        self._sample_ok_since_fault = False
        self._inputs = det.Inputs(s=None)
        self._build_detectors(config)

    # -- configuration ------------------------------------------------------------------------
    def _build_detectors(self, config: ControllerConfig) -> None:
        self.limits = det.limit_detectors(config)
        self.specimen_break = det.SpecimenBreak(config)
        self.cell = det.CellPlausibility(config)
        self.frozen = det.FrozenSensor(config)
        self.motion = det.MotionConsistency(config)
        self.supply = det.SupplyWindow(config)
        self.order = det.pressure_order(config)
        spool_measured = not self.derived & det.mask("x_v")
        self.spool = det.SpoolFollowing(config, measured=spool_measured)
        self.flow = det.FlowBalance(config)
        self.saturation = det.ValveSaturation(config)
        # Evaluation order = first-out order within one sample: the most specific cause first. A
        # comparison of a derived reading with what it is derived from proves nothing: left out.
        self.detectors = [d for d in (self.specimen_break, self.supply, self.order, det.LimitDetectors(self.limits),
                                      self.spool if spool_measured else None,
                                      None if self.derived & det.mask("v_p") else self.motion,
                                      self.frozen, self.cell, self.saturation, self.flow) if d is not None]
        self.supply.command(self.power)

    def _use_config(self, config: ControllerConfig) -> None:
        """The controller configuration in force, and the constants the sample path takes from it."""
        self.config = config
        self._cell_feedback = config.feedback == "cell"  # feedback_force's choice and constants
        self._area_a, self._area_b, self._alpha = config.area_a, config.area_b, config.alpha
        sl = config.safety.soft_limits
        self._soft_limits = (sl.envelope, sl.zone, sl.braking_time)

    def predicted_spool(self) -> float:
        """The valve model's spool position at this sample [-] (the x_v of a rig without a spool
        position monitor): the response of eq 4.11 to the commands sent so far."""
        return self.spool.model.x

    @property
    def state(self) -> BenchState:
        return self.machine.state

    # -- the bench PC ---------------------------------------------------------------------------
    def on_bench_command(self, cmd: BenchCommand, now: float) -> None:
        """The bench PC's request (a level: it is sent every 100 ms); acted on at the next sample,
        except a reset, which is decided now."""
        self._request_cmd = cmd
        requested = S.DISABLED if not cmd.enable else (S.HOLD if cmd.hold else S.ACTIVE)
        if requested == S.DISABLED:
            self._seen_enable_low = True
        if requested != self._requested:
            self._requested, self._blocked = requested, False
        power = _POWER[cmd.hydraulic_request]
        if power != self._power_request:
            self._power_request, self._power_blocked = power, False
        if cmd.reset_fault and not self._reset_prev:
            self._reset(now)
        self._reset_prev = cmd.reset_fault
        if requested != S.DISABLED and not self._seen_enable_low:
            self._refuse(Request.ENABLE, RefusalReason.NEEDS_ENABLE_EDGE, "this firmware arms only on an Enable "
                         "it has seen rise: send Enable = 0 first (a restarted firmware stays DISABLED)")
        elif self.state == S.INIT and requested != S.DISABLED:  # pending until the first valid sample
            self.refused = (Request.ENABLE, RefusalReason.NOT_READY)

    def on_bench_reference(self, ref: BenchReference) -> None:
        self.bench_reference = ref

    def _refuse(self, request: Request, reason: RefusalReason, why: str) -> None:
        if self.refused != (request, reason):
            self._say(f"refused {request.name.lower()}: {reason.name.lower()} ({why})")
        self.refused = (request, reason)

    def _reset(self, now: float) -> None:
        if not self.machine.faulted or self.state == S.FAULT_REACTION:
            return
        present = [code for code in sorted(self.latched) if self.cause_present(code)]
        if present:
            self._refuse(Request.RESET, RefusalReason.CAUSE_PRESENT,
                         f"{', '.join(FaultCode(c).name.lower() for c in present)} still present")
            return
        self.machine.fire(Event.RESET, now)
        self._say("fault reset by the bench PC")
        self.first_out, self.trip_action = FaultCode.NONE, TripAction.NONE
        self.latched.clear()
        self.refused = (Request.NONE, RefusalReason.NONE)
        self._blocked = self._requested != S.DISABLED  # a request to close the loop needs its edge again
        self._power_blocked = self._power_request != PowerLevel.OFF
        self.controller = None

    def cause_present(self, code: int) -> bool:
        """Whether a latched cause persists (a reset is refused while one does)."""
        if code >= det.FIRST_DETECTOR and code != FaultCode.INTERNAL:
            return bool(self.present & det.bit(FaultCode(code)))
        if code in (FaultCode.SENSOR_TIMEOUT, FaultCode.SENSOR_E2E, FaultCode.SAMPLE_SEQUENCE):
            return not self._sample_ok_since_fault
        if code in (FaultCode.SENSOR_RANGE, FaultCode.NON_FINITE):
            return bool(self.invalid) or not self._sample_ok_since_fault
        return False  # bench PC (a reset frame proves it is back), loop overrun, internal

    # -- faults from outside the sample path (timeouts, frame checks) ---------------------------
    def fault(self, code: FaultCode, why: str, now: float, action: TripAction | None = None) -> None:
        """Latch a fault found by the outer layers (timeouts, frame checks, loop health): an
        interlock unless ``action`` says otherwise (the bench PC's timeout: its configured action)."""
        self._trip(code, TripAction.INTERLOCK if action is None else action, why, now)

    def _trip(self, code: int, action: TripAction, why: str, now: float) -> None:
        if action == TripAction.NONE:
            return
        self.latched.add(int(code))
        if not self.machine.faulted:
            self.first_out, self.trip_action = FaultCode(code), action
            self._sample_ok_since_fault = False
            self.trips.append(TripRecord(int(code), action, self.samples, why))
            self._say(f"FAULT {FaultCode(code).name.lower()} ({int(code)}), {action.name.lower()}: {why}")
        elif action <= self.trip_action or self.state == S.FAULT_DISABLED:
            return
        else:  # a more severe trip while a reaction runs or while holding: escalate
            self.trip_action = action
            self.trips.append(TripRecord(int(code), action, self.samples, why))
            self._say(f"escalated to {action.name.lower()} by {FaultCode(code).name.lower()}: {why}")
        was_controlling = self.machine.loop_closed
        self.machine.fire(Event.FAULT, now)
        if action == TripAction.INTERLOCK or not was_controlling:
            self.machine.fire(Event.REACTION_DISABLE, now)
            if action == TripAction.INTERLOCK:
                self._set_power(PowerLevel.OFF)
                if self._power_request != PowerLevel.OFF:  # refused from now; _power_requests blocks it
                    self.refused = (Request.POWER_ON, RefusalReason.FAULT_LATCHED)
        elif action == TripAction.STOP:
            start = self.f_ref if not self.position_hold else self.last_force
            self._taper = (start, self.samples, max(1, round(self.config.safety.stop_taper_s / self.config.dt)))
            self.position_hold = False
        else:  # HOLD
            self._hold_here()
            self.machine.fire(Event.REACTION_HOLD, now)

    # -- one sample ------------------------------------------------------------------------------
    def on_sample(self, s: SensorSample, now: float) -> Command:
        """Sample k (complete and in sequence) -> the valve command that answers it."""
        self.samples += 1
        self.invalid = self._invalid_readings(s)
        if self.machine.state == S.INIT:
            if self.invalid:  # a pending request stays NOT_READY (on_bench_command); InvalidSensors says why
                return self._open()
            self.machine.fire(Event.SENSORS_VALID, now)
            if self.refused[1] == RefusalReason.NOT_READY:  # (the request may have been withdrawn since)
                self.refused = (Request.NONE, RefusalReason.NONE)
        # feedback_force(s, self.config), with the configuration's constants kept
        self.last_force = s.f_cell if self._cell_feedback else self._area_a * (s.p_a - self._alpha * s.p_b)
        x = self._inputs
        x.s = s  # before the requests: a hold they start holds this sample's position
        self._requests(s, now)
        if self.runner is not None:
            self._program_stop()
        x.f_fb, x.f_l = self.last_force, self._area_a * s.p_a - self._area_b * s.p_b
        x.invalid, x.u_prev, x.saturated_prev = self.invalid, self._u_prev, self._saturated_prev
        x.power, x.supply_armed = self.power, self.supply.armed
        self._setpoint_inputs(x)
        present = 0
        for detector in self.detectors:
            code = detector.update(x)
            while code:
                self._trip(code, detector.action(code), self._detail(detector, code, s), now)
                if self.machine.faulted:
                    self._setpoint_inputs(x)
                code = detector.resume(x)
            present |= detector.present
        self.present = present
        required = self._required()
        if self.invalid & required and self.machine.state in _LOOP_CLOSED:
            bad = [n for n in det.SENSOR_NAMES if self.invalid & required & det.mask(n)]
            finite = all(math.isfinite(getattr(s, n)) for n in bad)
            self._trip(FaultCode.SENSOR_RANGE if finite else FaultCode.NON_FINITE, TripAction.INTERLOCK,
                       f"invalid reading of {', '.join(bad)} (at or beyond the transducer's rail)", now)
        if not self.invalid:
            self._sample_ok_since_fault = True
        return self._command(s, now)

    def _invalid_readings(self, s: SensorSample) -> int:
        values = self._readings(s)
        if all(map(lt, self._rail_lo, values)) and all(map(lt, values, self._rail_hi)):
            return 0  # the common case, checked in C
        bits = 0
        for v, lo, hi, b in zip(values, self._rail_lo, self._rail_hi, self._rail_bits):
            if not lo < v < hi:  # NaN fails too
                bits |= b
        return bits

    def _required(self) -> int:
        c = self.config if self._request_cmd is None else self._request_cmd
        return required_readings(c.law, c.switch, c.feedback)

    def _setpoint_inputs(self, x: det.Inputs) -> None:
        state = self.machine.state
        x.loop_closed = state in _LOOP_CLOSED
        x.force_control = x.loop_closed and not self.position_hold
        x.tracking = state in _TRACKING and not self.position_hold
        x.powered = x.loop_closed or x.power != PowerLevel.OFF
        self._uncorrected = None
        self.f_ref, self._f_ref_rate = self._setpoint(x.f_fb) if x.loop_closed else (0.0, 0.0)
        self.f_program, self.f_program_rate = (self.f_ref, self._f_ref_rate) if self._uncorrected is None \
            else self._uncorrected
        x.f_ref = self.f_ref
        x.tracking_error = abs(x.f_ref - x.f_fb)

    def _setpoint(self, f_measured: float) -> tuple[float, float]:
        state = self.machine.state
        amplitude = self.amplitude
        if state == S.ACTIVE:
            if amplitude is None:
                return self.runner.step()
            runner = self.runner
            f_ref, rate = runner.step()
            self._uncorrected = (f_ref, rate)
            if runner.state == ProgramState.RUNNING:
                amplitude.observe(runner.cycles, f_ref, f_measured, rate)
            else:
                amplitude.interrupt()
            return amplitude.command(f_ref, rate, runner.scale)
        if amplitude is not None:
            amplitude.interrupt()  # frozen while it holds or reacts to a fault
        if state == S.FAULT_REACTION:
            start, k_start, n = self._taper
            w, dw = _raised_cosine((self.samples - k_start) / n)
            return start * (1.0 - w), -start * dw / (n * self.config.dt)
        return self.hold_force, 0.0

    # -- requests and their guards ---------------------------------------------------------------
    def _requests(self, s: SensorSample, now: float) -> None:
        if self._power_request != self.power:
            self._power_requests()
        want = self._requested
        if self._request_cmd is None or self._blocked:
            return
        if want != S.DISABLED and not self._seen_enable_low:
            return
        state = self.machine.state
        if state == want:  # already there: every branch below would do nothing
            return
        if want == S.DISABLED:
            if state in (S.HOLD, S.ACTIVE):
                self._say("disabled by the bench PC; valve to 0")
                self.machine.fire(Event.DISABLE, now)
            elif state == S.FAULT_HOLD:
                self.machine.fire(Event.DISABLE, now)
            return
        if state == S.DISABLED:
            self._enable(s, now)
            state = self.machine.state
        if want == S.ACTIVE and state == S.HOLD:
            self._activate(now)
        elif want == S.HOLD and state == S.ACTIVE:
            self.machine.fire(Event.HOLD, now)
            self._hold_here()

    def _power_requests(self) -> None:
        want = self._power_request
        if want == self.power or self._power_blocked:
            return
        if want == PowerLevel.OFF:
            self._set_power(PowerLevel.OFF)
            return
        if self.machine.faulted:
            self._refuse(Request.POWER_ON, RefusalReason.FAULT_LATCHED, "reset first")
        elif self.invalid & self._required():
            self._refuse(Request.POWER_ON, RefusalReason.FEEDBACK_INVALID, self._invalid_names())
        else:
            self._set_power(want)
            return
        self._power_blocked = True

    def _set_power(self, level: PowerLevel) -> None:
        if level != self.power:
            self._say(f"hydraulic power {level.name.lower()}")
        self.power = level
        self.supply.command(level)

    def _enable(self, s: SensorSample, now: float) -> None:
        """DISABLED -> HOLD if every guard holds; else refused with the reason."""
        cmd = self._request_cmd
        reason = why = None
        if self.power == PowerLevel.OFF:
            reason, why = RefusalReason.HYDRAULICS_OFF, "request hydraulic power first"
        elif not self.supply.in_window(s.p_s, self.power):
            reason, why = RefusalReason.SUPPLY_NOT_AT_PRESSURE, f"p_S = {s.p_s / 1e5:.1f} bar"
        elif self.invalid & self._required():
            reason, why = RefusalReason.FEEDBACK_INVALID, self._invalid_names()
        elif cmd.feedback in UNTUNED_FEEDBACK:
            reason, why = RefusalReason.CONFIG, UNTUNED_FEEDBACK[cmd.feedback]
        else:
            try:
                config = self.base_config.with_changes(law=cmd.law, switch=cmd.switch, feedback=cmd.feedback)
                controller = make_controller(config, fixed_point=self.fixed_point)
            except ValueError as exc:
                reason, why = RefusalReason.CONFIG, str(exc)
        if reason is not None:
            self._refuse(Request.ENABLE, reason, why)
            self._blocked = True
            return
        if config.feedback != self.config.feedback or config.law != self.config.law:
            self._build_detectors_keeping(config)
        self._use_config(config)
        self.controller = controller
        self.machine.fire(Event.ENABLE, now)
        self.refused = (Request.NONE, RefusalReason.NONE)
        self.position_hold = False
        self.last_force = feedback_force(s, config)
        self.controller.reset(f_measured=self.last_force)
        self._hold_here(force=self.last_force)
        self._say(f"enabled, law {cmd.law}, holding {self.hold_force / 1e3:.2f} kN")

    def _build_detectors_keeping(self, config: ControllerConfig) -> None:
        power = self.power
        self._build_detectors(config)
        self.power = power
        self.supply.command(power)
        self.supply.entered = True

    def _activate(self, now: float) -> None:
        """HOLD -> ACTIVE: the same selection goes on where it was held (a block end's pause is
        resumed); another one starts bumplessly from the force held."""
        cmd, ref = self._request_cmd, self.bench_reference
        selection = (cmd.reference_mode, cmd.scenario_id, cmd.cycles, cmd.ramp_time, cmd.program_parameters) + (
            () if cmd.reference_mode == "scenario" and not cmd.program_parameters
            else (ref.amplitude, ref.frequency, ref.offset))
        goes_on = (self.runner is not None and self.runner.resumable and selection == self._selection
                   and not self.position_hold)
        if not goes_on:
            try:
                program = reference_from_bench(
                    cmd.reference_mode, amplitude=ref.amplitude, frequency=ref.frequency, offset=ref.offset,
                    cycles=cmd.cycles, ramp_time=cmd.ramp_time, scenario_id=cmd.scenario_id, dt=self.config.dt,
                    programs=self.programs, program_parameters=cmd.program_parameters)
            except (ValueError, ReferenceSelectionError) as exc:
                self._refuse(Request.ACTIVATE, RefusalReason.CONFIG, str(exc))
                self._blocked = True
                return
        if self.invalid & self._required():
            self._refuse(Request.ACTIVATE, RefusalReason.FEEDBACK_INVALID, self._invalid_names())
            self._blocked = True
            return
        if self.position_hold:  # back to force control from a position hold: bumpless at the force
            self.controller.reset(f_measured=self.last_force)
            self.hold_force, self.position_hold = self.last_force, False
        if goes_on:
            if self.runner.state == ProgramState.PAUSED:
                self.runner.resume()
        else:
            self.runner = ProgramRunner(program, f_start=self.hold_force, taper_s=self.config.safety.stop_taper_s)
            self.amplitude = _amplitude_control(getattr(program, "amplitude_control", "off"), self.config)
            self.program_id = cmd.scenario_id if cmd.reference_mode == "scenario" else 0
            self._selection = selection
        self.machine.fire(Event.ACTIVATE, now)
        self._say(f"active: reference {cmd.reference_mode}" + (" (goes on)" if goes_on else ""))

    def _program_stop(self) -> None:
        """BenchCommand.ProgramStop while ACTIVE: taper the reference out, and back in when cleared."""
        runner = self.runner
        if runner is None or self.machine.state != S.ACTIVE:
            return
        if self._request_cmd.stop_program:
            if runner.state in (ProgramState.RUNNING, ProgramState.PAUSED, ProgramState.TAPER_IN):
                runner.stop()
                self._say("program stop: tapering to 0 N")
        elif runner.state == ProgramState.STOPPED and runner.resume():  # (a taper out ends first)
            self._say("program resumed: tapering in")

    def _hold_here(self, force: float | None = None) -> None:
        """Hold what is there now: the setpoint of the moment (bumpless), or the position."""
        self.hold_force = self.f_ref if force is None else force
        if self.config.safety.hold == "position" and self._inputs.s is not None:
            self.position_hold = True
            self.hold_position = self._inputs.s.x_p

    # -- the command -----------------------------------------------------------------------------
    def _open(self) -> Command:
        self._u_prev, self._saturated_prev, self.last_output = 0.0, False, None
        self.soft_limit_active = False
        self.spool.commanded(0.0)
        return _command(0.0, False, None, 0.0)

    def _command(self, s: SensorSample, now: float) -> Command:
        state = self.machine.state
        if state == S.FAULT_REACTION:
            start, k_start, n = self._taper
            if self.samples - k_start >= n:
                self._taper = None
                self.hold_force = 0.0
                self.machine.fire(Event.REACTION_HOLD, now)
                state = self.machine.state
        if state not in _LOOP_CLOSED or self.controller is None:
            return self._open()
        if self.position_hold:
            u = self.config.safety.position_gain * (s.x_p - self.hold_position)
            u = 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)
            out = None
        else:
            self.controller.adapting = state == S.ACTIVE  # an adapting law learns only while tracking
            out = self.controller.step(s, self.f_ref, self._f_ref_rate)
            if out.fault != FAULT_NONE:
                self._trip(FaultCode(out.fault), TripAction.INTERLOCK,
                           f"the control law refused the sample ({FaultCode(out.fault).name.lower()})", now)
                return self._open()
            u = out.u_v
        envelope, zone, braking_time = self._soft_limits
        u, self.soft_limit_active = det.soft_limit(u, s.x_p, s.v_p, envelope, zone, braking_time)
        if not -1.0 <= u <= 1.0:  # NaN fails this too: the last guard before the valve
            self._trip(FaultCode.INTERNAL, TripAction.INTERLOCK, f"the law gave u_v = {u!r}", now)
            return self._open()
        self._u_prev = u
        self._saturated_prev = bool(out.saturated) if out is not None else abs(u) >= 1.0
        self.last_output = out
        self.spool.commanded(u)
        return _command(u, True, out, self.f_ref)

    # -- reporting -------------------------------------------------------------------------------
    def _invalid_names(self) -> str:
        return "invalid " + ", ".join(n for n in det.SENSOR_NAMES if self.invalid & det.mask(n))

    def _detail(self, detector, code: int, s: SensorSample) -> str:
        name = FaultCode(code).name.lower()
        if detector is self.cell:
            return f"{name}: F_cell - model = {detector.residual / 1e3:+.1f} kN"
        if detector is self.frozen:
            return f"{name}: {detector.frozen} unchanged while the piston moves"
        if detector is self.specimen_break:
            return (f"{name}: F_cell = {s.f_cell / 1e3:+.2f} kN (peak {max(detector._recent) / 1e3:.2f} kN "
                    f"in the last {len(detector._recent)} samples), x_p = {s.x_p * 1e3:.1f} mm, v_p = {s.v_p:.3f} m/s")
        if detector is self.motion:
            return f"{name}: x_p against the integral of v_p differs by {detector.residual * 1e3:+.2f} mm"
        return (f"{name} at F = {self.last_force / 1e3:.2f} kN, x_p = {s.x_p * 1e3:.1f} mm, "
                f"v_p = {s.v_p:.3f} m/s, p_A = {s.p_a / 1e5:.1f}, p_B = {s.p_b / 1e5:.1f}, "
                f"p_S = {s.p_s / 1e5:.1f} bar, x_v = {s.x_v:.3f}")

    def _say(self, text: str) -> None:
        if self.log is not None:
            print(f"firmware: {text}", file=self.log)
