"""The supervisor's detectors one by one, against what their docstrings and SAFETY.md promise.

Each detector is driven directly with :class:`~firmware_py.detectors.Inputs` (no supervisor in
between), and every expected figure is computed here: the limits' edges (a value at its bound is
inside), persistence counted from a fresh detector, the readings that disarm each detector, the
residuals from the seed's equations (eq 4.18 for the load cell, eqs 4.8-4.9 and 4.19-4.20 for the
flow balance, the trapezoidal integral of v_p for the motion check), the spool model against the
closed-form step response of eq 4.11. test_supervisor.py covers the same detectors through the
supervisor (their actions, first-out, reset); this file pins their arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.vocabulary import FaultCode, PowerLevel, TripAction
from firmware_py.controller_config import load_controller_config
from firmware_py.detectors import (
    CellPlausibility,
    FlowBalance,
    FrozenSensor,
    Inputs,
    LimitDetector,
    LimitDetectors,
    MotionConsistency,
    SpecimenBreak,
    SpoolFollowing,
    SpoolModel,
    SupplyWindow,
    ValveSaturation,
    limit_detectors,
    mask,
    pressure_order,
    soft_limit,
)
from firmware_py.force_loop import SensorSample
from firmware_py.safety_config import Limit
from test_supervisor import SENSOR_BIT, bit, friction
from test_supervisor import sensor_mask as invalid  # Inputs.invalid of these readings

BAR = 1e5
CONFIG = load_controller_config()
SC = CONFIG.safety
DT = CONFIG.dt
READING_BIT = SENSOR_BIT  # the DBC's bits of InvalidSensors
F = FaultCode


def sample(**values) -> SensorSample:
    base = dict(p_a=100 * BAR, p_b=120 * BAR, p_s=250 * BAR, p_t=1 * BAR, x_p=0.0, v_p=0.0, x_v=0.0, f_cell=0.0)
    base.update(values)
    return SensorSample(**base)


def inputs(s: SensorSample | None = None, **fields) -> Inputs:
    return Inputs(s=sample() if s is None else s, **fields)


def safety(**changes):
    return CONFIG.with_changes(safety=replace(SC, **changes))


def run(detector, xs) -> list[int]:
    """The codes of a detector's updates over the Inputs xs."""
    return [detector.update(x) for x in xs]


def first_trip(codes: list[int]) -> int | None:
    """The 1-based sample of the first nonzero code."""
    return next((i + 1 for i, c in enumerate(codes) if c), None)


def test_mask_is_the_or_of_the_dbc_bits():
    assert mask() == 0
    assert mask("p_a") == 1
    assert mask("p_b", "x_v") == (1 << 1) | (1 << 6)
    assert mask(*READING_BIT) == 0xFF


# -- the limit detectors ------------------------------------------------------------------------

# name in limit_detectors' order -> (the Inputs field it reads, how it is armed, the codes lower / upper)
LIMITS = {
    "force": ("f_fb", "loop_closed", F.FORCE_LOWER, F.FORCE_UPPER),
    "position": ("x_p", "loop_closed", F.POSITION_LOWER, F.POSITION_UPPER),
    "velocity": ("v_p", "loop_closed", F.VELOCITY_LOWER, F.VELOCITY_UPPER),
    "p_a": ("p_a", "powered", F.P_A_LOWER, F.P_A_UPPER),
    "p_b": ("p_b", "powered", F.P_B_LOWER, F.P_B_UPPER),
    "p_s": ("p_s", "powered", F.P_S_LOWER, F.P_S_UPPER),
    "tracking_error": ("tracking_error", "tracking", F.TRACKING_ERROR, F.TRACKING_ERROR),
}
ARMED_ALL = dict(loop_closed=True, powered=True, tracking=True)


def limit_inputs(name: str, value: float, *, bad: int = 0, **armed) -> Inputs:
    """Inputs with every limit's value well inside but ``name``'s, which is ``value``."""
    field = LIMITS[name][0]
    inside = dict(f_fb=0.0, tracking_error=0.0)
    values = dict(p_a=100 * BAR, p_b=100 * BAR, p_s=250 * BAR, x_p=0.0, v_p=0.0)
    if field in inside:
        inside[field] = value
    else:
        values[field] = value
    return Inputs(s=sample(**values), invalid=bad, **inside, **{**ARMED_ALL, **armed})


def group(config=CONFIG) -> LimitDetectors:
    return LimitDetectors(limit_detectors(config))


def group_codes(g: LimitDetectors, x: Inputs) -> list[int]:
    """Every code of one sample: update, then resume until it reports nothing more."""
    codes, code = [], g.update(x)
    while code:
        codes.append(code)
        code = g.resume(x)
    return codes


@pytest.mark.parametrize("name, side", [(name, side) for name in LIMITS for side in ("lower", "upper")
                                        if getattr(getattr(SC, name), side) is not None])  # p_s, tracking: upper only
def test_a_limit_at_its_bound_is_inside_and_beyond_it_trips_after_its_persistence(name, side):
    limit: Limit = getattr(SC, name)
    bound = getattr(limit, side)
    field, _, lower_code, upper_code = LIMITS[name]
    code = lower_code if side == "lower" else upper_code
    beyond = math.nextafter(bound, -math.inf if side == "lower" else math.inf)
    g = group()
    for _ in range(3 * limit.persistence + 2):
        assert group_codes(g, limit_inputs(name, bound)) == []
        assert g.present == 0
    codes = [group_codes(g, limit_inputs(name, beyond)) for _ in range(limit.persistence)]
    assert codes == [[]] * (limit.persistence - 1) + [[code]]
    assert g.present == bit(code)
    expected_action = limit.lower_action if side == "lower" else limit.upper_action
    assert g.action(code) == expected_action


def test_a_limit_counts_afresh_after_a_sample_inside():
    """Persistence means samples in a row: a sample back inside clears the count (also through
    the group's shortcut for a sample with every value inside)."""
    n = SC.velocity.persistence + 3
    config = safety(velocity=replace(SC.velocity, persistence=n))
    g = group(config)
    beyond, inside = 1.01 * SC.velocity.upper, 0.0
    for _ in range(3):
        for _ in range(n - 1):
            assert group_codes(g, limit_inputs("velocity", beyond)) == []
        assert g.present == bit(F.VELOCITY_UPPER)
        assert group_codes(g, limit_inputs("velocity", inside)) == []
        assert g.present == 0
    assert [group_codes(g, limit_inputs("velocity", beyond)) for _ in range(n)][-1] == [F.VELOCITY_UPPER]


def test_a_limit_counts_afresh_after_a_sample_beyond_its_other_side():
    n = 3
    config = safety(position=replace(SC.position, persistence=n))
    g = group(config)
    low, high = 1.01 * SC.position.lower, 1.01 * SC.position.upper
    xs = [low, low, high, high, low, low, high, high, high]
    codes = [group_codes(g, limit_inputs("position", v)) for v in xs]
    assert codes == [[]] * 8 + [[F.POSITION_UPPER]]


@pytest.mark.parametrize("name", list(LIMITS))
def test_a_limit_not_armed_holds_its_count_at_zero(name):
    limit: Limit = getattr(SC, name)
    n = limit.persistence + 2
    config = safety(**{name: replace(limit, persistence=n)})
    armed_by = LIMITS[name][1]
    value = 1.5 * limit.upper
    g = group(config)
    for _ in range(4):
        for _ in range(n - 1):
            assert group_codes(g, limit_inputs(name, value)) == []
        assert group_codes(g, limit_inputs(name, value, **{armed_by: False})) == []
        assert g.present == 0
    assert [group_codes(g, limit_inputs(name, value)) for _ in range(n)][-1] != []


