"""Laws over input ranges (hypothesis): the compensator inverts the valve, the loop stays bounded.

The oracle for "inverts the valve" is the plant's own orifice equation (plant_sim.model, eq 4.8).
"""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_py import (
    BRANCH_SUPPLY,
    BRANCH_TANK,
    FAULT_NONE,
    ForceController,
    SensorSample,
    ValveCompensator,
    load_controller_config,
)
from plant_sim.model import orifice_flows

BAR = 1e5
CONFIG = load_controller_config()
LAWS = ("pi", "comp1", "comp2", "ff")
SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

LIM = CONFIG.limits  # the law's full scales: inputs within them must give a bounded output
pressure = st.floats(min_value=0.0, max_value=400 * BAR)
any_pressure = st.floats(min_value=-LIM.pressure, max_value=LIM.pressure)  # full scale, noise included
flow = st.floats(min_value=-3e-3, max_value=3e-3)  # +-180 l/min
sigma = st.sampled_from([1.0, 0.75])  # symmetric and matched valve (chapter 7)


def saturate(u: float) -> float:
    return max(-1.0, min(1.0, u))


def valve_command(comp: ValveCompensator, q_ref, branch, p_a, p_b, p_s, p_t) -> float:
    return saturate(comp.command(q_ref, comp.drop(branch, p_a, p_b, p_s, p_t)))


def valve_flow(config, u_v, p_a, p_b, p_s, p_t) -> float:
    """Q_A the valve passes at spool u_v (eq 4.8), the plant's own orifice law."""
    return orifice_flows(u_v, p_a, p_b, p_s, p_t, config.k_v, config.sigma * config.k_v, 0.05 * BAR)[0]


@st.composite
def comp1_case(draw):
    """Pressures with the drop of the flow's branch above dp_min, and the flow's sign picking it."""
    p_s = draw(st.floats(min_value=20 * BAR, max_value=350 * BAR))
    p_t = draw(st.floats(min_value=0.0, max_value=5 * BAR))
    p_a = draw(st.floats(min_value=p_t + CONFIG.dp_min * 1.001, max_value=p_s - CONFIG.dp_min * 1.001))
    p_b = draw(pressure)
    q_ref = draw(flow.filter(lambda q: q != 0.0))
    return q_ref, p_a, p_b, p_s, p_t


@given(comp1_case())
@SETTINGS
def test_compensator_1_inverts_the_orifice_on_both_branches(case):
    q_ref, p_a, p_b, p_s, p_t = case
    comp = ValveCompensator(CONFIG)
    branch = BRANCH_SUPPLY if q_ref > 0 else BRANCH_TANK
    u_unsat = comp.command(q_ref, comp.drop(branch, p_a, p_b, p_s, p_t))
    if abs(u_unsat) <= 1.0:
        assert valve_flow(CONFIG, u_unsat, p_a, p_b, p_s, p_t) == pytest.approx(q_ref, rel=1e-12)
    else:  # saturated: the valve gives what it can, in the asked direction, and no more
        q = valve_flow(CONFIG, saturate(u_unsat), p_a, p_b, p_s, p_t)
        assert abs(q) < abs(q_ref) and math.copysign(1.0, q) == math.copysign(1.0, q_ref)


@st.composite
def steady_case(draw):
    """Steady-flow pressures of eqs 4.35-4.38 at load pressure p_L, for a valve of ratio sigma."""
    s = draw(sigma)
    config = CONFIG.with_changes(sigma=s)
    a, s2 = config.alpha, s * s
    p_s = draw(st.floats(min_value=50 * BAR, max_value=350 * BAR))
    p_t = draw(st.floats(min_value=0.0, max_value=3 * BAR))
    q_ref = draw(flow.filter(lambda q: q != 0.0))
    den = s2 + a**3
    if q_ref > 0:  # supply branch: p_S - p_A = sigma^2 (p_S - p_L - alpha p_T) / den > dp_min
        p_l_max = p_s - a * p_t - CONFIG.dp_min * 1.01 * den / s2
        p_l = draw(st.floats(min_value=-a * p_s, max_value=p_l_max))
        p_a = (a**3 * p_s + s2 * p_l + s2 * a * p_t) / den
        p_b = (a**2 * p_s - a**2 * p_l + s2 * p_t) / den
    else:  # tank branch: p_A - p_T = sigma^2 (alpha p_S + p_L - p_T) / den > dp_min
        p_l_min = p_t - a * p_s + CONFIG.dp_min * 1.01 * den / s2
        p_l = draw(st.floats(min_value=p_l_min, max_value=p_s))
        p_a = (s2 * p_l + a * s2 * p_s + a**3 * p_t) / den
        p_b = (s2 * p_s - a**2 * p_l + a**2 * p_t) / den
    return config, q_ref, p_a, p_b, p_s, p_t


@given(steady_case())
@SETTINGS
def test_compensator_2_inverts_the_orifice_at_steady_flow_pressures(case):
    config, q_ref, p_a, p_b, p_s, p_t = case
    comp = ValveCompensator(config, load_pressure=True)
    branch = BRANCH_SUPPLY if q_ref > 0 else BRANCH_TANK
    u_unsat = comp.command(q_ref, comp.drop(branch, p_a, p_b, p_s, p_t))
    if abs(u_unsat) <= 1.0:
        assert valve_flow(config, u_unsat, p_a, p_b, p_s, p_t) == pytest.approx(q_ref, rel=1e-9)


