"""Closed loop in one process (issue 3 section 5): the seed's sine, the figures, the CLI.

Each 4 s sine run takes about half a second; every (scenario, supply) is simulated once per
session and shared by the tests that look at it.
"""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from expected_figures import about, at_most
from firmware_py.force_loop import SensorSample
from hil.__main__ import main as hil_main
from hil.closed_loop import Trace, run_closed_loop
from hil.metrics import METRIC_KEYS, compute_metrics
from hil.scenarios import SCENARIOS, get_scenario
from benchio.bench_file import BAR, load_bench
from plant_sim.simulator import PlantSimulator

SEED_PI_250_N = 1311.0  # seed fig. 5.11

_RUNS: dict = {}


def _run(name: str, supply_bar: float = 250.0):
    """(trace, metrics) of a scenario at a supply, simulated once per session."""
    key = (name, supply_bar)
    if key not in _RUNS:
        scenario = get_scenario(name)
        trace = run_closed_loop(scenario, supply_pa=supply_bar * BAR)
        _RUNS[key] = trace, compute_metrics(trace, scenario)
    return _RUNS[key]


def _mean_error(name: str, supply_bar: float = 250.0) -> float:
    return _run(name, supply_bar)[1]["mean_abs_error_n"]


# --- the seed's expectations (issue 3, section 5) ----------------------------------------------

def test_pi_is_in_the_seeds_neighbourhood():
    assert 0.5 * SEED_PI_250_N <= _mean_error("pi-sine") <= 2.0 * SEED_PI_250_N


def test_with_the_seeds_flow_gains_compensator_1_is_at_least_twice_better_than_pi_at_250_bar():
    """The seed's result (533 N against 1311 N), with its table 6.1 flow PI in the delay-free loop."""
    assert _mean_error("comp1-sine-seed-gains") <= 0.5 * _mean_error("pi-sine")


def test_the_seeds_flow_gains_go_unstable_with_one_sample_of_bus_delay():
    """Why they are not the default: one sample more (the bus) and the loop diverges."""
    scenario = get_scenario("comp1-sine-seed-gains")
    trace = run_closed_loop(scenario, delay_samples=1)
    assert compute_metrics(trace, scenario)["mean_abs_error_n"] > 5.0 * _mean_error("pi-sine")


def test_with_gains_that_survive_the_bus_delay_compensator_1_tracks_like_pi_at_250_bar():
    """Gains with GM >= 2 under one sample of delay (GAINS.md) give up the seed's 250 bar gain:
    the compensator cancels k_qp, the damping of the hydraulic resonance, so the loop gain at 1 Hz
    cannot be raised beyond the PI's. The compensator's worth shows at 100 bar (next tests)."""
    ratio = _mean_error("comp1-sine") / _mean_error("pi-sine")
    assert 0.8 <= ratio <= 1.25


def test_at_100_bar_pi_error_at_least_doubles():
    assert _mean_error("pi-sine", 100.0) >= 2.0 * _mean_error("pi-sine")


@pytest.mark.parametrize("comp1", ["comp1-sine", "comp1-sine-seed-gains"])
def test_at_100_bar_compensator_1_grows_at_most_half_as_much_as_pi(comp1):
    growth_pi = _mean_error("pi-sine", 100.0) / _mean_error("pi-sine") - 1.0
    growth_comp1 = _mean_error(comp1, 100.0) / _mean_error(comp1) - 1.0
    assert growth_comp1 <= 0.5 * growth_pi


# The runs the tests above simulate: their mean and max |error| within 2x of tests/figures.json
# (ff-sine at 250 bar measures 29 N; this file allowed 150 N before).
FIGURE_RUNS = [("pi-sine", 250.0), ("pi-sine", 100.0), ("comp1-sine", 250.0), ("comp1-sine", 100.0),
               ("comp1-sine-seed-gains", 250.0), ("comp1-sine-seed-gains", 100.0), ("ff-sine", 250.0),
               ("ff-sine", 100.0)]


@pytest.mark.parametrize("name, supply_bar", FIGURE_RUNS)
def test_the_tracking_errors_are_the_recorded_figures(name, supply_bar):
    metrics = _run(name, supply_bar)[1]
    for key in ("mean_abs_error_n", "max_abs_error_n"):
        about(f"hil_sim.{name}.{supply_bar:g}bar.{key}", metrics[key])


def test_feed_forward_at_100_bar_is_at_most_half_of_compensator_1():
    assert _mean_error("ff-sine", 100.0) <= 0.5 * _mean_error("comp1-sine", 100.0)


