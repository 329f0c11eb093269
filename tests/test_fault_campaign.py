"""A fast subset of the fault campaign in process (one case per family, issue 8's goals), and the
fault oracle's pieces on hand-made arrays."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dbc.vocabulary import BenchState, FaultCode
from hil import fault_campaign as campaign
from hil import fault_oracle as oracle
from hil.fault_bus import BUS_SET, bus_cases
from test_supervisor import CONFIG, friction

# (label, law, moment): the campaign's representative set (one case of each family: break, sensor
# offset, dropout, supply loss, spool stuck, corruption), and the two the bus set leaves out.
EXTRA = (("one sensor frame lost", "comp1", "static_hold"), ("valve commands lost", "comp2", "peak"))
SUBSET = BUS_SET + EXTRA
TOLERATED = {"one sensor frame lost"}  # fewer than 3 samples lost: not detectable by design
MOMENT_OF = {label: moment for label, _, moment in SUBSET}
# The oracle asks a model-based condition to exceed its tolerance by MODEL_MARGIN (5 %), the
# firmware only to exceed it: these detections may come before the oracle's "detectable".
MODEL_BASED = {"spool_following", "cell_plausibility", "flow_balance (indicate)"}


@pytest.fixture(scope="module")
def results() -> dict[str, campaign.CaseResult]:
    every = {(c.label, c.law, c.moment): c for c in campaign.all_cases()}
    chosen = bus_cases() + [every[key] for key in EXTRA]
    assert [(c.label, c.law, c.moment) for c in chosen] == list(SUBSET)
    return {r.label: r for r in campaign.run_cases(chosen, workers=2)}


@pytest.mark.parametrize("label", [label for label, _, _ in SUBSET])
def test_the_case_meets_the_goals(results, label):
    r = results[label]
    assert r.passed, r.problems
    assert r.min_stop_distance_mm > 0.0  # no end-stop contact
    assert r.peak_pressure_bar < campaign.PRESSURE_GOAL_PA / 1e5
    assert r.invalid_commands == 0
    if label in TOLERATED:
        assert (r.detectable_k, r.detected_k, r.final_state) == (None, None, "active")
    else:
        assert r.detectable_k is not None and r.detected_k is not None
        assert r.latency <= r.latency_goal
        assert r.latency >= 0 or r.cause in MODEL_BASED, r.cause
        assert r.final_state.startswith("fault") and r.max_u_after <= 1.0


def test_the_latency_goals_are_issue_8s():
    assert (campaign.LATENCY_GOAL, campaign.COMM_LATENCY_GOAL, campaign.PRESSURE_GOAL_PA) == (2, 3, 350e5)


def test_a_lost_sample_stream_is_detected_within_the_sensor_timeout(results):
    for label in ("x_p dropout", "sensor frames corrupted"):
        r = results[label]
        assert r.latency_goal == 3 and r.cause in ("sensor_timeout", "sensor_e2e")
        onset = round(campaign.MOMENTS[MOMENT_OF[label]][1] / CONFIG.dt)
        assert r.detectable_k == onset + oracle.TIMEOUT_PERIODS - 1


def test_an_interlocked_case_leaves_the_valve_closed(results):
    for label in ("specimen_break", "spool stuck", "valve commands lost"):
        r = results[label]
        assert (r.action, r.final_state, r.max_u_after) == ("interlock", "fault_disabled", 0.0), label


# --- the oracle's pieces ------------------------------------------------------------------------------

def test_run_lengths_count_consecutive_samples_of_the_condition():
    c = np.array([False, True, True, False, True, True, True, False])
    assert oracle.run_lengths(c).tolist() == [0, 1, 2, 0, 1, 2, 3, 0]
    assert oracle.run_lengths(np.zeros(0, dtype=bool)).tolist() == []


@pytest.mark.parametrize("persistence, start, expected", [
    (1, 0, 1), (2, 0, 2), (3, 0, 6), (4, 0, None),
    (2, 3, 5),  # the second run, once it has held twice
    (3, 2, 6),
    (1, 7, None),
    (2, 2, 2),  # a run that began before start counts: it has held twice at sample 2
])
def test_first_met_is_the_first_sample_from_start_with_the_persistence_reached(persistence, start, expected):
    c = np.array([False, True, True, False, True, True, True, False])
    assert oracle.first_met(c, persistence, start) == expected


def test_detected_is_the_first_faulted_period_from_the_onset_or_an_indication():
    states = np.array([BenchState.ACTIVE] * 10 + [BenchState.FAULT_DISABLED] * 5, dtype=np.int8)
    present = np.zeros(15, dtype=np.int64)
    run = SimpleNamespace(states=states, present=present, first_out=FaultCode.CELL_PLAUSIBILITY)
    assert oracle.detected(run, 3) == (10, "cell_plausibility")
    present[6] = 1 << (FaultCode.FLOW_BALANCE - 32)
    assert oracle.detected(run, 3) == (6, "flow_balance (indicate)")
    assert oracle.detected(SimpleNamespace(states=states[:10], present=np.zeros(10, np.int64),
                                           first_out=FaultCode.NONE), 0) == (None, "none")


def test_the_oracles_friction_is_eq_4_14():
    v = np.array([-0.5, -0.01, -1e-4, 0.0, 2e-3, 0.05, 0.3])
    assert oracle.friction(v, CONFIG) == pytest.approx([friction(x) for x in v], rel=1e-12, abs=1e-9)


def test_the_spool_model_settles_at_the_command():
    out = oracle.spool_model(np.full(300, 0.37), CONFIG, 0.0)
    assert out[0] == 0.0 and out[-1] == pytest.approx(0.37, abs=1e-12)


def test_the_spool_models_step_response_is_the_critically_damped_closed_form():
    """zeta_v = 1: x(t) = u (1 - (1 + w t) e^(-w t)) at the samples (exact zero-order hold)."""
    assert CONFIG.zeta_v == 1.0
    u, w = -0.6, CONFIG.omega_v
    out = oracle.spool_model(np.full(40, u), CONFIG, 0.0)
    for k in (1, 2, 3, 5, 10, 20, 39):
        t = k * CONFIG.dt
        assert out[k] == pytest.approx(u * (1.0 - (1.0 + w * t) * math.exp(-w * t)), abs=1e-12), k


def test_the_spool_models_release_from_an_offset_is_the_closed_form():
    x0, w = 0.25, CONFIG.omega_v
    out = oracle.spool_model(np.zeros(30), CONFIG, x0)
    for k in (0, 1, 4, 12, 29):
        t = k * CONFIG.dt
        assert out[k] == pytest.approx(x0 * (1.0 + w * t) * math.exp(-w * t), abs=1e-12), k


def test_on_a_rig_without_velocity_and_spool_transducers_their_faults_are_not_in_the_matrix():
    bench = {c.label for c in campaign.all_cases(laws=("pi",), moments=("peak",))}
    rig = {c.label for c in campaign.all_cases(laws=("pi",), moments=("peak",), profile="profiles/foreign_rig.toml")}
    missing = {label for label in bench if label.split(" ")[0] in ("v_p", "x_v")}
    assert len(missing) == 10 and rig == bench - missing  # stuck, offset, drift, noise, dropout of each
