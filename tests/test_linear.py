"""The linear model (plant_sim.linear): operating point, gains, transfer functions, margins.

Seed figures: eq 5.10 (x_v0 = 0.17, p_L0 = -20.6 bar), fig 5.5 (5.5e-5 1/N), fig 5.3 (~25 Hz),
fig 5.6 (7.4 kN linear steady state of a 10 % step). Gaps are explained in plant_sim/LINEAR.md.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim import linear as lm
from plant_sim.cli import main
from plant_sim.model import SCALAR, constants_of, friction_force, make_derivatives, orifice_flows


@pytest.fixture(scope="module")
def lin(bench):
    return lm.linear_model_at(bench)


def _within(value, seed, tolerance=0.30):
    return abs(value - seed) <= tolerance * abs(seed)


# --- operating point --------------------------------------------------------------------------


def test_operating_point_matches_eq_5_10_with_our_sign(bench):
    op = lm.operating_point(bench)
    assert op.x_p == 0.0 and op.v_p == 0.1
    assert op.x_v < 0.0  # x_v > 0 drives v_p negative (fig 4.1); the seed prints |x_v0|
    assert _within(abs(op.x_v), lm.SEED_X_V0)
    assert _within(op.p_l, lm.SEED_P_L0)
    assert op.f_l == pytest.approx(-friction_force(0.1, bench), rel=1e-9)
    assert op.p_l == pytest.approx(op.f_l / bench.area_a, rel=1e-9)


@settings(max_examples=30, deadline=None)
@given(v_p=st.floats(0.01, 0.3) | st.floats(-0.3, -0.01), x_p=st.floats(-0.3, 0.3))
def test_operating_point_is_a_steady_state_of_the_nonlinear_model(no_load_bench, v_p, x_p):
    op = lm.operating_point(no_load_bench, x_p=x_p, v_p=v_p)
    f = make_derivatives(constants_of(no_load_bench), SCALAR)
    d = f((op.x_v, 0.0, op.x_p, op.v_p, op.p_a, op.p_b), op.x_v, no_load_bench.p_s, 0.0)
    assert math.copysign(1.0, op.x_v) == -math.copysign(1.0, v_p)
    assert d[0] == 0.0 and d[1] == 0.0 and d[2] == v_p
    assert abs(d[3]) * no_load_bench.mass < 1e-5  # force balance [N]
    v_a = no_load_bench.v_a0 - x_p * no_load_bench.area_a
    v_b = no_load_bench.v_b0 + x_p * no_load_bench.area_b
    flow_scale = no_load_bench.area_a * abs(v_p)
    assert abs(d[4]) * v_a / no_load_bench.beta < 1e-8 * flow_scale
    assert abs(d[5]) * v_b / no_load_bench.beta < 1e-8 * flow_scale


def test_operating_point_at_rest_is_the_null_point(bench):
    op = lm.operating_point(bench, v_p=0.0)
    assert op.x_v == 0.0 and op.p_l == 0.0 and op.f_l == 0.0


def test_operating_point_refuses_unreachable_points(bench):
    with pytest.raises(ValueError, match="outside the stroke"):
        lm.operating_point(bench, x_p=0.4)
    with pytest.raises(ValueError, match="v_p = 1.0"):
        lm.operating_point(bench, v_p=1.0)


# --- gains and transfer functions -------------------------------------------------------------


@pytest.mark.parametrize("v_p", [0.1, -0.1])
def test_flow_gains_are_the_slopes_of_the_orifice_flow(bench, v_p):
    """k_qx, k_qp (eqs 4.51-4.52) = dQ_A/dx_v, dQ_A/dp_L of eq 4.8 with steady-flow pressures 4.35-4.38."""
    op = lm.operating_point(bench, v_p=v_p)
    k_qx, k_qp = lm.flow_gains(bench, op)
    a, p_s, p_t = bench.alpha, bench.p_s, bench.p_t
    den = 1.0 + a**3  # sigma = 1

    def q_a(x_v, p_l):
        if x_v >= 0:
            p_a, p_b = (a**3 * p_s + p_l + a * p_t) / den, (a**2 * p_s - a**2 * p_l + p_t) / den
        else:
            p_a, p_b = (p_l + a * p_s + a**3 * p_t) / den, (p_s - a**2 * p_l + a**2 * p_t) / den
        return orifice_flows(x_v, p_a, p_b, p_s, p_t, bench.k_v, bench.k_vb, bench.dp_laminar)[0]

    hx, hp = 1e-6, 1.0
    assert q_a(op.x_v, op.p_l) == pytest.approx(-bench.area_a * v_p, rel=1e-9)
    assert (q_a(op.x_v + hx, op.p_l) - q_a(op.x_v - hx, op.p_l)) / (2 * hx) == pytest.approx(k_qx, rel=1e-6)
    assert (q_a(op.x_v, op.p_l + hp) - q_a(op.x_v, op.p_l - hp)) / (2 * hp) == pytest.approx(k_qp, rel=1e-6)
    assert k_qx > 0.0 and k_qp < 0.0


def test_hydraulic_capacitance_eq_4_31(bench, lin):
    expected = bench.beta / bench.v_a0 + 0.75**2 * bench.beta / bench.v_b0
    assert lin.c_h == pytest.approx(expected, rel=1e-12)
    assert lm.hydraulic_capacitance(bench, 0.3) > lm.hydraulic_capacitance(bench, 0.0)


def test_dc_gains_are_the_closed_forms(bench, lin):
    a_a, b_v = bench.area_a, bench.b_v
    g_fx_dc = a_a * b_v * lin.k_qx / (a_a**2 - b_v * lin.k_qp)  # eq 5.7 at s = 0
    assert lin.g_fx.dcgain() == pytest.approx(g_fx_dc, rel=1e-12)
    assert lin.g_fu.dcgain() == pytest.approx(g_fx_dc, rel=1e-12)
    assert lin.g_fq.dcgain() == pytest.approx(b_v / a_a, rel=1e-12)  # eq 6.5 at s = 0
    assert lin.g_fqref.dcgain() == pytest.approx(b_v / a_a, rel=1e-12)
    assert lin.g_v.dcgain() == pytest.approx(1.0, rel=1e-12)


def test_g_fu_is_g_v_times_g_fx_and_equals_eq_5_8(bench, lin):
    m, b_v, a_a, c_h, k_qx, k_qp = bench.mass, bench.b_v, bench.area_a, lin.c_h, lin.k_qx, lin.k_qp
    w, z = bench.omega_v, bench.zeta_v
    k1 = 2 * z * m * w - c_h * m * k_qp + b_v
    k2 = 2 * z * b_v * w + a_a**2 * c_h + m * w**2 - 2 * z * c_h * m * k_qp * w - c_h * b_v * k_qp
    k3 = 2 * a_a**2 * z * c_h * w - 2 * z * c_h * b_v * k_qp * w - c_h * m * k_qp * w**2 + b_v * w**2
    k4 = a_a**2 * c_h * w**2 - c_h * b_v * k_qp * w**2
    eq_5_8 = ct.tf([a_a * c_h * m * k_qx * w**2, a_a * c_h * b_v * k_qx * w**2], [m, k1, k2, k3, k4])
    s = 2j * np.pi * np.array([0.1, 5.0, 25.0, 60.0, 300.0])
    np.testing.assert_allclose(lin.g_fu(s), lin.g_v(s) * lin.g_fx(s), rtol=1e-10)
    np.testing.assert_allclose(lin.g_fu(s), eq_5_8(s), rtol=1e-10)
    np.testing.assert_allclose(lin.g_fqref(s), lin.g_v(s) * lin.g_fq(s), rtol=1e-10)


# --- seed's figures ---------------------------------------------------------------------------


def test_critical_gain_of_g_fu_within_30_percent_of_seed(lin):
    k = lm.critical_gain(lin.g_fu)
    assert _within(k, lm.SEED_CRITICAL_GAIN)
    assert lm.continuous_margins(lin.g_fu, 0.99 * k).stable
    assert not lm.continuous_margins(lin.g_fu, 1.01 * k).stable
    assert lm.critical_gain(lin.g_fx) == math.inf  # second order with a zero: never unstable


def test_seed_point_reproduces_the_seeds_numbers(bench):
    """eq 5.10 as printed (x_v0 = +0.17 on the x_v >= 0 branch) gives fig 5.5's and fig 5.6's figures."""
    seed = lm.linearise(bench, lm.seed_operating_point(bench))
    assert lm.critical_gain(seed.g_fu) == pytest.approx(lm.SEED_CRITICAL_GAIN, rel=0.03)
    assert 0.1 * seed.g_fu.dcgain() == pytest.approx(7.4e3, rel=0.02)  # fig 5.6: 7.4 kN linear


def test_bandwidth_is_the_3db_point_and_the_seeds_25hz_is_the_natural_frequency(lin):
    bw = lm.bandwidth_hz(lin.g_fx)
    magnitude = abs(lin.g_fx(2j * math.pi * bw))
    assert magnitude == pytest.approx(lin.g_fx.dcgain() * 10 ** (-3 / 20), rel=1e-4)  # control.bandwidth: -3 dB
    # The -3 dB point lies far above the seed's "about 25 Hz" (zero at b_v/M and a +5 dB resonance
    # peak, LINEAR.md); the seed's figure is the pole pair's break frequency.
    assert bw > 1.3 * lm.SEED_BANDWIDTH_HZ
    assert _within(lm.natural_frequency_hz(lin.g_fx), lm.SEED_BANDWIDTH_HZ)


def test_hydraulic_mode_is_slowest_near_the_middle(bench):
    """Fig 5.3: the break frequency rises towards the end stops."""
    f_n = {x: lm.natural_frequency_hz(lm.linear_model_at(bench, x_p=x).g_fx) for x in lm.FIG_5_3_POSITIONS}
    assert min(f_n[-0.3], f_n[0.3]) > max(f_n[-0.15], f_n[0.15]) > f_n[0.0]


# --- sampled loops ----------------------------------------------------------------------------


def test_discrete_margins_flag_an_unstable_gain(lin):
    m = lm.discrete_loop_margins(lin.g_fu, (1e-3, 0.0), 1e-3, delay_samples=1)
    assert not m.stable and m.gain_margin < 1.0 and m.phase_margin_deg < 0.0


def test_seed_pi_on_g_fu_is_stable_at_1khz_and_the_gain_margin_is_exact(lin):
    kp, ki = lm.SEED_PI_GAINS
    m = lm.discrete_loop_margins(lin.g_fu, (kp, ki), 1e-3, delay_samples=1)
    assert m.stable and m.gain_margin > 1.0 and m.phase_margin_deg > 45.0
    assert 5.0 < m.crossover_hz < 30.0
    below = lm.discrete_loop_margins(lin.g_fu, (0.98 * m.gain_margin * kp, 0.98 * m.gain_margin * ki), 1e-3)
    above = lm.discrete_loop_margins(lin.g_fu, (1.02 * m.gain_margin * kp, 1.02 * m.gain_margin * ki), 1e-3)
    assert below.stable and not above.stable


def test_seed_flow_pi_needs_a_faster_loop_than_1khz_with_one_sample_delay(lin):
    """Table 6.1's flow PI: stable in continuous time (PM ~12 deg) but not at 1 kHz + z^-1."""
    gains = lm.SEED_FLOW_PI_GAINS
    assert lm.continuous_margins(ct.tf(list(gains), [1.0, 0.0]) * lin.g_fqref).stable
    assert not lm.discrete_loop_margins(lin.g_fqref, gains, 1e-3, delay_samples=1).stable
    assert lm.discrete_loop_margins(lin.g_fqref, gains, 1e-3, delay_samples=0).stable