# --- the scenarios and the trace ---------------------------------------------------------------

def test_the_four_sine_scenarios_are_the_seeds_30_kn_1_hz_case():
    for name, law in (("pi-sine", "pi"), ("comp1-sine", "comp1"), ("comp2-sine", "comp2"), ("ff-sine", "ff")):
        scenario = SCENARIOS[name]
        assert (scenario.law, scenario.supply_bar, scenario.duration_s) == (law, 250.0, 4.0)
        assert scenario.scored_window_s() == (1.0, 4.0)
        ref = scenario.reference(1e-3)
        assert ref.value(250)[0] == pytest.approx(30e3)
        assert ref.value(1750)[0] == pytest.approx(-30e3)


def test_metrics_cover_the_contract_keys_and_score_periods_2_to_4():
    trace, metrics = _run("comp1-sine")
    assert set(METRIC_KEYS) <= set(metrics)
    assert (metrics["scenario"], metrics["controller"], metrics["rate_hz"], metrics["supply_bar"]) == (
        "comp1-sine", "comp1", 1000.0, 250.0)
    assert (metrics["scored_from_s"], metrics["scored_to_s"]) == (1.0, 4.0)
    scored = slice(1000, 4000)
    assert metrics["mean_abs_error_n"] == pytest.approx(np.mean(np.abs(trace.f_ref - trace.f_l)[scored]))
    assert metrics["peak_pressure_bar"] == pytest.approx(max(trace.p_a.max(), trace.p_b.max()) / BAR)
    assert 0.0 <= metrics["saturated_fraction"] <= 1.0


def _synthetic_trace(n=10, dt=0.5):
    zeros = np.zeros(n)
    signals = {name: zeros.copy() for name in Trace.__dataclass_fields__ if name not in
               ("scenario", "law", "dt", "supply_pa", "fixed_point", "delay_samples")}
    signals["t"] = np.arange(n) * dt
    signals["saturated"] = np.zeros(n, dtype=bool)
    signals["fault"] = np.zeros(n, dtype=np.int32)
    signals["p_s"] = np.full(n, 250 * BAR)
    return Trace(scenario="comp1-sine", law="comp1", dt=dt, supply_pa=250 * BAR, fixed_point=False, **signals)


def test_metrics_of_a_known_trace():
    trace = _synthetic_trace()  # 10 samples at 0.5 s: the 1 s periods 2-4 are samples 2..7
    trace.f_ref[:] = [9, 9, 1, -2, 3, -4, 5, -6, 9, 9]
    trace.f_l[:] = 0.0
    trace.p_a[:] = 100 * BAR
    trace.p_b[0] = 300 * BAR  # the start-up counts for the peak pressure
    trace.u_unsat[:] = [0, 0, 1.5, 0, -1.01, 0, 0, 0, 5, 5]
    trace.saturated[5] = True
    metrics = compute_metrics(trace, get_scenario("comp1-sine"))
    assert metrics["mean_abs_error_n"] == pytest.approx(21 / 6)
    assert metrics["max_abs_error_n"] == 6.0
    assert metrics["peak_pressure_bar"] == pytest.approx(300.0)
    assert metrics["saturated_fraction"] == pytest.approx(3 / 6)


def test_the_command_of_sample_k_is_held_over_k_to_k_plus_1():
    trace, _ = _run("comp1-sine")
    scenario = get_scenario("comp1-sine")
    plant = PlantSimulator(load_bench(scenario.bench_file).replace(p_s=trace.supply_pa), dt=trace.dt)
    f_l = [plant.sample().f_l] + [plant.step(u).f_l for u in trace.u_v[:-1]]
    assert np.array_equal(np.array(f_l), trace.f_l)  # replaying the commands gives the same bits


def test_a_run_is_deterministic():
    first, _ = _run("ff-sine")
    again = run_closed_loop("ff-sine")
    for name, column in first.columns().items():
        assert np.array_equal(column, again.columns()[name]), name


def test_hooks_see_sensor_samples_and_shape_the_applied_command():
    seen = []

    def sense(sample):
        assert isinstance(sample, SensorSample)
        seen.append(sample)
        return replace(sample, p_a=round(sample.p_a / 1e3) * 1e3)

    def quantise(u_v):
        return round(u_v * 2**15) / 2**15

    trace = run_closed_loop("comp1-sine", sensor_transform=sense, command_transform=quantise, duration_s=0.3)
    assert len(seen) == len(trace.t)  # each plant sample passes the hook once
    assert np.array_equal(trace.u_v, [quantise(u) for u in trace.u_ctrl])
    assert not np.array_equal(trace.u_v, trace.u_ctrl)


