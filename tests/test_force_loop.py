"""The force loop's behaviour, one named case each, exact expectations and signs (PIDTest style)."""

import math

import pytest

from expected_figures import at_most
from firmware_py import (
    BRANCH_NONE,
    BRANCH_SUPPLY,
    BRANCH_TANK,
    FAULT_NONE,
    FAULT_NOT_FINITE,
    FAULT_OUT_OF_RANGE,
    ForceController,
    PIGains,
    SensorSample,
    load_controller_config,
    make_controller,
)
from plant_sim.simulator import PlantSimulator

BAR = 1e5


@pytest.fixture(scope="module")
def config():
    return load_controller_config()


def sample(**changes) -> SensorSample:
    """A bench at rest near its null pressures (250 bar supply), spool slightly open to A."""
    values = dict(p_a=110 * BAR, p_b=140 * BAR, p_s=250 * BAR, p_t=1 * BAR, x_p=0.0, v_p=0.0,
                  x_v=0.01, f_cell=0.0)
    values.update(changes)
    return SensorSample(**values)


def load_force(config, s: SensorSample) -> float:
    return config.area_a * (s.p_a - config.alpha * s.p_b)


def p_only(config, law):
    """A proportional-only controller of ``law`` (no integral, no lead)."""
    return config.with_changes(
        law=law, force_pi=PIGains(kp=6.5e-6, ki=0.0, kt=0.0),
        flow_pi=PIGains(kp=7.3e-8, ki=0.0, kt=0.0), ff_pi=PIGains(kp=7.3e-8, ki=0.0, kt=0.0),
        ff_lead=0.0)


@pytest.mark.parametrize("law", ["pi", "comp1", "comp2", "ff"])
def test_positive_force_error_gives_positive_valve_signal(config, law):
    s = sample()
    out = ForceController(config.with_law(law)).step(s, load_force(config, s) + 1000.0)
    assert out.error == pytest.approx(1000.0)
    assert out.u_v > 0.0 and out.fault == FAULT_NONE


@pytest.mark.parametrize("law", ["pi", "comp1", "comp2", "ff"])
def test_negative_force_error_gives_negative_valve_signal(config, law):
    s = sample(x_v=-0.01)
    out = ForceController(config.with_law(law)).step(s, load_force(config, s) - 1000.0)
    assert out.u_v < 0.0


def test_p_only_pi_response_equals_kp_times_error(config):
    s = sample()
    f_fb = load_force(config, s)
    out = ForceController(p_only(config, "pi")).step(s, f_fb + 2000.0)
    assert out.u_v == 6.5e-6 * out.error
    assert out.error == pytest.approx(2000.0)
    assert out.integrator == 0.0 and out.branch == BRANCH_NONE and out.q_ref == 0.0


def test_p_only_flow_law_inverts_the_valve_with_the_supply_drop(config):
    s = sample()
    cfg = p_only(config, "comp1")
    out = ForceController(cfg).step(s, load_force(config, s) + 2000.0)
    assert out.q_ref == 7.3e-8 * out.error
    assert out.branch == BRANCH_SUPPLY
    assert out.u_v == pytest.approx(out.q_ref / (cfg.k_v * math.sqrt(s.p_s - s.p_a)), rel=1e-15)


def test_pi_integrator_accumulates_ki_dt_error(config):
    controller = ForceController(config.with_law("pi"))
    s = sample()
    f_ref = load_force(config, s) + 1000.0
    first = controller.step(s, f_ref)
    second = controller.step(s, f_ref)
    step = config.force_pi.ki * config.dt * first.error
    assert first.integrator == pytest.approx(step)
    assert second.integrator == pytest.approx(2 * step)
    assert second.u_v == pytest.approx(config.force_pi.kp * first.error + 2 * step)


def test_reset_clears_the_state_and_a_run_repeats_bit_for_bit(config):
    controller = ForceController(config.with_law("ff"))
    s = sample()
    f_ref = load_force(config, s) + 5000.0
    run = [controller.step(s, f_ref, 1e5) for _ in range(20)]
    assert controller.integrator != 0.0
    controller.reset(f_measured=load_force(config, s))
    assert controller.integrator == 0.0 and controller.u_prev == 0.0 and controller.fault == FAULT_NONE
    assert [controller.step(s, f_ref, 1e5) for _ in range(20)] == run


