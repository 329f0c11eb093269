"""The supervisor's configuration: the ``[safety]`` section of controller.toml, in SI.

Every key has a declared default (the table :data:`KEYS`, whose reasons are in SAFETY.md), so a
controller file may give only what it changes; an unknown key or a bad value is a
:class:`~firmware_py.controller_config.ConfigError` naming the key (CLIs exit 2).

Each detector pairs its condition with a persistence (consecutive samples) and an action:
``indicate`` (report only), ``hold``, ``stop`` (taper the reference to 0), ``interlock``
(valve 0, driver off, hydraulics off).
"""

from __future__ import annotations

from dataclasses import dataclass

from benchio.toml_schema import REQUIRED, Key, check
from benchio.units import BAR, KN, L_PER_MIN, MM, MS, PERCENT
from dbc.vocabulary import TripAction

ACTIONS = ("indicate", "hold", "stop", "interlock")
_ACTION = {"indicate": TripAction.NONE, "hold": TripAction.HOLD, "stop": TripAction.STOP,
           "interlock": TripAction.INTERLOCK}
HOLD_MODES = ("force", "position")


@dataclass(frozen=True, kw_only=True, slots=True)
class Limit:
    """A limit detector: trips when the value is below ``lower`` or above ``upper`` (SI; None =
    no such side) for ``persistence`` consecutive samples; each side has its action."""

    lower: float | None
    upper: float | None
    persistence: int
    lower_action: TripAction
    upper_action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class Check:
    """A plausibility detector: ``tolerance`` (SI) exceeded for ``persistence`` samples."""

    tolerance: float
    persistence: int
    action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class FrozenSensorCheck:
    samples: int  # identical readings over this many samples ...
    min_valve: float  # ... while |u_v| > this [-] ...
    min_velocity: float  # ... and |v_p| > this [m/s]; the regulated readings not while the loop holds
    settled_error: float  # a constant F_ref: |F_ref - F| <= this [N], all of them unchanged
    action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class MotionCheck:
    window: int  # samples: x_p's change over the window against the integral of v_p
    tolerance: float  # m
    persistence: int
    action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class SupplyWindow:
    high: tuple[float, float]  # p_S window at power HIGH, fractions of the nominal p_S
    low: tuple[float, float]  # ... at power LOW, fractions of low_pressure
    low_pressure: float  # the power unit's LOW set-up pressure [Pa]
    tank_tolerance: float  # |p_T - nominal p_T| allowed [Pa]
    settle_s: float  # after a level change p_S must enter its window within this time [s]
    persistence: int
    action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class SpecimenBreakCheck:
    drop_arm: float  # the sudden-drop criterion is armed when the recent peak |F_cell| >= this [N]
    drop_fraction: float  # trips when |F_cell| falls to this fraction of its recent peak ...
    drop_window: int  # ... within this many samples
    idle_force: float  # the unloaded criterion: |F_cell| at most this [N] ...
    travel: float  # ... while the piston travels this far [m] (a specimen softer than
    #               2 idle_force / travel looks broken), once the test has reached drop_arm
    velocity: float  # |v_p| beyond this in force control [m/s]; 0 = not used
    persistence: int  # samples, for the velocity criterion
    action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class SoftLimits:
    envelope: float  # |x_p| the piston must not pass in force control [m] (inside the end stops)
    zone: float  # the valve opening towards the near end stop tapers to 0 over this distance [m]
    braking_time: float  # the distance is taken at x_p + v_p * braking_time [s]


@dataclass(frozen=True, kw_only=True, slots=True)
class FlowBalanceCheck:
    tolerance: float  # unexplained flow into a chamber [m^3/s]
    max_velocity: float  # evaluated only while |v_p| <= this [m/s] ...
    max_spool: float  # ... and |x_v| <= this [-] (near null, where the valve model is best)
    persistence: int
    action: TripAction