# the readings whose invalidity disarms each limit, by feedback
NEEDS = {
    "pressure": {"force": ("p_a", "p_b"), "position": ("x_p",), "velocity": ("v_p",), "p_a": ("p_a",),
                 "p_b": ("p_b",), "p_s": ("p_s",), "tracking_error": ("p_a", "p_b")},
    "cell": {"force": ("f_cell",), "position": ("x_p",), "velocity": ("v_p",), "p_a": ("p_a",),
             "p_b": ("p_b",), "p_s": ("p_s",), "tracking_error": ("f_cell",)},
}


@pytest.mark.parametrize("feedback", ["pressure", "cell"])
@pytest.mark.parametrize("name", list(LIMITS))
def test_a_limit_is_disarmed_by_exactly_the_readings_it_needs(feedback, name):
    config = CONFIG.with_changes(feedback=feedback)
    limit: Limit = getattr(SC, name)
    value = 1.5 * limit.upper
    code = LIMITS[name][3]
    for reading in READING_BIT:
        g = group(config)
        codes = [group_codes(g, limit_inputs(name, value, bad=invalid(reading))) for _ in range(limit.persistence)]
        if reading in NEEDS[feedback][name]:
            assert codes[-1] == [] and g.present == 0, reading
        else:
            assert codes[-1] == [code] and g.present == bit(code), reading


def test_two_limits_in_one_sample_trip_in_the_group_order_and_both_are_present():
    g = group()
    x = Inputs(s=sample(x_p=1.01 * SC.position.upper, p_s=1.01 * SC.p_s.upper), **ARMED_ALL)
    codes = [group_codes(g, x) for _ in range(SC.p_s.persistence)]
    assert codes[0] == [F.POSITION_UPPER]  # position's persistence is 1
    assert codes[-1] == [F.POSITION_UPPER, F.P_S_UPPER]
    assert g.present == bit(F.POSITION_UPPER) | bit(F.P_S_UPPER)
    assert g.action(F.P_S_UPPER) == SC.p_s.upper_action


def test_a_missing_bound_is_no_bound():
    lim = LimitDetector(Limit(lower=None, upper=None, persistence=1, lower_action=TripAction.STOP,
                              upper_action=TripAction.INTERLOCK), F.FORCE_LOWER, F.FORCE_UPPER, "f_fb", 0,
                        "loop_closed")
    for v in (-1e300, -1.0, 0.0, 1.0, 1e300, math.inf, -math.inf):
        assert lim.update(Inputs(s=sample(), f_fb=v, loop_closed=True)) == 0
        assert lim.present == 0
    upper_only = LimitDetector(Limit(lower=None, upper=5.0, persistence=1, lower_action=TripAction.STOP,
                                     upper_action=TripAction.INTERLOCK), F.FORCE_LOWER, F.FORCE_UPPER, "f_fb", 0,
                               "loop_closed")
    assert upper_only.update(Inputs(s=sample(), f_fb=-1e300, loop_closed=True)) == 0
    assert upper_only.update(Inputs(s=sample(), f_fb=6.0, loop_closed=True)) == F.FORCE_UPPER
    assert upper_only.action(F.FORCE_UPPER) == TripAction.INTERLOCK


_limit_value = st.one_of(st.floats(-2.0, 2.0), st.sampled_from([-1.0, 1.0, math.nextafter(1.0, 2.0),
                                                                 math.nextafter(-1.0, -2.0)]))


@settings(max_examples=150, deadline=None)
@given(persistences=st.lists(st.integers(0, 3), min_size=3, max_size=3),
       samples=st.lists(st.tuples(_limit_value, _limit_value, _limit_value, st.booleans(), st.booleans()),
                        min_size=1, max_size=30))
def test_the_group_reports_what_its_limits_report_run_one_by_one(persistences, samples):
    """LimitDetectors' shortcut (one comparison of every value when all are inside) and its
    resume give, sample for sample, the codes and present bits of the limits run alone in order."""

    def limits():
        codes = [(F.FORCE_LOWER, F.FORCE_UPPER), (F.POSITION_LOWER, F.POSITION_UPPER),
                 (F.VELOCITY_LOWER, F.VELOCITY_UPPER)]
        fields = ["f_fb", "s.x_p", "s.v_p"]
        return [LimitDetector(Limit(lower=-1.0, upper=1.0, persistence=n, lower_action=TripAction.STOP,
                                    upper_action=TripAction.HOLD), lo, hi, field, mask("x_p") << i, "loop_closed")
                for i, (n, (lo, hi), field) in enumerate(zip(persistences, codes, fields))]

    alone, g = limits(), LimitDetectors(limits())
    for f, x_p, v_p, closed, x_p_bad in samples:
        x = Inputs(s=sample(x_p=x_p, v_p=v_p), f_fb=f, loop_closed=closed, invalid=mask("v_p") if x_p_bad else 0)
        expected = [code for code in (lim.update(x) for lim in alone) if code]
        present = 0
        for lim in alone:
            present |= lim.present
        assert group_codes(g, x) == expected
        assert g.present == present
        assert [lim.present for lim in g.limits] == [lim.present for lim in alone]


# -- soft limits --------------------------------------------------------------------------------

ENV, ZONE = 0.25, 0.125  # powers of two: room / zone exact


@pytest.mark.parametrize("u", [0.5, -0.5, 1.0, -1.0])
def test_soft_limit_a_command_at_exactly_the_allowed_opening_passes_unlimited(u):
    # room 0.0625 to the near stop (u > 0 moves towards -ENV): allowed 0.5
    x = -ENV + 0.0625 if u > 0 else ENV - 0.0625
    out, limiting = soft_limit(0.5 * math.copysign(1.0, u), x, 0.0, ENV, ZONE, 0.0)
    assert (out, limiting) == (0.5 * math.copysign(1.0, u), False)
    out, limiting = soft_limit(u, x, 0.0, ENV, ZONE, 0.0)
    assert (out, limiting) == ((math.copysign(0.5, u), True) if abs(u) > 0.5 else (u, False))


def test_soft_limit_leaves_zero_and_the_far_direction_alone():
    for x in (-ENV, -ENV + 0.01, 0.0, ENV - 0.01, ENV, 2 * ENV):
        assert soft_limit(0.0, x, 0.0, ENV, ZONE, 0.0) == (0.0, False)
    assert soft_limit(-1.0, -ENV, 0.0, ENV, ZONE, 0.0) == (-1.0, False)  # away from the near stop
    assert soft_limit(1.0, ENV, 0.0, ENV, ZONE, 0.0) == (1.0, False)
    assert soft_limit(1.0, -ENV + ZONE, 0.0, ENV, ZONE, 0.0) == (1.0, False)  # at the zone's edge: room = zone
    assert soft_limit(-1.0, ENV - ZONE, 0.0, ENV, ZONE, 0.0) == (-1.0, False)


def test_soft_limit_at_and_beyond_the_envelope_closes_the_opening_towards_it():
    assert soft_limit(0.3, -ENV, 0.0, ENV, ZONE, 0.0) == (0.0, True)
    assert soft_limit(-0.3, ENV, 0.0, ENV, ZONE, 0.0) == (-0.0, True)
    assert soft_limit(0.3, -ENV - 0.01, 0.0, ENV, ZONE, 0.0) == (0.0, True)
    # the braking distance: at rest 0.0625 from the stop, 0.5 m/s towards it for 0.0625 s: no room
    assert soft_limit(0.3, -ENV + 0.0625, -0.5, ENV, ZONE, 0.125) == (0.0, True)


