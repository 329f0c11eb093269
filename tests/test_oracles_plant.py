"""The plant against oracles that do not go through plant_sim.model (issue 13).

- closed-form steady states: the no-load valve step's steady motion (MODEL.md: F_L = b_v |v| +
  F_c with both orifice drops, a quadratic in |v|), its chamber pressures as eqs 4.35-4.38 at
  that load pressure, the null pressures' figures, the rest at an end stop;
- balances the integrator cannot fake: the state's increments over a run against the integrals,
  by Simpson's rule over the samples, of the right-hand sides written here from the seed's
  equations (continuity eqs 4.19-4.20 as oil mass V exp(G(p)), dG/dp = 1/beta(p); motion eq
  4.18 with friction eq 4.14 and the load eq 4.15; spool eq 4.11). Radau of the same derivative
  function cannot catch a wrong term in it; these can;
- the sub-step count: an upper estimate of the Jacobian's largest eigenvalue (computed here by
  finite differences), and h |lambda| <= 2.5 (MODEL.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from plant_sim.model import (
    AIR_STIFFNESS_LOSS,
    MAX_SUBSTEPS,
    MIN_SUBSTEPS,
    constants_of,
    make_constraints,
    make_derivatives,
    make_stiffness,
    null_pressures,
    substeps_for,
)
from plant_sim.simulator import PlantSimulator, rest_state

BAR = 1e5


# --- steady states ---------------------------------------------------------------------------

def steady_speed(b, x_v: float, *, stribeck: bool = True) -> float:
    """|v| of the steady no-load motion at spool x_v (MODEL.md): the positive root of
    (A_A^3 / (k_vA x_v)^2 + A_B^3 / (k_vB x_v)^2) v^2 + b_v v + F_c - F_0 = 0, F_0 = A_A p_S - A_B p_T
    for x_v > 0 (S->A, B->T) and A_B p_S - A_A p_T for x_v < 0; then two Newton steps with eq 4.14's
    Stribeck and tanh terms (a few mN at these speeds)."""
    c2 = b.area_a**3 / (b.k_v * x_v) ** 2 + b.area_b**3 / (b.k_vb * x_v) ** 2
    f0 = b.area_a * b.p_s - b.area_b * b.p_t if x_v > 0 else b.area_b * b.p_s - b.area_a * b.p_t
    w = (-b.b_v + math.sqrt(b.b_v**2 + 4.0 * c2 * (f0 - b.f_c))) / (2.0 * c2)
    for _ in range(2 if stribeck else 0):
        residual = c2 * w * w + friction(b, w) - f0
        w -= residual / (2.0 * c2 * w + b.b_v)
    return w


def steady_flow_pressures(b, p_l: float, positive: bool) -> tuple[float, float]:
    """(p_A, p_B) of steady flow at load pressure p_L: eqs 4.35-4.36 (x_v >= 0), 4.37-4.38 (x_v < 0)."""
    a, s2, p_s, p_t = b.alpha, b.sigma**2, b.p_s, b.p_t
    den = s2 + a**3
    if positive:
        return (a**3 * p_s + s2 * p_l + s2 * a * p_t) / den, (a**2 * p_s - a**2 * p_l + s2 * p_t) / den
    return (s2 * p_l + a * s2 * p_s + a**3 * p_t) / den, (s2 * p_s - a**2 * p_l + a**2 * p_t) / den


@pytest.mark.parametrize("x_v", [0.1, -0.1, 0.2], ids=["+10%", "-10%", "+20%"])
@pytest.mark.parametrize("valve", ["symmetric", "matched"])
def test_a_no_load_valve_step_settles_at_the_closed_form_steady_motion(no_load_bench, matched_bench, x_v, valve):
    b = no_load_bench if valve == "symmetric" else matched_bench.replace(k_s=0.0, b_p=0.0)
    w = steady_speed(b, x_v)
    sign = 1.0 if x_v > 0 else -1.0
    f_l = sign * friction(b, w)  # eq 4.18 at rest acceleration: F_L = F_fr(v)
    plant = PlantSimulator(b)
    for _ in range(2000):  # 2 s: the slow pressure-level mode (tau ~ 0.17 s) has died out
        end = plant.step(x_v)
    assert end.v_p == pytest.approx(-sign * w, rel=2e-8)  # measured <= 1.0e-8 (2x)
    assert end.f_l == pytest.approx(f_l, rel=2e-8)
    # both orifice drops: Q_A = A_A |v| through S->A (A->T), Q_B = A_B |v| through B->T (S->B)
    if x_v > 0:
        p_a, p_b = b.p_s - (b.area_a * w / (b.k_v * x_v)) ** 2, b.p_t + (b.area_b * w / (b.k_vb * x_v)) ** 2
    else:
        p_a, p_b = b.p_t + (b.area_a * w / (b.k_v * x_v)) ** 2, b.p_s - (b.area_b * w / (b.k_vb * x_v)) ** 2
    assert (end.p_a, end.p_b) == (pytest.approx(p_a, abs=6.0), pytest.approx(p_b, abs=6.0))
    # ... which are eqs 4.35-4.38's steady-flow pressures at that load pressure
    want = steady_flow_pressures(b, f_l / b.area_a, x_v > 0)
    assert (end.p_a, end.p_b) == (pytest.approx(want[0], abs=6.0), pytest.approx(want[1], abs=6.0))


def test_the_ten_percent_step_is_mode_ls_7_495_kn():
    """MODEL.md's figures for the default bench: |v| = 71.95 mm/s, F_L = 7495 N, 85.2 / 93.7 bar."""
    from benchio.bench_file import DEFAULT_BENCH, load_bench

    b = load_bench(DEFAULT_BENCH)
    w = steady_speed(b, 0.1, stribeck=False)
    assert w == pytest.approx(0.07195, abs=5e-6)
    assert b.b_v * w + b.f_c == pytest.approx(7495.1, abs=0.05)