@dataclass(frozen=True, kw_only=True, slots=True)
class LoopHealth:
    deadline_fraction: float  # an answer later than this fraction of the period is late
    late_in_a_row: int  # this many late answers in a row is a fault (realtime only)


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """Every detector and reaction of the supervisor (firmware_py/supervisor.py), SI."""

    hold: str  # what HOLD holds: "force" | "position"
    position_gain: float  # position hold: u_v per metre of position error [1/m]
    stop_taper_s: float  # the stop action tapers the reference to 0 over this time [s]
    bench_pc_action: TripAction  # reaction to a silent bench PC
    force: Limit
    position: Limit
    velocity: Limit
    p_a: Limit
    p_b: Limit
    p_s: Limit
    tracking_error: Limit  # upper only: |F_ref - F| [N]
    valve_saturation: Limit  # upper only: time continuously saturated [s]
    cell_plausibility: Check  # |F_cell - (F_L + friction + M a)| [N]
    frozen_sensor: FrozenSensorCheck
    motion_consistency: MotionCheck
    supply_window: SupplyWindow
    pressure_order: Check  # p_T - tol <= p_A, p_B <= p_S + tol [Pa]
    specimen_break: SpecimenBreakCheck
    soft_limits: SoftLimits
    spool_following: Check  # |x_v - x_v of the valve model| [-]
    flow_balance: FlowBalanceCheck
    loop_health: LoopHealth


def _limit_keys(name: str, unit: str, scale: float, lower, upper, persistence: int | None, action: str,
                *, lo: float, hi: float, sides=("lower", "upper"), lower_action: str | None = None
                ) -> tuple[Key, ...]:
    """persistence_samples (unless None: a time limit), action (both sides), lower_action /
    upper_action (one side), and lower_<unit> / upper_<unit> (a side whose default is None is off
    unless the file gives it)."""
    base = f"safety.{name}"
    keys = [Key(f"{base}.action", choices=ACTIONS, default=action)]
    if persistence is not None:
        keys.append(Key(f"{base}.persistence_samples", low=1, high=100000, default=persistence, integer=True))
    for side, default in (("lower", lower), ("upper", upper)):
        if side not in sides:
            continue
        keys.append(Key(f"{base}.{side}_{unit}", scale=scale, low=lo, high=hi, optional=default is None,
                        default=REQUIRED if default is None else default))
        side_action = lower_action if side == "lower" else None  # None: the section's action
        keys.append(Key(f"{base}.{side}_action", choices=ACTIONS, optional=True,
                        default=REQUIRED if side_action is None else side_action))
    return tuple(keys)


def _check_keys(name: str, unit: str, scale: float, tolerance, persistence: int, action: str,
                *, hi: float) -> tuple[Key, ...]:
    base = f"safety.{name}"
    return (Key(f"{base}.tolerance_{unit}", scale=scale, low=0.0, high=hi, default=tolerance, low_open=True),
            Key(f"{base}.persistence_samples", low=1, high=10000, default=persistence, integer=True),
            Key(f"{base}.action", choices=ACTIONS, default=action))


def _samples(key: str, default: int) -> Key:
    return Key(key, low=1, high=100000, default=default, integer=True)


def _action(key: str, default: str) -> Key:
    return Key(key, choices=ACTIONS, default=default)


