"""The control laws against formulas computed here from the gains (issue 13), not against each other.

Anti-windup (force_loop.py's docstring): the integral takes the current error, integral =
I + T_s ki e; after the clamp it gets T_s kt (u_sat - u_unsat) (the flow laws: T_s kt (Q_sat -
Q_ref), Q_sat = sgn(u) k_vC sqrt(dp)); the stored integrator is clamped to the full-open output
(|u| = 1, resp. k_vC sqrt(dp)). Under a constant error that the valve cannot remove, the stored
integrator converges to the fixed point of that map,

    I* = u_sat - kp e + (ki / kt) e - T_s ki e       (pi)
    I* = Q_sat - Q_ff - kp e + (ki / kt) e - T_s ki e    (comp1, comp2, ff)

and with kt = 0 it grows by T_s ki e per step up to the clamp. The compensator divides by
sqrt(max(dp, dp_min)). Each figure is checked for the float and for the fixed-point law, each
against the formula; the fixed-point law within a few of its lsb (Q30 for u and the force-PI
integrator, Q36 m^3/s for flows, FIXED_POINT.md). Further down: the fault record, the full-scale
check at its edges, and the fixed-point arithmetic (block floating point, QConst) against exact
rationals.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from fractions import Fraction

import pytest

from firmware_py import PIGains, SensorSample, load_controller_config
from firmware_py.controller_config import ConfigError
from firmware_py.fixed_point import (
    FixedPointForceController,
    QConst,
    isqrt64,
    pf_add,
    pf_div,
    pf_mul,
    pf_norm,
    wrap32,
)
from firmware_py.force_loop import BRANCH_SUPPLY, BRANCH_TANK, ForceController

BAR = 1e5
BASE = load_controller_config()
T_S = 1e-3  # controller.toml: rate_hz = 1000
K_VC = 100e-3 / 60.0 / math.sqrt(35 * BAR)  # Q_N / sqrt(dp_N), k_vc_ratio 1 (controller.toml)
DP_MIN = 5 * BAR  # controller.toml: compensator.dp_min_bar
# The fixed-point law's tolerances: a few lsb of its formats (FIXED_POINT.md), gains at 2^-31.
U_TOL = {False: 1e-12, True: 8 * 2.0**-30}
FLOW_TOL = {False: 1e-17, True: 2e-10}
# u_v relative: the fixed-point drop is whole pascals (0.5 Pa of dp_min = 5 bar is 5e-7 of its root)
U_REL = {False: 1e-13, True: 6e-7}
LAWS = ["pi", "comp1", "comp2", "ff"]
FLOW_LAWS = ["comp1", "comp2", "ff"]
VARIANTS = [False, True]  # fixed point?


def make(config, fixed: bool):
    return FixedPointForceController(config) if fixed else ForceController(config)


def variant_id(fixed: bool) -> str:
    return "fixed" if fixed else "float"


def sample(**values) -> SensorSample:
    base = dict(p_a=110 * BAR, p_b=140 * BAR, p_s=250 * BAR, p_t=1 * BAR, x_p=0.0, v_p=0.0, x_v=0.0,
                f_cell=0.0)
    base.update(values)
    return SensorSample(**base)


def test_the_constants_the_oracles_use_are_the_shipped_configuration():
    assert BASE.dt == T_S and BASE.dp_min == DP_MIN
    assert BASE.k_vc == pytest.approx(K_VC, rel=1e-15)
    assert BASE.force_pi == PIGains(kp=6.5e-6, ki=9.8e-4, kt=150.0)
    assert BASE.flow_pi == PIGains(kp=5.0e-9, ki=2.8e-6, kt=200.0)
    assert BASE.ff_pi == PIGains(kp=3.0e-8, ki=1.6e-6, kt=53.0)


def gains_of(config) -> PIGains:
    return {"pi": config.force_pi, "comp1": config.flow_pi, "comp2": config.flow_pi, "ff": config.ff_pi}[config.law]


def settled(first: float, step, n: int = 400) -> list[float]:
    values = [first]
    for _ in range(n):
        values.append(step())
    return values


# --- the force PI ---------------------------------------------------------------------------

PI_ERROR = 2e5  # N: F_ref 100 kN against F_cell -100 kN (cell feedback): u_unsat 1.5 on step 1


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_pi_back_calculation_first_saturated_step_and_settled_state(fixed, sign):
    config = BASE.with_changes(law="pi", feedback="cell")
    kp, ki, kt = 6.5e-6, 9.8e-4, 150.0
    e = sign * PI_ERROR
    s = sample(f_cell=-e / 2)
    law = make(config, fixed)
    out = law.step(s, e / 2)
    assert out.error == e
    u_unsat = kp * e + T_S * ki * e
    assert abs(u_unsat) > 1.0  # the precondition: saturated on the first step
    assert out.u_v == sign and out.saturated
    assert out.u_unsat == pytest.approx(u_unsat, abs=U_TOL[fixed])
    assert out.integrator == pytest.approx(T_S * ki * e + T_S * kt * (sign - u_unsat), abs=U_TOL[fixed])
    for _ in range(300):  # |1 - T_s kt| = 0.85 per step
        out = law.step(s, e / 2)
    i_star = sign - kp * e + ki / kt * e - T_S * ki * e
    assert abs(i_star) < 1.0  # inside the clamp: the back-calculation alone holds it
    assert out.integrator == pytest.approx(i_star, abs=U_TOL[fixed])
    assert out.u_v == sign and out.u_unsat == pytest.approx(sign + ki / kt * e, abs=U_TOL[fixed])


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_pi_without_back_calculation_integrates_up_to_the_clamp(fixed, sign):
    config = BASE.with_changes(law="pi", feedback="cell", force_pi=PIGains(kp=6.5e-6, ki=9.8e-4, kt=0.0))
    e = sign * PI_ERROR
    s = sample(f_cell=-e / 2)
    law = make(config, fixed)
    got = [law.step(s, e / 2).integrator for _ in range(10)]
    want = [sign * min((n + 1) * T_S * 9.8e-4 * PI_ERROR, 1.0) for n in range(10)]  # 0.196 per step
    assert got == pytest.approx(want, abs=U_TOL[fixed])
    assert got[-1] == sign  # held at the clamp, exactly


# --- the flow laws --------------------------------------------------------------------------

FLOW_ERROR = 2e5  # N
V_P = -0.02  # m/s for "ff": Q_ff = -A_A v_p (reduced model, no lead) = 1.0e-4 m^3/s
A_A = math.pi * 0.080**2 / 4  # controller.toml: piston_diameter_mm


def flow_case(law: str, sign: float, gains: PIGains | None = None):
    """The law's configuration and a sample with a 10 bar drop on the branch the error asks for."""
    changes = dict(law=law, feedback="cell", switch="spool", ff_model="reduced", ff_lead=0.0)
    if gains is not None:
        changes[{"comp1": "flow_pi", "comp2": "flow_pi", "ff": "ff_pi"}[law]] = gains
    config = BASE.with_changes(**changes)
    e = sign * FLOW_ERROR
    v_p = V_P if law == "ff" else 0.0
    if sign > 0:  # supply branch: comp1's drop p_S - p_A = 10 bar
        s = sample(p_s=40 * BAR, p_a=30 * BAR, p_b=20 * BAR, p_t=1 * BAR, x_v=0.5, v_p=v_p, f_cell=-e / 2)
    else:  # tank branch: p_A - p_T = 10 bar
        s = sample(p_s=40 * BAR, p_a=11 * BAR, p_b=20 * BAR, p_t=1 * BAR, x_v=-0.5, v_p=-v_p, f_cell=-e / 2)
    return config, s, e


