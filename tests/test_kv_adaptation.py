"""The ff law's online k_v estimate (firmware_py/force_loop.py, ``kv_adaptation``).

Goals (issue 12, part 2): on the seed sine, with the plant's valve passing 0.7x or 1.5x the flow
the controller's datasheet says and no commissioning, mean |error| <= 100 N after three periods;
stable across the stroke and at 100 and 250 bar. The runs are the whole firmware in process
(supervisor, frames) against a plant whose bench parameters differ from the controller's
(``Scenario.plant_factors``, ``--plant-factor``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchio.bench_file import PlantFactorError, parse_plant_factors
from firmware_py.controller_config import ConfigError, KvAdaptation, load_controller_config
from firmware_py.force_loop import ForceController, SensorSample, feedback_force
from firmware_py.laws import make_controller
from hil.closed_loop import run_closed_loop
from hil.in_process import run_scenario
from hil.run_arguments import with_program
from hil.scenarios import get_scenario

ROOT = Path(__file__).resolve().parent.parent
ADAPTIVE = get_scenario("ff-sine-adaptive")


def _period_errors(trace) -> list[float]:
    """Mean |F_ref - F_L| [N] of each whole 1 s period of the seed sine."""
    e, t = np.abs(trace.f_ref - trace.f_l), trace.t
    return [float(e[(t >= k) & (t < k + 1)].mean()) for k in range(int(round(t[-1])))]


def _run(scenario, *, kv: float, supply_pa: float | None = None, duration_s: float = 4.0):
    run = run_scenario(dataclasses.replace(scenario, plant_factors=(("q_n", kv),)), supply_pa=supply_pa,
                       duration_s=duration_s)
    assert run.first_out.name == "NONE", run.trips
    return run.trace


@pytest.mark.parametrize("kv", [0.7, 1.5])
def test_a_valve_off_its_datasheet_is_tracked_to_the_nominal_figure_after_one_period(kv):
    """Measured: 29 N in each of periods 2-4 and the estimate within 0.1 % (0.6995, 1.4989);
    without the adaptation the same plant gives 1461 N (0.7x) and 1058 N (1.5x)."""
    trace = _run(ADAPTIVE, kv=kv)
    errors = _period_errors(trace)
    assert errors[3] <= 60.0 and max(errors[1:]) <= 60.0, errors  # goal 100 N after three periods
    assert trace.kv_ratio[-1] == pytest.approx(kv, rel=2e-3)
    plain = run_closed_loop(dataclasses.replace(get_scenario("ff-sine"), plant_factors=(("q_n", kv),)))
    assert _period_errors(plain)[3] > 700.0  # the problem the estimate solves (the law alone, no adaptation)
    assert np.all(plain.kv_ratio == 1.0)


def test_on_the_datasheet_valve_the_estimate_stays_at_one_and_the_figure_does_not_change():
    trace = run_closed_loop(ADAPTIVE)  # the law alone: the estimate is the law's
    plain = run_closed_loop(get_scenario("ff-sine"))
    assert abs(trace.kv_ratio[-1] - 1.0) < 2e-3
    assert _period_errors(trace)[3] <= 1.05 * _period_errors(plain)[3]


@pytest.mark.parametrize("offset_kn, kv", [(-30.0, 0.7), (30.0, 1.5)])
def test_across_the_stroke_the_estimate_converges_where_the_mean_force_moves_the_piston(tmp_path, offset_kn, kv):
    """A sine about +-30 kN puts the piston at -80..0 or 0..+80 mm (C_H(x_p) changes): measured
    29 N (+30 kN) and 43 N (-30 kN) from the second period on, as on the datasheet valve."""
    program = tmp_path / "offset-sine.toml"
    program.write_text((ROOT / "programs" / "seed-sine.toml").read_text()
                       .replace("offset_kn = 0.0", f"offset_kn = {offset_kn}"))
    scenario, problem = with_program(ADAPTIVE, str(program))
    assert problem is None
    trace = _run(scenario, kv=kv)
    assert np.ptp(trace.x_p) > 0.07  # the piston travels
    errors = _period_errors(trace)
    assert errors[3] <= {-30.0: 90.0, 30.0: 60.0}[offset_kn], errors  # 2x the datasheet valve's 43 N, 29 N
    assert trace.kv_ratio[-1] == pytest.approx(kv, rel=5e-3)


@pytest.mark.parametrize("kv", [0.7, 1.5])
def test_at_100_bar_the_loop_stays_stable_where_the_valve_cannot_pass_the_flow(kv):
    """At 100 bar the datasheet valve already saturates (16 % of samples, 427 N); with 0.7x the
    valve it saturates 37 % (1694 N): the valve's limit, not the estimate's. The errors settle
    period after period, nothing faults, and the estimate is frozen in saturation, so it still
    lands on the valve (measured 0.6971, 1.4857)."""
    trace = _run(ADAPTIVE, kv=kv, supply_pa=100e5, duration_s=5.0)
    errors = _period_errors(trace)
    assert errors[4] <= 1.02 * errors[2], errors  # not growing
    assert trace.kv_ratio[-1] == pytest.approx(kv, rel=0.02)
    assert np.all(np.abs(trace.u_v) <= 1.0)


# -- the estimator as a small state class -------------------------------------------------------
CONFIG = load_controller_config().with_changes(law="ff", kv_adaptation=KvAdaptation(enabled=True))


def _sample(p_a=150e5, p_b=100e5, v_p=-0.2, x_p=0.0) -> SensorSample:
    return SensorSample(p_a=p_a, p_b=p_b, p_s=250e5, p_t=1e5, x_p=x_p, v_p=v_p, x_v=0.1, f_cell=0.0)


def test_it_is_frozen_outside_active_in_saturation_and_at_small_flows():
    law = ForceController(CONFIG)
    f0 = feedback_force(_sample(), CONFIG)
    law.reset(f_measured=f0)
    rate = 150e3  # N/s, with the piston moving at 0.2 m/s: |Q_ff| well above the gate
    for _ in range(50):  # a flow error: the PI adds to Q_ff, the estimate moves
        law.step(_sample(), f0 + 1000.0, rate)
    assert law.kv_updated and law.kv_ratio < 1.0
    moved = law.kv_ratio
    law.adapting = False  # not ACTIVE (HOLD, a fault reaction)
    for _ in range(50):
        law.step(_sample(), f0 + 1000.0, rate)
    assert law.kv_ratio == moved and not law.kv_updated
    law.adapting = True
    for _ in range(50):  # saturated: a 100 kN error
        out = law.step(_sample(), f0 + 100e3, rate)
    assert out.saturated and law.kv_ratio == moved and not law.kv_updated
    for _ in range(50):  # no reference rate, piston at rest: Q_ff = 0
        law.step(_sample(v_p=0.0), f0, 0.0)
    assert law.kv_ratio == moved and not law.kv_updated


def test_it_survives_a_reset_and_the_fixed_point_law_refuses_it():
    law = ForceController(CONFIG)
    f0 = feedback_force(_sample(), CONFIG)
    law.reset(f_measured=f0)
    for _ in range(100):
        law.step(_sample(), f0 - 2000.0, 150e3)
    held = law.kv_ratio
    law.reset(f_measured=5e3)
    assert law.kv_ratio == held != 1.0
    with pytest.raises(ConfigError) as refused:
        make_controller(CONFIG, fixed_point=True)
    assert refused.value.key == "gains.ff.kv_adaptation.enabled"
    assert make_controller(CONFIG.with_changes(law="comp1"), fixed_point=True) is not None  # only ff adapts


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.tuples(st.floats(-60e3, 60e3), st.floats(-400e3, 400e3), st.floats(20e5, 240e5),
                                st.floats(20e5, 240e5), st.floats(-0.3, 0.3), st.booleans()),
                      min_size=1, max_size=80),
       ratio_max=st.floats(1.0, 3.0), rate=st.floats(0.5, 20.0))
def test_the_estimate_stays_in_its_bounds_and_moves_at_most_its_rate(steps, ratio_max, rate):
    config = CONFIG.with_changes(kv_adaptation=KvAdaptation(enabled=True, rate=rate, ratio_min=0.6,
                                                            ratio_max=ratio_max))
    law = ForceController(config)
    law.reset()
    previous = law.kv_ratio
    for f_ref, f_rate, p_a, p_b, v_p, adapting in steps:
        law.adapting = adapting
        out = law.step(_sample(p_a=p_a, p_b=p_b, v_p=v_p), f_ref, f_rate)
        assert math.isfinite(out.u_v) and -1.0 <= out.u_v <= 1.0
        assert 0.6 - 1e-12 <= law.kv_ratio <= ratio_max + 1e-12
        assert abs(law.kv_ratio - previous) <= rate * config.dt * (1 + 1e-9)
        assert law.kv_ratio == previous or (adapting and law.kv_updated)
        previous = law.kv_ratio


def test_the_estimate_follows_the_forgetting_least_squares_fit_of_its_docstring():
    """An oracle of the fit from the configuration (force_loop.py's docstring): forgetting
    w = 1 - T_s / time, a prior of one time constant of samples at the gate flow on the estimate
    held, theta <- sum(theta Q_ff^2) / sum(Q_ff Q_ref) clamped to [ratio_min, ratio_max], moved at
    most rate T_s per step; the flows are the law's own outputs. The prior's gate flow is taken at
    the nominal drop p_S / 2 (min_flow k_vC sqrt(p_S / 2)), which the docstring does not say: that
    figure is ForceController's construction, pinned here."""
    adapt = KvAdaptation(enabled=True, time=0.2, rate=5.0, ratio_min=0.9, ratio_max=1.1)
    config = CONFIG.with_changes(kv_adaptation=adapt)
    law = ForceController(config)
    assert law.kv_updated is False and law.kv_ratio == 1.0  # nothing fitted yet
    f0 = feedback_force(_sample(), config)
    law.reset(f_measured=f0)
    w = 1.0 - config.dt / adapt.time
    gate = adapt.min_flow * config.k_vc * math.sqrt(config.p_s / 2.0)
    prior = gate * gate * adapt.time / config.dt
    theta, num, den = 1.0, prior, prior
    step_max = adapt.rate * config.dt
    at_max = at_min = limited = 0
    # the PI adds to Q_ff (estimate up, to its upper bound), then takes from it (down to the lower)
    for k, offset in enumerate([-3000.0] * 120 + [4000.0] * 240):
        out = law.step(_sample(), f0 + offset, 150e3)
        assert out.kv_ratio == theta  # the estimate the compensator used
        assert law.kv_updated
        num = w * num + theta * out.q_ff * out.q_ff
        den = w * den + out.q_ff * out.q_ref
        assert den > 0.0
        target = min(max(num / den, adapt.ratio_min), adapt.ratio_max)
        move = min(max(target - theta, -step_max), step_max)
        limited += abs(target - theta) > step_max
        theta += move
        assert law.kv_ratio == pytest.approx(theta, rel=1e-12), k
        at_max += theta == pytest.approx(adapt.ratio_max, rel=1e-12)
        at_min += theta == pytest.approx(adapt.ratio_min, rel=1e-12)
    assert at_max > 10 and at_min > 10 and limited > 2  # the bounds and the rate limit were in play
    pi = ForceController(config.with_changes(law="pi"))
    pi.reset(f_measured=f0)
    assert pi.step(_sample(), f0 + 1000.0).kv_ratio == 1.0  # only ff estimates k_v


# -- configuration and command line -------------------------------------------------------------
@pytest.mark.parametrize("old, new, key", [
    ('enabled = "off"', 'enabled = "yes"', "gains.ff.kv_adaptation.enabled"),
    ("ratio_min = 0.5", "ratio_min = 1.5", "gains.ff.kv_adaptation.ratio_min"),
    ("time_s = 0.5", "time_s = 0.0", "gains.ff.kv_adaptation.time_s"),
    ("[gains.ff.kv_adaptation]", "[gains.ff.kv_adaptation]\nspeed = 2.0", "gains.ff.kv_adaptation.speed"),
])
def test_a_bad_adaptation_key_is_named(tmp_path, old, new, key):
    text = (ROOT / "firmware_py" / "controller.toml").read_text()
    assert text.count(old) == 1
    path = tmp_path / "controller.toml"
    path.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as bad:
        load_controller_config(path)
    assert bad.value.key == key


def _hil(capsys, *args) -> tuple[int, str]:
    """``python -m hil ARGS`` in this process (its main, as the console script calls it): status, output."""
    from hil.__main__ import main

    status = main(list(args))
    out = capsys.readouterr()
    return status, out.out + out.err


def test_hil_sim_shows_the_plant_factor_and_the_estimate_and_refuses_a_bad_factor(capsys):
    """(a bad factor on the command line: exit 2 naming it, tests/test_hil_bus.py)"""
    status, out = _hil(capsys, "sim", "ff-sine-adaptive", "--plant-factor", "q_n=0.7")
    assert status == 0, out
    assert "plant q_n x0.7" in out
    estimate = [line for line in out.splitlines() if "k_v / k_vC estimate" in line]
    assert estimate and float(estimate[0].split()[-2]) == pytest.approx(0.7, rel=2e-3)
    for bad, why in (("q_n=-1", "finite and > 0"), ("q_n=x", "not a number"), ("p_s=2", "expected NAME=FACTOR")):
        with pytest.raises(PlantFactorError, match=why):
            parse_plant_factors([bad])
    assert parse_plant_factors(["q_n=0.7", "q_n=2", "beta=1.5"]) == {"q_n": pytest.approx(1.4), "beta": 1.5}
    status, out = _hil(capsys, "sim", "ff-sine-adaptive", "--fixed-point")
    assert status == 1
    assert "LOOP NEVER CLOSED" in out and "gains.ff.kv_adaptation.enabled" in out
    assert "mean_abs_error_n omitted: the loop never closed" in out
    assert "FAILED: the loop never closed: refused enable" in out