def test_null_pressures_are_eqs_4_35_and_4_36(bench, matched_bench):
    """MODEL.md: 74.70 and 99.60 bar for the default bench (132.2 and 176.2 bar on the x_v < 0 branch)."""
    assert [round(p / BAR, 2) for p in null_pressures(bench)] == [74.70, 99.60]
    assert [round(p / BAR, 2) for p in steady_flow_pressures(bench, 0.0, False)] == [132.16, 176.22]
    for b in (bench, matched_bench):
        for p_l in (-120 * BAR, -20.5 * BAR, 0.0, 33 * BAR):
            for p_s in (None, 100 * BAR):
                got = null_pressures(b, p_l, p_s)
                b_s = b if p_s is None else b.replace(p_s=p_s)
                assert got == pytest.approx(steady_flow_pressures(b_s, p_l, True), rel=1e-15)


# --- balances ------------------------------------------------------------------------------

def signed_root(dp: float, dp_lam: float) -> float:
    return math.copysign(math.sqrt(abs(dp)), dp) if abs(dp) >= dp_lam else dp / math.sqrt(dp_lam)


def valve_flows(b, x_v, p_a, p_b, p_s):
    """(Q_A into A, Q_B out of B), eqs 4.8-4.9, laminar below dp_lam (MODEL.md decision 1)."""
    if x_v >= 0.0:
        return (b.k_v * x_v * signed_root(p_s - p_a, b.dp_laminar),
                b.k_vb * x_v * signed_root(p_b - b.p_t, b.dp_laminar))
    return (b.k_v * x_v * signed_root(p_a - b.p_t, b.dp_laminar),
            b.k_vb * x_v * signed_root(p_s - p_b, b.dp_laminar))


def compressibility(b, p: float) -> float:
    """G(p) = int dp / beta(p): p / beta, or with beta(p) = beta (1 - a exp(-p / knee)) (decision 5)
    (p + knee ln(1 - a exp(-p / knee))) / beta."""
    if b.beta_knee > 0.0:
        return (p + b.beta_knee * math.log(1.0 - AIR_STIFFNESS_LOSS * math.exp(-p / b.beta_knee))) / b.beta
    return p / b.beta


def friction(b, v: float) -> float:
    """Eq 4.14."""
    return math.tanh(v / b.gamma) * (b.f_c + (b.f_s - b.f_c) * math.exp(-abs(v) / b.c_s)) + b.b_v * v


def simpson(y, h: float) -> float:
    y = np.asarray(y, dtype=float)
    assert len(y) % 2 == 1
    return h / 3.0 * (y[0] + y[-1] + 4.0 * y[1:-1:2].sum() + 2.0 * y[2:-1:2].sum())


def rates(b, s, u_v: float, f_ext: float) -> dict[str, float]:
    """The seed's right-hand sides at state s, and the quantities whose rates they are."""
    x_v, v_v, x_p, v_p, p_a, p_b = s
    q_a, q_b = valve_flows(b, x_v, p_a, p_b, b.p_s)
    q_le = b.c_le * (p_a - p_b)
    e_a, e_b = math.exp(compressibility(b, p_a)), math.exp(compressibility(b, p_b))
    return {  # name: (quantity, its rate)
        "oil A": ((b.v_a0 - x_p * b.area_a) * e_a, e_a * (q_a - q_le - b.c_a_ext * (p_a - b.p_t))),
        "oil B": ((b.v_b0 + x_p * b.area_b) * e_b, e_b * (q_le - q_b - b.c_b_ext * (p_b - b.p_t))),
        "momentum": (b.mass * v_p, p_b * b.area_b - p_a * b.area_a - friction(b, v_p)
                     + f_ext - b.k_s * x_p - b.b_p * v_p),
        "position": (x_p, v_p),
        "spool velocity": (v_v, b.omega_v**2 * (u_v - x_v) - 2.0 * b.zeta_v * b.omega_v * v_v),
        "spool position": (x_v, v_v),
    }


