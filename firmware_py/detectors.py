"""The supervisor's detectors: limits, plausibility, specimen break, each with persistence.

Every detector is a small state class with ``update(x: Inputs) -> FaultCode | 0``: it sees one
sample's :class:`Inputs`, keeps what it must remember (counters, windows), and returns the code of
a condition that has persisted long enough to trip. ``present`` is the mask of its conditions
present now (ActiveDetectors on the bus), which is also what a reset checks: a cause has
cleared when its bit is gone. A detector whose inputs are invalid this sample (bit set in
``Inputs.invalid``) or that is not armed in this state holds its counters at zero.
Pure: no clock, no I/O; time is the sample count.

Every detector runs once per sample (16 of them): they keep their constants (bits, windows,
friction terms, limits) precomputed and their persistence counters as plain integers, and build
nothing per sample. The limit detectors run as one group (:class:`LimitDetectors`: one C-level
comparison settles the common sample); when one of them trips, the group goes on with the next
one once the supervisor has reacted (:meth:`Detector.resume`), exactly as if each were a
detector of its own.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from operator import attrgetter, gt, lt

from dbc.frames import READINGS
from dbc.vocabulary import FIRST_DETECTOR, FaultCode, PowerLevel, TripAction
from firmware_py.controller_config import ControllerConfig
from firmware_py.force_loop import SensorSample
from firmware_py.safety_config import Limit

# Bits of Inputs.invalid (and SupervisorStatus.InvalidSensors), one per reading.
SENSOR_BITS = {name: bit for bit, name in enumerate(READINGS)}  # 0 p_a, 1 p_b, ... 7 f_cell
SENSOR_NAMES = READINGS


def bit(code: FaultCode) -> int:
    """The ActiveDetectors bit of a detector code."""
    return 1 << (code - FIRST_DETECTOR)


def mask(*names: str) -> int:
    """The Inputs.invalid bits of these readings."""
    out = 0
    for name in names:
        out |= 1 << SENSOR_BITS[name]
    return out


@dataclass(slots=True)
class Inputs:
    """What every detector sees of one sample (SI)."""

    s: SensorSample
    f_fb: float = 0.0  # the force the loop controls [N]
    f_l: float = 0.0  # A_A p_A - A_B p_B [N] (eq 4.25)
    f_ref: float = 0.0  # the reference of this sample [N] (0 with the loop open)
    u_prev: float = 0.0  # the valve command applied over the last period [-]
    saturated_prev: bool = False  # the last step's command was saturated
    loop_closed: bool = False  # HOLD, ACTIVE, FAULT_REACTION, FAULT_HOLD
    force_control: bool = False  # the loop controls the force (not a position hold)
    tracking: bool = False  # ACTIVE or HOLD: the error against the reference is meaningful
    power: PowerLevel = PowerLevel.OFF  # commanded hydraulic power
    supply_armed: bool = False  # p_S is in the window of the commanded level
    invalid: int = 0  # readings that are not valid this sample (SENSOR_BITS)
    powered: bool = False  # loop_closed or power != OFF (the pressure limits are armed)
    tracking_error: float = 0.0  # |f_ref - f_fb| [N]


class Detector:
    """What the supervisor calls on every detector: ``update(x)`` once per sample (a code or 0),
    ``present`` (ActiveDetectors bits, 0 until the first update sets them), ``action(code)``, and
    ``resume(x)`` after a reported trip (0: nothing more this sample)."""

    present = 0

    def resume(self, x: Inputs) -> int:
        return 0


class LimitDetector(Detector):
    """Lower/upper limit on one value (a :class:`~firmware_py.safety_config.Limit`).

    ``value`` and ``armed`` name attributes of :class:`Inputs` (dotted: ``"s.x_p"``); ``needs``:
    the Inputs.invalid bits that disarm it. A missing bound is an infinite one (no value passes it).
    """

    __slots__ = ("limit", "lower_code", "upper_code", "needs", "value", "value_name", "armed", "present", "_lo",
                 "_hi", "_n", "_low_count", "_high_count", "_lower_bit", "_upper_bit")

    def __init__(self, limit: Limit, lower: FaultCode, upper: FaultCode, value: str, needs: int, armed: str):
        self.limit, self.lower_code, self.upper_code = limit, lower, upper
        self.value, self.needs, self.armed = attrgetter(value), needs, attrgetter(armed)
        self.value_name = value
        self._lo = -math.inf if limit.lower is None else limit.lower  # v < -inf never holds (NaN neither)
        self._hi = math.inf if limit.upper is None else limit.upper
        self._n = limit.persistence
        self._low_count = self._high_count = 0  # samples in a row below / above
        self._lower_bit, self._upper_bit = bit(lower), bit(upper)
        self.present = 0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs or not self.armed(x):
            self._low_count = self._high_count = 0
            self.present = 0
            return 0
        v = self.value(x)
        below = v < self._lo
        above = v > self._hi
        self.present = (self._lower_bit if below else 0) | (self._upper_bit if above else 0)
        self._low_count = self._low_count + 1 if below else 0
        if self._low_count >= self._n:
            return self.lower_code
        self._high_count = self._high_count + 1 if above else 0
        if self._high_count >= self._n:
            return self.upper_code
        return 0

    def action(self, code: int) -> TripAction:
        return self.limit.lower_action if code == self.lower_code else self.limit.upper_action


class LimitDetectors(Detector):
    """The limit detectors in one pass, in their order (first-out within the group).

    The common sample has every value inside its limits: then no limit can be present or count,
    whatever its arming, and one C-level comparison of all values against all bounds settles the
    group (their counters are cleared, as each limit would clear its own). Otherwise each limit
    runs in turn; when one trips the group stops there, and :meth:`resume` goes on with the next
    one once the supervisor has reacted (the reaction may disarm the rest).
    """

    def __init__(self, limits: list[LimitDetector]):
        self.limits = limits
        self._values = attrgetter(*(lim.value_name for lim in limits))
        self._lows = tuple(lim._lo for lim in limits)
        self._highs = tuple(lim._hi for lim in limits)
        self._always = any(lim._n <= 0 for lim in limits)  # a limit that trips without a condition
        self._dirty = True  # some limit may hold a count or a present bit
        self._next = len(limits)  # the limit resume() goes on with
        self._tripped: LimitDetector | None = None

    def update(self, x: Inputs) -> int:
        values = self._values(x)
        if not self._always and not any(map(lt, values, self._lows)) and not any(map(gt, values, self._highs)):
            if self._dirty:
                for lim in self.limits:
                    lim._low_count = lim._high_count = 0
                    lim.present = 0
                self._dirty = False
            self.present = 0
            return 0
        self._dirty = True
        self.present, self._next = 0, 0
        return self.resume(x)

    def resume(self, x: Inputs) -> int:
        limits = self.limits
        while self._next < len(limits):
            lim = limits[self._next]
            self._next += 1
            code = lim.update(x)
            self.present |= lim.present
            if code:
                self._tripped = lim
                return code
        return 0

    def action(self, code: int) -> TripAction:
        return self._tripped.action(code)


class ConditionDetector(Detector):
    """One code, one action: a condition function with persistence (``condition(x)`` -> bool or
    None when not evaluable this sample)."""

    def __init__(self, code: FaultCode, action: TripAction, persistence: int, condition, needs: int):
        self.code, self._action, self.condition, self.needs = code, action, condition, needs
        self._n, self._in_a_row = persistence, 0
        self._bit = bit(code)

    def update(self, x: Inputs) -> int:
        present = False if x.invalid & self.needs else self.condition(x)
        present = bool(present)
        self.present = self._bit if present else 0
        self._in_a_row = self._in_a_row + 1 if present else 0
        return self.code if self._in_a_row >= self._n else 0

    def action(self, code: int) -> TripAction:
        return self._action


class CellPlausibility(Detector):
    """F_cell against the pressures: F_cell = M a + F_L + F_fric(v_p) (eq 4.18 with f_ext =
    F_cell); a [m/s^2] from v_p differences, low-passed (5 ms)."""

    TAU_S = 5e-3

    def __init__(self, config: ControllerConfig):
        spec = config.safety.cell_plausibility
        self.config, self.tolerance = config, spec.tolerance
        self.code, self._action = FaultCode.CELL_PLAUSIBILITY, spec.action
        self._n, self._in_a_row = spec.persistence, 0
        self._bit = bit(self.code)
        self._alpha = config.dt / (self.TAU_S + config.dt)
        self._dt, self._mass = config.dt, config.mass
        # the terms of eq 4.14's friction with the datasheet's values
        self._f_c, self._f_s_minus_c, self._c_s = config.f_c, config.f_s - config.f_c, config.c_s
        self._gamma, self._b_v = config.gamma, config.b_v
        self._v_prev: float | None = None
        self._accel = 0.0
        self.needs = mask("p_a", "p_b", "v_p", "f_cell")
        self.envelope = config.safety.soft_limits.envelope
        self.residual = 0.0

    def update(self, x: Inputs) -> int:
        s = x.s
        if x.invalid & self.needs:
            self._v_prev = None
            self._in_a_row, self.present = 0, 0
            return 0
        v_p = s.v_p
        if self._v_prev is not None:
            a = (v_p - self._v_prev) / self._dt
            self._accel += self._alpha * (a - self._accel)
        self._v_prev = v_p
        if abs(s.x_p) >= self.envelope:  # end-stop forces are not in the model
            self._in_a_row, self.present = 0, 0
            return 0
        friction = (math.tanh(v_p / self._gamma) * (self._f_c + self._f_s_minus_c * math.exp(-abs(v_p) / self._c_s))
                    + self._b_v * v_p)  # eq 4.14
        self.residual = s.f_cell - (self._mass * self._accel + x.f_l + friction)
        present = abs(self.residual) > self.tolerance
        self.present = self._bit if present else 0
        self._in_a_row = self._in_a_row + 1 if present else 0
        return self.code if self._in_a_row >= self._n else 0

    def action(self, code: int) -> TripAction:
        return self._action


class FrozenSensor(Detector):
    """A reading identical over N samples while the valve is open and the piston moves.

    Except the readings the force loop regulates (p_A and p_B with pressure feedback, F_cell with
    the load cell) in a sample where the loop holds a constant force: the reference unchanged
    since the last sample, the error within ``settled_error`` and every regulated reading
    unchanged. A loop that holds a constant force while the specimen creeps keeps them constant
    by its own action (within one DBC quantum), which is not a stuck transducer. While the
    reference moves (a sine even at its peak) a regulated reading that stops changing is
    counted as before; in a hold, a stuck one shows as its partner (the other chamber) changing."""

    WATCHED = ("p_a", "p_b", "x_p", "f_cell")

    def __init__(self, config: ControllerConfig):
        spec = config.safety.frozen_sensor
        self.spec, self.code, self._action = spec, FaultCode.FROZEN_SENSOR, spec.action
        self._min_valve, self._min_velocity, self._samples = spec.min_valve, spec.min_velocity, spec.samples
        self._settled_error = spec.settled_error
        regulated = ("f_cell",) if config.feedback == "cell" else ("p_a", "p_b")
        self._regulated = tuple(i for i, name in enumerate(self.WATCHED) if name in regulated)
        self._is_regulated = tuple(name in regulated for name in self.WATCHED)  # per watched reading
        self._bit = bit(self.code)
        self._readings = attrgetter(*self.WATCHED)
        self._bits = tuple(1 << SENSOR_BITS[name] for name in self.WATCHED)
        self._last: list = [None] * len(self.WATCHED)  # per watched reading, in WATCHED order
        self._count = [0] * len(self.WATCHED)
        self.needs = mask("v_p")
        self.frozen: str | None = None
        self._f_ref_prev: float | None = None

    def update(self, x: Inputs) -> int:
        moving = abs(x.u_prev) > self._min_valve and abs(x.s.v_p) > self._min_velocity
        invalid = x.invalid
        if invalid & self.needs:
            moving = False
        tripped = None
        last, count = self._last, self._count
        values = self._readings(x.s)
        holding = (moving and x.force_control and x.f_ref == self._f_ref_prev
                   and x.tracking_error <= self._settled_error and all(values[i] == last[i] for i in self._regulated))
        self._f_ref_prev = x.f_ref
        for i, value in enumerate(values):
            if not moving or invalid & self._bits[i] or value != last[i] or (holding and self._is_regulated[i]):
                count[i] = 0
            else:
                count[i] += 1
                if count[i] >= self._samples and tripped is None:
                    tripped = self.WATCHED[i]
            last[i] = value
        self.frozen = tripped
        self.present = self._bit if tripped else 0
        return self.code if tripped else 0

    def action(self, code: int) -> TripAction:
        return self._action


class MotionConsistency(Detector):
    """x_p's change over a window against the trapezoidal integral of v_p over it."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.motion_consistency
        self.spec, self.dt, self.code, self._action = spec, config.dt, FaultCode.MOTION_CONSISTENCY, spec.action
        self._x: deque[float] = deque(maxlen=spec.window + 1)
        self._dx: deque[float] = deque(maxlen=spec.window)  # per-sample integral increments
        self._x_full, self._dx_full = spec.window + 1, spec.window
        self._v_prev: float | None = None
        self._sum = 0.0
        self._n, self._in_a_row = spec.persistence, 0
        self._bit = bit(self.code)
        self._tolerance = spec.tolerance
        self.needs = mask("x_p", "v_p")
        self.residual = 0.0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs:
            self._x.clear(), self._dx.clear()
            self._v_prev, self._sum = None, 0.0
            self._in_a_row, self.present = 0, 0
            return 0
        s = x.s
        xs, dx = self._x, self._dx
        if self._v_prev is not None:
            if len(dx) == self._dx_full:
                self._sum -= dx[0]
            inc = 0.5 * (s.v_p + self._v_prev) * self.dt
            dx.append(inc)
            self._sum += inc
        self._v_prev = s.v_p
        xs.append(s.x_p)
        if len(xs) < self._x_full:
            self.present = 0
            return 0
        self.residual = (xs[-1] - xs[0]) - self._sum
        present = abs(self.residual) > self._tolerance
        self.present = self._bit if present else 0
        self._in_a_row = self._in_a_row + 1 if present else 0
        return self.code if self._in_a_row >= self._n else 0

    def action(self, code: int) -> TripAction:
        return self._action