# -- pressure order -----------------------------------------------------------------------------

def test_pressure_order_at_its_bounds_is_inside_and_trips_beyond_after_its_persistence():
    tol, n = SC.pressure_order.tolerance, SC.pressure_order.persistence
    d = pressure_order(CONFIG)
    p_t, p_s = 1 * BAR, 250 * BAR
    low, high = p_t - tol, p_s + tol
    for p_a, p_b in [(low, low), (high, high), (low, high), (high, low)]:
        assert run(d, [inputs(sample(p_a=p_a, p_b=p_b, p_t=p_t, p_s=p_s), supply_armed=True)] * (n + 1)) == [0] * (n + 1)
        assert d.present == 0
    for name, value in [("p_a", math.nextafter(low, -math.inf)), ("p_a", math.nextafter(high, math.inf)),
                        ("p_b", math.nextafter(low, -math.inf)), ("p_b", math.nextafter(high, math.inf))]:
        d = pressure_order(CONFIG)
        codes = run(d, [inputs(sample(p_t=p_t, p_s=p_s, **{name: value}), supply_armed=True)] * n)
        assert codes == [0] * (n - 1) + [F.PRESSURE_ORDER], (name, value)
        assert d.present == bit(F.PRESSURE_ORDER)
        assert d.action(F.PRESSURE_ORDER) == SC.pressure_order.action


def test_pressure_order_needs_the_supply_up_and_its_four_readings():
    n = SC.pressure_order.persistence
    wrong = sample(p_b=300 * BAR)
    d = pressure_order(CONFIG)
    assert run(d, [inputs(wrong, supply_armed=False)] * (n + 2)) == [0] * (n + 2)
    assert d.present == 0
    for name in READING_BIT:
        d = pressure_order(CONFIG)
        codes = run(d, [inputs(wrong, supply_armed=True, invalid=invalid(name))] * n)
        disarms = name in ("p_a", "p_b", "p_s", "p_t")
        assert codes[-1] == (0 if disarms else F.PRESSURE_ORDER), name
    d = pressure_order(CONFIG)  # an invalid sample clears the count
    xs = [inputs(wrong, supply_armed=True)] * (n - 1) + [inputs(wrong, supply_armed=True, invalid=invalid("p_b"))]
    assert run(d, xs + [inputs(wrong, supply_armed=True)] * (n - 1)) == [0] * (2 * n - 1)


# -- supply window ------------------------------------------------------------------------------

def test_supply_window_is_the_configured_fraction_of_each_level():
    w = SupplyWindow(CONFIG)
    spec = SC.supply_window
    assert w.window(PowerLevel.HIGH) == (spec.high[0] * CONFIG.p_s, spec.high[1] * CONFIG.p_s)
    assert w.window(PowerLevel.LOW) == (spec.low[0] * spec.low_pressure, spec.low[1] * spec.low_pressure)
    assert w.window(PowerLevel.OFF) is None
    for level in (PowerLevel.HIGH, PowerLevel.LOW):
        lo, hi = w.window(level)
        assert w.in_window(lo, level) and w.in_window(hi, level)
        assert not w.in_window(math.nextafter(lo, 0.0), level)
        assert not w.in_window(math.nextafter(hi, math.inf), level)
    assert not w.in_window(CONFIG.p_s, PowerLevel.OFF)


def test_supply_window_without_a_command_or_with_power_off_never_trips_on_p_s():
    n = SC.supply_window.settle_s / DT + 10
    for commanded in (False, True):
        w = SupplyWindow(CONFIG)
        if commanded:
            w.command(PowerLevel.HIGH)
            w.command(PowerLevel.OFF)
        assert not w.armed
        assert run(w, [inputs(sample(p_s=0.0))] * int(n)) == [0] * int(n)
        assert w.present == 0 and not w.armed


def test_supply_window_trips_when_p_s_leaves_the_window_it_entered():
    spec, n = SC.supply_window, SC.supply_window.persistence
    w = SupplyWindow(CONFIG)
    w.command(PowerLevel.HIGH)
    lo, hi = w.window(PowerLevel.HIGH)
    assert run(w, [inputs(sample(p_s=0.5 * lo))] * 5) == [0] * 5  # not entered yet, within settle_s
    assert not w.armed
    assert run(w, [inputs(sample(p_s=lo)), inputs(sample(p_s=hi))]) == [0, 0]  # the bounds are inside
    assert w.armed and w.present == 0
    assert run(w, [inputs(sample(p_s=lo))] * (n + 1)) == [0] * (n + 1)
    codes = run(w, [inputs(sample(p_s=math.nextafter(hi, math.inf)))] * n)
    assert codes == [0] * (n - 1) + [F.SUPPLY_WINDOW]
    assert w.present == bit(F.SUPPLY_WINDOW)
    assert w.action(F.SUPPLY_WINDOW) == spec.action


def test_supply_window_not_entered_trips_after_settle_s_at_the_low_level():
    n = SC.supply_window.persistence
    settle = round(SC.supply_window.settle_s / DT)
    w = SupplyWindow(CONFIG)
    w.command(PowerLevel.LOW)
    codes = run(w, [inputs(sample(p_s=CONFIG.p_s))] * (settle + n))  # HIGH's pressure: not LOW's window
    assert first_trip(codes) == settle + n
    w.command(PowerLevel.LOW)  # the same level again: no re-arm
    assert w.update(inputs(sample(p_s=CONFIG.p_s))) == F.SUPPLY_WINDOW


def test_supply_window_checks_the_tank_at_any_level_within_its_tolerance():
    n, tol = SC.supply_window.persistence, SC.supply_window.tank_tolerance
    for p_t in (CONFIG.p_t, CONFIG.p_t + tol, CONFIG.p_t - tol):
        w = SupplyWindow(CONFIG)
        assert run(w, [inputs(sample(p_t=p_t))] * (n + 1)) == [0] * (n + 1), p_t
    for p_t in (math.nextafter(CONFIG.p_t + tol, math.inf), math.nextafter(CONFIG.p_t - tol, -math.inf)):
        w = SupplyWindow(CONFIG)
        assert run(w, [inputs(sample(p_t=p_t))] * n) == [0] * (n - 1) + [F.SUPPLY_WINDOW], p_t
        assert w.present == bit(F.SUPPLY_WINDOW)


@pytest.mark.parametrize("name", list(READING_BIT))
def test_supply_window_is_disarmed_by_an_invalid_p_s_or_p_t_only(name):
    n = SC.supply_window.persistence
    w = SupplyWindow(CONFIG)
    bad_tank = sample(p_t=CONFIG.p_t + 2 * SC.supply_window.tank_tolerance)
    codes = run(w, [inputs(bad_tank, invalid=invalid(name))] * n)
    assert codes[-1] == (0 if name in ("p_s", "p_t") else F.SUPPLY_WINDOW)
    if name in ("p_s", "p_t"):
        assert w.present == 0
        # the invalid samples cleared the count: n - 1 valid ones do not trip
        assert run(w, [inputs(bad_tank)] * (n - 1)) == [0] * (n - 1)


# -- valve saturation ---------------------------------------------------------------------------

@pytest.mark.parametrize("seconds, samples", [(SC.valve_saturation.upper, round(SC.valve_saturation.upper / DT)),
                                              (DT, 1), (0.4 * DT, 1), (2.6 * DT, 3)])