BALANCE_DT = 1e-4  # Simpson over 0.1 ms samples: its error is far below any wrong term's
BALANCE_TOLERANCE = {  # |increment - integral| / integral of |rate|: 2x the largest measured
    "oil A": 4.6e-7, "oil B": 3.9e-7, "momentum": 1.8e-5, "position": 1.5e-8, "spool velocity": 1.3e-7,
    "spool position": 7.4e-8}


@pytest.mark.parametrize("case", ["spring load", "leaks", "soft oil and a force"])
def test_the_run_conserves_oil_and_momentum_as_the_seeds_equations_say(bench, case):
    """Valve +10 % for 0.2 s, then -6 % for 0.2 s (the spool crosses 0, the piston turns)."""
    b, f_ext = {
        "spring load": (bench, 0.0),
        "leaks": (bench.replace(c_le=2e-12, c_a_ext=5e-13, c_b_ext=8e-13), 0.0),
        "soft oil and a force": (bench.replace(beta_knee=50 * BAR), 5e3),
    }[case]
    plant = PlantSimulator(b, dt=BALANCE_DT)
    n = round(0.2 / BALANCE_DT)
    for u_v in (0.1, -0.06):
        states = [plant.state]
        for _ in range(n):
            plant.step(u_v, f_ext=f_ext)
            states.append(plant.state)
        assert all(p >= 50 * BAR for s in states for p in s[4:])  # no cavitation, no end stop, no slew limit
        assert all(abs(s[2]) < 0.1 and abs(s[1]) < b.slew_rate for s in states)
        at = [rates(b, s, u_v, f_ext) for s in states]
        for name, tolerance in BALANCE_TOLERANCE.items():
            increment = at[-1][name][0] - at[0][name][0]
            integral = simpson([r[name][1] for r in at], BALANCE_DT)
            scale = simpson([abs(r[name][1]) for r in at], BALANCE_DT)
            assert abs(increment - integral) <= tolerance * scale, (name, u_v, increment, integral)


# --- the sub-step count --------------------------------------------------------------------

def largest_eigenvalue(b, s, u_v: float) -> float:
    """max |lambda| of the right-hand side's Jacobian, by central differences."""
    f = make_derivatives(constants_of(b))
    scale = (1.0, 10.0, 0.01, None, 1e6, 1e6)
    jacobian = np.zeros((6, 6))
    for j in range(6):
        h = 1e-8 if j == 3 else 1e-6 * max(abs(s[j]), scale[j])
        up, down = list(s), list(s)
        up[j] += h
        down[j] -= h
        jacobian[:, j] = (np.array(f(tuple(up), u_v, b.p_s, 0.0)) - np.array(f(tuple(down), u_v, b.p_s, 0.0))) / (2 * h)
    return float(np.max(np.abs(np.linalg.eigvals(jacobian))))


STIFF_STATES = {  # state (x_v, v_v, x_p, v_p, p_A, p_B), u_v; the estimate is tight at these
    "at rest (tanh friction)": ((0.0, 0.0, 0.0, 0.0, 74.7 * BAR, 99.6 * BAR), 0.0),
    "open, A near supply (laminar)": ((1.0, 0.0, 0.0, 0.0, 249.99 * BAR, 1.02 * BAR), 1.0),
    "open at the stop": ((1.0, 0.0, -0.35, 0.0, 249.999 * BAR, 1.0001 * BAR), 1.0),
}


@pytest.mark.parametrize("name", STIFF_STATES)
def test_the_stiffness_estimate_bounds_the_largest_eigenvalue_tightly(no_load_bench, name):
    s, u_v = STIFF_STATES[name]
    exact = largest_eigenvalue(no_load_bench, s, u_v)
    estimate = make_stiffness(constants_of(no_load_bench))(s, u_v, no_load_bench.p_s)
    assert exact <= estimate <= 1.03 * exact