def test_more_delay_costs_phase_margin(lin):
    pms = [lm.discrete_loop_margins(lin.g_fu, lm.SEED_PI_GAINS, 1e-3, n).phase_margin_deg for n in (0, 1, 2)]
    assert pms[0] > pms[1] > pms[2]


def test_controller_as_gains_or_continuous_tf_agree(lin):
    kp, ki = lm.SEED_PI_GAINS
    for integrator in ("backward", "forward"):
        from_gains = lm.discrete_loop_margins(lin.g_fu, (kp, ki), 1e-3, integrator=integrator)
        from_tf = lm.discrete_loop_margins(lin.g_fu, ct.tf([kp, ki], [1.0, 0.0]), 1e-3, integrator=integrator)
        assert from_tf.phase_margin_deg == pytest.approx(from_gains.phase_margin_deg, rel=1e-6)
        assert from_tf.gain_margin == pytest.approx(from_gains.gain_margin, rel=1e-6)
    with pytest.raises(ValueError, match="integrator"):
        lm.discrete_pi(kp, ki, 1e-3, integrator="trapezoid")


# --- command line -----------------------------------------------------------------------------


def test_cli_prints_the_figures_and_writes_bode_plots(tmp_path, capsys):
    assert main(["linear", "--png", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # our figures (LINEAR.md), not the seed's constants the command prints beside them
    for text in ("x_v0 = -0.1651", "p_L0 = -20.49 bar", "k_qx = 3.0440e-03", "k_qp = -1.5139e-11",
                 "C_H = 7.2476e+11", "critical proportional gain of G_Fu : 6.993e-05 1/N",
                 "-3 dB bandwidth              :   53.4 Hz", "natural frequency |p|/2pi    :   26.0 Hz",
                 "1 kHz, 1 delay : GM   -2.3 dB, PM  -11.3 deg, crossover  42.4 Hz, UNSTABLE"):
        assert text in out
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 3
    for path in pngs:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_bad_position_exits_2_with_a_message(capsys):
    assert main(["linear", "--x-p", "0.5"]) == 2
    assert "outside the stroke" in capsys.readouterr().err