class SupplyWindow(Detector):
    """p_S inside the window of the commanded power level (once it has entered it after a level
    change, and within settle_s of the change), p_T near its nominal value."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.supply_window
        self.spec, self.code, self._action = spec, FaultCode.SUPPLY_WINDOW, spec.action
        self.p_high, self.p_t = config.p_s, config.p_t
        self.settle_samples = round(spec.settle_s / config.dt)
        self._n, self._in_a_row = spec.persistence, 0
        self._bit = bit(self.code)
        self._tank_tolerance = spec.tank_tolerance
        self._windows = {level: self._window(level) for level in PowerLevel}
        self.level = PowerLevel.OFF
        self.entered = False  # p_S has been in the window since the last level change
        self._since_change = 0
        self.needs = mask("p_s", "p_t")

    def _window(self, level: PowerLevel) -> tuple[float, float] | None:
        if level == PowerLevel.HIGH:
            return self.spec.high[0] * self.p_high, self.spec.high[1] * self.p_high
        if level == PowerLevel.LOW:
            return self.spec.low[0] * self.spec.low_pressure, self.spec.low[1] * self.spec.low_pressure
        return None

    def window(self, level: PowerLevel) -> tuple[float, float] | None:
        """(lowest, highest) p_S [Pa] of a power level's window; None when off."""
        return self._windows.get(level)

    def in_window(self, p_s: float, level: PowerLevel) -> bool:
        w = self.window(level)
        return w is not None and w[0] <= p_s <= w[1]

    def command(self, level: PowerLevel) -> None:
        """The commanded level changed: the window re-arms once p_S has entered the new one."""
        if level != self.level:
            self.level, self.entered, self._since_change = level, False, 0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs:
            self._in_a_row, self.present = 0, 0
            return 0
        s = x.s
        tank_bad = abs(s.p_t - self.p_t) > self._tank_tolerance
        supply_bad = False
        if self.level != PowerLevel.OFF:
            self._since_change += 1
            w = self._windows.get(self.level)
            inside = w is not None and w[0] <= s.p_s <= w[1]  # in_window(s.p_s, self.level)
            if inside:
                self.entered = True
            supply_bad = (self.entered and not inside) or (
                not self.entered and self._since_change > self.settle_samples)
        present = tank_bad or supply_bad
        self.present = self._bit if present else 0
        self._in_a_row = self._in_a_row + 1 if present else 0
        return self.code if self._in_a_row >= self._n else 0

    @property
    def armed(self) -> bool:
        return self.level != PowerLevel.OFF and self.entered

    def action(self, code: int) -> TripAction:
        return self._action