def test_the_sub_step_count_keeps_h_lambda_within_2_5():
    for dt in (1e-3, 5e-4):
        for lam in (0.0, 1.0, 1096.0, 5000.0, 6852.0, 66515.0, 1e6, 1e9):
            n = substeps_for(lam, dt)
            assert n == min(max(math.ceil(dt * lam / 2.5), MIN_SUBSTEPS), MAX_SUBSTEPS)
    assert (MIN_SUBSTEPS, MAX_SUBSTEPS) == (2, 400)
    assert substeps_for(66515.0, 1e-3) == 27  # MODEL.md: up to 27 per period on a stop, valve open
    assert substeps_for(1096.0, 1e-3) == 2  # ... usually 2


def test_a_full_valve_run_onto_the_stop_its_sub_steps_and_the_rest_there(no_load_bench):
    """Looking one period ahead (the pressure rates and the stop): 2 per period in free motion,
    27 at most while the piston sits on the stop with the valve open (MODEL.md). There the
    chambers reach p_S and p_T; closed again, they hold them and the stop holds the piston."""
    b = no_load_bench
    c = constants_of(b)
    f, stiffness = make_derivatives(c), make_stiffness(c)
    plant = PlantSimulator(b, state=rest_state(b))
    counts = []
    for _ in range(1200):
        s = plant.state
        counts.append(substeps_for(stiffness(s, 1.0, b.p_s, 1e-3, f(s, 1.0, b.p_s, 0.0)), 1e-3))
        plant.step(1.0)
    assert counts[0] == 2 and max(counts) == 27 and counts[-1] == 27
    for _ in range(100):
        end = plant.step(0.0)
    assert end.x_p == -b.half_stroke and end.v_p == 0.0
    assert end.p_a == pytest.approx(b.p_s, abs=1e-3) and end.p_b == pytest.approx(b.p_t, abs=1e-3)
    assert end.f_l == pytest.approx(b.area_a * b.p_s - b.area_b * b.p_t, abs=1e-3)


# --- the command line prints our figures ----------------------------------------------------------

def test_the_step_command_prints_the_closed_form_steady_force_and_our_transient(no_load_bench, tmp_path, capsys):
    """`python -m plant_sim step --valve 0.1 --no-load`: 7.50 kN (the closed form above), 53 ms,
    34 % (MODEL.md), beside the seed's constants (6.7 kN, ~60 ms, ~20 %)."""
    import re

    from plant_sim.cli import main

    csv = tmp_path / "step.csv"
    assert main(["step", "--valve", "0.1", "--t-end", "1.0", "--no-load", "--csv", str(csv)]) == 0
    out = capsys.readouterr().out
    figures = dict(re.findall(r"^\s+(steady load force|settling time \(2%\)|overshoot)\s*:\s+([\d.]+)", out, re.M))
    steady = friction(no_load_bench, steady_speed(no_load_bench, 0.1))
    assert float(figures["steady load force"]) == round(steady / 1e3, 2)
    assert (float(figures["settling time (2%)"]), float(figures["overshoot"])) == (53.0, 34.4)
    last = csv.read_text().splitlines()[-1].split(",")
    assert float(last[-1]) == pytest.approx(steady, rel=1.2e-5)  # after 1 s (see test_plant_physics)


# --- the orifice and friction laws, one value at a time --------------------------------------------

DROPS = [-300 * BAR, -2 * BAR, -0.05 * BAR, -0.02 * BAR, -1.0, 0.0, 1.0, 0.01 * BAR, 0.05 * BAR, 0.051 * BAR,
         3 * BAR, 249 * BAR]  # Pa: turbulent, the laminar region (< 0.05 bar) and its edge, both signs


def test_the_valve_flows_are_eqs_4_8_and_4_9_with_the_laminar_region(bench, matched_bench):
    from plant_sim.model import ARRAY, orifice_flows

    for b in (bench, matched_bench):
        for x_v in (-1.0, -0.3, -1e-6, 0.0, 1e-6, 0.25, 1.0):
            for drop in DROPS:
                for p_a, p_b in ((b.p_s - drop, b.p_t + drop), (b.p_t + drop, b.p_s - drop), (120 * BAR, 80 * BAR)):
                    want = valve_flows(b, x_v, p_a, p_b, b.p_s)
                    got = orifice_flows(x_v, p_a, p_b, b.p_s, b.p_t, b.k_v, b.k_vb, b.dp_laminar)
                    assert got == pytest.approx(want, rel=1e-14, abs=1e-20)
                    vector = orifice_flows(np.array([x_v]), np.array([p_a]), np.array([p_b]), b.p_s, b.p_t,
                                           b.k_v, b.k_vb, b.dp_laminar, ARRAY)
                    assert (float(vector[0][0]), float(vector[1][0])) == pytest.approx(want, rel=1e-14, abs=1e-20)