@given(st.sampled_from([False, True]), st.sampled_from([BRANCH_SUPPLY, BRANCH_TANK]),
       flow, flow, any_pressure, any_pressure, any_pressure, any_pressure)
@SETTINGS
def test_compensator_is_monotone_signed_bounded_and_finite(load_pressure, branch, q1, q2, p_a, p_b, p_s, p_t):
    comp = ValveCompensator(CONFIG, load_pressure=load_pressure)
    u1, u2 = (valve_command(comp, q, branch, p_a, p_b, p_s, p_t) for q in (q1, q2))
    for q, u in ((q1, u1), (q2, u2)):
        assert math.isfinite(u) and abs(u) <= 1.0
        assert (u > 0) == (q > 0) and (u < 0) == (q < 0)  # sign(u_v) = sign(Q_ref)
    if q1 <= q2:
        assert u1 <= u2


@given(comp1_case())
@SETTINGS
def test_no_jump_at_the_switching_point_beyond_what_the_pressures_imply(case):
    """Across x_v = 0 the command changes only by sqrt(dp_supply / dp_tank): the flow stays Q_ref."""
    q_ref, p_a, p_b, p_s, p_t = case
    q_ref = q_ref * 1e-2  # small flow: the switch happens near a closed spool
    comp = ValveCompensator(CONFIG)
    u_supply = valve_command(comp, q_ref, BRANCH_SUPPLY, p_a, p_b, p_s, p_t)
    u_tank = valve_command(comp, q_ref, BRANCH_TANK, p_a, p_b, p_s, p_t)
    implied = math.sqrt((p_a - p_t) / (p_s - p_a))
    assert u_supply == pytest.approx(u_tank * implied, rel=1e-12)


sensor = st.builds(
    SensorSample, p_a=any_pressure, p_b=any_pressure, p_s=any_pressure, p_t=any_pressure,
    x_p=st.floats(min_value=-LIM.position, max_value=LIM.position),
    v_p=st.floats(min_value=-LIM.velocity, max_value=LIM.velocity),
    x_v=st.floats(min_value=-LIM.spool, max_value=LIM.spool), f_cell=st.floats(min_value=-LIM.force, max_value=LIM.force))
reference = st.tuples(st.floats(min_value=-LIM.force, max_value=LIM.force),
                      st.floats(min_value=-LIM.force_rate, max_value=LIM.force_rate))


@given(st.sampled_from(LAWS), st.sampled_from(["spool", "valve", "reference"]),
       st.lists(st.tuples(sensor, reference), min_size=1, max_size=20))
@SETTINGS
def test_any_finite_input_within_full_scale_gives_a_bounded_finite_output(law, switch, steps):
    controller = ForceController(CONFIG.with_changes(law=law, switch=switch))
    for s, (f_ref, rate) in steps:
        out = controller.step(s, f_ref, rate)
        assert out.fault == FAULT_NONE
        assert abs(out.u_v) <= 1.0
        for value in (out.u_v, out.u_unsat, out.f_fb, out.error, out.q_ref, out.q_ff, out.integrator):
            assert math.isfinite(value)


@given(st.sampled_from(LAWS), st.lists(st.tuples(sensor, reference), min_size=1, max_size=30))
@SETTINGS
def test_determinism_two_runs_give_the_same_bits(law, steps):
    runs = []
    for _ in range(2):
        controller = ForceController(CONFIG.with_law(law))
        runs.append([tuple(float.hex(float(v)) for v in (o.u_v, o.u_unsat, o.q_ref, o.q_ff, o.integrator))
                     for o in (controller.step(s, f, r) for s, (f, r) in steps)])
    assert runs[0] == runs[1]


def bench_sample(**changes) -> SensorSample:
    values = dict(p_a=110 * BAR, p_b=140 * BAR, p_s=250 * BAR, p_t=1 * BAR, x_p=0.0, v_p=0.0, x_v=0.0,
                  f_cell=0.0)
    values.update(changes)
    return SensorSample(**values)


@given(st.sampled_from(LAWS), st.floats(min_value=100e3, max_value=LIM.force), st.integers(50, 400),
       st.sampled_from([1.0, -1.0]), st.floats(min_value=100.0, max_value=20e3))
@settings(max_examples=30, deadline=None)
def test_anti_windup_integrator_bounded_and_leaves_saturation_quickly(law, error, n_saturated, sign, back):
    """A force error the valve cannot remove for n steps, then a small error the other way.

    The integrator is held within the full-open output of the present step (|u| = 1, resp. the
    full-open flow at the present drop), so the first step on the new branch brings it back.
    """
    config = CONFIG.with_changes(law=law, feedback="cell")
    controller = ForceController(config)
    s = bench_sample(x_v=sign * 0.5)
    comp = ValveCompensator(config, load_pressure=law == "comp2")
    q_limit = comp.full_open_flow(comp.drop(int(sign), s.p_a, s.p_b, s.p_s, s.p_t))
    for _ in range(n_saturated):
        out = controller.step(s, sign * error)
        assert abs(out.integrator) <= (1.0 if law == "pi" else q_limit)
    assert out.saturated and out.u_v == sign
    reverse = bench_sample(x_v=-sign * 0.5)
    steps = 1
    while controller.step(reverse, -sign * back).saturated:
        steps += 1
        assert steps <= 2