def drop_of(law: str, config, s: SensorSample) -> float:
    """The compensator's drop from eq 6.1 (comp 1) or eq 6.2 in the steady-flow form (comp 2)."""
    supply = s.x_v >= 0.0
    if law == "comp2":
        a, s2 = config.alpha, config.sigma**2
        p_l = s.p_a - a * s.p_b
        dp = s2 / (s2 + a**3) * ((s.p_s - p_l - a * s.p_t) if supply else (a * s.p_s + p_l - s.p_t))
    else:
        dp = (s.p_s - s.p_a) if supply else (s.p_a - s.p_t)
    return max(dp, DP_MIN)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("law", FLOW_LAWS)
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_flow_back_calculation_on_the_first_saturated_step(fixed, law, sign):
    config, s, e = flow_case(law, sign)
    g = gains_of(config)
    q_full = K_VC * math.sqrt(drop_of(law, config, s))
    q_ff = -A_A * s.v_p if law == "ff" else 0.0
    out = make(config, fixed).step(s, e / 2)
    q_ref = q_ff + g.kp * e + T_S * g.ki * e
    assert abs(q_ref) > q_full  # the precondition: saturated on the first step
    assert out.branch == (BRANCH_SUPPLY if sign > 0 else BRANCH_TANK)
    assert out.u_v == sign and out.saturated
    assert out.q_ff == pytest.approx(q_ff, abs=FLOW_TOL[fixed])
    assert out.q_ref == pytest.approx(q_ref, abs=FLOW_TOL[fixed])
    assert out.u_unsat == pytest.approx(q_ref / q_full, rel=U_REL[fixed] if fixed else 1e-13)
    want = T_S * g.ki * e + T_S * g.kt * (sign * q_full - q_ref)
    assert abs(want) < q_full  # inside the clamp: the back-calculation alone sets it
    assert out.integrator == pytest.approx(want, abs=FLOW_TOL[fixed])