def test_the_laminar_region_joins_the_turbulent_law_at_its_edge():
    from plant_sim.model import signed_sqrt

    lam = 0.05 * BAR
    for dp in DROPS:
        want = signed_root(dp, lam)
        assert signed_sqrt(dp, lam) == pytest.approx(want, rel=1e-15, abs=0.0)
    assert signed_sqrt(lam, lam) == math.sqrt(lam) and signed_sqrt(-lam, lam) == -math.sqrt(lam)
    # the edge is the turbulent law's: at 1 bar the laminar line's dp / sqrt(dp) is 1 ulp below it
    assert signed_sqrt(1e5, 1e5) == math.sqrt(1e5) != 1e5 / math.sqrt(1e5)
    assert signed_sqrt(math.nextafter(lam, 0.0), lam) == pytest.approx(math.sqrt(lam), rel=1e-15)


@pytest.mark.parametrize("v", [-0.5, -0.01, -1e-3, -1e-5, 0.0, 2e-6, 4e-4, 0.005, 0.0719, 1.0])
def test_friction_is_eq_4_14(bench, v):
    from plant_sim.model import ARRAY, friction_force

    assert friction_force(v, bench) == pytest.approx(friction(bench, v), rel=1e-14, abs=1e-12)
    assert float(friction_force(np.array([v]), bench, ARRAY)[0]) == pytest.approx(friction(bench, v), rel=1e-14,
                                                                                  abs=1e-12)
    assert PlantSimulator(bench, state=(0.0, 0.0, 0.0, v, 74.7 * BAR, 99.6 * BAR)).friction() == pytest.approx(
        friction(bench, v), rel=1e-14, abs=1e-12)


def test_a_batch_must_share_the_laminar_drop(bench):
    from plant_sim.simulator import BatchPlant

    with pytest.raises(ValueError, match="^a batch must share dp_laminar$"):
        BatchPlant([bench, bench.replace(dp_laminar=0.1 * BAR)])


def _orifice_slope(b, drop):
    """d sqrt(dp) / d dp above the laminar region, 1/sqrt(dp_laminar) within it (make_stiffness)."""
    return 0.5 / math.sqrt(drop) if drop > b.dp_laminar else 1.0 / math.sqrt(b.dp_laminar)


def _docstring_terms(b, *, opening, drop_a, drop_b, v_a, v_b) -> dict[str, float]:
    """make_stiffness's terms as its docstring states them [1/s]: mechanical (viscous + the tanh
    friction's slope at v = 0, over the mass), the valve's 2 zeta_v omega_v, and each chamber's
    beta / V (k_v opening s(dp) + its leakage)."""
    return {"mechanical": (b.b_v + b.f_s / b.gamma + b.b_p) / b.mass,
            "valve": 2.0 * b.zeta_v * b.omega_v,
            "chamber A": b.beta / v_a * (b.k_v * opening * _orifice_slope(b, drop_a) + b.c_le + b.c_a_ext),
            "chamber B": b.beta / v_b * (b.k_vb * opening * _orifice_slope(b, drop_b) + b.c_le + b.c_b_ext)}


def _the_chambers_decide(terms: dict[str, float]) -> float:
    """The estimate the terms give, after checking that a chamber's term is the largest."""
    assert max(terms, key=terms.get) in ("chamber A", "chamber B")
    return max(terms.values())


@pytest.mark.parametrize("dominant, changes", [
    ("mechanical", {"b_p": 5e6}),  # a stiff viscous load: (b_v + F_s/gamma + b_p) / M
    ("valve", {"f_c": 0.0, "f_s": 0.0, "b_v": 1e4, "zeta_v": 0.7}),  # little friction: the spool's 2 zeta_v omega_v
    ("chamber B", {"c_b_ext": 1e-8}),  # a leaking chamber B: beta / V_B (c_le + c_B,ext)
])
def test_the_stiffness_estimate_is_its_docstrings_largest_term(bench, dominant, changes):
    """make_stiffness's estimate of the largest |eigenvalue| with the spool closed and the piston
    at rest (no look-ahead), each of its terms made the largest in turn: the mechanical one, the
    valve's, a chamber's (the orifice's slope is 0 at x_v = 0, only the leakage is left)."""
    b = bench.replace(**changes)
    terms = _docstring_terms(b, opening=0.0, drop_a=b.p_s, drop_b=b.p_s, v_a=b.v_a0, v_b=b.v_b0)
    assert max(terms, key=terms.get) == dominant
    closed = (0.0, 0.0, 0.0, 0.0, 105e5, 140e5)
    assert make_stiffness(constants_of(b))(closed, 0.0, 250e5) == pytest.approx(terms[dominant], rel=1e-12)


def _chambers_stiffest(bench):
    """The bench with little friction and a lightly damped spool: its chambers' terms decide."""
    return bench.replace(f_c=0.0, f_s=0.0, b_v=1e4, zeta_v=0.05)




