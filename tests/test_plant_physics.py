"""Behaviour of the plant with exact expectations, signs included (seed chapter 4, chapter 7).

Sign conventions (seed fig. 4.1): x_p positive to the left; F_L = p_A A_A - p_B A_B; positive
x_v connects S->A and B->T, so Q_A > 0 raises p_A and drives the piston to negative x_p.
"""

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from plant_sim.model import null_pressures
from plant_sim.simulator import BatchPlant, PlantSimulator, rest_state


def _run(bench, u_v, seconds, *, f_ext=0.0, state=None):
    plant = PlantSimulator(bench, state=state)
    return plant, [plant.step(u_v, f_ext=f_ext) for _ in range(round(seconds * 1000))]


def _null_pressures_negative_spool(bench, p_l=0.0):
    """Eqs 4.37-4.38: the chamber pressures of steady flow at load pressure p_L for x_v < 0."""
    a, s2 = bench.alpha, bench.sigma**2
    den = s2 + a**3
    return ((s2 * p_l + a * s2 * bench.p_s + a**3 * bench.p_t) / den,
            (s2 * bench.p_s - a**2 * p_l + a**2 * bench.p_t) / den)


# --- null pressures, holding ---------------------------------------------------------------

@pytest.mark.parametrize("which", ["symmetric", "matched"])
def test_null_pressures_give_zero_load_pressure(bench, matched_bench, which):
    b = bench if which == "symmetric" else matched_bench
    p_a, p_b = null_pressures(b)
    assert p_a - b.alpha * p_b == pytest.approx(0.0, abs=1e-6)  # p_L, eq 4.26
    assert PlantSimulator(b).sample().f_l == pytest.approx(0.0, abs=1e-6)


@settings(deadline=None)
@given(p_l=st.floats(-200e5, 200e5), sigma=st.floats(0.3, 1.5))
def test_null_pressures_hold_the_load_pressure_and_the_steady_flow_ratio(bench, p_l, sigma):
    b = bench.replace(sigma=sigma)
    p_a, p_b = null_pressures(b, p_l)
    assert p_a - b.alpha * p_b == pytest.approx(p_l, abs=1e-6 * b.p_s)  # eq 4.26
    # eq 4.34: (sigma / alpha)^2 (p_B - p_T) = p_S - p_A, i.e. Q_B = alpha Q_A in steady flow
    assert (sigma / b.alpha) ** 2 * (p_b - b.p_t) == pytest.approx(b.p_s - p_a, abs=1e-6 * b.p_s)


def test_closed_valve_without_leakage_holds_the_piston(no_load_bench):
    assert no_load_bench.c_le == 0.0
    plant, _ = _run(no_load_bench, 0.0, 1.0)
    x_v, v_v, x_p, v_p, p_a, p_b = plant.state
    p_a0, p_b0 = null_pressures(no_load_bench)
    assert (x_v, v_v) == (0.0, 0.0)
    assert abs(x_p) < 2e-17 and abs(v_p) < 2e-17  # measured 9.1e-18
    assert (p_a, p_b) == (p_a0, p_b0)  # measured: exactly


def test_closed_valve_is_a_stiff_hydraulic_spring(no_load_bench):
    """10 kN pushing to +x_p compresses chamber A by F / k_h and the piston then stays."""
    b = no_load_bench
    k_h = b.beta * b.area_a**2 / b.v_a0 + b.beta * b.area_b**2 / b.v_b0  # N/m, both chambers
    plant, samples = _run(b, 0.0, 1.0, f_ext=10e3)
    assert samples[-1].x_p == pytest.approx(10e3 / k_h, rel=2.5e-4)  # measured 1.2e-4 (k_h linearised)
    assert samples[-1].x_p == pytest.approx(samples[-101].x_p, abs=3e-14)  # held, no drift (1.3e-14)
    assert samples[-1].f_l == pytest.approx(10e3, rel=5e-12)  # F_L carries the force (2.5e-12)
    p_a0, p_b0 = null_pressures(b)
    assert samples[-1].p_a > p_a0 and samples[-1].p_b < p_b0


# --- flow signs -----------------------------------------------------------------------------

def test_positive_spool_fills_a_and_drives_the_piston_to_negative_x(no_load_bench):
    b = no_load_bench
    p_a0, p_b0 = null_pressures(b)  # eqs 4.35-4.36, the x_v >= 0 branch
    _, samples = _run(b, 0.05, 0.3, state=rest_state(b))
    assert all(s.x_v > 0 and s.q_a > 0 and s.q_b > 0 and s.v_p < 0 for s in samples)
    assert all(s.p_a > p_a0 and s.p_b < p_b0 for s in samples)
    assert samples[-1].x_p < 0 and samples[-1].f_l > 0