# The declared keys with their defaults (file units; SAFETY.md gives the reasons).
KEYS: tuple[Key, ...] = (
    Key("safety.hold", choices=HOLD_MODES, default="force"),
    Key("safety.position_hold_gain_per_m", low=0.0, high=1e4, default=60.0, low_open=True),
    Key("safety.stop_taper_s", low=0.0, high=60.0, default=1.0, low_open=True),
    _action("safety.bench_pc_timeout_action", "stop"),
    *_limit_keys("force", "kn", KN, -100.0, 100.0, 2, "stop", lo=-1e6 * KN, hi=1e6 * KN),
    *_limit_keys("position", "mm", MM, -320.0, 320.0, 1, "interlock", lo=-1e5 * MM, hi=1e5 * MM),
    *_limit_keys("velocity", "m_s", 1.0, -0.8, 0.8, 2, "interlock", lo=-1e3, hi=1e3),
    *_limit_keys("p_a", "bar", BAR, 0.5, 300.0, 2, "interlock", lo=-10 * BAR, hi=1e4 * BAR,
                 lower_action="indicate"),
    *_limit_keys("p_b", "bar", BAR, 0.5, 300.0, 2, "interlock", lo=-10 * BAR, hi=1e4 * BAR,
                 lower_action="indicate"),
    *_limit_keys("p_s", "bar", BAR, None, 290.0, 2, "interlock", lo=-10 * BAR, hi=1e4 * BAR),
    *_limit_keys("tracking_error", "kn", KN, None, 20.0, 100, "stop", lo=0.0, hi=1e6 * KN, sides=("upper",)),
    *_limit_keys("valve_saturation", "s", 1.0, None, 1.0, None, "stop", lo=0.0, hi=3600.0, sides=("upper",)),
    *_check_keys("cell_plausibility", "kn", KN, 10.0, 3, "interlock", hi=1e6 * KN),
    _samples("safety.frozen_sensor.samples", 100),
    Key("safety.frozen_sensor.min_valve", low=0.0, high=1.0, default=0.02),
    Key("safety.frozen_sensor.min_velocity_m_s", low=0.0, high=10.0, default=0.01),
    Key("safety.frozen_sensor.settled_error_kn", low=0.0, high=1e3, scale=KN, default=0.2),
    _action("safety.frozen_sensor.action", "interlock"),
    _samples("safety.motion_consistency.window_samples", 20),
    *_check_keys("motion_consistency", "mm", MM, 1.0, 2, "interlock", hi=1e3 * MM),
    Key("safety.supply_window.high_lower_fraction", low=0.0, high=1.0, default=0.85),
    Key("safety.supply_window.high_upper_fraction", low=1.0, high=2.0, default=1.10),
    Key("safety.supply_window.low_lower_fraction", low=0.0, high=1.0, default=0.6),
    Key("safety.supply_window.low_upper_fraction", low=1.0, high=3.0, default=1.5),
    Key("safety.supply_window.low_pressure_bar", scale=BAR, low=0.0, high=1e4 * BAR, default=30.0, low_open=True),
    Key("safety.supply_window.tank_tolerance_bar", scale=BAR, low=0.0, high=1e3 * BAR, default=5.0, low_open=True),
    Key("safety.supply_window.settle_s", low=0.0, high=600.0, default=5.0, low_open=True),
    Key("safety.supply_window.persistence_samples", low=1, high=10000, default=2, integer=True),
    _action("safety.supply_window.action", "interlock"),
    *_check_keys("pressure_order", "bar", BAR, 15.0, 3, "interlock", hi=1e4 * BAR),
    Key("safety.specimen_break.drop_arm_kn", scale=KN, low=0.0, high=1e6 * KN, default=5.0, low_open=True),
    Key("safety.specimen_break.drop_fraction", low=0.0, high=1.0, default=0.3, low_open=True),
    _samples("safety.specimen_break.drop_window_samples", 3),
    Key("safety.specimen_break.idle_force_kn", scale=KN, low=0.0, high=1e6 * KN, default=0.5, low_open=True),
    Key("safety.specimen_break.travel_mm", scale=MM, low=0.0, high=1e5 * MM, default=10.0, low_open=True),
    Key("safety.specimen_break.velocity_m_s", low=0.0, high=100.0, default=0.0),
    Key("safety.specimen_break.persistence_samples", low=1, high=10000, default=2, integer=True),
    _action("safety.specimen_break.action", "interlock"),
    Key("safety.soft_limits.envelope_mm", scale=MM, low=0.0, high=1e5 * MM, default=300.0, low_open=True),
    Key("safety.soft_limits.zone_mm", scale=MM, low=0.0, high=1e5 * MM, default=40.0, low_open=True),
    Key("safety.soft_limits.braking_time_ms", scale=MS, low=0.0, high=1e4 * MS, default=20.0),
    *_check_keys("spool_following", "percent", PERCENT, 10.0, 5, "interlock", hi=200 * PERCENT),
    Key("safety.flow_balance.tolerance_l_min", scale=L_PER_MIN, low=0.0, high=1e5 * L_PER_MIN, default=4.0,
        low_open=True),
    Key("safety.flow_balance.max_velocity_m_s", low=0.0, high=10.0, default=0.005),
    Key("safety.flow_balance.max_spool_percent", scale=PERCENT, low=0.0, high=100 * PERCENT, default=10.0),
    Key("safety.flow_balance.persistence_samples", low=1, high=100000, default=50, integer=True),
    _action("safety.flow_balance.action", "indicate"),
    Key("safety.loop_health.deadline_fraction", low=0.0, high=10.0, default=0.9, low_open=True),
    Key("safety.loop_health.late_in_a_row", low=1, high=100000, default=10, integer=True),
)


def _limit(v: dict, name: str, unit: str) -> Limit:
    base = f"safety.{name}"
    both = v[f"{base}.action"]
    return Limit(lower=v.get(f"{base}.lower_{unit}"), upper=v.get(f"{base}.upper_{unit}"),
                 persistence=v.get(f"{base}.persistence_samples", 1),
                 lower_action=_ACTION[v.get(f"{base}.lower_action") or both],
                 upper_action=_ACTION[v.get(f"{base}.upper_action") or both])