def test_valve_saturation_trips_after_its_time_saturated_with_the_loop_closed(seconds, samples):
    config = safety(valve_saturation=replace(SC.valve_saturation, upper=seconds))
    d = ValveSaturation(config)
    assert run(d, [inputs(loop_closed=False, saturated_prev=True)] * (samples + 1)) == [0] * (samples + 1)
    assert d.present == 0
    codes = run(d, [inputs(loop_closed=True, saturated_prev=True)] * samples)
    assert codes == [0] * (samples - 1) + [F.VALVE_SATURATION]
    assert d.present == bit(F.VALVE_SATURATION)
    assert d.update(inputs(loop_closed=True, saturated_prev=False)) == 0
    assert d.present == 0
    assert d.action(F.VALVE_SATURATION) == SC.valve_saturation.upper_action
    fresh = ValveSaturation(config)
    assert run(fresh, [inputs(loop_closed=True, saturated_prev=True)] * samples) == [0] * (samples - 1) + [
        F.VALVE_SATURATION]


# -- load-cell plausibility (eq 4.18) -----------------------------------------------------------

@pytest.mark.parametrize("v", [0.0, 1e-4, -3e-3, 0.02, -0.15])
def test_cell_residual_at_constant_velocity_is_what_eq_4_18_leaves_over(v):
    d = CellPlausibility(CONFIG)
    f_l, extra = 12e3, 1234.5
    for _ in range(5):
        d.update(inputs(sample(v_p=v, f_cell=f_l + friction(v) + extra), f_l=f_l))
        assert d.residual == pytest.approx(extra, abs=1e-6)


def test_cell_residual_under_constant_acceleration_follows_the_5_ms_filter():
    """a from v_p differences, low-passed: accel_k = accel_{k-1} + dt/(tau + dt) (a - accel_{k-1})."""
    a, tau = 2.0, 5e-3
    alpha = DT / (tau + DT)
    d = CellPlausibility(CONFIG)
    accel = 0.0
    for k in range(40):
        v = 0.05 + a * k * DT
        d.update(inputs(sample(v_p=v, f_cell=friction(v)), f_l=0.0))
        if k > 0:
            accel += alpha * (a - accel)
        assert d.residual == pytest.approx(-CONFIG.mass * accel, rel=1e-9, abs=1e-9), k
    assert accel == pytest.approx(a, rel=1e-3)


def test_cell_plausibility_at_its_tolerance_is_inside_and_beyond_it_trips_after_its_persistence():
    tol, n = SC.cell_plausibility.tolerance, SC.cell_plausibility.persistence
    d = CellPlausibility(CONFIG)
    assert run(d, [inputs(sample(f_cell=tol), f_l=0.0)] * (n + 1)) == [0] * (n + 1)
    assert d.residual == tol and d.present == 0
    codes = run(d, [inputs(sample(f_cell=-math.nextafter(tol, math.inf)), f_l=0.0)] * n)
    assert codes == [0] * (n - 1) + [F.CELL_PLAUSIBILITY]
    assert d.present == bit(F.CELL_PLAUSIBILITY)
    assert d.action(F.CELL_PLAUSIBILITY) == SC.cell_plausibility.action


def test_cell_plausibility_counts_its_persistence_from_a_fresh_start_and_after_invalid_readings():
    n, off = SC.cell_plausibility.persistence, 2 * SC.cell_plausibility.tolerance
    d = CellPlausibility(CONFIG)
    assert run(d, [inputs(sample(f_cell=off))] * n) == [0] * (n - 1) + [F.CELL_PLAUSIBILITY]
    for reset in (dict(invalid=invalid("f_cell")), dict(x_p=SC.soft_limits.envelope)):
        d = CellPlausibility(CONFIG)
        run(d, [inputs(sample(f_cell=off))] * (n - 1))
        if "invalid" in reset:
            d.update(inputs(sample(f_cell=off), invalid=reset["invalid"]))
        else:
            d.update(inputs(sample(f_cell=off, x_p=reset["x_p"])))
        assert d.present == 0
        assert run(d, [inputs(sample(f_cell=off))] * n) == [0] * (n - 1) + [F.CELL_PLAUSIBILITY], reset


def test_cell_plausibility_is_not_evaluated_at_or_beyond_the_envelope():
    env, n = SC.soft_limits.envelope, SC.cell_plausibility.persistence
    off = 5 * SC.cell_plausibility.tolerance
    for x_p in (env, -env, 1.1 * env):
        d = CellPlausibility(CONFIG)
        assert run(d, [inputs(sample(x_p=x_p, f_cell=off))] * (n + 1)) == [0] * (n + 1)
        assert d.present == 0 and d.residual == 0.0
    d = CellPlausibility(CONFIG)
    assert run(d, [inputs(sample(x_p=math.nextafter(env, 0.0), f_cell=off))] * n)[-1] == F.CELL_PLAUSIBILITY


@pytest.mark.parametrize("name", list(READING_BIT))
def test_cell_plausibility_is_disarmed_by_its_four_readings_and_restarts_its_velocity(name):
    n = SC.cell_plausibility.persistence
    needs = ("p_a", "p_b", "v_p", "f_cell")
    off = sample(f_cell=5 * SC.cell_plausibility.tolerance)
    d = CellPlausibility(CONFIG)
    codes = run(d, [inputs(off, invalid=invalid(name))] * n)
    assert codes[-1] == (0 if name in needs else F.CELL_PLAUSIBILITY)
    if name in needs:
        assert d.present == 0
        # after the invalid samples: the count starts afresh and a velocity jump is not an acceleration
        d.update(inputs(sample(v_p=0.0, f_cell=0.0), f_l=0.0))
        d.update(inputs(sample(v_p=0.1, f_cell=friction(0.1)), invalid=invalid(name)))
        assert d.update(inputs(sample(v_p=0.2, f_cell=friction(0.2)), f_l=0.0)) == 0
        assert d.residual == pytest.approx(0.0, abs=1e-6)


# -- motion consistency -------------------------------------------------------------------------

def test_motion_residual_is_x_p_change_over_the_window_minus_the_trapezoidal_integral_of_v_p():
    w = SC.motion_consistency.window
    d = MotionConsistency(CONFIG)
    v = [0.1 * math.sin(0.05 * k) + 0.02 for k in range(5 * w)]
    x = [0.0]
    for k in range(1, len(v)):
        x.append(x[-1] + 0.5 * (v[k] + v[k - 1]) * DT)
    xs_reported = [xi + 1e-4 * k for k, xi in enumerate(x)]  # x_p creeps 0.1 mm per sample beyond v_p
    for k in range(len(v)):
        d.update(inputs(sample(x_p=xs_reported[k], v_p=v[k])))
        if k < w:
            assert d.residual == 0.0 and d.present == 0
        else:
            assert d.residual == pytest.approx(1e-4 * w, rel=1e-6), k


def test_motion_consistency_at_its_tolerance_is_inside_and_beyond_it_trips_after_its_persistence():
    w, tol, n = SC.motion_consistency.window, SC.motion_consistency.tolerance, SC.motion_consistency.persistence
    d = MotionConsistency(CONFIG)
    xs = [inputs(sample(x_p=0.0))] * w + [inputs(sample(x_p=tol))] * w
    codes = run(d, xs)
    assert codes == [0] * (2 * w)
    assert d.residual == tol
    d = MotionConsistency(CONFIG)
    beyond = math.nextafter(tol, 1.0)
    codes = run(d, [inputs(sample(x_p=0.0))] * w + [inputs(sample(x_p=beyond))] * n)
    assert codes == [0] * (w + n - 1) + [F.MOTION_CONSISTENCY]
    assert d.present == bit(F.MOTION_CONSISTENCY)
    assert d.action(F.MOTION_CONSISTENCY) == SC.motion_consistency.action