# Gains whose settled integrator lies inside the clamp (the shipped flow PI's lies on it: next test).
SETTLE_GAINS = {"comp1": PIGains(kp=5.0e-9, ki=2.8e-6, kt=500.0), "comp2": PIGains(kp=5.0e-9, ki=2.8e-6, kt=500.0),
                "ff": None}  # ff's shipped gains (kt = ki/kp) settle inside


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("law", FLOW_LAWS)
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_flow_back_calculation_settles_at_its_fixed_point(fixed, law, sign):
    config, s, e = flow_case(law, sign, SETTLE_GAINS[law])
    g = gains_of(config)
    q_full = K_VC * math.sqrt(drop_of(law, config, s))
    q_ff = -A_A * s.v_p if law == "ff" else 0.0
    law_ = make(config, fixed)
    for _ in range(800):  # |1 - T_s kt| <= 0.947 per step: 0.947^800 = 1e-19
        out = law_.step(s, e / 2)
    i_star = sign * q_full - q_ff - g.kp * e + g.ki / g.kt * e - T_S * g.ki * e
    assert abs(i_star) < 0.9 * q_full  # inside the clamp
    assert out.integrator == pytest.approx(i_star, abs=FLOW_TOL[fixed])
    assert out.u_v == sign
    assert out.q_ref == pytest.approx(sign * q_full + g.ki / g.kt * e, abs=FLOW_TOL[fixed])


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("law", ["comp1", "comp2"])
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_shipped_flow_gains_settle_on_the_clamp_at_the_full_open_flow(fixed, law, sign):
    config, s, e = flow_case(law, sign)
    g = gains_of(config)
    q_full = K_VC * math.sqrt(drop_of(law, config, s))
    i_star = sign * q_full - g.kp * e + g.ki / g.kt * e - T_S * g.ki * e
    assert abs(i_star) > q_full  # the unclamped fixed point lies beyond the full-open flow ...
    law_ = make(config, fixed)
    for _ in range(50):
        out = law_.step(s, e / 2)
    assert out.integrator == pytest.approx(sign * q_full, abs=FLOW_TOL[fixed])  # ... so the clamp holds it


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("law", FLOW_LAWS)
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_flow_law_without_back_calculation_integrates_up_to_the_full_open_flow(fixed, law, sign):
    config, s, e = flow_case(law, sign, PIGains(kp=5.0e-9, ki=1.0e-6, kt=0.0))
    q_full = K_VC * math.sqrt(drop_of(law, config, s))
    law_ = make(config, fixed)
    got = [law_.step(s, e / 2).integrator for _ in range(8)]
    step = T_S * 1.0e-6 * FLOW_ERROR  # 2e-4 m^3/s per step; the clamp k_vC sqrt(10 bar) = 8.9e-4
    want = [sign * min((n + 1) * step, q_full) for n in range(8)]
    assert got == pytest.approx(want, abs=FLOW_TOL[fixed])
    assert abs(got[-1]) == pytest.approx(q_full, abs=FLOW_TOL[fixed])