@pytest.mark.parametrize("p_a, p_b", [(240e5, 20e5), (20e5, 245e5)], ids=["A near supply", "B near supply"])
def test_the_stiffness_estimate_of_an_open_spool_takes_each_chambers_smaller_drop(bench, p_a, p_b):
    """Spool at 0.3 (the signal 0.2): each chamber's term is beta / V (k_v opening s(dp) + leak),
    dp the smaller of its drops to supply and to tank, opening the larger of |x_v| and |u_v|."""
    bench, p_s = _chambers_stiffest(bench), 250e5
    lam = make_stiffness(constants_of(bench))((0.3, 0.0, 0.0, 0.0, p_a, p_b), 0.2, p_s)
    drop_a, drop_b = min(abs(p_s - p_a), abs(p_a - bench.p_t)), min(abs(p_b - bench.p_t), abs(p_s - p_b))
    terms = _docstring_terms(bench, opening=0.3, drop_a=drop_a, drop_b=drop_b, v_a=bench.v_a0, v_b=bench.v_b0)
    assert lam == pytest.approx(_the_chambers_decide(terms), rel=1e-12)


@pytest.mark.parametrize("v_p, stops", [(0.5, True), (-0.5, False)], ids=["onto the stop", "away from it"])
def test_the_stiffness_look_ahead_takes_off_the_pressure_rate_and_at_a_stop_the_displacement_flow(bench, v_p, stops):
    """With the period dt and the state's rate, each drop is first reduced by dt |dp/dt|, and when
    the piston reaches an end stop within dt also by dt |v_p| beta A / V (its displacement flow
    left unbalanced once it stops); the piston 1 mm short of +L/2."""
    bench, p_s, p_a, p_b, dt = _chambers_stiffest(bench), 250e5, 150e5, 100e5, 4e-3
    x_p = bench.stroke / 2.0 - 1e-3
    rate = (0.0, 0.0, v_p, 0.0, 2e8, -3e8)  # dp_A/dt, dp_B/dt [Pa/s]
    lam = make_stiffness(constants_of(bench))((0.3, 0.0, x_p, v_p, p_a, p_b), 0.3, p_s, dt, rate)
    v_a, v_b = bench.v_a0 - x_p * bench.area_a, bench.v_b0 + x_p * bench.area_b
    piston = abs(v_p) * bench.beta if stops else 0.0
    drop_a = min(abs(p_s - p_a), abs(p_a - bench.p_t)) - dt * (abs(rate[4]) + piston * bench.area_a / v_a)
    drop_b = min(abs(p_b - bench.p_t), abs(p_s - p_b)) - dt * (abs(rate[5]) + piston * bench.area_b / v_b)
    terms = _docstring_terms(bench, opening=0.3, drop_a=drop_a, drop_b=drop_b, v_a=v_a, v_b=v_b)
    assert lam == pytest.approx(_the_chambers_decide(terms), rel=1e-12)
    without = make_stiffness(constants_of(bench))((0.3, 0.0, x_p, v_p, p_a, p_b), 0.3, p_s)
    assert lam > without  # the look-ahead only ever raises the estimate here


@pytest.mark.parametrize("exactly", [False, True], ids=["within dt", "exactly at dt"])
@pytest.mark.parametrize("stop", [1.0, -1.0], ids=["+L/2 (A the small chamber)", "-L/2 (B the small chamber)"])
def test_the_look_ahead_onto_a_stop_takes_the_displacement_flow_off_the_small_chambers_drop(bench, stop, exactly):
    """Slowly onto either end stop (0.026 m/s, reaching it within the period or exactly at its
    end): each drop falls by dt |v_p| beta A / V, by some 20 bar in the small chamber, whose
    term then decides; the drops stay turbulent, so the estimate depends on that fall."""
    bench, p_s, dt, v = _chambers_stiffest(bench), 250e5, 4e-3, 0.026
    v_p = stop * v
    c = constants_of(bench)
    x_p = stop * (c.half_stroke - 5e-5)
    if exactly:
        x_p = stop * c.half_stroke - v_p * dt
        while x_p + v_p * dt != stop * c.half_stroke:
            x_p = math.nextafter(x_p, stop * math.inf)
    assert (x_p + v_p * dt) * stop >= c.half_stroke
    p_a, p_b = 130e5, 120e5
    lam = make_stiffness(c)((0.3, 0.0, x_p, v_p, p_a, p_b), 0.3, p_s, dt, (0.0,) * 6)
    v_a, v_b = bench.v_a0 - x_p * bench.area_a, bench.v_b0 + x_p * bench.area_b
    fall_a, fall_b = (dt * v * bench.beta * area / vol for area, vol in ((bench.area_a, v_a), (bench.area_b, v_b)))
    drop_a = min(abs(p_s - p_a), abs(p_a - bench.p_t)) - fall_a
    drop_b = min(abs(p_b - bench.p_t), abs(p_s - p_b)) - fall_b
    small = fall_a if stop > 0 else fall_b
    assert 10e5 < small < 40e5 and min(drop_a, drop_b) > 50.0 * bench.dp_laminar  # the fall counts, turbulent
    terms = _docstring_terms(bench, opening=0.3, drop_a=drop_a, drop_b=drop_b, v_a=v_a, v_b=v_b)
    assert max(terms, key=terms.get) == ("chamber A" if stop > 0 else "chamber B")
    assert lam == pytest.approx(_the_chambers_decide(terms), rel=1e-12)