@pytest.mark.parametrize("name", list(READING_BIT))
def test_motion_consistency_is_disarmed_by_x_p_or_v_p_and_refills_its_window(name):
    w = SC.motion_consistency.window
    d = MotionConsistency(CONFIG)
    run(d, [inputs(sample(x_p=0.0, v_p=0.0))] * (w + 1))
    jump = inputs(sample(x_p=0.5, v_p=0.0), invalid=invalid(name))
    code = d.update(jump)
    if name in ("x_p", "v_p"):
        assert (code, d.present) == (0, 0)
        # the window starts afresh: w samples at the new position and velocity 0.05 m/s integrate exactly
        for k in range(w + 1):
            d.update(inputs(sample(x_p=0.5 + 0.05 * k * DT, v_p=0.05)))
        assert d.residual == pytest.approx(0.0, abs=1e-12)
    else:
        assert d.present == bit(F.MOTION_CONSISTENCY)


def test_motion_consistency_counts_its_persistence_afresh_after_an_invalid_reading():
    w, tol, n = SC.motion_consistency.window, SC.motion_consistency.tolerance, SC.motion_consistency.persistence
    d = MotionConsistency(CONFIG)
    off = [inputs(sample(x_p=0.0))] * w + [inputs(sample(x_p=2 * tol))] * (n - 1)
    run(d, off)
    d.update(inputs(sample(x_p=2 * tol), invalid=invalid("v_p")))
    assert run(d, off + [inputs(sample(x_p=2 * tol))]) == [0] * (w + n - 1) + [F.MOTION_CONSISTENCY]


# -- frozen sensor ------------------------------------------------------------------------------

def frozen_inputs(k: int, *, frozen: str | None = None, u: float = 0.1, v: float = 0.05, **fields) -> Inputs:
    """Sample k of a moving piston whose readings all change, but ``frozen``."""
    values = dict(p_a=100 * BAR + k, p_b=120 * BAR - k, x_p=1e-5 * k, f_cell=1e3 + k)
    if frozen is not None:
        values[frozen] = 42.0
    return Inputs(s=sample(v_p=v, **values), u_prev=u, **fields)


@pytest.mark.parametrize("frozen", FrozenSensor.WATCHED)
def test_a_watched_reading_identical_for_its_samples_trips_and_is_named(frozen):
    n = SC.frozen_sensor.samples
    d = FrozenSensor(CONFIG)
    codes = run(d, [frozen_inputs(k, frozen=frozen) for k in range(n + 1)])
    assert codes == [0] * n + [F.FROZEN_SENSOR]  # n samples unchanged after the first
    assert d.frozen == frozen and d.present == bit(F.FROZEN_SENSOR)
    assert d.action(F.FROZEN_SENSOR) == SC.frozen_sensor.action


def test_frozen_sensor_needs_the_valve_open_and_the_piston_moving_beyond_their_thresholds():
    n, spec = SC.frozen_sensor.samples, SC.frozen_sensor
    for u, v in [(spec.min_valve, 0.05), (-spec.min_valve, 0.05), (0.1, spec.min_velocity), (0.1, -spec.min_velocity)]:
        d = FrozenSensor(CONFIG)
        assert run(d, [frozen_inputs(k, frozen="x_p", u=u, v=v) for k in range(2 * n)]) == [0] * (2 * n)
        assert d.present == 0 and d.frozen is None
    d = FrozenSensor(CONFIG)
    u, v = math.nextafter(spec.min_valve, 1.0), -math.nextafter(spec.min_velocity, 1.0)
    assert run(d, [frozen_inputs(k, frozen="x_p", u=u, v=v) for k in range(n + 1)])[-1] == F.FROZEN_SENSOR


@pytest.mark.parametrize("name", list(READING_BIT))
def test_frozen_sensor_an_invalid_reading_is_not_counted_and_an_invalid_v_p_stops_all(name):
    n = SC.frozen_sensor.samples
    d = FrozenSensor(CONFIG)
    codes = run(d, [frozen_inputs(k, frozen="x_p", invalid=invalid(name)) for k in range(n + 1)])
    assert codes[-1] == (0 if name in ("x_p", "v_p") else F.FROZEN_SENSOR), name
    for frozen in FrozenSensor.WATCHED:  # every watched reading's own bit
        d = FrozenSensor(CONFIG)
        codes = run(d, [frozen_inputs(k, frozen=frozen, invalid=invalid(frozen)) for k in range(n + 1)])
        assert codes[-1] == 0 and d.frozen is None, frozen


@pytest.mark.parametrize("feedback, regulated", [("pressure", ("p_a", "p_b")), ("cell", ("f_cell",))])
def test_frozen_sensor_the_regulated_readings_of_a_settled_hold_are_not_counted(feedback, regulated):
    n, settled = SC.frozen_sensor.samples, SC.frozen_sensor.settled_error
    config = CONFIG.with_changes(feedback=feedback)
    for frozen in FrozenSensor.WATCHED:
        def hold(k, error=settled, f_ref=5e3):
            values = dict(p_a=100 * BAR + k, p_b=120 * BAR - k, x_p=1e-5 * k, f_cell=1e3 + k)
            for name in regulated:  # the loop holds them constant
                values[name] = 7.0
            values[frozen] = 42.0
            return Inputs(s=sample(v_p=0.05, **values), u_prev=0.1, force_control=True, f_ref=f_ref,
                          tracking_error=error)

        d = FrozenSensor(config)
        codes = run(d, [hold(k) for k in range(n + 1)])
        if frozen in regulated:
            assert codes[-1] == 0 and d.frozen is None, frozen
        else:
            assert codes[-1] == F.FROZEN_SENSOR and d.frozen == frozen, frozen
        # beyond the settled error, or with the reference moving, they count as any reading
        for moved in (dict(error=math.nextafter(settled, math.inf)), dict(f_ref=None)):
            d = FrozenSensor(config)
            xs = [hold(k, **{**moved, "f_ref": float(k)} if "f_ref" in moved else moved) for k in range(n + 1)]
            assert run(d, xs)[-1] == F.FROZEN_SENSOR


# -- specimen break -----------------------------------------------------------------------------

def cell(f: float, x_p: float = 0.0, v_p: float = 0.0, **fields) -> Inputs:
    return Inputs(s=sample(f_cell=f, x_p=x_p, v_p=v_p), **{"force_control": True, **fields})


def test_specimen_break_a_drop_from_exactly_the_arming_force_to_exactly_the_fraction_trips():
    spec = SC.specimen_break
    d = SpecimenBreak(CONFIG)
    assert run(d, [cell(spec.drop_arm), cell(spec.drop_fraction * spec.drop_arm)]) == [0, F.SPECIMEN_BREAK]
    assert d.present == bit(F.SPECIMEN_BREAK)
    assert d.action(F.SPECIMEN_BREAK) == spec.action
    for peak, f in [(math.nextafter(spec.drop_arm, 0.0), 0.0),
                    (spec.drop_arm, math.nextafter(spec.drop_fraction * spec.drop_arm, math.inf))]:
        d = SpecimenBreak(CONFIG)
        assert run(d, [cell(peak), cell(f)]) == [0, 0]
        assert d.present == 0