@pytest.mark.parametrize("law", ["comp1", "comp2"])
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_the_integrator_clamp_follows_the_drop_of_the_present_step(fixed, law):
    """Wound up on the full-open flow of one drop, then a step with a smaller drop: the clamp is
    the new step's k_vC sqrt(dp), not the old one."""
    config, s, e = flow_case(law, 1.0)
    law_ = make(config, fixed)
    for _ in range(50):
        law_.step(s, e / 2)
    low = sample(p_s=40 * BAR, p_a=36 * BAR, p_b=20 * BAR, p_t=1 * BAR, x_v=0.5, f_cell=-e / 2)
    assert drop_of(law, config, low) < drop_of(law, config, s)
    out = law_.step(low, e / 2)
    assert out.integrator == pytest.approx(K_VC * math.sqrt(drop_of(law, config, low)), abs=FLOW_TOL[fixed])


# --- the compensator's floor ----------------------------------------------------------------

FLOOR_ERROR = 1e4  # N: Q_ref = (kp + T_s ki) e, u_v about 0.12 at dp_min


def floor_sample(law: str, branch: int, drop: float) -> SensorSample:
    """Pressures whose compensator drop (eq 6.1, or eq 6.2's steady form for comp 2) is ``drop``."""
    if law == "comp2":
        a = BASE.alpha
        steady = BASE.sigma**2 / (BASE.sigma**2 + a**3)
        if branch == BRANCH_SUPPLY:  # drop = steady (p_S - p_L - alpha p_T), p_B = p_T = 0: p_L = p_A
            return sample(p_s=100 * BAR, p_a=100 * BAR - drop / steady, p_b=0.0, p_t=0.0, x_v=0.2)
        return sample(p_s=100 * BAR, p_a=drop / steady - a * 100 * BAR, p_b=0.0, p_t=0.0, x_v=-0.2)
    if branch == BRANCH_SUPPLY:
        return sample(p_s=100 * BAR, p_a=100 * BAR - drop, x_v=0.2)
    return sample(p_t=1 * BAR, p_a=1 * BAR + drop, x_v=-0.2)


@pytest.mark.parametrize("drop", [1 * BAR, -2 * BAR], ids=["1 bar", "-2 bar"])
@pytest.mark.parametrize("branch", [BRANCH_SUPPLY, BRANCH_TANK], ids=["supply", "tank"])
@pytest.mark.parametrize("law", FLOW_LAWS)
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_a_drop_below_dp_min_divides_by_sqrt_dp_min(fixed, law, branch, drop):
    config = BASE.with_changes(law=law, feedback="cell", switch="spool")
    g = gains_of(config)
    e = FLOOR_ERROR if branch == BRANCH_SUPPLY else -FLOOR_ERROR
    s = floor_sample(law, branch, drop)
    assert drop_of(law, config, s) == DP_MIN  # the test's own eq 6.1 / 6.2: floored
    out = make(config, fixed).step(s, e)
    q_ref = g.kp * e + T_S * g.ki * e  # v_p = 0, no reference rate: Q_ff = 0
    assert out.branch == branch
    assert out.q_ref == pytest.approx(q_ref, abs=FLOW_TOL[fixed])
    assert out.u_v == pytest.approx(q_ref / (K_VC * math.sqrt(DP_MIN)), rel=U_REL[fixed] if fixed else 1e-13)
    assert 0.05 < abs(out.u_v) < 1.0 and not out.saturated


@pytest.mark.parametrize("law", FLOW_LAWS)
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_a_drop_just_above_dp_min_is_used_as_it_is(fixed, law):
    config = BASE.with_changes(law=law, feedback="cell", switch="spool")
    g = gains_of(config)
    s = floor_sample(law, BRANCH_SUPPLY, 6 * BAR)
    out = make(config, fixed).step(s, FLOOR_ERROR)
    q_ref = (g.kp + T_S * g.ki) * FLOOR_ERROR
    assert out.u_v == pytest.approx(q_ref / (K_VC * math.sqrt(6 * BAR)), rel=U_REL[fixed] if fixed else 1e-12)


