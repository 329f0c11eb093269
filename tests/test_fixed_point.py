"""The fixed-point force law: integer primitives, and the whole law against the float one."""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from expected_figures import at_most
from firmware_py import fixed_point
from firmware_py.controller_config import FEEDBACKS, FF_MODELS, LAWS, SWITCHES, ConfigError, load_controller_config
from firmware_py.force_loop import (
    FAULT_NONE,
    FAULT_NOT_FINITE,
    FAULT_OUT_OF_RANGE,
    ForceController,
    SensorSample,
    feedback_force,
)
from firmware_py.law_contract import BRANCH_SUPPLY, BRANCH_TANK
from firmware_py.laws import make_controller
from firmware_py.fixed_point import (
    FixedPointForceController,
    INT32_MAX,
    INT32_MIN,
    INT64_MAX,
    INT64_MIN,
    INV_SQRT_TABLE_Q29,
    Q_MODEL_FRAC,
    add32,
    add64,
    div_round,
    from_q,
    inv_sqrt,
    isqrt64,
    mul32,
    pf,
    pf_add,
    pf_div,
    pf_mul,
    pf_norm,
    pf_to_q,
    quantise_inputs,
    sat32,
    sat64,
    shr_round,
    sub32,
    wrap32,
)
from plant_sim.simulator import PlantSimulator

int32s = st.integers(INT32_MIN, INT32_MAX)
int64s = st.integers(INT64_MIN, INT64_MAX)
wide = st.integers(-(1 << 100), 1 << 100)


# --- saturation and wrapping ---------------------------------------------------------------

def test_saturation_clamps_exactly_at_the_int32_and_int64_edges():
    assert sat32(INT32_MAX + 1) == INT32_MAX
    assert sat32(INT32_MIN - 1) == INT32_MIN
    assert sat32(INT32_MAX) == INT32_MAX and sat32(INT32_MIN) == INT32_MIN
    assert add32(INT32_MAX, 1) == INT32_MAX
    assert sub32(INT32_MIN, 1) == INT32_MIN
    assert add64(INT64_MAX, 1) == INT64_MAX
    assert add64(INT64_MIN, -1) == INT64_MIN


def test_wrap32_is_twos_complement():
    assert wrap32(INT32_MAX + 1) == INT32_MIN
    assert wrap32(INT32_MIN - 1) == INT32_MAX
    assert wrap32(1 << 32) == 0
    assert wrap32(-1) == -1


@given(wide)
def test_sat32_and_sat64_stay_in_range_and_are_identity_inside(x):
    assert INT32_MIN <= sat32(x) <= INT32_MAX
    assert INT64_MIN <= sat64(x) <= INT64_MAX
    if INT32_MIN <= x <= INT32_MAX:
        assert sat32(x) == x
    if INT64_MIN <= x <= INT64_MAX:
        assert sat64(x) == x


@given(int32s, int32s)
def test_saturating_add_is_the_clamped_exact_sum(a, b):
    assert add32(a, b) == min(max(a + b, INT32_MIN), INT32_MAX)
    assert sub32(a, b) == min(max(a - b, INT32_MIN), INT32_MAX)


@given(wide)
def test_wrap32_keeps_the_low_32_bits(x):
    w = wrap32(x)
    assert INT32_MIN <= w <= INT32_MAX
    assert (w - x) % (1 << 32) == 0


@given(int32s, int32s)
def test_mul32_is_exact_and_fits_int64(a, b):
    assert mul32(a, b) == a * b
    assert INT64_MIN <= mul32(a, b) <= INT64_MAX


def test_mul32_saturates_its_operands_to_int32():
    assert mul32(INT32_MAX + 5, 2) == 2 * INT32_MAX
    assert mul32(INT32_MIN - 5, 1) == INT32_MIN


# --- rounding --------------------------------------------------------------------------------

@given(int64s, st.integers(1, 62))
def test_shr_round_is_nearest_with_ties_toward_plus_infinity(x, n):
    r = shr_round(x, n)
    twice_residual = 2 * (x - r * (1 << n))
    assert -(1 << n) <= twice_residual < (1 << n)  # a tie (residual -1/2 lsb) was rounded up