def test_specimen_break_the_first_sample_has_no_peak_to_drop_from():
    spec = replace(SC.specimen_break, drop_arm=0.5, idle_force=0.1)
    d = SpecimenBreak(safety(specimen_break=spec))
    assert d.update(cell(0.1)) == 0  # a peak of 0 (no sample before it), not of anything at all
    assert d.present == 0


def test_specimen_break_the_peak_is_the_largest_magnitude_of_the_drop_window():
    spec = SC.specimen_break
    w, peak = spec.drop_window, 3 * spec.drop_arm
    d = SpecimenBreak(CONFIG)
    xs = [cell(-peak)] + [cell(0.9 * peak)] * (w - 1) + [cell(spec.drop_fraction * peak)]
    assert run(d, xs)[-1] == F.SPECIMEN_BREAK  # -peak is w samples back
    d = SpecimenBreak(CONFIG)
    xs = [cell(-peak)] + [cell(0.5 * peak)] * w + [cell(spec.drop_fraction * peak)]
    assert run(d, xs)[-1] == 0  # now it is w + 1 back: 0.3 x peak is 0.6 of the window's 0.5 x peak


def test_specimen_break_the_cell_unloaded_at_most_idle_force_while_the_piston_travels():
    spec = SC.specimen_break
    for start in (0.0, 0.05, -0.05):
        d = SpecimenBreak(CONFIG)
        d.update(cell(spec.drop_arm, x_p=start))  # loaded, exactly at the arming force
        run(d, [cell(0.9 * spec.drop_arm, x_p=start)] * (spec.drop_window + 1))  # then a slow unloading
        xs = [cell(spec.idle_force, x_p=start + dx) for dx in (0.0, 0.5 * spec.travel)]
        assert run(d, xs) == [0, 0]
        assert d.present == 0
        assert d.update(cell(-spec.idle_force, x_p=start - 0.5 * spec.travel)) == 0  # back the other way
        assert d.update(cell(0.0, x_p=start + spec.travel)) == F.SPECIMEN_BREAK, start
        assert d.present == bit(F.SPECIMEN_BREAK)


def test_specimen_break_not_loaded_or_reloaded_is_no_break():
    spec = SC.specimen_break
    d = SpecimenBreak(CONFIG)
    d.update(cell(math.nextafter(spec.drop_arm, 0.0)))  # never reached drop_arm
    assert run(d, [cell(0.0, x_p=k * spec.travel) for k in range(4)]) == [0] * 4
    d = SpecimenBreak(CONFIG)
    d.update(cell(2 * spec.drop_arm))
    run(d, [cell(0.99 * spec.drop_arm)] * (spec.drop_window + 1))  # a slow unloading
    # just above idle_force the travel does not count, and it restarts from where the cell unloads
    xs = [cell(math.nextafter(spec.idle_force, math.inf), x_p=k * spec.travel) for k in range(4)]
    xs += [cell(0.0, x_p=3 * spec.travel + 0.5 * spec.travel)]
    assert run(d, xs) == [0] * 5


@pytest.mark.parametrize("why", ["open loop", "f_cell invalid", "x_p invalid"])
def test_specimen_break_outside_force_control_or_without_its_readings_forgets_the_load(why):
    spec = SC.specimen_break
    d = SpecimenBreak(CONFIG)
    d.update(cell(2 * spec.drop_arm))
    off = dict(force_control=False) if why == "open loop" else dict(invalid=invalid(why.split()[0]))
    assert d.update(cell(0.0, **off)) == 0  # the drop itself is not seen
    assert d.present == 0
    # back in force control: not loaded any more, and the window is empty
    xs = [cell(0.0, x_p=k * spec.travel) for k in range(4)]
    assert run(d, xs) == [0] * 4
    assert d.update(cell(0.5 * spec.drop_arm)) == 0


def test_specimen_break_velocity_criterion_with_its_persistence():
    spec = replace(SC.specimen_break, velocity=0.25, persistence=3)
    config = safety(specimen_break=spec)
    d = SpecimenBreak(config)
    assert run(d, [cell(0.0, v_p=0.25), cell(0.0, v_p=-0.25)] * 3) == [0] * 6  # at the limit: inside
    assert d.present == 0
    fast = math.nextafter(0.25, 1.0)
    assert run(d, [cell(0.0, v_p=fast), cell(0.0, v_p=-fast), cell(0.0, v_p=fast)]) == [0, 0, F.SPECIMEN_BREAK]
    assert d.present == bit(F.SPECIMEN_BREAK)
    d = SpecimenBreak(config)
    assert run(d, [cell(0.0, v_p=1.0)] * 2 + [cell(0.0, v_p=0.0)] + [cell(0.0, v_p=1.0)] * 2) == [0] * 5
    d = SpecimenBreak(config)
    assert run(d, [cell(0.0, v_p=1.0, invalid=invalid("v_p"))] * 5) == [0] * 5  # v_p invalid: not used
    assert d.present == 0
    d = SpecimenBreak(config)  # an open-loop sample clears the count
    xs = [cell(0.0, v_p=1.0)] * 2 + [cell(0.0, v_p=1.0, force_control=False)] + [cell(0.0, v_p=1.0)] * 3
    assert run(d, xs) == [0] * 5 + [F.SPECIMEN_BREAK]
    d = SpecimenBreak(CONFIG)  # velocity 0: the criterion is off
    assert CONFIG.safety.specimen_break.velocity == 0.0
    assert run(d, [cell(0.0, v_p=5.0)] * 5) == [0] * 5 and d.present == 0


# -- spool model and spool following (eq 4.11) --------------------------------------------------

def second_order_step(t: float, w: float, z: float) -> float:
    """Unit step response of w^2 / (s^2 + 2 z w s + w^2)."""
    if abs(z - 1.0) < 1e-12:
        return 1.0 - (1.0 + w * t) * math.exp(-w * t)
    if z < 1.0:
        wd = w * math.sqrt(1.0 - z * z)
        return 1.0 - math.exp(-z * w * t) * (math.cos(wd * t) + z * w / wd * math.sin(wd * t))
    r = math.sqrt(z * z - 1.0)
    s1, s2 = -w * (z - r), -w * (z + r)
    return 1.0 + (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s1 - s2)


@pytest.mark.parametrize("omega, zeta", [(CONFIG.omega_v, CONFIG.zeta_v), (150.0, 0.5), (250.0, 1.6)])
def test_spool_model_small_step_follows_the_closed_form_of_eq_4_11(omega, zeta):
    config = CONFIG.with_changes(omega_v=omega, zeta_v=zeta, slew_rate=1e6)
    m, step = SpoolModel(config), 0.01
    worst = 0.0
    for k in range(1, 60):
        x = m.step(step)
        worst = max(worst, abs(x - step * second_order_step(k * DT, omega, zeta)))
    assert worst < 0.03 * step  # semi-implicit Euler at dt / 4: within 3 % of the step


def test_spool_model_rate_limit_and_travel_limits():
    slew = CONFIG.slew_rate
    m = SpoolModel(CONFIG)
    xs = [0.0] + [m.step(1.0) for _ in range(40)]
    rates = [(b - a) / DT for a, b in zip(xs, xs[1:])]
    assert max(rates) == pytest.approx(slew, rel=1e-9)  # the full step is slew-limited
    assert all(r <= slew * (1 + 1e-12) for r in rates)
    m = SpoolModel(CONFIG)
    xs = [0.0] + [m.step(-1.0) for _ in range(40)]
    rates = [(b - a) / DT for a, b in zip(xs, xs[1:])]
    assert min(rates) == pytest.approx(-slew, rel=1e-9)
    assert all(r >= -slew * (1 + 1e-12) for r in rates)
    m = SpoolModel(CONFIG)
    for u in (2.0, -2.0):
        xs = [m.step(u) for _ in range(100)]
        assert max(map(abs, xs)) <= 1.0
        assert xs[-1] == math.copysign(1.0, u) and m.v == 0.0