class SpecimenBreak(Detector):
    """The specimen broke, in force control: (1) the load cell fell from at least drop_arm to
    drop_fraction of that within drop_window samples, faster than a specimen's stiffness lets the
    force fall; or (2) once the test has loaded the specimen beyond drop_arm, the cell stays
    unloaded (|F_cell| <= idle_force) while the piston travels ``travel`` (a zero crossing of an
    intact specimen moves the piston far less); or (3, optional) |v_p| beyond a limit."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.specimen_break
        self.spec, self.code, self._action = spec, FaultCode.SPECIMEN_BREAK, spec.action
        self._recent: deque[float] = deque(maxlen=spec.drop_window)  # the previous drop_window samples
        self._n, self._in_a_row = spec.persistence, 0
        self._bit = bit(self.code)
        self._v_p_bit = mask("v_p")
        self.needs = mask("f_cell", "x_p")
        self.loaded = False  # the cell has carried drop_arm since force control began
        self._idle_from: float | None = None  # x_p where the cell last left |F| > idle_force

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs or not x.force_control:
            self._recent.clear()
            self.loaded, self._idle_from = False, None
            self._in_a_row, self.present = 0, 0
            return 0
        spec, s = self.spec, x.s
        f = abs(s.f_cell)
        peak = max(self._recent) if self._recent else 0.0
        self._recent.append(f)
        if f >= spec.drop_arm:
            self.loaded = True
        dropped = peak >= spec.drop_arm and f <= spec.drop_fraction * peak
        if f > spec.idle_force:
            self._idle_from = None
        elif self._idle_from is None:
            self._idle_from = s.x_p
        unloaded = self.loaded and self._idle_from is not None and abs(s.x_p - self._idle_from) >= spec.travel
        running = spec.velocity > 0.0 and not x.invalid & self._v_p_bit and abs(s.v_p) > spec.velocity
        self._in_a_row = self._in_a_row + 1 if running else 0
        persisted = self._in_a_row >= self._n
        self.present = self._bit if (dropped or unloaded or running) else 0
        return self.code if dropped or unloaded or persisted else 0

    def action(self, code: int) -> TripAction:
        return self._action


class SpoolModel:
    """The valve of eq 4.11 driven by the commanded u_v: x_v'' = w^2 (u - x_v) - 2 z w x_v',
    |x_v'| <= slew, |x_v| <= 1; semi-implicit Euler, 4 sub-steps per period."""

    SUBSTEPS = 4

    def __init__(self, config: ControllerConfig):
        self.w2, self.two_zw = config.omega_v**2, 2.0 * config.zeta_v * config.omega_v
        self.slew, self.h = config.slew_rate, config.dt / self.SUBSTEPS
        self.x = self.v = 0.0

    def seed(self, x_v: float) -> None:
        self.x, self.v = max(-1.0, min(1.0, x_v)), 0.0

    def step(self, u: float) -> float:
        x, v, h, slew, w2, two_zw = self.x, self.v, self.h, self.slew, self.w2, self.two_zw
        for _ in range(self.SUBSTEPS):
            v += h * (w2 * (u - x) - two_zw * v)
            v = slew if v > slew else (-slew if v < -slew else v)
            x += h * v
            if x > 1.0 or x < -1.0:
                x, v = (1.0 if x > 0 else -1.0), 0.0
        self.x, self.v = x, v
        return x