def test_shr_round_signs_and_ties():
    assert shr_round(5, 1) == 3  # 2.5 -> 3
    assert shr_round(-5, 1) == -2  # -2.5 -> -2 (ties toward +inf)
    assert shr_round(-6, 1) == -3
    assert shr_round(7, 0) == 7
    assert shr_round(7, -2) == 28  # n < 0: exact left shift


@given(int64s, int32s.filter(lambda d: d != 0))
def test_div_round_is_nearest_with_ties_away_from_zero(n, d):
    q = div_round(n, d)
    assert abs(q * d - n) * 2 <= abs(d)
    if abs(q * d - n) * 2 == abs(d):  # a tie: away from zero
        assert abs(q * d) > abs(n)
    assert div_round(-n, d) == -q


def test_div_round_examples():
    assert div_round(7, 2) == 4
    assert div_round(-7, 2) == -4
    assert div_round(7, -2) == -4
    assert div_round(5, 3) == 2
    assert div_round(-4, 3) == -1


# --- square roots ------------------------------------------------------------------------------

@given(st.integers(0, (1 << 64) - 1))
def test_isqrt64_is_the_exact_floor_root(n):
    r = isqrt64(n)
    assert r * r <= n < (r + 1) * (r + 1)
    assert r == math.isqrt(n)


def test_isqrt64_edges():
    assert [isqrt64(n) for n in (0, 1, 2, 3, 4, 15, 16)] == [0, 1, 1, 1, 2, 3, 4]
    assert isqrt64((1 << 64) - 1) == (1 << 32) - 1