def test_a_transport_delay_shifts_the_applied_command():
    trace = run_closed_loop("comp1-sine", duration_s=0.2, delay_samples=3)
    assert trace.delay_samples == 3
    assert np.array_equal(trace.u_v[:3], np.zeros(3))
    assert np.array_equal(trace.u_v[3:], trace.u_ctrl[:-3])


def test_the_start_is_bumpless_and_at_rest():
    trace, _ = _run("pi-sine")
    assert trace.f_ref[0] == pytest.approx(trace.f_l[0], abs=1e-6)
    assert abs(trace.u_v[0]) < 1e-3


def test_the_matched_valve_scenario_tells_the_controller_sigma():
    from hil.closed_loop import controller_config_for

    cfg = controller_config_for(get_scenario("comp1-sine-matched"))
    assert cfg.sigma == pytest.approx(0.75)
    assert controller_config_for(get_scenario("comp1-sine")).sigma == 1.0


# --- the command line --------------------------------------------------------------------------

def test_cli_writes_the_json_csv_and_png(tmp_path, capsys):
    paths = {ext: tmp_path / f"run.{ext}" for ext in ("json", "csv", "png")}
    code = hil_main(["sim", "comp2-sine", "--json", str(paths["json"]), "--csv", str(paths["csv"]),
                     "--png", str(paths["png"])])
    assert code == 0
    record = json.loads(paths["json"].read_text())
    assert set(METRIC_KEYS) <= set(record)
    assert record["scenario"] == "comp2-sine" and record["controller"] == "comp2"
    assert math.isfinite(record["mean_abs_error_n"])
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = paths["csv"].read_text().splitlines()[0].split(",")
    assert {"t", "f_ref", "f_l", "u_v", "x_v", "p_a", "p_b"} <= set(header)
    out = capsys.readouterr().out
    # the table's "ours" column is this run's figures (the seed's column is a constant)
    rows = {line.split("]")[0].strip() + "]": line.split("]")[1].split() for line in out.splitlines()
            if line.strip().startswith(("mean |error| [N]", "max |error| [N]"))}
    assert rows["mean |error| [N]"][0] == f"{record['mean_abs_error_n']:.0f}"
    assert rows["max |error| [N]"][0] == f"{record['max_abs_error_n']:.0f}"
    about("hil_sim.cli.comp2-sine.250bar.mean_abs_error_n", record["mean_abs_error_n"])


@pytest.mark.parametrize("argv, word", [
    (["sim", "no-such-scenario"], "unknown scenario"),
    (["sim", "pi-sine", "--controller", "pid"], "unknown controller"),
    (["sim", "pi-sine", "--supply-bar", "-5"], "supply"),
])
def test_cli_bad_input_exits_2_with_a_message(argv, word, capsys):
    assert hil_main(argv) == 2
    assert word in capsys.readouterr().err


def test_cli_list_names_every_scenario_and_program(capsys):
    assert hil_main(["list"]) == 0
    out = capsys.readouterr().out
    for name in SCENARIOS:
        assert name in out
    assert "id 1   seed-sine.toml" in out and "endless" in out and "id 2   seed-steps.toml" in out
    assert "4.25 s" in out  # the steps' length


def test_fixed_point_runs_the_same_scenario_close_to_the_float_law():
    scenario = get_scenario("comp1-sine")
    metrics = compute_metrics(run_closed_loop(scenario, fixed_point=True), scenario)
    assert metrics["fixed_point"] is True
    # FIXED_POINT.md: the same to the mN (measured 1.7e-5 N; this test allowed 20 %, 395 N)
    at_most("hil_sim.comp1-sine.250bar.fixed_minus_float_mean_abs_error_n",
            abs(metrics["mean_abs_error_n"] - _mean_error("comp1-sine")))


@pytest.mark.parametrize("name", [n for n in SCENARIOS if n.endswith(("-steps", "-hold"))])
def test_every_step_and_hold_scenario_runs_through_the_firmware_without_a_trip(name):
    """The supervisor's detectors stay quiet on the seed's own tests (ff-steps latched
    frozen_sensor at 2.675 s once: the loop held 40 kN while the specimen crept)."""
    from dbc.vocabulary import BenchState, FaultCode
    from hil.in_process import run_scenario

    run = run_scenario(get_scenario(name))
    assert run.first_out == FaultCode.NONE and run.trips == [], run.trips
    assert BenchState(int(run.states[-1])) == BenchState.ACTIVE