class SpoolFollowing(Detector):
    """The measured spool position against the valve model driven by what was commanded.

    ``measured=False`` (a rig without a spool position monitor): the model alone, from a closed
    valve, is the rig's x_v; there is nothing to compare it with."""

    def __init__(self, config: ControllerConfig, *, measured: bool = True):
        spec = config.safety.spool_following
        self.spec, self.code, self._action = spec, FaultCode.SPOOL_FOLLOWING, spec.action
        self.model = SpoolModel(config)
        self._seeded = not measured
        self._n, self._in_a_row = spec.persistence, 0
        self._bit = bit(self.code)
        self.needs = mask("x_v")

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs:
            self._seeded = False
            self._in_a_row, self.present = 0, 0
            return 0
        if not self._seeded:
            self.model.seed(x.s.x_v)
            self._seeded = True
        present = abs(x.s.x_v - self.model.x) > self.spec.tolerance
        self.present = self._bit if present else 0
        self._in_a_row = self._in_a_row + 1 if present else 0
        return self.code if self._in_a_row >= self._n else 0

    def commanded(self, u_v: float) -> None:
        """The command sent for the next period (0 when the driver is disabled)."""
        if self._seeded:
            self.model.step(u_v)

    def action(self, code: int) -> TripAction:
        return self._action