def test_after_reset_a_reference_at_the_measured_force_holds_the_valve_closed(config):
    for law in ("pi", "comp1", "comp2", "ff"):
        controller = ForceController(config.with_law(law))
        s = sample()
        controller.step(s, 50e3)
        controller.reset(f_measured=load_force(config, s))
        out = controller.step(s, load_force(config, s))
        assert out.u_v == 0.0 and out.integrator == 0.0, law


def test_first_step_after_reset_has_no_lead_kick(config):
    cfg = config.with_law("ff")
    controller = ForceController(cfg)
    s = sample(v_p=0.1)
    out = controller.step(s, load_force(config, s))
    assert out.q_ff == controller.feed_forward(s.x_p, s.v_p, 0.0,
                                               controller.flow_ratio(out.branch, s.p_s - s.p_a, s))


def test_pressure_feedback_is_the_load_force(config):
    s = sample(f_cell=-12345.0)
    out = ForceController(config.with_law("pi")).step(s, 0.0)
    assert out.f_fb == config.area_a * (s.p_a - config.alpha * s.p_b)
    assert out.error == -out.f_fb


def test_load_cell_feedback_uses_f_cell(config):
    s = sample(f_cell=-12345.0)
    for law in ("pi", "comp1"):
        out = ForceController(config.with_changes(law=law, feedback="cell")).step(s, 1000.0)
        assert out.f_fb == -12345.0 and out.error == 13345.0


def test_constant_pressure_compensator_ignores_measured_p_a(config):
    cfg = config.with_changes(law="comp1", feedback="cell", constant_p_a=105 * BAR)
    low = ForceController(cfg).step(sample(p_a=60 * BAR, f_cell=0.0), 3000.0)
    high = ForceController(cfg).step(sample(p_a=200 * BAR, f_cell=0.0), 3000.0)
    assert low.u_v == high.u_v
    assert low.u_v == pytest.approx(low.q_ref / (cfg.k_v * math.sqrt(250 * BAR - 105 * BAR)))


def test_measured_pressure_compensator_follows_p_a(config):
    cfg = config.with_changes(law="comp1", feedback="cell")
    low = ForceController(cfg).step(sample(p_a=60 * BAR), 3000.0)
    high = ForceController(cfg).step(sample(p_a=200 * BAR), 3000.0)
    assert high.u_v > low.u_v > 0.0


@pytest.mark.parametrize("f_ref, branch", [(20e3, BRANCH_SUPPLY), (0.0, BRANCH_SUPPLY), (-20e3, BRANCH_TANK)])
def test_reference_governed_switching_follows_the_sign_of_f_ref(config, f_ref, branch):
    controller = ForceController(config.with_changes(law="comp1", switch="reference"))
    for x_v in (0.3, -0.3):
        assert controller.step(sample(x_v=x_v), f_ref).branch == branch


@pytest.mark.parametrize("x_v, branch", [(0.2, BRANCH_SUPPLY), (0.0, BRANCH_SUPPLY), (-0.2, BRANCH_TANK)])
def test_spool_governed_switching_follows_the_sign_of_x_v(config, x_v, branch):
    controller = ForceController(config.with_changes(law="comp1", switch="spool"))
    for f_ref in (20e3, -20e3):
        assert controller.step(sample(x_v=x_v), f_ref).branch == branch


def test_valve_governed_switching_follows_the_previous_valve_signal(config):
    controller = ForceController(config.with_changes(law="comp1", switch="valve"))
    s = sample(x_v=0.5)
    f_fb = load_force(config, s)
    first = controller.step(s, f_fb - 20e3)
    assert first.branch == BRANCH_SUPPLY and first.u_v < 0.0  # u_prev = 0 after reset
    assert controller.step(s, f_fb - 20e3).branch == BRANCH_TANK