@pytest.mark.parametrize("zeta_v", [0.5, 1.0, 1.6])
def test_a_small_spool_step_follows_the_closed_form_of_eq_4_11(bench, zeta_v):
    """x_v'' = omega_v^2 (u_v - x_v) - 2 zeta_v omega_v x_v' from rest, a step of 1 % (below the
    slew limit): under-, critically and over-damped closed forms, sampled every period."""
    b = bench.replace(zeta_v=zeta_v)
    plant, step, w = PlantSimulator(b), 0.01, b.omega_v

    def closed_form(t):
        if zeta_v < 1.0:
            wd = w * math.sqrt(1.0 - zeta_v**2)
            return step * (1.0 - math.exp(-zeta_v * w * t) * (math.cos(wd * t) + zeta_v * w / wd * math.sin(wd * t)))
        if zeta_v == 1.0:
            return step * (1.0 - math.exp(-w * t) * (1.0 + w * t))
        r1, r2 = -w * (zeta_v - math.sqrt(zeta_v**2 - 1.0)), -w * (zeta_v + math.sqrt(zeta_v**2 - 1.0))
        return step * (1.0 + (r2 * math.exp(r1 * t) - r1 * math.exp(r2 * t)) / (r1 - r2))

    errors = []
    for k in range(1, 31):
        plant.step(step)
        errors.append(abs(plant.state[0] - closed_form(k * plant.dt)))
    # RK4 with its sub-steps; measured 8.7e-8, 1.5e-7, 5.6e-7 (of a 0.01 step): bounds at 2x
    assert max(errors) <= {0.5: 1.8e-7, 1.0: 3.0e-7, 1.6: 1.2e-6}[zeta_v]


# --- the hard limits ---------------------------------------------------------------------------

def _travel_fraction():
    """A position as a fraction of the travel: on a stop exactly (either one), beyond it, or between."""
    return st.one_of(st.sampled_from([1.0, -1.0]), st.floats(-1.5, 1.5))


@given(x_v=_travel_fraction(), v_v=st.floats(-100.0, 100.0), x_p=_travel_fraction(), v_p=st.floats(-2.0, 2.0))
@example(x_v=1.0, v_v=0.3, x_p=1.0, v_p=0.2)  # on the stops, moving out: stopped dead
@example(x_v=-1.0, v_v=-0.3, x_p=-1.0, v_p=-0.2)
@example(x_v=-1.0, v_v=0.5, x_p=-1.0, v_p=0.5)  # on the stops, leaving them slowly: kept
@example(x_v=1.0, v_v=-0.5, x_p=1.0, v_p=-0.5)
def test_the_hard_limits_stop_motion_out_of_a_stop_and_keep_motion_away_from_it(bench, x_v, v_v, x_p, v_p):
    """make_constraints' laws (its docstring): the spool within +-1 and the piston within +-L/2;
    on a stop (or beyond it) no velocity out of it, a velocity away from it (or anywhere between
    the stops) kept as it is, the spool's within its slew limit; chambers at least p_cav."""
    c = constants_of(bench)
    x_max, slew = c.half_stroke, c.slew_rate  # 0.35 m, 80 /s
    x_p *= x_max
    out = make_constraints(c)((x_v, v_v, x_p, v_p, c.p_cavitation - 1e3, 300e5))
    assert -1.0 <= out[0] <= 1.0 and -x_max <= out[2] <= x_max
    assert out[0] == min(max(x_v, -1.0), 1.0) and out[2] == min(max(x_p, -x_max), x_max)
    v_v_limited = min(max(v_v, -slew), slew)
    for x, v, v_out, stop in ((x_v, v_v_limited, out[1], 1.0), (x_p, v_p, out[3], x_max)):
        outward = x >= stop and v > 0.0 or x <= -stop and v < 0.0
        assert v_out == (0.0 if outward else v), (x, v, v_out)
    assert out[4] == c.p_cavitation and out[5] == 300e5