@pytest.mark.parametrize("rail", [1.0, -1.0])
def test_spool_model_at_its_rail_moves_off_it_as_one_seeded_there(rail):
    at_rail, seeded = SpoolModel(CONFIG), SpoolModel(CONFIG)
    for _ in range(100):
        at_rail.step(3 * rail)
    seeded.seed(rail)
    assert (at_rail.x, at_rail.v) == (seeded.x, seeded.v) == (rail, 0.0)
    assert [at_rail.step(0.0) for _ in range(20)] == [seeded.step(0.0) for _ in range(20)]


def test_spool_model_seed_clamps_to_the_travel_and_starts_at_rest():
    m = SpoolModel(CONFIG)
    for x, expected in [(1.5, 1.0), (-1.5, -1.0), (0.3, 0.3), (-0.7, -0.7)]:
        m.step(0.9)
        m.seed(x)
        assert (m.x, m.v) == (expected, 0.0)


def test_spool_following_seeds_its_model_from_the_first_valid_x_v():
    tol, n = SC.spool_following.tolerance, SC.spool_following.persistence
    d = SpoolFollowing(CONFIG)
    assert d.update(inputs(sample(x_v=0.5))) == 0
    assert d.model.x == 0.5 and d.present == 0
    assert run(d, [inputs(sample(x_v=0.5 + tol))] * (n + 1)) == [0] * (n + 1)  # at the tolerance: inside
    assert d.present == 0
    codes = run(d, [inputs(sample(x_v=math.nextafter(0.5 - tol, -1.0)))] * n)
    assert codes == [0] * (n - 1) + [F.SPOOL_FOLLOWING]
    assert d.present == bit(F.SPOOL_FOLLOWING)
    assert d.action(F.SPOOL_FOLLOWING) == SC.spool_following.action
    # an invalid x_v: not evaluated, and the next valid one seeds the model again
    assert d.update(inputs(sample(x_v=0.9), invalid=invalid("x_v"))) == 0
    assert d.present == 0
    assert d.update(inputs(sample(x_v=-0.2))) == 0 and d.model.x == -0.2


def test_spool_following_at_exactly_its_tolerance_is_inside():
    tol, n = SC.spool_following.tolerance, SC.spool_following.persistence
    for x_v in (tol, -tol):
        d = SpoolFollowing(CONFIG)
        d.update(inputs(sample(x_v=0.0)))
        assert run(d, [inputs(sample(x_v=x_v))] * (n + 1)) == [0] * (n + 1)
        assert d.present == 0


def test_spool_following_counts_its_persistence_from_a_fresh_start_and_after_an_invalid_x_v():
    n = SC.spool_following.persistence
    d = SpoolFollowing(CONFIG, measured=False)  # the model stays at 0: x_v 0.5 is off from the first sample
    assert run(d, [inputs(sample(x_v=0.5))] * n) == [0] * (n - 1) + [F.SPOOL_FOLLOWING]
    d = SpoolFollowing(CONFIG, measured=False)
    run(d, [inputs(sample(x_v=0.5))] * (n - 1))
    d.update(inputs(sample(x_v=0.5), invalid=invalid("x_v")))
    assert run(d, [inputs(sample(x_v=0.0))] + [inputs(sample(x_v=0.5))] * n) == [0] * n + [F.SPOOL_FOLLOWING]


def test_spool_following_the_model_steps_with_the_commands_once_seeded():
    d = SpoolFollowing(CONFIG)
    d.commanded(0.5)  # before any sample: nothing to step from
    assert d.model.x == 0.0
    d.update(inputs(sample(x_v=0.1)))
    reference = SpoolModel(CONFIG)
    reference.seed(0.1)
    for u in (0.5, 0.5, -0.2, 0.0):
        d.commanded(u)
        assert d.model.x == reference.step(u)


def test_spool_following_without_a_spool_monitor_is_the_model_from_a_closed_valve():
    d = SpoolFollowing(CONFIG, measured=False)
    d.commanded(0.5)
    reference = SpoolModel(CONFIG)
    assert d.model.x == reference.step(0.5) != 0.0
    d.update(inputs(sample(x_v=d.model.x)))
    assert d.model.x == reference.x  # not seeded from the (derived) x_v


@pytest.mark.parametrize("name", list(READING_BIT))
def test_spool_following_is_disarmed_by_x_v_only(name):
    n = SC.spool_following.persistence
    d = SpoolFollowing(CONFIG)
    d.update(inputs(sample(x_v=0.0)))
    codes = run(d, [inputs(sample(x_v=0.5), invalid=invalid(name))] * n)
    assert codes[-1] == (0 if name == "x_v" else F.SPOOL_FOLLOWING)


# -- flow balance (eqs 4.8-4.9, 4.19-4.20) ------------------------------------------------------

def orifice(k_v: float, x_v: float, dp: float) -> float:
    """Eq 4.8 / 4.9: Q = k_v x_v sgn(dp) sqrt|dp|."""
    return k_v * x_v * math.copysign(math.sqrt(abs(dp)), dp)


def flow_rows(config, n_rows: int, *, x_v: float, v_p: float, x_p: float, r_a: float, r_b: float,
              p_a0: float = 90 * BAR, p_b0: float = 110 * BAR, p_s: float = 250 * BAR, p_t: float = 1 * BAR):
    return [sample(p_a=p_a0 + r_a * k * DT, p_b=p_b0 + r_b * k * DT, p_s=p_s, p_t=p_t, x_p=x_p, v_p=v_p, x_v=x_v)
            for k in range(n_rows)]


def flow_residual(config, rows: list[SensorSample]) -> tuple[float, float]:
    """The unexplained outflow of A and inflow into B over the last persistence + 1 rows: the mean
    of the valve's and the piston's flows over the last persistence rows against the chambers'
    compression flows (V / beta) dp/dt, dp/dt over the whole window."""
    n = config.safety.flow_balance.persistence
    window = rows[-(n + 1):]
    k_a, k_b = config.k_v, config.sigma * config.k_v
    q_a = q_b = 0.0
    for s in window[1:]:
        supply_side = s.x_v >= 0.0
        dp_a = s.p_s - s.p_a if supply_side else s.p_a - s.p_t
        dp_b = s.p_b - s.p_t if supply_side else s.p_s - s.p_b
        q_a += orifice(k_a, s.x_v, dp_a) + config.area_a * s.v_p
        q_b += orifice(k_b, s.x_v, dp_b) + config.area_b * s.v_p
    last, first = window[-1], window[0]
    v_a = config.v_a0 - config.area_a * last.x_p
    v_b = config.v_b0 + config.area_b * last.x_p
    rate_a = (last.p_a - first.p_a) / (n * config.dt)
    rate_b = (last.p_b - first.p_b) / (n * config.dt)
    return q_a / n - v_a / config.beta * rate_a, q_b / n + v_b / config.beta * rate_b


FLOW = CONFIG.with_changes(sigma=0.8, safety=replace(SC, flow_balance=replace(SC.flow_balance, persistence=6)))


@pytest.mark.parametrize("x_v, v_p, x_p", [(0.02, 0.0, 0.0), (-0.03, 0.001, 0.05), (0.0, -0.004, -0.1),
                                           (0.1, 0.005, 0.02), (-0.1, -0.005, 0.0)])