def test_tank_branch_uses_the_drop_from_a_to_tank(config):
    cfg = p_only(config, "comp1")
    s = sample(x_v=-0.2)
    out = ForceController(cfg).step(s, load_force(config, s) - 2000.0)
    assert out.branch == BRANCH_TANK
    assert out.u_v == pytest.approx(out.q_ref / (cfg.k_v * math.sqrt(s.p_a - s.p_t)), rel=1e-15)


def test_compensator_2_equals_compensator_1_at_steady_flow_pressures(config, bench):
    from plant_sim.model import null_pressures

    p_a, p_b = null_pressures(bench, p_l=30 * BAR)
    s = sample(p_a=p_a, p_b=p_b, f_cell=0.0)
    one = ForceController(config.with_changes(law="comp1", feedback="cell")).step(s, 4000.0)
    two = ForceController(config.with_changes(law="comp2", feedback="cell")).step(s, 4000.0)
    assert two.u_v == pytest.approx(one.u_v, rel=1e-12)


def test_k_vc_ratio_scales_the_valve_signal_inversely(config):
    s = sample()
    f_ref = load_force(config, s) + 3000.0
    nominal = ForceController(config.with_changes(law="comp1")).step(s, f_ref)
    halved = ForceController(config.with_changes(law="comp1", k_vc_ratio=0.5)).step(s, f_ref)
    assert halved.u_v == pytest.approx(2.0 * nominal.u_v)


def test_reduced_feed_forward_is_eq_4_31(config):
    cfg = config.with_changes(law="ff", ff_model="reduced", ff_lead=0.0)
    controller = ForceController(cfg)
    x_p, v_p, rate = 0.05, -0.2, 1.9e5
    v_a, v_b = cfg.v_a0 - x_p * cfg.area_a, cfg.v_b0 + x_p * cfg.area_b
    c_h = cfg.beta / v_a + cfg.alpha**2 * cfg.beta / v_b
    expected = -cfg.area_a * v_p + rate / (cfg.area_a * c_h)
    assert controller.feed_forward(x_p, v_p, rate) == pytest.approx(expected, rel=1e-14)
    assert controller.feed_forward(x_p, v_p, rate, flow_ratio=cfg.alpha) == pytest.approx(expected, rel=1e-12)


def test_feed_forward_signs(config):
    controller = ForceController(config.with_law("ff"))
    assert controller.feed_forward(0.0, 0.0, 0.0) == 0.0
    assert controller.feed_forward(0.0, 0.0, 1e5) > 0.0  # a rising force needs flow into A
    assert controller.feed_forward(0.0, -0.1, 0.0) == pytest.approx(0.1 * config.area_a)


def test_feed_forward_appears_in_q_ref(config):
    cfg = config.with_changes(law="ff", ff_lead=0.0)
    s = sample(v_p=-0.1)
    out = ForceController(cfg).step(s, load_force(config, s), 2e5)
    assert out.q_ff > 0.0 and out.q_ref == out.q_ff  # zero error: Q_ref is the feed-forward alone


@pytest.mark.parametrize("field", ["p_a", "p_b", "p_s", "p_t", "x_p", "v_p", "x_v", "f_cell"])
def test_a_nan_in_the_sample_is_a_latched_fault(config, field):
    controller = ForceController(config.with_law("comp1"))
    out = controller.step(sample(**{field: math.nan}), 1000.0)
    assert out.fault == FAULT_NOT_FINITE and out.u_v == 0.0
    again = controller.step(sample(), 1000.0)  # a good sample does not clear it
    assert again.fault == FAULT_NOT_FINITE and again.u_v == 0.0
    controller.reset()
    assert controller.step(sample(), 1000.0).fault == FAULT_NONE


@pytest.mark.parametrize("f_ref, rate", [(math.inf, 0.0), (0.0, -math.inf), (math.nan, 0.0), (0.0, math.nan)])
def test_a_non_finite_reference_is_a_latched_fault(config, f_ref, rate):
    controller = ForceController(config.with_law("ff"))
    assert controller.step(sample(), f_ref, rate).fault == FAULT_NOT_FINITE
    assert controller.step(sample(), 0.0).u_v == 0.0