# --- the limits inside the derivative (what RK4's stages see between the projections) -------

def _spool_rate(bench, u_v: float, x_v: float, v_v: float) -> float:
    """Eq 4.11 unlimited: omega_v^2 (u_v - x_v) - 2 zeta_v omega_v v_v [1/s^2]."""
    return bench.omega_v**2 * (u_v - x_v) - 2.0 * bench.zeta_v * bench.omega_v * v_v


@pytest.mark.parametrize("at_limit, wanted, kept", [
    (+1, 0.5, False), (+1, -0.5, True), (-1, -0.5, False), (-1, 0.5, True), (+1, 3e3, False)])
def test_at_the_slew_limit_the_spool_gains_no_speed_and_may_lose_it(bench, at_limit, wanted, kept):
    """The spool at +-slew: an acceleration outward (even 0.5 /s^2) is 0, one inward is eq 4.11's."""
    c = constants_of(bench)
    v_v, u_v = at_limit * c.slew_rate, 0.2
    x_v = u_v - (wanted + 2.0 * bench.zeta_v * bench.omega_v * v_v) / bench.omega_v**2
    a_v = _spool_rate(bench, u_v, x_v, v_v)
    assert a_v == pytest.approx(wanted, abs=1e-6)
    d = make_derivatives(c)((x_v, v_v, 0.0, 0.0, 100e5, 100e5), u_v, 250e5, 0.0)
    assert d[0] == v_v and d[1] == (a_v if kept else 0.0)


@pytest.mark.parametrize("push, kept", [(0.5, False), (-0.5, True)], ids=["into the stop", "away from it"])
def test_on_the_end_stop_the_piston_does_not_accelerate_into_it(bench, push, kept):
    """At +L/2 at rest: the acceleration the forces give, 0.5 m/s^2 into the stop, is 0; away, kept."""
    c = constants_of(bench)
    state = (0.0, 0.0, c.half_stroke, 0.0, 100e5, 100e5)
    f = make_derivatives(c)
    free = f(state, 0.0, 250e5, 0.0)[3]
    assert free < 0.0  # the specimen's spring pulls it back: unlimited
    f_in = (push - free) * bench.mass
    a_p = f(state, 0.0, 250e5, f_in)[3]
    assert a_p == (pytest.approx(push, rel=1e-9) if kept else 0.0)


@pytest.mark.parametrize("chamber", ["A", "B"])
def test_a_chamber_at_the_cavitation_floor_falls_no_further_and_rises_at_once(bench, chamber):
    """p at p_cav exactly (where the projection leaves it): a falling pressure's rate is 0; a
    rising one, however small (a piston creeping at 0.1 nm/s, the valve closed: 0.2 Pa/s), is eqs 4.19-4.20's."""
    b = bench.replace(p_cavitation=0.3 * BAR)
    c = constants_of(b)
    f = make_derivatives(c)
    index, sign = (4, 1.0) if chamber == "A" else (5, -1.0)  # +v_p compresses A, -v_p compresses B
    for v_p in (sign * 1e-10, -sign * 1e-10, -sign * 1e-3):
        p = [100e5, 100e5]
        p[index - 4] = c.p_cavitation
        rate = f((0.0, 0.0, 0.0, v_p, *p), 0.0, 250e5, 0.0)[index]
        area, volume = (b.area_a, b.v_a0) if chamber == "A" else (b.area_b, b.v_b0)
        rising = b.beta / volume * abs(v_p) * area
        if v_p * sign > 0.0:
            assert rate == pytest.approx(rising, rel=1e-9) and 0.0 < rate < 1.0
        else:
            assert rate == 0.0


@pytest.mark.parametrize("knee", [1.0, 50e5], ids=["1 Pa", "50 bar"])
def test_the_pressure_dependent_bulk_modulus_is_its_formula_at_any_positive_knee(bench, knee):
    """beta(p) = beta (1 - 0.99 exp(-p / knee)) (benchio.bench_file) in chamber A's rate, the
    valve closed and the piston moving at 1 mm/s: dp_A/dt = beta(p_A) / V_A A_A v_p."""
    b = bench.replace(beta_knee=knee)
    c = constants_of(b)
    for p_a in (0.5, 2.0 * knee):
        rate = make_derivatives(c)((0.0, 0.0, 0.0, 1e-3, p_a, 100e5), 0.0, 250e5, 0.0)[4]
        beta_p = b.beta * (1.0 - 0.99 * math.exp(-p_a / knee))
        assert rate == pytest.approx(beta_p / b.v_a0 * b.area_a * 1e-3, rel=1e-12)