def test_negative_spool_fills_b_and_drives_the_piston_to_positive_x(no_load_bench):
    b = no_load_bench
    p_a0, p_b0 = _null_pressures_negative_spool(b)  # eqs 4.37-4.38, the x_v < 0 branch
    _, samples = _run(b, -0.05, 0.3, state=rest_state(b, p_a=p_a0, p_b=p_b0))
    assert all(s.x_v < 0 and s.q_a < 0 and s.q_b < 0 and s.v_p > 0 for s in samples)
    assert all(s.p_a < p_a0 and s.p_b > p_b0 for s in samples)
    assert samples[-1].x_p > 0 and samples[-1].f_l < 0


# --- steady states --------------------------------------------------------------------------

def _closed_form_steady_speed(b, x_v):
    """|v_p| of steady motion at spool x_v > 0, no load: F_L(v) from the orifices = F_fr(v).

    p_A = p_S - (A_A v / (k_vA x_v))^2, p_B = p_T + (A_B v / (k_vB x_v))^2 (eqs 4.8-4.9 with
    Q_A = A_A v, Q_B = A_B v) and F_L = F_fr(v) of eq 4.14 (eq 4.18 at rest acceleration).
    """
    def load_force(w):
        return (b.area_a * (b.p_s - (b.area_a * w / (b.k_v * x_v)) ** 2)
                - b.area_b * (b.p_t + (b.area_b * w / (b.k_vb * x_v)) ** 2))

    def friction(w):
        return math.tanh(w / b.gamma) * (b.f_c + (b.f_s - b.f_c) * math.exp(-w / b.c_s)) + b.b_v * w

    w = brentq(lambda w: load_force(w) - friction(w), 1e-9, 10.0, xtol=1e-15)
    return w, load_force(w)


def test_ten_percent_step_settles_at_the_closed_form_steady_state(no_load_bench):
    b = no_load_bench
    w, f_l = _closed_form_steady_speed(b, 0.1)
    assert f_l == pytest.approx(7.495e3, abs=0.2)  # the 7495 N of MODEL.md (seed: 6.7 kN)
    _, samples = _run(b, 0.1, 1.0)
    end = samples[-1]
    # after 1 s the slow pressure-level mode (tau ~ 0.17 s) is still there: measured 5.8e-6,
    # 5.3e-6, 265 Pa, 343 Pa (tests/test_oracles_plant.py holds the state at 2 s to 1e-8)
    assert end.v_p == pytest.approx(-w, rel=1.2e-5)
    assert end.f_l == pytest.approx(f_l, rel=1.1e-5)
    assert end.p_a == pytest.approx(b.p_s - (b.area_a * w / (b.k_v * 0.1)) ** 2, abs=530.0)
    assert end.p_b == pytest.approx(b.p_t + (b.area_b * w / (b.k_vb * 0.1)) ** 2, abs=690.0)


def _steady_drops(b):
    _, samples = _run(b, 0.1, 1.0)
    end = samples[-1]
    return end.p_s - end.p_a, end.p_b - end.p_t  # supply->A and B->tank drops [Pa]


def test_matched_valve_has_equal_pressure_drops_across_both_lands(matched_bench):
    """Chapter 7, eq 7.3: k_vB = alpha k_vA makes dp_SA = dp_BT in steady flow."""
    drop_sa, drop_bt = _steady_drops(matched_bench.replace(k_s=0.0, b_p=0.0))
    assert drop_bt == pytest.approx(drop_sa, rel=2.1e-5)  # measured 1.03e-5 after 1 s


def test_symmetric_valve_has_unequal_pressure_drops(bench):
    """Eq 7.2 with sigma = 1: dp_BT = alpha^2 dp_SA (0.5625) on the asymmetric cylinder."""
    drop_sa, drop_bt = _steady_drops(bench.replace(k_s=0.0, b_p=0.0))
    assert drop_bt / drop_sa == pytest.approx(bench.alpha**2, rel=1.1e-4)  # measured 5.3e-5 after 1 s
    assert drop_bt < 0.6 * drop_sa


# --- hard limits ----------------------------------------------------------------------------