class FlowBalance(Detector):
    """Oil unaccounted for, near null and at rest: the valve's flows (eqs 4.8-4.9 at the measured
    spool and pressures) against the chambers' pressure rates and the piston's displacement flow
    (eqs 4.19-4.20), averaged over the persistence window. It sees leaks the loop compensates."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.flow_balance
        self.spec, self.c, self.code, self._action = spec, config, FaultCode.FLOW_BALANCE, spec.action
        self.k_va, self.k_vb = config.k_v, config.sigma * config.k_v
        self._rows: deque[tuple[float, float, float, float]] = deque()
        self._n = spec.persistence  # rows in the average (plus one for the pressure difference)
        self._sum_a = self._sum_b = 0.0  # sums of the flow terms of rows[1:]
        self.needs = mask("p_a", "p_b", "p_s", "p_t", "x_p", "v_p", "x_v")
        self._bit = bit(self.code)
        self._max_velocity, self._max_spool = spec.max_velocity, spec.max_spool
        self.residual = (0.0, 0.0)  # unexplained outflow of A, inflow into B [m^3/s]

    def _flows(self, s: SensorSample) -> tuple[float, float]:
        x = s.x_v
        dp_a = s.p_s - s.p_a if x >= 0.0 else s.p_a - s.p_t
        dp_b = s.p_b - s.p_t if x >= 0.0 else s.p_s - s.p_b
        return (self.k_va * x * math.copysign(math.sqrt(abs(dp_a)), dp_a),
                self.k_vb * x * math.copysign(math.sqrt(abs(dp_b)), dp_b))

    def update(self, x: Inputs) -> int:
        s = x.s
        quiet = abs(s.v_p) <= self._max_velocity and abs(s.x_v) <= self._max_spool
        if x.invalid & self.needs or not quiet or x.power == PowerLevel.OFF:
            if not self._rows and self._sum_a == 0.0 and self._sum_b == 0.0 and not self.present:
                return 0  # already clear (the common case in motion)
            self._rows.clear()
            self._sum_a = self._sum_b = 0.0
            self.present = 0
            return 0
        q_a, q_b = self._flows(s)
        row = (s.p_a, s.p_b, q_a + s.v_p * self.c.area_a, q_b + s.v_p * self.c.area_b)
        if self._rows:
            self._sum_a += row[2]
            self._sum_b += row[3]
        self._rows.append(row)
        if len(self._rows) > self._n + 1:
            self._rows.popleft()
            self._sum_a -= self._rows[0][2]
            self._sum_b -= self._rows[0][3]
        if len(self._rows) <= self._n:
            self.present = 0
            return 0
        c, n = self.c, self._n
        v_a, v_b = c.v_a0 - s.x_p * c.area_a, c.v_b0 + s.x_p * c.area_b
        first, last = self._rows[0], self._rows[-1]
        rate_a = (last[0] - first[0]) / (n * c.dt)
        rate_b = (last[1] - first[1]) / (n * c.dt)
        self.residual = (self._sum_a / n - v_a / c.beta * rate_a, v_b / c.beta * rate_b + self._sum_b / n)
        present = max(abs(self.residual[0]), abs(self.residual[1])) > self.spec.tolerance
        self.present = self._bit if present else 0
        return self.code if present else 0

    def action(self, code: int) -> TripAction:
        return self._action


class ValveSaturation(Detector):
    """Time continuously in valve saturation, loop closed."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.valve_saturation
        self.code, self._action = FaultCode.VALVE_SATURATION, spec.upper_action
        self.samples = max(1, round(spec.upper / config.dt))
        self._in_a_row = 0
        self._bit = bit(self.code)

    def update(self, x: Inputs) -> int:
        present = x.loop_closed and x.saturated_prev
        self.present = self._bit if present else 0
        self._in_a_row = self._in_a_row + 1 if present else 0
        return self.code if self._in_a_row >= self.samples else 0

    def action(self, code: int) -> TripAction:
        return self._action