def test_an_out_of_range_value_is_a_latched_fault(config):
    controller = ForceController(config.with_law("pi"))
    out = controller.step(sample(p_a=5000 * BAR), 0.0)
    assert out.fault == FAULT_OUT_OF_RANGE and out.u_v == 0.0 and not out.saturated
    assert controller.step(sample(), 0.0).fault == FAULT_OUT_OF_RANGE


def test_a_nan_at_reset_keeps_the_valve_closed(config):
    controller = ForceController(config.with_law("pi"))
    controller.reset(f_measured=math.nan)
    assert controller.step(sample(), 10e3).fault == FAULT_NOT_FINITE


def test_make_controller_returns_the_float_law(config):
    assert isinstance(make_controller(config), ForceController)


@pytest.mark.parametrize("law", ["pi", "comp1", "comp2", "ff"])
def test_each_law_tracks_the_seed_sine_with_one_sample_of_bus_delay(bench, config, law):
    """Closed loop on the nonlinear plant, 30 kN 1 Hz, u_v applied one period late (the bus)."""
    plant = PlantSimulator(bench, dt=config.dt)
    controller = ForceController(config.with_law(law))
    measured, pending, errors = plant.sample(), 0.0, []
    for k in range(1250):
        phase = 2 * math.pi * k * config.dt
        f_ref, f_ref_rate = 30e3 * math.sin(phase), 30e3 * 2 * math.pi * math.cos(phase)
        out = controller.step(SensorSample(
            p_a=measured.p_a, p_b=measured.p_b, p_s=measured.p_s, p_t=measured.p_t, x_p=measured.x_p,
            v_p=measured.v_p, x_v=measured.x_v, f_cell=measured.f_cell), f_ref, f_ref_rate)
        measured, pending = plant.step(pending), out.u_v
        if k >= 250:
            errors.append(abs(f_ref - measured.f_l))
        assert out.fault == FAULT_NONE
    # within 2x of tests/figures.json (ff: 134 / 500 N, where 400 / 1200 N were allowed)
    at_most(f"force_loop.bus_delay_sine.{law}.mean_abs_error_n", sum(errors) / len(errors))
    at_most(f"force_loop.bus_delay_sine.{law}.max_abs_error_n", max(errors))


# --- discrete margins of the chosen gains (firmware_py/GAINS.md) ------------------------------


@pytest.fixture(scope="module")
def linear_models(bench):
    from plant_sim.linear import linear_model_at

    return {x_p: linear_model_at(bench, x_p=x_p) for x_p in (-0.3, 0.0, 0.3)}


def loop_plant(law, lin, bench):
    """The plant each law's PI sees: G_Fu, G_Fqref, or G_Fqref with the displacement flow fed."""
    import control as ct

    if law == "pi":
        return lin.g_fu
    if law == "ff":
        return ct.feedback(lin.g_fqref, ct.tf([bench.area_a], [bench.mass, bench.b_v]), sign=1)
    return lin.g_fqref


@pytest.mark.parametrize("law", ["pi", "comp1", "ff"])
def test_discrete_margins_of_the_chosen_gains_with_one_sample_of_bus_delay(config, bench, linear_models, law):
    from plant_sim.linear import discrete_loop_margins

    gains = {"pi": config.force_pi, "comp1": config.flow_pi, "ff": config.ff_pi}[law]
    for x_p, lin in linear_models.items():
        m = discrete_loop_margins(loop_plant(law, lin, bench), (gains.kp, gains.ki), config.dt, 1)
        assert m.stable, x_p
        if x_p == 0.0:
            assert m.gain_margin >= 2.0 and m.phase_margin_deg >= 45.0
        else:
            assert m.gain_margin >= (1.15 if law == "pi" else 1.41)


def test_discrete_margins_the_seeds_flow_gains_are_unstable_with_bus_delay(config, bench, linear_models):
    from plant_sim.linear import discrete_loop_margins

    m = discrete_loop_margins(linear_models[0.0].g_fqref, (7.3e-8, 7.1e-6), config.dt, 1)
    assert not m.stable and m.gain_margin < 1.0