# --- the step's record, at a fault and without one --------------------------------------------

@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_a_fault_outputs_zero_in_every_field_and_zeroes_the_previous_valve_signal(fixed, law):
    from firmware_py.force_loop import BRANCH_NONE, FAULT_NOT_FINITE, FAULT_OUT_OF_RANGE, ControlOutput

    for bad, code in ((sample(p_a=math.nan), FAULT_NOT_FINITE), (sample(p_s=401 * BAR), FAULT_OUT_OF_RANGE)):
        controller = make(BASE.with_changes(law=law, switch="valve"), fixed)
        assert controller.step(sample(x_v=0.3), 20e3).u_v != 0.0  # a valve signal to forget
        zero = ControlOutput(u_v=0.0, u_unsat=0.0, f_fb=0.0, error=0.0, q_ref=0.0, q_ff=0.0, integrator=0.0,
                             branch=BRANCH_NONE, saturated=False, fault=code)
        assert controller.step(bad, 20e3) == zero
        assert controller.step(sample(), 20e3) == zero  # latched
        assert (controller.u_prev_q if fixed else controller.u_prev) == 0


@pytest.mark.parametrize("fixed", VARIANTS, ids=variant_id)
def test_the_force_pi_reports_no_flow_and_no_branch(fixed):
    from firmware_py.force_loop import BRANCH_NONE

    controller = make(BASE.with_changes(law="pi"), fixed)
    out = controller.step(sample(), 10e3)
    assert (out.q_ref, out.q_ff, out.branch) == (0.0, 0.0, BRANCH_NONE)
    assert 0.0 < out.u_v < 1.0 and not out.saturated
    assert (controller.u_prev_q * 2.0**-30 if fixed else controller.u_prev) == out.u_v


def test_the_controller_keeps_its_configuration():
    config = BASE.with_changes(law="ff")
    assert ForceController(config).config is config and FixedPointForceController(config).config is config


@pytest.mark.parametrize("feedback", ["pressure", "cell"])
def test_feedback_force_is_eq_4_25_or_the_load_cell_and_the_steps_own(feedback):
    from firmware_py.force_loop import feedback_force

    config = BASE.with_changes(law="pi", feedback=feedback)
    s = sample(p_a=120 * BAR, p_b=90 * BAR, f_cell=-4321.0)
    want = s.f_cell if feedback == "cell" else A_A * (s.p_a - 0.75 * s.p_b)  # alpha = (80^2 - 40^2) / 80^2
    assert feedback_force(s, config) == pytest.approx(want, rel=1e-14)
    assert ForceController(config).step(s, 0.0).f_fb == feedback_force(s, config)


@pytest.mark.parametrize("model", ["reduced", "chambers"])
def test_the_feed_forward_takes_x_p_within_the_end_stops(model):
    """Beyond a stop (a sensor may read past it, up to its full scale) the chambers are those at it."""
    controller = ForceController(BASE.with_changes(law="ff", ff_model=model))
    ratio = None if model == "reduced" else 0.9
    for stop in (0.35, -0.35):
        at_stop = controller.feed_forward(stop, -0.05, 2e5, ratio)
        assert controller.feed_forward(stop * 1.02, -0.05, 2e5, ratio) == at_stop
        assert controller.feed_forward(stop * 0.98, -0.05, 2e5, ratio) != at_stop


# --- the full-scale check (a safety path: a latched fault, u_v = 0) ---------------------------

FULL_SCALE = {"p_a": 400 * BAR, "p_b": 400 * BAR, "p_s": 400 * BAR, "p_t": 400 * BAR, "x_p": 0.36, "v_p": 3.0,
              "x_v": 1.02, "f_cell": 150e3, "f_ref": 150e3, "f_ref_rate": 1e8}  # controller.toml [limits]