def test_inverse_square_root_table_is_what_its_comment_says():
    assert INV_SQRT_TABLE_Q29 == tuple(isqrt64((1 << 65) // (2 * i + 1)) for i in range(16, 64))


@given(st.integers(1, (1 << 32) - 1))
def test_inv_sqrt_is_within_two_parts_in_a_billion(x):
    y, e = inv_sqrt(x)
    assert 1 << 29 <= y <= 1 << 30
    assert abs(y * 2.0**-e * math.sqrt(x) - 1.0) < 3e-9


def test_inv_sqrt_at_powers_of_four_is_exact():
    for k in range(16):
        y, e = inv_sqrt(4**k)
        assert y * 2.0**-e == 2.0**-k


@given(st.integers(1, (1 << 32) - 2))
def test_inv_sqrt_is_monotone_non_increasing(x):
    y0, e0 = inv_sqrt(x)
    y1, e1 = inv_sqrt(x + 1)
    assert y1 * 2.0**-e1 <= y0 * 2.0**-e0 * (1 + 3e-9)


# --- block floating point (the feed-forward) -----------------------------------------------------

def pf_value(a):
    return math.ldexp(a[0], a[1])


nonzero64 = int64s.filter(lambda x: x != 0)
exponents = st.integers(-80, 40)


@given(nonzero64, exponents)
def test_pf_norm_is_canonical_and_rounds_to_31_bits(x, e):
    m, k = pf_norm(x, e)
    assert 1 << 30 <= abs(m) < 1 << 31
    assert abs(pf_value((m, k)) - math.ldexp(x, e)) <= math.ldexp(abs(x), e) * 2.0**-31
    assert pf_norm(0, e) == (0, 0)


@given(nonzero64, exponents, nonzero64, exponents)
def test_pf_arithmetic_is_within_one_rounding_of_exact(x, ex, y, ey):
    a, b = pf_norm(x, ex), pf_norm(y, ey)
    va, vb = pf_value(a), pf_value(b)
    rel = 2.0**-30  # operands and result each carry <= 2^-31
    assert abs(pf_value(pf_mul(a, b)) - va * vb) <= abs(va * vb) * rel
    assert abs(pf_value(pf_div(a, b)) - va / vb) <= abs(va / vb) * rel
    assert abs(pf_value(pf_add(a, b)) - (va + vb)) <= (abs(va) + abs(vb)) * rel


def test_pf_adding_zero_keeps_the_other_term_whatever_its_exponent():
    small = pf(3, 40)  # 3 * 2^-40
    assert pf_add(pf(0, 0), small) == small
    assert pf_add(small, pf(0, 60)) == small
    assert pf_to_q(pf_add(pf(1, 0), pf(-1, 0)), 34) == 0


# --- the law against the float law -------------------------------------------------------------

BASE = load_controller_config()
LIM = BASE.limits
VARIANTS = {  # law -> the configurations it is checked in (every switch and feedback; ff's models)
    law: [
        BASE.with_changes(law=law, switch=switch, feedback=feedback, ff_model=model, constant_p_a=p_a)
        for switch in SWITCHES for feedback in FEEDBACKS
        for model in (FF_MODELS if law == "ff" else FF_MODELS[:1])
        for p_a in ((None, 105e5) if law != "pi" else (None,))
    ]
    for law in LAWS
}
# The stated bound max |u_v(fixed) - u_v(float)| (FIXED_POINT.md, "The bound"): the number of the
# document, not the module's constant (a looser constant must not loosen the test).
STATED_BOUND_U = 2e-5
Q_MODEL_VALID = 0.1  # m^3/s: the feed-forward flow up to which the bound is stated (FIXED_POINT.md)
EXAMPLES = int(os.environ.get("FIXED_POINT_EXAMPLES", "60"))  # per law; FIXED_POINT.md used 1500


def full_scale(limit: float):
    return st.floats(-limit, limit, allow_nan=False)


samples = st.builds(
    SensorSample,
    p_a=full_scale(LIM.pressure), p_b=full_scale(LIM.pressure), p_s=full_scale(LIM.pressure),
    p_t=full_scale(LIM.pressure), x_p=full_scale(LIM.position), v_p=full_scale(LIM.velocity),
    x_v=full_scale(LIM.spool), f_cell=full_scale(LIM.force),
)
# Pressures a bench can show (tank to above supply), the positions of the stroke, modest speeds:
# where the flow laws' compensator is not simply saturated, so u_v itself is compared.
bench_samples = st.builds(
    SensorSample,
    p_a=st.floats(-5e5, 300e5), p_b=st.floats(-5e5, 300e5), p_s=st.floats(50e5, 300e5),
    p_t=st.floats(0.0, 5e5), x_p=st.floats(-0.36, 0.36), v_p=st.floats(-0.5, 0.5),
    x_v=st.floats(-1.0, 1.0), f_cell=st.floats(-1.2e5, 1.2e5),
)
# ... and a quiet bench (slow piston, sine-like rates), where the feed-forward is not saturated.
quiet_steps = st.tuples(
    st.builds(SensorSample, p_a=st.floats(50e5, 160e5), p_b=st.floats(80e5, 200e5),
              p_s=st.floats(240e5, 260e5), p_t=st.floats(0.5e5, 1.5e5), x_p=st.floats(-0.1, 0.1),
              v_p=st.floats(-0.02, 0.02), x_v=st.floats(-0.3, 0.3), f_cell=st.floats(-4e4, 4e4)),
    st.floats(-4e4, 4e4), st.floats(-2e5, 2e5))
steps = st.tuples(samples | bench_samples, full_scale(LIM.force) | st.floats(-1.2e5, 1.2e5),
                  full_scale(LIM.force_rate) | st.floats(-1e6, 1e6)) | quiet_steps
sequences = st.lists(steps, min_size=1, max_size=25)


def assert_within_bound(config, sequence):
    """Both laws from reset over one input sequence; the float one fed what the integers see."""
    float_law, fixed_law = ForceController(config), FixedPointForceController(config)
    for sample, f_ref, rate in sequence:
        want = float_law.step(*quantise_inputs(sample, f_ref, rate))
        got = fixed_law.step(sample, f_ref, rate)
        assert got.fault == want.fault
        assert abs(got.u_v - want.u_v) <= STATED_BOUND_U, (got, want)
        assert got.branch == want.branch
        assert abs(got.u_v) <= 1.0
        if config.law == "ff" and abs(from_q(fixed_law.q_model_prev_q, Q_MODEL_FRAC)) > Q_MODEL_VALID:
            return  # beyond the stated range of the feed-forward flow (60x the valve's rating)
        if config.switch == "valve" and abs(want.u_v) < STATED_BOUND_U:
            return  # next step's branch is sgn(u_prev): undecidable within the bound, see FIXED_POINT.md


@pytest.mark.parametrize("law", LAWS)
@settings(max_examples=EXAMPLES, deadline=None)
@given(data=st.data())
def test_fixed_point_law_is_within_its_bound_of_the_float_law(law, data):
    config = data.draw(st.sampled_from(VARIANTS[law]))
    assert_within_bound(config, data.draw(sequences))


def test_the_stated_bound_is_the_documents_and_the_modules():
    text = (Path(__file__).parents[1] / "firmware_py" / "FIXED_POINT.md").read_text()
    assert "`FIXED_POINT_BOUND_U = 2e-5`" in text and STATED_BOUND_U == 2e-5
    assert fixed_point.FIXED_POINT_BOUND_U == STATED_BOUND_U


def test_bound_holds_along_a_long_bench_like_sequence():
    """4000 steps of slowly varying inputs: the integer state does not drift from the float one."""
    for law in LAWS:
        config = BASE.with_changes(law=law)
        sequence = []
        for k in range(4000):
            t = k * 1e-3
            w = 2 * math.pi * t
            p_a, p_b = 105e5 + 35e5 * math.sin(w), 130e5 - 45e5 * math.sin(w + 0.3)
            sample = SensorSample(p_a=p_a, p_b=p_b, p_s=250e5, p_t=1e5, x_p=-0.07 * math.sin(w),
                                  v_p=-0.44 * math.cos(w), x_v=0.3 * math.cos(w + 0.2), f_cell=-3e4 * math.sin(w))
            sequence.append((sample, 3e4 * math.sin(w + 0.05), 3e4 * 2 * math.pi * math.cos(w + 0.05)))
        assert_within_bound(config, sequence)


# --- the boundary: faults, configuration, factory ----------------------------------------------

REST = SensorSample(p_a=105e5, p_b=140e5, p_s=250e5, p_t=1e5, x_p=0.0, v_p=0.0, x_v=0.0, f_cell=0.0)


@pytest.mark.parametrize("law", LAWS)
def test_non_finite_input_is_a_latched_fault_with_the_valve_at_zero(law):
    config = BASE.with_changes(law=law)
    fixed, ref = FixedPointForceController(config), ForceController(config)
    bad = replace(REST, p_a=float("nan"))
    for controller in (fixed, ref):
        assert controller.step(bad, 0.0).fault == FAULT_NOT_FINITE
        out = controller.step(REST, 1e4)  # latched
        assert out.fault == FAULT_NOT_FINITE and out.u_v == 0.0
    assert fixed.step(REST, float("inf")).fault == FAULT_NOT_FINITE
    fixed.reset()
    assert fixed.step(REST, 1e4).fault == FAULT_NONE


@pytest.mark.parametrize("law", LAWS)
def test_out_of_range_input_faults_as_in_the_float_law(law):
    config = BASE.with_changes(law=law)
    beyond = replace(REST, p_s=1.01 * LIM.pressure)
    fixed, ref = FixedPointForceController(config), ForceController(config)
    assert fixed.step(beyond, 0.0) == ref.step(beyond, 0.0)
    assert fixed.step(beyond, 0.0).fault == FAULT_OUT_OF_RANGE
    fixed.reset()
    assert fixed.step(REST, 2 * LIM.force).fault == FAULT_OUT_OF_RANGE


def test_a_configuration_beyond_the_q_formats_is_refused_naming_the_key():
    with pytest.raises(ConfigError) as info:
        FixedPointForceController(BASE.with_changes(limits=replace(LIM, pressure=1e9)))
    assert info.value.key == "limits.pressure_bar"
    with pytest.raises(ConfigError) as info:
        FixedPointForceController(BASE.with_changes(limits=replace(LIM, velocity=20.0)))
    assert info.value.key == "limits.velocity_m_s"


def _refusal(config) -> str | None:
    """The ConfigError text of building the fixed-point law from ``config`` (None: accepted)."""
    try:
        FixedPointForceController(config)
    except ConfigError as refused:
        return f"{refused.key}: {refused.problem}"
    return None


_UP, _DOWN = math.inf, -math.inf
_SMALL_KVC = BASE.with_changes(k_vc_ratio=0.05)  # a full-open flow that fits at 5000 bar
_BIG_AREAS = BASE.with_changes(area_a=0.02, area_b=0.01, v_a0=0.02, v_b0=0.01, k_vc_ratio=0.05)
_RANGE = "(fixed-point range, see firmware_py/FIXED_POINT.md)"
_FULL_SCALE_250_BAR = BASE.with_changes(limits=replace(LIM, pressure=25e6))  # sqrt(4 x 250 bar) = 1e4 exactly


def _k_vc_ratio_at_the_flow_edge() -> float:
    """The k_vc_ratio whose full-open flow k_vC sqrt(4 x 250 bar) is exactly 0.9 of the int32 Q36
    flow range (FIXED_POINT.md: "<= 0.028 m^3/s"), found by stepping over the floats near it."""
    edge = 0.9 * (2**31 - 1) / 2**36
    ratio = edge / 1e4 / BASE.k_v
    for _ in range(1000):
        flow = _FULL_SCALE_250_BAR.with_changes(k_vc_ratio=ratio).k_vc * 1e4
        if flow == edge:
            return ratio
        ratio = math.nextafter(ratio, math.inf if flow < edge else -math.inf)
    raise AssertionError("no k_vc_ratio gives the edge flow exactly")


@pytest.mark.parametrize("config, field, edge, direction, refusal", [
    (_SMALL_KVC, "pressure", 5e8, _UP, f"limits.pressure_bar: 5000 bar > 5000 bar: drops would overflow int32 Pa {_RANGE}"),
    (BASE, "force", 4e6, _UP, f"limits.force_kn: a force error up to 8000 kN > 8000 kN would overflow int32 N Q8 {_RANGE}"),
    (BASE, "force_rate", 5e8, _UP, f"limits.force_rate_kn_per_s: 500000 kN/s > 5e5 kN/s (int32 N/s Q2) {_RANGE}"),
    (BASE, "position", 7.9, _UP, f"limits.position_mm: 7900 mm > 7900 mm (int32 m Q28) {_RANGE}"),
    (BASE, "velocity", 15.9, _UP, f"limits.velocity_m_s: 15.9 m/s > 15.9 m/s (int32 m/s Q27) {_RANGE}"),
    (BASE, "dp_min", 1.0, _DOWN, f"compensator.dp_min_bar: 1 Pa < 1 Pa, the pressure lsb {_RANGE}"),
    (_FULL_SCALE_250_BAR, "k_vc_ratio", _k_vc_ratio_at_the_flow_edge(), _UP,
     f"compensator.k_vc_ratio: full-open flow k_vC sqrt(dp) up to 0.028125 m^3/s > 0.028 m^3/s (int32 m^3/s Q36) {_RANGE}"),
])
def test_each_q_format_bound_accepts_its_edge_and_refuses_one_ulp_beyond(config, field, edge, direction, refusal):
    """FIXED_POINT.md's ranges: the limit's own value is accepted, the next float beyond it refused,
    naming its key; the force check adds the error's two ends (|F_ref| + |F_fb|, the latter the
    larger of the force limit and the full-pressure force on both areas)."""
    def at(value):
        if field in ("dp_min", "k_vc_ratio"):
            return config.with_changes(**{field: value})
        return config.with_changes(limits=replace(config.limits, **{field: value}))
    assert _refusal(at(edge)) is None
    assert _refusal(at(math.nextafter(edge, direction))) == refusal


def test_the_full_pressure_force_on_both_areas_and_the_full_open_flow_are_bounded_too():
    # A_A + A_B = 0.03 m^2 at 3000 bar: 9000 kN on the areas + 100 kN of limit
    beyond = _BIG_AREAS.with_changes(limits=replace(LIM, force=1e5, pressure=3e8))
    assert _refusal(beyond) == f"limits.force_kn: a force error up to 9100 kN > 8000 kN would overflow int32 N Q8 {_RANGE}"
    assert _refusal(_BIG_AREAS.with_changes(limits=replace(LIM, force=1e5, pressure=2e8))) is None  # 6100 kN
    # k_vC sqrt(4 x 5000 bar) = 8.9087e-7 x 44721 m^3/s
    assert _refusal(BASE.with_changes(limits=replace(LIM, pressure=5e8))) == (
        "compensator.k_vc_ratio: full-open flow k_vC sqrt(dp) up to 0.039841 m^3/s > 0.028 m^3/s (int32 m^3/s Q36) "
        + _RANGE)


def test_the_k_v_adaptation_is_refused_by_its_key_and_only_in_the_ff_law():
    adaptive = BASE.with_changes(kv_adaptation=replace(BASE.kv_adaptation, enabled=True))
    assert _refusal(adaptive.with_changes(law="ff")) == ('gains.ff.kv_adaptation.enabled: the fixed-point law has no '
                                                         'k_v adaptation yet: set it "off" or run the float law')
    assert _refusal(adaptive.with_changes(law="comp1")) is None  # only ff reads it
    assert _refusal(BASE.with_changes(law="ff")) is None


def test_make_controller_gives_the_fixed_point_law_on_request():
    assert isinstance(make_controller(BASE, fixed_point=True), FixedPointForceController)
    assert isinstance(make_controller(BASE), ForceController)


@pytest.mark.parametrize("law", LAWS)
def test_signs_at_the_seeds_operating_point(law):
    """Force below the reference opens S->A (u_v > 0); above it, A->T (u_v < 0)."""
    fixed = FixedPointForceController(BASE.with_changes(law=law))
    assert abs(fixed.step(REST, 0.0).f_fb) < 1.0  # REST: the null pressures, F_L = 0
    fixed.reset()
    assert fixed.step(REST, 5e3).u_v > 0.0
    fixed.reset()
    assert fixed.step(REST, -5e3).u_v < 0.0


@pytest.mark.parametrize("law", LAWS)
def test_a_reset_clears_the_integrator_and_a_non_finite_takeover_force_latches_the_fault(law):
    fixed = FixedPointForceController(BASE.with_changes(law=law))
    f_rest = fixed.step(REST, 0.0).f_fb
    for _ in range(20):
        fixed.step(REST, f_rest + 4e3)
    fixed.reset(f_measured=f_rest)
    held = fixed.step(REST, f_rest)  # no error, at rest, no rate: the integrator stays at 0
    assert (held.u_v, held.integrator, held.fault, held.kv_ratio) == (0.0, 0.0, FAULT_NONE, 1.0)
    fixed.reset(f_measured=math.nan)
    assert fixed.step(REST, f_rest).fault == FAULT_NOT_FINITE
    fixed.reset(f_measured=f_rest)
    assert fixed.step(REST, f_rest).fault == FAULT_NONE


@pytest.mark.parametrize("end", [+1.0, -1.0])
def test_the_feed_forward_takes_the_end_stops_volumes_at_the_end_stop_and_beyond(end):
    """x_p beyond an end stop gives, to the bit, the flow at the end stop: the chambers' volumes
    are held at their end-stop values (V_A > 0 and V_B > 0 whatever the transducer reads)."""
    config = BASE.with_changes(law="ff")
    outputs = []
    for x_p in (end * config.stroke / 2.0, end * (config.stroke / 2.0 + 1e-3)):
        sample = replace(REST, x_p=x_p, v_p=0.05)
        fixed = FixedPointForceController(config)
        outputs.append(fixed.step(sample, 2e3, 80e3))
    assert outputs[0].q_ff != 0.0 and outputs[0] == outputs[1]


@pytest.mark.parametrize("law", ["comp1", "comp2", "ff"])
def test_the_matched_valve_is_within_the_bound_too(law):
    """sigma = 0.75 (chapter 7): comp2's drop sigma^2 / (sigma^2 + alpha^3) (eqs 4.43-4.44) and
    the flow ratio of the ff law's chamber model in integers as in float, both branches (switch
    "reference": the branch is the sign of F_ref; REST has F_L = 0)."""
    config = BASE.with_changes(law=law, sigma=0.75, switch="reference")
    moving = replace(REST, v_p=0.05, x_p=0.1)
    for f_ref in (20e3, -20e3, 3e3, -3e3):
        assert_within_bound(config, [(REST, f_ref, 0.0), (moving, f_ref, 60e3)])
    assert {FixedPointForceController(config).step(REST, f_ref).branch for f_ref in (3e3, -3e3)} == {
        BRANCH_SUPPLY, BRANCH_TANK}


def test_the_fixed_point_floor_at_the_smallest_accepted_dp_min_is_that_dp_min():
    """dp_min = 1 Pa (the pressure lsb, the smallest the ranges accept): at a drop of 0 Pa the
    compensator divides by k_vC sqrt(1 Pa), eq 6.1 with the floor, as the float law does."""
    config = BASE.with_changes(law="comp1", dp_min=1.0)
    at_supply = replace(REST, p_a=REST.p_s)
    f_fb = feedback_force(at_supply, config)
    for error in (100.0, 30.0, -30.0):
        out = FixedPointForceController(config).step(at_supply, f_fb + error)
        assert out.u_v == pytest.approx(out.q_ref / (config.k_vc * math.sqrt(1.0)), rel=1e-4)
    # these steps stay within the stated bound (measured 9.1e-6); at dp_min = 1 Pa it does not
    # hold for every input (FIXED_POINT.md states it for the shipped dp_min, scaling with
    # sqrt(5 bar / dp_min): a drop of exactly 1 Pa unfloored reaches 2.5e-5)
    assert_within_bound(config, [(at_supply, f_fb + error, 0.0) for error in (100.0, 30.0, -30.0)])


# --- determinism -------------------------------------------------------------------------------

@settings(max_examples=25, deadline=None)
@given(law=st.sampled_from(LAWS), sequence=sequences)
def test_two_runs_give_the_same_bits(law, sequence):
    config = BASE.with_changes(law=law)
    first, second = FixedPointForceController(config), FixedPointForceController(config)
    outs = [first.step(*step) for step in sequence]
    assert outs == [second.step(*step) for step in sequence]
    first.reset()
    assert outs == [first.step(*step) for step in sequence]  # reset restores the start state


# --- closed loop against the plant -------------------------------------------------------------

def track_sine(controller, bench, seconds=2.0, amplitude=3e4, frequency=1.0):
    """Mean |F_ref - F_L| [N] over the last whole period of a sine on the spring load."""
    plant = PlantSimulator(bench)
    dt = plant.dt
    errors = []
    for k in range(round(seconds / dt)):
        p = plant.sample()
        w = 2 * math.pi * frequency * k * dt
        f_ref, rate = amplitude * math.sin(w), amplitude * 2 * math.pi * frequency * math.cos(w)
        sample = SensorSample(p_a=p.p_a, p_b=p.p_b, p_s=p.p_s, p_t=p.p_t, x_p=p.x_p, v_p=p.v_p,
                              x_v=p.x_v, f_cell=p.f_cell)
        out = controller.step(sample, f_ref, rate)
        assert out.fault == FAULT_NONE
        if k * dt >= seconds - 1.0 / frequency:
            errors.append(abs(f_ref - p.f_l))
        plant.step(out.u_v)
    return sum(errors) / len(errors)


@pytest.mark.parametrize("law", ["pi", "comp1", "ff"])
def test_fixed_point_tracks_the_seeds_sine_as_well_as_float(law, bench):
    config = BASE.with_bench(bench).with_changes(law=law)
    float_error = track_sine(ForceController(config), bench)
    fixed_error = track_sine(FixedPointForceController(config), bench)
    # measured 1.3e-5 / 6.1e-5 / 4.5e-4 N (this test allowed 10 % or 50 N)
    at_most(f"fixed_point.track_sine.{law}.fixed_minus_float_mean_abs_error_n", abs(fixed_error - float_error))
