"""The stepped plant against a scipy Radau reference of the same equations; determinism; batch = single.

Criterion (issue 2, section 4): the load force F_L = p_A A_A - p_B A_B stays within 0.5 % of its
range from the Radau (rtol 1e-9) solution on the 1 ms grid. Each case also stays within 2x of the
error it measures (tests/figures.json: 3.8e-6, 9.1e-7, 1.9e-4), so a worse integrator fails here
long before it breaks the criterion.
"""

import math
import struct

import numpy as np
import pytest

from expected_figures import at_most
from plant_sim.ode_reference import ReferenceDomainError, plant_run, radau_reference, relative_error
from plant_sim.simulator import BatchPlant, PlantSimulator

ACCURACY = 0.005  # 0.5 % of the reference F_L range


def _hold(*segments):
    """A valve signal per 1 ms period from (value, seconds) segments."""
    return np.concatenate([np.full(round(seconds * 1000), value) for value, seconds in segments])


# The seed's validation (section 4.1.4): the valve stepped by 2 % in both directions.
TWO_PERCENT_SEQUENCE = _hold((0.0, 0.2), (0.02, 1.0), (0.0, 0.5), (-0.02, 1.0), (0.0, 0.5))


def test_ten_percent_valve_step_without_load_matches_radau(no_load_bench):
    """Seed figure 5.6: a 10 % valve step with F_ext = 0, 0.3 s."""
    u = np.full(300, 0.1)
    reference = radau_reference(no_load_bench, u)
    plant = plant_run(no_load_bench, u)
    assert reference.f_l[-1] == pytest.approx(7.49e3, abs=5.0)  # 7492.2 N at 0.3 s (was 1 %, 75 N)
    error = relative_error(plant, reference)
    assert error < ACCURACY
    at_most("plant_accuracy.valve_step_10pct_no_load.f_l_error_of_range", error)


@pytest.mark.parametrize("load", ["spring-damper", "constant force"])
def test_two_percent_step_sequence_matches_radau(bench, no_load_bench, load):
    """+2 % for 1 s, 0, -2 % for 1 s, 0; the load keeps the mass clear of both end stops."""
    if load == "spring-damper":
        plant_bench, f_ext = bench, 0.0
    else:  # the seed's set-up: a constant force from the main cylinder, no specimen spring
        plant_bench, f_ext = no_load_bench, -10e3
    reference = radau_reference(plant_bench, TWO_PERCENT_SEQUENCE, f_ext=f_ext)
    plant = plant_run(plant_bench, TWO_PERCENT_SEQUENCE, f_ext=f_ext)
    assert np.max(np.abs(reference.state[:, 2])) < 0.1 * plant_bench.half_stroke
    assert np.ptp(reference.f_l) > 5e3  # the sequence does move the load force
    error = relative_error(plant, reference)
    assert error < ACCURACY
    at_most(f"plant_accuracy.two_percent_sequence.{load.replace(' ', '_')}.f_l_error_of_range", error)


def test_reference_refuses_a_run_onto_an_end_stop(no_load_bench):
    """The inelastic stop is an impulse the smooth ODE cannot follow: no silent comparison."""
    with pytest.raises(ReferenceDomainError, match="end stop"):
        radau_reference(no_load_bench, np.full(700, 1.0))


def _bits(state):
    return struct.pack("6d", *state)


def test_same_inputs_give_identical_bits(bench):
    def run():
        plant = PlantSimulator(bench)
        trace = []
        for k in range(1500):
            u = 0.4 * math.sin(2.0 * math.pi * 3.0 * k * 1e-3) + (0.5 if k % 400 < 30 else 0.0)
            sample = plant.step(u, p_s=bench.p_s * (1.0 - 0.1 * (k > 700)), f_ext=2e3 * math.cos(k * 1e-2))
            trace.append(_bits(plant.state) + struct.pack("3d", sample.q_a, sample.q_b, sample.f_cell))
        return trace

    assert run() == run()


def _sine(n, amplitude=0.3, hz=1.0):
    return [amplitude * math.sin(2.0 * math.pi * hz * k * 1e-3) for k in range(n)]


@pytest.mark.parametrize("n_copies", [1, 8])
def test_batch_of_copies_equals_the_single_bench(bench, n_copies):
    single = PlantSimulator(bench)
    batch = BatchPlant([bench] * n_copies)
    scale = (1.0, bench.slew_rate, bench.half_stroke, 1.0, bench.p_s, bench.p_s)
    for u in _sine(600) + [0.8] * 200 + [-0.8] * 200:
        single.step(u)
        batch.step(u)
        for column, value, size in zip(batch.state, single.state, scale):
            assert column.shape == (n_copies,)
            # numpy's and math's functions may differ in the last bit: measured <= 8.7e-19 of the size
            assert np.all(np.abs(column - value) <= 2e-18 * max(abs(value), size))
    assert batch.load_force() == pytest.approx(np.full(n_copies, single.sample().f_l), rel=1e-15, abs=0.0)


def test_each_member_of_a_parameter_grid_batch_follows_its_own_run(bench):
    """Members of a batch share one sub-step count (the largest); the result stays as accurate."""
    benches = [bench.replace(beta=beta, b_v=b_v) for beta in (4000e5, 12000e5) for b_v in (50e3, 200e3)]
    u = _sine(1000)
    batch = BatchPlant(benches)
    forces = []
    for x in u:
        batch.step(x)
        forces.append(batch.load_force())
    forces = np.array(forces)
    for i, member in enumerate(benches):
        alone = plant_run(member, u)
        span = np.ptp(alone.f_l)
        assert np.max(np.abs(forces[:, i] - alone.f_l[1:])) <= 1e-12 * span  # measured: 0 (the same bits)