@pytest.mark.parametrize("u_v, stop_sign", [(1.0, -1.0), (-1.0, 1.0)])
def test_full_valve_drives_the_piston_onto_its_end_stop_and_holds_it(no_load_bench, u_v, stop_sign):
    b = no_load_bench
    plant, samples = _run(b, u_v, 1.2)
    assert all(abs(s.x_p) <= b.half_stroke for s in samples)
    assert all(b.v_a0 - s.x_p * b.area_a > 0 and b.v_b0 + s.x_p * b.area_b > 0 for s in samples)
    assert all(np.isfinite(plant.state))
    end = samples[-1]
    assert end.x_p == stop_sign * b.half_stroke and end.v_p == 0.0
    # At the stop the open valve connects one chamber to supply and the other to tank.
    fed, drained = (end.p_a, end.p_b) if u_v > 0 else (end.p_b, end.p_a)
    # measured 1.9e-8 Pa (5 ulp of p_S) and 0; this test allowed 100 Pa
    assert fed == pytest.approx(b.p_s, abs=4e-8) and drained == pytest.approx(b.p_t, abs=4e-8)


@pytest.mark.parametrize("u_v, f_ext", [(0.0, -200e3), (-0.2, -300e3)])
@pytest.mark.parametrize("floor_bar", [0.0, 0.2])
def test_pulled_piston_cavitates_chamber_a_at_the_floor_and_never_below(no_load_bench, u_v, f_ext, floor_bar):
    """Pulling to -x_p expands chamber A; with the valve closed (or A on tank) A cavitates."""
    b = no_load_bench.replace(p_cavitation=floor_bar * 1e5)
    plant, samples = _run(b, u_v, 0.5, f_ext=f_ext)
    assert all(np.isfinite(plant.state))
    assert min(s.p_a for s in samples) == b.p_cavitation  # reached, exactly held
    assert all(s.p_a >= b.p_cavitation and s.p_b >= b.p_cavitation for s in samples)
    assert samples[-1].x_p < 0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_full_valve_step_is_slew_rate_limited(bench, sign):
    """Table 4.1: |dx_v/dt| <= 80 1/s, so a full step takes at least 12.5 ms; travel stops at 1."""
    plant = PlantSimulator(bench)
    x_v, v_v = [], []
    for _ in range(50):
        plant.step(sign)
        x_v.append(sign * plant.state[0])
        v_v.append(sign * plant.state[1])
    assert all(x <= bench.slew_rate * (k + 1) * 1e-3 + 1e-12 for k, x in enumerate(x_v))
    assert max(v_v) == bench.slew_rate  # the limit is reached and held, not exceeded
    assert max(x_v) <= 1.0 and x_v[-1] == pytest.approx(1.0, abs=1e-6)  # measured 4.3e-7 short


@pytest.mark.parametrize("zeta_v", [0.3, 0.95])
def test_an_underdamped_spool_stops_dead_at_its_travel_and_leaves_it_on_the_reverse_command(bench, zeta_v):
    """A spool whose damping lets it overshoot (zeta_v below the seed's 1.0; at 0.95 it arrives
    slowly) runs onto its travel stop at +-1: it is held there at exactly +-1 with no velocity
    (an inelastic stop, as the piston's), and the reverse command takes it off the stop to the
    other one."""
    plant = PlantSimulator(bench.replace(zeta_v=zeta_v))
    path = []
    for command in (-1.0, 1.0, -1.0):
        for _ in range(50):
            plant.step(command)
            path.append((command, plant.state[0], plant.state[1]))
    assert all(-1.0 <= x_v <= 1.0 for _, x_v, _ in path)
    for stop in (1.0, -1.0):
        held = [(command, v_v) for command, x_v, v_v in path if x_v == stop]
        assert len(held) > 5 and all(command == stop for command, _ in held)
        assert all(v_v == 0.0 for _, v_v in held)
    assert path[-1][1] == -1.0 and path[99][1] == 1.0  # each command ends on its stop


@pytest.mark.parametrize("stop", [1.0, -1.0])
def test_a_spool_on_its_stop_leaves_it_for_a_command_just_inside(bench, stop):
    """From the stop, a command of 0.995 of the travel pulls the spool off it gently (a velocity
    well below 1 /s at first): it settles at the command (eq 4.11), not held on the stop."""
    plant = PlantSimulator(bench.replace(zeta_v=0.3))
    for _ in range(50):
        plant.step(stop)
    assert plant.state[0] == stop
    for _ in range(100):
        plant.step(0.995 * stop)
    assert plant.state[0] == pytest.approx(0.995 * stop, abs=1e-4)