def test_flow_balance_residual_is_the_unexplained_flow_of_each_chamber(x_v, v_p, x_p):
    n = FLOW.safety.flow_balance.persistence
    rows = flow_rows(FLOW, 4 * n, x_v=x_v, v_p=v_p, x_p=x_p, r_a=30 * BAR, r_b=-50 * BAR)
    d = FlowBalance(FLOW)
    for k, s in enumerate(rows):
        d.update(inputs(s, power=PowerLevel.HIGH))
        if k < n:
            assert d.present == 0 and d.residual == (0.0, 0.0)
        else:
            expected = flow_residual(FLOW, rows[:k + 1])
            assert d.residual == pytest.approx(expected, rel=1e-9, abs=1e-15), k


def test_flow_balance_residual_with_a_drop_against_the_flow_direction():
    """A chamber above supply (or below tank) flows back through the valve: sgn(dp) in eq 4.8."""
    n = FLOW.safety.flow_balance.persistence
    for x_v in (0.05, -0.05):
        rows = flow_rows(FLOW, n + 1, x_v=x_v, v_p=0.0, x_p=0.0, r_a=0.0, r_b=0.0, p_a0=260 * BAR, p_b0=0.5 * BAR)
        d = FlowBalance(FLOW)
        for s in rows:
            d.update(inputs(s, power=PowerLevel.HIGH))
        assert d.residual == pytest.approx(flow_residual(FLOW, rows), rel=1e-12)


def test_flow_balance_reports_a_residual_beyond_its_tolerance_at_once_and_not_at_it():
    n = FLOW.safety.flow_balance.persistence
    rows = flow_rows(FLOW, n + 1, x_v=0.0, v_p=0.0, x_p=0.0, r_a=-400 * BAR, r_b=0.0)  # A loses oil: a leak
    probe = FlowBalance(FLOW)
    for s in rows:
        probe.update(inputs(s, power=PowerLevel.HIGH))
    leak = abs(probe.residual[0])
    assert leak == pytest.approx(FLOW.v_a0 / FLOW.beta * 400 * BAR, rel=1e-9) and probe.residual[1] == 0.0
    for tolerance, code in [(leak, 0), (math.nextafter(leak, 0.0), F.FLOW_BALANCE)]:
        config = FLOW.with_changes(safety=replace(FLOW.safety, flow_balance=replace(FLOW.safety.flow_balance,
                                                                                    tolerance=tolerance)))
        d = FlowBalance(config)
        codes = run(d, [inputs(s, power=PowerLevel.HIGH) for s in rows])
        assert codes == [0] * n + [code]
        assert d.present == (bit(F.FLOW_BALANCE) if code else 0)
        assert d.action(F.FLOW_BALANCE) == SC.flow_balance.action
    # chamber B's residual alone also counts
    rows_b = flow_rows(FLOW, n + 1, x_v=0.0, v_p=0.0, x_p=0.0, r_a=0.0, r_b=-400 * BAR)
    d = FlowBalance(FLOW)
    assert run(d, [inputs(s, power=PowerLevel.HIGH) for s in rows_b])[-1] == F.FLOW_BALANCE


@pytest.mark.parametrize("why", ["power off", "moving", "spool open", "invalid"])
def test_flow_balance_away_from_null_or_rest_starts_its_window_afresh(why):
    n = FLOW.safety.flow_balance.persistence
    spec = FLOW.safety.flow_balance
    leak = flow_rows(FLOW, 3 * n, x_v=0.0, v_p=0.0, x_p=0.0, r_a=-400 * BAR, r_b=0.0)
    d = FlowBalance(FLOW)
    run(d, [inputs(s, power=PowerLevel.HIGH) for s in leak[:n + 1]])
    assert d.present == bit(F.FLOW_BALANCE)
    s = leak[n + 1]
    away = {"power off": (s, dict(power=PowerLevel.OFF)),
            "moving": (replace(s, v_p=math.nextafter(spec.max_velocity, 1.0)), dict(power=PowerLevel.HIGH)),
            "spool open": (replace(s, x_v=-math.nextafter(spec.max_spool, 1.0)), dict(power=PowerLevel.HIGH)),
            "invalid": (s, dict(power=PowerLevel.HIGH, invalid=invalid("p_s")))}[why]
    assert d.update(inputs(away[0], **away[1])) == 0
    assert d.present == 0
    codes = run(d, [inputs(s, power=PowerLevel.HIGH) for s in leak[n + 2:2 * n + 3]])
    assert codes == [0] * n + [F.FLOW_BALANCE]  # n + 1 rows again before the first verdict


def test_flow_balance_a_window_interrupted_before_it_filled_starts_afresh_with_its_sums():
    n = FLOW.safety.flow_balance.persistence
    leak = flow_rows(FLOW, 3 * n, x_v=0.0, v_p=0.0, x_p=0.0, r_a=-400 * BAR, r_b=0.0)
    d = FlowBalance(FLOW)
    run(d, [inputs(s, power=PowerLevel.HIGH) for s in leak[:n // 2]])
    assert d.present == 0
    assert d.update(inputs(leak[n // 2], power=PowerLevel.OFF)) == 0
    rest = leak[n // 2 + 1:]
    codes = run(d, [inputs(s, power=PowerLevel.HIGH) for s in rest[:n + 1]])
    assert codes == [0] * n + [F.FLOW_BALANCE]
    assert d.residual == pytest.approx(flow_residual(FLOW, rest[:n + 1]), rel=1e-9, abs=1e-15)
    # moving flows of both chambers, interrupted twice
    rows = flow_rows(FLOW, 4 * n, x_v=0.03, v_p=0.002, x_p=0.01, r_a=20 * BAR, r_b=-10 * BAR)
    d = FlowBalance(FLOW)
    run(d, [inputs(s, power=PowerLevel.HIGH) for s in rows[:n + 3]])
    d.update(inputs(rows[n + 3], power=PowerLevel.HIGH, invalid=invalid("x_v")))
    d.update(inputs(rows[n + 4], power=PowerLevel.OFF))
    run(d, [inputs(s, power=PowerLevel.HIGH) for s in rows[n + 5:2 * n + 6]])
    assert d.residual == pytest.approx(flow_residual(FLOW, rows[n + 5:2 * n + 6]), rel=1e-9, abs=1e-15)


def test_flow_balance_at_its_velocity_and_spool_bounds_is_evaluated():
    n, spec = FLOW.safety.flow_balance.persistence, FLOW.safety.flow_balance
    for v_p, x_v in [(spec.max_velocity, 0.0), (-spec.max_velocity, spec.max_spool), (0.0, -spec.max_spool)]:
        rows = flow_rows(FLOW, n + 1, x_v=x_v, v_p=v_p, x_p=0.0, r_a=-400 * BAR, r_b=0.0)
        d = FlowBalance(FLOW)
        assert run(d, [inputs(s, power=PowerLevel.HIGH) for s in rows])[-1] == F.FLOW_BALANCE, (v_p, x_v)


@pytest.mark.parametrize("name", list(READING_BIT))
def test_flow_balance_needs_all_its_readings_but_the_load_cell(name):
    n = FLOW.safety.flow_balance.persistence
    rows = flow_rows(FLOW, n + 1, x_v=0.0, v_p=0.0, x_p=0.0, r_a=-400 * BAR, r_b=0.0)
    d = FlowBalance(FLOW)
    codes = run(d, [inputs(s, power=PowerLevel.HIGH, invalid=invalid(name)) for s in rows])
    assert codes[-1] == (0 if name != "f_cell" else F.FLOW_BALANCE), name