def soft_limit(u_v: float, x_p: float, v_p: float, envelope: float, zone: float,
               braking_time: float) -> tuple[float, bool]:
    """The valve command with its opening towards the near end stop tapered to 0 as the piston
    (taken at x_p + v_p * braking_time) nears the envelope: (u_v, limiting?).

    Positive u_v opens S->A and moves the piston towards -L/2 (x_p decreases, seed fig 4.1).
    """
    x_ahead = x_p + v_p * braking_time
    if u_v > 0.0:  # towards the -envelope
        room = x_ahead + envelope
    elif u_v < 0.0:
        room = envelope - x_ahead
    else:
        return u_v, False
    if room >= zone:
        return u_v, False
    allowed = 0.0 if room <= 0.0 else room / zone
    if abs(u_v) <= allowed:
        return u_v, False
    return math.copysign(allowed, u_v), True


def limit_detectors(config: ControllerConfig) -> list[LimitDetector]:
    """Force, position, velocity, chamber and supply pressure limits, and the tracking error."""
    sc = config.safety
    feedback = mask("f_cell") if config.feedback == "cell" else mask("p_a", "p_b")
    f = FaultCode
    return [  # armed: "loop_closed"; "powered" = loop closed or power on; "tracking" = HOLD/ACTIVE in force control
        LimitDetector(sc.force, f.FORCE_LOWER, f.FORCE_UPPER, "f_fb", feedback, "loop_closed"),
        LimitDetector(sc.position, f.POSITION_LOWER, f.POSITION_UPPER, "s.x_p", mask("x_p"), "loop_closed"),
        LimitDetector(sc.velocity, f.VELOCITY_LOWER, f.VELOCITY_UPPER, "s.v_p", mask("v_p"), "loop_closed"),
        LimitDetector(sc.p_a, f.P_A_LOWER, f.P_A_UPPER, "s.p_a", mask("p_a"), "powered"),
        LimitDetector(sc.p_b, f.P_B_LOWER, f.P_B_UPPER, "s.p_b", mask("p_b"), "powered"),
        LimitDetector(sc.p_s, f.P_S_LOWER, f.P_S_UPPER, "s.p_s", mask("p_s"), "powered"),
        LimitDetector(sc.tracking_error, f.TRACKING_ERROR, f.TRACKING_ERROR, "tracking_error", feedback, "tracking"),
    ]


def pressure_order(config: ControllerConfig) -> ConditionDetector:
    """p_T - tol <= p_A, p_B <= p_S + tol, while the supply is up."""
    spec, tol = config.safety.pressure_order, config.safety.pressure_order.tolerance

    def condition(x: Inputs) -> bool:
        if not x.supply_armed:
            return False
        s = x.s
        low, high = s.p_t - tol, s.p_s + tol
        return not (low <= s.p_a <= high and low <= s.p_b <= high)

    return ConditionDetector(FaultCode.PRESSURE_ORDER, spec.action, spec.persistence, condition,
                             mask("p_a", "p_b", "p_s", "p_t"))