def checked(field: str, value: float):
    from firmware_py.force_loop import full_scales, input_fault

    values = {"f_ref": 0.0, "f_ref_rate": 0.0, field: value}
    s = sample(**{k: v for k, v in values.items() if k not in ("f_ref", "f_ref_rate")})
    return input_fault(full_scales(BASE), s, values["f_ref"], values["f_ref_rate"])


@pytest.mark.parametrize("field", FULL_SCALE)
def test_each_input_is_accepted_up_to_its_full_scale_and_refused_beyond(field):
    from firmware_py.force_loop import FAULT_NONE, FAULT_NOT_FINITE, FAULT_OUT_OF_RANGE

    limit = FULL_SCALE[field]
    for sign in (1.0, -1.0):
        assert checked(field, sign * limit) == FAULT_NONE
        assert checked(field, sign * math.nextafter(limit, math.inf)) == FAULT_OUT_OF_RANGE
        assert checked(field, sign * math.inf) == FAULT_NOT_FINITE
    assert checked(field, math.nan) == FAULT_NOT_FINITE


# --- the fixed-point law's building blocks against exact arithmetic ---------------------------
# Block floating point (pf_*) and QConst against the correctly rounded exact result (Fraction,
# round to nearest with ties toward +inf, a 31-bit mantissa), not against one rounding's bound: a
# result one lsb off is a wrong result. Then the feed-forward's end-stop volumes and a
# configuration's refusal text, where the float law does not reach.

def value(a: tuple[int, int]) -> Fraction:
    return Fraction(a[0]) * Fraction(2) ** a[1]


def nearest(x: Fraction) -> tuple[int, int]:
    """x as (m, e), |m| in [2^30, 2^31), m = round(x / 2^e) to nearest, ties toward +inf; 0 is (0, 0)."""
    if x == 0:
        return 0, 0
    e = math.floor(math.log2(abs(x))) - 30
    while abs(x) / Fraction(2) ** e >= 2**31:  # log2 of a Fraction can be off by one near a power of 2
        e += 1
    while abs(x) / Fraction(2) ** e < 2**30:
        e -= 1
    m = math.floor(x / Fraction(2) ** e + Fraction(1, 2))
    if abs(m) == 2**31:
        m, e = m // 2, e + 1
    return m, e


def operands(rnd: random.Random, spread: int):
    m = rnd.choice([1, -1]) * rnd.randrange(1 << 30, 1 << 31)
    n = rnd.choice([1, -1]) * rnd.randrange(1 << 30, 1 << 31)
    e = rnd.randrange(-60, 20)
    return (m, e), (n, e - rnd.randrange(0, spread + 1))


def test_pf_add_is_the_correctly_rounded_sum():
    rnd = random.Random(13)
    for _ in range(4000):  # up to 40 bits apart: beyond 32 the smaller one is below half an lsb
        a, b = operands(rnd, 40)
        assert pf_add(a, b) == nearest(value(a) + value(b)), (a, b)
        assert pf_add(b, a) == pf_add(a, b)
    # 32 bits apart, the sum falls below a power of two: its last bit counts
    a, b = (-(1 << 30), 32), ((1 << 31) - 1, 0)
    assert pf_add(a, b) == nearest(value(a) + value(b)) == (-((1 << 31) - 1), 31)


def test_pf_add_of_zero_is_the_other_operand_whatever_its_exponent():
    for a in ((1 << 30, 0), (-(1 << 30) - 5, 0), (3 << 29, -40), ((1 << 31) - 1, 7)):
        assert pf_add(a, (0, 0)) == a and pf_add((0, 0), a) == a


def test_pf_mul_and_div_are_correctly_rounded():
    rnd = random.Random(31)
    for _ in range(2000):
        a, b = operands(rnd, 40)
        assert pf_mul(a, b) == nearest(value(a) * value(b))
        q = pf_div(a, b)
        assert abs(value(q) - value(a) / value(b)) <= abs(value(a) / value(b)) * Fraction(1, 2**30)


def test_pf_norm_rounds_to_the_nearest_31_bit_mantissa():
    rnd = random.Random(7)
    for _ in range(2000):
        x = rnd.choice([1, -1]) * rnd.randrange(1, 1 << 63)
        e = rnd.randrange(-80, 40)
        assert pf_norm(x, e) == nearest(Fraction(x) * Fraction(2) ** e)