def _check(v: dict, name: str, unit: str) -> Check:
    base = f"safety.{name}"
    return Check(tolerance=v[f"{base}.tolerance_{unit}"], persistence=v[f"{base}.persistence_samples"],
                 action=_ACTION[v[f"{base}.action"]])


def safety_from_flat(flat: dict, fail) -> SafetyConfig:
    """The SafetyConfig of a flattened controller file (keys ``safety.*``); ``fail(key, problem)``
    makes the error to raise."""
    v = check(flat, KEYS, fail, prefix="safety.")
    if v["safety.specimen_break.idle_force_kn"] >= v["safety.specimen_break.drop_arm_kn"]:
        raise fail("safety.specimen_break.idle_force_kn", "must be below drop_arm_kn (an unloaded cell "
                   "cannot arm the break criteria)")
    return SafetyConfig(
        hold=v["safety.hold"],
        position_gain=v["safety.position_hold_gain_per_m"],
        stop_taper_s=v["safety.stop_taper_s"],
        bench_pc_action=_ACTION[v["safety.bench_pc_timeout_action"]],
        force=_limit(v, "force", "kn"),
        position=_limit(v, "position", "mm"),
        velocity=_limit(v, "velocity", "m_s"),
        p_a=_limit(v, "p_a", "bar"),
        p_b=_limit(v, "p_b", "bar"),
        p_s=_limit(v, "p_s", "bar"),
        tracking_error=_limit(v, "tracking_error", "kn"),
        valve_saturation=_limit(v, "valve_saturation", "s"),
        cell_plausibility=_check(v, "cell_plausibility", "kn"),
        frozen_sensor=FrozenSensorCheck(samples=v["safety.frozen_sensor.samples"],
                                        min_valve=v["safety.frozen_sensor.min_valve"],
                                        min_velocity=v["safety.frozen_sensor.min_velocity_m_s"],
                                        settled_error=v["safety.frozen_sensor.settled_error_kn"],
                                        action=_ACTION[v["safety.frozen_sensor.action"]]),
        motion_consistency=MotionCheck(window=v["safety.motion_consistency.window_samples"],
                                       tolerance=v["safety.motion_consistency.tolerance_mm"],
                                       persistence=v["safety.motion_consistency.persistence_samples"],
                                       action=_ACTION[v["safety.motion_consistency.action"]]),
        supply_window=SupplyWindow(
            high=(v["safety.supply_window.high_lower_fraction"], v["safety.supply_window.high_upper_fraction"]),
            low=(v["safety.supply_window.low_lower_fraction"], v["safety.supply_window.low_upper_fraction"]),
            low_pressure=v["safety.supply_window.low_pressure_bar"],
            tank_tolerance=v["safety.supply_window.tank_tolerance_bar"],
            settle_s=v["safety.supply_window.settle_s"],
            persistence=v["safety.supply_window.persistence_samples"],
            action=_ACTION[v["safety.supply_window.action"]]),
        pressure_order=_check(v, "pressure_order", "bar"),
        specimen_break=SpecimenBreakCheck(
            drop_arm=v["safety.specimen_break.drop_arm_kn"],
            drop_fraction=v["safety.specimen_break.drop_fraction"],
            drop_window=v["safety.specimen_break.drop_window_samples"],
            idle_force=v["safety.specimen_break.idle_force_kn"],
            travel=v["safety.specimen_break.travel_mm"],
            velocity=v["safety.specimen_break.velocity_m_s"],
            persistence=v["safety.specimen_break.persistence_samples"],
            action=_ACTION[v["safety.specimen_break.action"]]),
        soft_limits=SoftLimits(envelope=v["safety.soft_limits.envelope_mm"], zone=v["safety.soft_limits.zone_mm"],
                               braking_time=v["safety.soft_limits.braking_time_ms"]),
        spool_following=_check(v, "spool_following", "percent"),
        flow_balance=FlowBalanceCheck(tolerance=v["safety.flow_balance.tolerance_l_min"],
                                      max_velocity=v["safety.flow_balance.max_velocity_m_s"],
                                      max_spool=v["safety.flow_balance.max_spool_percent"],
                                      persistence=v["safety.flow_balance.persistence_samples"],
                                      action=_ACTION[v["safety.flow_balance.action"]]),
        loop_health=LoopHealth(deadline_fraction=v["safety.loop_health.deadline_fraction"],
                               late_in_a_row=v["safety.loop_health.late_in_a_row"]),
    )
