"""The supervisor's detectors: limits, plausibility, specimen break, each with persistence.

Every detector is a small state class with ``update(x: Inputs) -> FaultCode | 0``: it sees one
sample's :class:`Inputs`, keeps what it must remember (counters, windows), and returns the code of
a condition that has persisted long enough to trip. ``present`` is the mask of its conditions
present now (ActiveDetectors on the bus), which is also what a reset checks: a cause has
cleared when its bit is gone. A detector whose inputs are invalid this sample (bit set in
``Inputs.invalid``) or that is not armed in this state holds its counters at zero.
Pure: no clock, no I/O; time is the sample count.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from dbc.vocabulary import FIRST_DETECTOR, FaultCode, PowerLevel, TripAction
from firmware_py.controller_config import ControllerConfig
from firmware_py.force_loop import SensorSample
from firmware_py.safety_config import Limit

# Bits of Inputs.invalid (and SupervisorStatus.InvalidSensors), one per reading.
SENSOR_BITS = {"p_a": 0, "p_b": 1, "p_s": 2, "p_t": 3, "x_p": 4, "v_p": 5, "x_v": 6, "f_cell": 7}
SENSOR_NAMES = tuple(SENSOR_BITS)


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


class Persistence:
    """Counts consecutive samples of a condition; ``update`` is True once it reached ``n``."""

    __slots__ = ("n", "count")

    def __init__(self, n: int):
        self.n, self.count = n, 0

    def update(self, condition: bool) -> bool:
        self.count = self.count + 1 if condition else 0
        return self.count >= self.n


class LimitDetector:
    """Lower/upper limit on one value (a :class:`~firmware_py.safety_config.Limit`)."""

    def __init__(self, limit: Limit, lower: FaultCode, upper: FaultCode, value, needs: int, armed):
        self.limit, self.lower_code, self.upper_code = limit, lower, upper
        self.value, self.needs, self.armed = value, needs, armed
        self._low, self._high = Persistence(limit.persistence), Persistence(limit.persistence)
        self.present = 0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs or not self.armed(x):
            self._low.count = self._high.count = 0
            self.present = 0
            return 0
        v = self.value(x)
        lo, hi = self.limit.lower, self.limit.upper
        below = lo is not None and v < lo
        above = hi is not None and v > hi
        self.present = (bit(self.lower_code) if below else 0) | (bit(self.upper_code) if above else 0)
        if self._low.update(below):
            return self.lower_code
        if self._high.update(above):
            return self.upper_code
        return 0

    def action(self, code: int) -> TripAction:
        return self.limit.lower_action if code == self.lower_code else self.limit.upper_action


class ConditionDetector:
    """One code, one action: a condition function with persistence (``condition(x)`` -> bool or
    None when not evaluable this sample)."""

    def __init__(self, code: FaultCode, action: TripAction, persistence: int, condition, needs: int = 0):
        self.code, self._action, self.condition, self.needs = code, action, condition, needs
        self._count = Persistence(persistence)
        self.present = 0

    def update(self, x: Inputs) -> int:
        present = False if x.invalid & self.needs else self.condition(x)
        present = bool(present)
        self.present = bit(self.code) if present else 0
        return self.code if self._count.update(present) else 0

    def action(self, code: int) -> TripAction:
        return self._action


def friction_force(v_p: float, c: ControllerConfig) -> float:
    """Stribeck friction with the tanh regularisation of eq 4.14 [N] (the datasheet's values)."""
    stribeck = c.f_c + (c.f_s - c.f_c) * math.exp(-abs(v_p) / c.c_s)
    return math.tanh(v_p / c.gamma) * stribeck + c.b_v * v_p


class CellPlausibility:
    """F_cell against the pressures: F_cell = M a + F_L + F_fric(v_p) (eq 4.18 with f_ext =
    F_cell); a [m/s^2] from v_p differences, low-passed (5 ms)."""

    TAU_S = 5e-3

    def __init__(self, config: ControllerConfig):
        spec = config.safety.cell_plausibility
        self.config, self.tolerance = config, spec.tolerance
        self.code, self._action = FaultCode.CELL_PLAUSIBILITY, spec.action
        self._count = Persistence(spec.persistence)
        self._alpha = config.dt / (self.TAU_S + config.dt)
        self._v_prev: float | None = None
        self._accel = 0.0
        self.needs = mask("p_a", "p_b", "v_p", "f_cell")
        self.envelope = config.safety.soft_limits.envelope
        self.present = 0
        self.residual = 0.0

    def update(self, x: Inputs) -> int:
        s = x.s
        if x.invalid & self.needs:
            self._v_prev = None
            self._count.count, self.present = 0, 0
            return 0
        if self._v_prev is not None:
            a = (s.v_p - self._v_prev) / self.config.dt
            self._accel += self._alpha * (a - self._accel)
        self._v_prev = s.v_p
        if abs(s.x_p) >= self.envelope:  # end-stop forces are not in the model
            self._count.count, self.present = 0, 0
            return 0
        self.residual = s.f_cell - (self.config.mass * self._accel + x.f_l + friction_force(s.v_p, self.config))
        present = abs(self.residual) > self.tolerance
        self.present = bit(self.code) if present else 0
        return self.code if self._count.update(present) else 0

    def action(self, code: int) -> TripAction:
        return self._action


class FrozenSensor:
    """A reading identical over N samples while the valve is open and the piston moves."""

    WATCHED = ("p_a", "p_b", "x_p", "f_cell")

    def __init__(self, config: ControllerConfig):
        spec = config.safety.frozen_sensor
        self.spec, self.code, self._action = spec, FaultCode.FROZEN_SENSOR, spec.action
        self._last = dict.fromkeys(self.WATCHED)
        self._count = dict.fromkeys(self.WATCHED, 0)
        self.needs = mask("v_p")
        self.present = 0
        self.frozen: str | None = None

    def update(self, x: Inputs) -> int:
        moving = abs(x.u_prev) > self.spec.min_valve and abs(x.s.v_p) > self.spec.min_velocity
        if x.invalid & self.needs:
            moving = False
        tripped = None
        for name in self.WATCHED:
            value = getattr(x.s, name)
            if not moving or x.invalid & (1 << SENSOR_BITS[name]) or value != self._last[name]:
                self._count[name] = 0
            else:
                self._count[name] += 1
                if self._count[name] >= self.spec.samples and tripped is None:
                    tripped = name
            self._last[name] = value
        self.frozen = tripped
        self.present = bit(self.code) if tripped else 0
        return self.code if tripped else 0

    def action(self, code: int) -> TripAction:
        return self._action


class MotionConsistency:
    """x_p's change over a window against the trapezoidal integral of v_p over it."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.motion_consistency
        self.spec, self.dt, self.code, self._action = spec, config.dt, FaultCode.MOTION_CONSISTENCY, spec.action
        self._x: deque[float] = deque(maxlen=spec.window + 1)
        self._dx: deque[float] = deque(maxlen=spec.window)  # per-sample integral increments
        self._v_prev: float | None = None
        self._sum = 0.0
        self._count = Persistence(spec.persistence)
        self.needs = mask("x_p", "v_p")
        self.present = 0
        self.residual = 0.0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs:
            self._x.clear(), self._dx.clear()
            self._v_prev, self._sum = None, 0.0
            self._count.count, self.present = 0, 0
            return 0
        s = x.s
        if self._v_prev is not None:
            if len(self._dx) == self._dx.maxlen:
                self._sum -= self._dx[0]
            inc = 0.5 * (s.v_p + self._v_prev) * self.dt
            self._dx.append(inc)
            self._sum += inc
        self._v_prev = s.v_p
        self._x.append(s.x_p)
        if len(self._x) < self._x.maxlen:
            self.present = 0
            return 0
        self.residual = (self._x[-1] - self._x[0]) - self._sum
        present = abs(self.residual) > self.spec.tolerance
        self.present = bit(self.code) if present else 0
        return self.code if self._count.update(present) else 0

    def action(self, code: int) -> TripAction:
        return self._action


class SupplyWindow:
    """p_S inside the window of the commanded power level (once it has entered it after a level
    change, and within settle_s of the change), p_T near its nominal value."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.supply_window
        self.spec, self.code, self._action = spec, FaultCode.SUPPLY_WINDOW, spec.action
        self.p_high, self.p_t = config.p_s, config.p_t
        self.settle_samples = round(spec.settle_s / config.dt)
        self._count = Persistence(spec.persistence)
        self.level = PowerLevel.OFF
        self.entered = False  # p_S has been in the window since the last level change
        self._since_change = 0
        self.needs = mask("p_s", "p_t")
        self.present = 0

    def window(self, level: PowerLevel) -> tuple[float, float] | None:
        if level == PowerLevel.HIGH:
            return self.spec.high[0] * self.p_high, self.spec.high[1] * self.p_high
        if level == PowerLevel.LOW:
            return self.spec.low[0] * self.spec.low_pressure, self.spec.low[1] * self.spec.low_pressure
        return None

    def in_window(self, p_s: float, level: PowerLevel) -> bool:
        w = self.window(level)
        return w is not None and w[0] <= p_s <= w[1]

    def command(self, level: PowerLevel) -> None:
        """The commanded level changed: the window re-arms once p_S has entered the new one."""
        if level != self.level:
            self.level, self.entered, self._since_change = level, False, 0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs:
            self._count.count, self.present = 0, 0
            return 0
        s = x.s
        tank_bad = abs(s.p_t - self.p_t) > self.spec.tank_tolerance
        supply_bad = False
        if self.level != PowerLevel.OFF:
            self._since_change += 1
            inside = self.in_window(s.p_s, self.level)
            if inside:
                self.entered = True
            supply_bad = (self.entered and not inside) or (
                not self.entered and self._since_change > self.settle_samples)
        present = tank_bad or supply_bad
        self.present = bit(self.code) if present else 0
        return self.code if self._count.update(present) else 0

    @property
    def armed(self) -> bool:
        return self.level != PowerLevel.OFF and self.entered

    def action(self, code: int) -> TripAction:
        return self._action


class SpecimenBreak:
    """The specimen broke, in force control: (1) the load cell fell from at least drop_arm to
    drop_fraction of that within drop_window samples, faster than a specimen's stiffness lets the
    force fall; or (2) once the test has loaded the specimen beyond drop_arm, the cell stays
    unloaded (|F_cell| <= idle_force) while the piston travels ``travel`` (a zero crossing of an
    intact specimen moves the piston far less); or (3, optional) |v_p| beyond a limit."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.specimen_break
        self.spec, self.code, self._action = spec, FaultCode.SPECIMEN_BREAK, spec.action
        self._recent: deque[float] = deque(maxlen=spec.drop_window + 1)
        self._count = Persistence(spec.persistence)
        self.needs = mask("f_cell", "x_p")
        self.present = 0
        self.loaded = False  # the cell has carried drop_arm since force control began
        self._idle_from: float | None = None  # x_p where the cell last left |F| > idle_force

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs or not x.force_control:
            self._recent.clear()
            self.loaded, self._idle_from = False, None
            self._count.count, self.present = 0, 0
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
        running = spec.velocity > 0.0 and not x.invalid & mask("v_p") and abs(s.v_p) > spec.velocity
        persisted = self._count.update(running)
        self.present = bit(self.code) if (dropped or unloaded or running) else 0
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
        x, v, h, slew = self.x, self.v, self.h, self.slew
        for _ in range(self.SUBSTEPS):
            v += h * (self.w2 * (u - x) - self.two_zw * v)
            v = slew if v > slew else (-slew if v < -slew else v)
            x += h * v
            if x > 1.0 or x < -1.0:
                x, v = (1.0 if x > 0 else -1.0), 0.0
        self.x, self.v = x, v
        return x


class SpoolFollowing:
    """The measured spool position against the valve model driven by what was commanded."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.spool_following
        self.spec, self.code, self._action = spec, FaultCode.SPOOL_FOLLOWING, spec.action
        self.model = SpoolModel(config)
        self._seeded = False
        self._count = Persistence(spec.persistence)
        self.needs = mask("x_v")
        self.present = 0

    def update(self, x: Inputs) -> int:
        if x.invalid & self.needs:
            self._seeded = False
            self._count.count, self.present = 0, 0
            return 0
        if not self._seeded:
            self.model.seed(x.s.x_v)
            self._seeded = True
        present = abs(x.s.x_v - self.model.x) > self.spec.tolerance
        self.present = bit(self.code) if present else 0
        return self.code if self._count.update(present) else 0

    def commanded(self, u_v: float) -> None:
        """The command sent for the next period (0 when the driver is disabled)."""
        if self._seeded:
            self.model.step(u_v)

    def action(self, code: int) -> TripAction:
        return self._action


class FlowBalance:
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
        self.present = 0
        self.residual = (0.0, 0.0)  # unexplained outflow of A, inflow into B [m^3/s]

    def _flows(self, s: SensorSample) -> tuple[float, float]:
        x = s.x_v
        dp_a = s.p_s - s.p_a if x >= 0.0 else s.p_a - s.p_t
        dp_b = s.p_b - s.p_t if x >= 0.0 else s.p_s - s.p_b
        return (self.k_va * x * math.copysign(math.sqrt(abs(dp_a)), dp_a),
                self.k_vb * x * math.copysign(math.sqrt(abs(dp_b)), dp_b))

    def update(self, x: Inputs) -> int:
        s = x.s
        quiet = abs(s.v_p) <= self.spec.max_velocity and abs(s.x_v) <= self.spec.max_spool
        if x.invalid & self.needs or not quiet or x.power == PowerLevel.OFF:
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
        self.present = bit(self.code) if present else 0
        return self.code if present else 0

    def action(self, code: int) -> TripAction:
        return self._action


class ValveSaturation:
    """Time continuously in valve saturation, loop closed."""

    def __init__(self, config: ControllerConfig):
        spec = config.safety.valve_saturation
        self.code, self._action = FaultCode.VALVE_SATURATION, spec.upper_action
        self.samples = max(1, round(spec.upper / config.dt))
        self._count = Persistence(self.samples)
        self.present = 0

    def update(self, x: Inputs) -> int:
        present = x.loop_closed and x.saturated_prev
        self.present = bit(self.code) if present else 0
        return self.code if self._count.update(present) else 0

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
    closed = lambda x: x.loop_closed  # noqa: E731
    powered = lambda x: x.loop_closed or x.power != PowerLevel.OFF  # noqa: E731
    pressures = mask("p_a", "p_b")
    f = FaultCode
    return [
        LimitDetector(sc.force, f.FORCE_LOWER, f.FORCE_UPPER, lambda x: x.f_fb,
                      mask("f_cell") if config.feedback == "cell" else pressures, closed),
        LimitDetector(sc.position, f.POSITION_LOWER, f.POSITION_UPPER, lambda x: x.s.x_p, mask("x_p"), closed),
        LimitDetector(sc.velocity, f.VELOCITY_LOWER, f.VELOCITY_UPPER, lambda x: x.s.v_p, mask("v_p"), closed),
        LimitDetector(sc.p_a, f.P_A_LOWER, f.P_A_UPPER, lambda x: x.s.p_a, mask("p_a"), powered),
        LimitDetector(sc.p_b, f.P_B_LOWER, f.P_B_UPPER, lambda x: x.s.p_b, mask("p_b"), powered),
        LimitDetector(sc.p_s, f.P_S_LOWER, f.P_S_UPPER, lambda x: x.s.p_s, mask("p_s"), powered),
        LimitDetector(sc.tracking_error, f.TRACKING_ERROR, f.TRACKING_ERROR, lambda x: abs(x.f_ref - x.f_fb),
                      mask("f_cell") if config.feedback == "cell" else pressures, lambda x: x.tracking),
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