@pytest.mark.parametrize("x", [0, 1, -1, (1 << 31) - 1, 1 << 31, -(1 << 31), -(1 << 31) - 1, 1 << 32, 5 << 40])
def test_wrap32_is_the_low_32_bits_as_a_signed_integer(x):
    low = x & 0xFFFFFFFF
    assert wrap32(x) == (low - (1 << 32) if low >= 1 << 31 else low)


def test_isqrt64_refuses_a_negative_number_by_name():
    with pytest.raises(ValueError) as err:
        isqrt64(-1)
    assert str(err.value) == "isqrt64 of a negative number"


def test_a_configuration_beyond_the_formats_names_key_problem_and_document():
    with pytest.raises(ConfigError) as err:
        FixedPointForceController(BASE.with_changes(limits=replace(BASE.limits, pressure=1e9)))
    assert str(err.value) == ("controller config key 'limits.pressure_bar': 10000 bar > 5000 bar: drops would "
                              "overflow int32 Pa (fixed-point range, see firmware_py/FIXED_POINT.md)")


@pytest.mark.parametrize("model", ["reduced", "chambers"])
def test_the_fixed_point_feed_forward_uses_the_end_stop_volumes_on_the_stop(model):
    """x_p exactly on the stop (its Q28 grid point) takes the exact volumes there, as beyond it."""
    law = FixedPointForceController(BASE.with_changes(law="ff", ff_model=model, ff_lead=0.0, feedback="cell"))

    def q_ff(x_p):
        law.reset()
        s = SensorSample(p_a=105 * BAR, p_b=140 * BAR, p_s=250 * BAR, p_t=1 * BAR, x_p=x_p, v_p=-0.05, x_v=0.1,
                         f_cell=0.0)
        return law.step(s, 0.0, 2e5).q_ff

    for stop in (0.35, -0.35):
        assert q_ff(stop) == q_ff(stop * 1.02)
        assert q_ff(stop * 0.99) != q_ff(stop)


@pytest.mark.parametrize("law", ["comp1", "comp2"])
def test_without_feed_forward_the_fixed_point_q_ff_is_exactly_zero(law):
    controller = FixedPointForceController(BASE.with_changes(law=law))
    s = SensorSample(p_a=105 * BAR, p_b=140 * BAR, p_s=250 * BAR, p_t=1 * BAR, x_p=0.01, v_p=-0.05, x_v=0.1,
                     f_cell=0.0)
    for _ in range(3):
        out = controller.step(s, 5e3, 2e5)
        assert out.q_ff == 0.0


def test_qconst_of_is_the_nearest_31_bit_mantissa_and_keeps_it_in_int32():
    rnd = random.Random(5)
    values = [1.0, -1.0, 1 - 2.0**-40, -(1 - 2.0**-40), 2.0**-31 * 3, 1e-3 * 9.8e-4, 150.0, 1 / 8.909e-7]
    values += [rnd.uniform(-1, 1) * 10.0 ** rnd.randrange(-12, 12) for _ in range(500)]
    for x in values:
        c = QConst.of(x)
        assert 1 << 30 <= abs(c.mant) < 1 << 31, x
        assert (c.mant, -c.exp) == nearest(Fraction(x)), x
    assert QConst.of(1 - 2.0**-40) == QConst(1 << 30, 30)  # rounds up to 2^31: one bit less, exactly 1
    assert QConst.of(0.0) == QConst(0, 0) and QConst.of(-0.0) == QConst(0, 0)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError) as err:
            QConst.of(bad)
        assert str(err.value) == f"constant must be finite, got {bad!r}"


@pytest.mark.parametrize("x", [0, -5, 1 << 32, (1 << 33) - 1])
def test_inv_sqrt_refuses_what_is_outside_1_to_2_32(x):
    from firmware_py.fixed_point import inv_sqrt

    with pytest.raises(ValueError) as err:
        inv_sqrt(x)
    assert str(err.value) == f"inv_sqrt needs 1 <= x < 2^32, got {x}"