@pytest.mark.parametrize("stop", [1.0, -1.0])
def test_a_piston_resting_on_an_end_stop_leaves_it_under_a_small_pull(no_load_bench, stop):
    """The end stop holds the piston only against forces into it: 300 N away from the stop (an
    acceleration of 0.4 m/s^2 on 730 kg, the valve closed) moves it off by micrometres within
    20 ms (measured 2.1 and 3.3 um), the oil's compliance taking the pull."""
    b = no_load_bench
    x_stop = stop * b.stroke / 2.0
    plant = PlantSimulator(b, state=rest_state(b, x_p=x_stop))
    for _ in range(20):
        plant.step(0.0, f_ext=-stop * 300.0)
    assert -stop * (plant.state[2] - x_stop) > 1e-6 and -stop * plant.state[3] > 0.0


# --- options and bad input ------------------------------------------------------------------

def test_pressure_dependent_bulk_modulus_changes_the_transient_not_the_steady_state(no_load_bench):
    soft = no_load_bench.replace(beta_knee=50e5)  # beta(75 bar) ~ 0.78 beta
    _, stiff_run = _run(no_load_bench, 0.1, 1.0)
    _, soft_run = _run(soft, 0.1, 1.0)
    stiff_f = np.array([s.f_l for s in stiff_run])
    soft_f = np.array([s.f_l for s in soft_run])
    assert np.all(np.isfinite(soft_f))
    assert np.max(np.abs(soft_f - stiff_f)) > 0.054 * np.ptp(stiff_f)  # measured 0.108
    assert soft_f[-1] == pytest.approx(stiff_f[-1], rel=3e-5)  # steady state does not depend on beta (1.4e-5)


def test_batch_may_mix_constant_and_pressure_dependent_bulk_modulus(no_load_bench):
    benches = [no_load_bench, no_load_bench.replace(beta_knee=50e5)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by the zero knee, building the model nor stepping it
        batch = BatchPlant(benches)
        singles = [PlantSimulator(b) for b in benches]
        for _ in range(200):
            batch.step(0.1)
            for plant in singles:
                plant.step(0.1)
    for i, plant in enumerate(singles):
        assert batch.load_force()[i] == pytest.approx(plant.sample().f_l, rel=1e-6)


def test_nan_valve_signal_counts_as_zero(bench):
    driven, zero = PlantSimulator(bench), PlantSimulator(bench)
    for plant in (driven, zero):
        plant.step(0.3)
    assert driven.step(float("nan")).u_v == 0.0
    zero.step(0.0)
    assert driven.state == zero.state
    batch = BatchPlant([bench, bench])
    batch.step(0.3)
    batch.step(np.array([np.nan, 0.0]))
    assert tuple(column[0] for column in batch.state) == tuple(column[1] for column in batch.state)


@pytest.mark.parametrize("inputs", [dict(p_s=float("nan")), dict(f_ext=float("inf")), dict(f_ext=float("nan"))])
def test_non_finite_supply_or_force_is_refused_and_the_state_kept(bench, inputs):
    plant = PlantSimulator(bench)
    plant.step(0.2)
    before = plant.state
    with pytest.raises(ValueError, match="finite"):
        plant.step(0.2, **inputs)
    assert plant.state == before and plant.k == 1
    batch = BatchPlant([bench, bench])
    with pytest.raises(ValueError, match="finite"):
        batch.step(0.2, **{key: np.array([1.0, value]) for key, value in inputs.items()})


# --- laws over input ranges -----------------------------------------------------------------

_segment = st.tuples(
    st.one_of(st.floats(-1.0, 1.0), st.sampled_from([-1.0, 1.0, 0.0])),  # valve signal
    st.integers(1, 120),  # periods held
    st.sampled_from([0.0, 50e3, -50e3, 250e3, -250e3]),  # external force [N]
)


@settings(max_examples=40, deadline=None)
@given(
    segments=st.lists(_segment, min_size=1, max_size=6),
    start=st.floats(-1.0, 1.0),
    loaded=st.booleans(),
)
def test_any_valve_sequence_keeps_every_state_physical(bench, no_load_bench, segments, start, loaded):
    b = bench if loaded else no_load_bench
    plant = PlantSimulator(b, state=rest_state(b, x_p=start * b.half_stroke))
    for u_v, periods, f_ext in segments:
        for _ in range(periods):
            plant.step(u_v, f_ext=f_ext)
            x_v, v_v, x_p, _, p_a, p_b = plant.state
            assert all(map(math.isfinite, plant.state))
            assert abs(x_v) <= 1.0 and abs(v_v) <= b.slew_rate
            assert abs(x_p) <= b.half_stroke
            assert p_a >= b.p_cavitation and p_b >= b.p_cavitation
