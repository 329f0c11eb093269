"""The hydraulic power unit against the closed form of its first-order lag; the plant fed by it."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad

from plant_sim.hydraulic_power import HydraulicPowerUnit
from plant_sim.simulator import PlantSimulator

DT = 1e-3


def _steps(unit, n, dt=DT):
    return [unit.step(dt) for _ in range(n)]


def test_bench_file_gives_the_levels_and_time_constants(bench):
    assert (bench.p_low, bench.tau_power, bench.tau_loss) == (30e5, 0.3, 0.03)
    targets = {level: HydraulicPowerUnit(bench, level=level).p_s for level in ("off", "low", "high")}
    assert targets == {"off": bench.p_t, "low": bench.p_low, "high": bench.p_s}


@pytest.mark.parametrize("level", ["off", "low", "high"])
def test_a_unit_at_its_target_stays_there_to_the_bit(bench, level):
    unit = HydraulicPowerUnit(bench, level=level)
    start = unit.p_s
    assert set(_steps(unit, 500)) == {start} and unit.p_s == start


def test_a_step_reaches_63_percent_in_one_time_constant(bench):
    unit = HydraulicPowerUnit(bench, level="low")
    unit.request("high")
    _steps(unit, round(bench.tau_power / DT))
    expected = bench.p_low + (1.0 - math.exp(-1.0)) * (bench.p_s - bench.p_low)
    assert unit.p_s == pytest.approx(expected, rel=1e-12)


@given(start=st.sampled_from(["off", "low", "high"]), goal=st.sampled_from(["off", "low", "high"]),
       n=st.integers(1, 3000), dt=st.floats(1e-4, 1e-2))
def test_the_lag_follows_its_closed_form(bench, start, goal, n, dt):
    unit = HydraulicPowerUnit(bench, level=start)
    p0 = unit.p_s
    unit.request(goal)
    _steps(unit, n, dt)
    target = HydraulicPowerUnit(bench, level=goal).p_s
    expected = target + (p0 - target) * math.exp(-n * dt / bench.tau_power)
    assert unit.p_s == pytest.approx(expected, rel=1e-9, abs=1e-6)
    assert unit.level == goal


@pytest.mark.parametrize("goal, pressure", [("off", "p_t"), ("low", "p_low")])
def test_off_settles_at_tank_and_low_at_the_low_pressure(bench, goal, pressure):
    unit = HydraulicPowerUnit(bench)
    unit.request(goal)
    _steps(unit, round(40 * bench.tau_power / DT))
    assert unit.p_s == pytest.approx(getattr(bench, pressure), abs=1.0)  # e^-40 of 250 bar: 1e-10 Pa


def test_step_returns_the_period_mean_of_the_lag(bench):
    unit = HydraulicPowerUnit(bench, level="off")
    unit.request("high")
    _steps(unit, 100)
    p0, tau = unit.p_s, bench.tau_power
    mean = unit.step(DT)
    exact, _ = quad(lambda t: bench.p_s + (p0 - bench.p_s) * math.exp(-t / tau), 0.0, DT)
    assert mean == pytest.approx(exact / DT, rel=1e-12)
    assert p0 < mean < unit.p_s  # a rising ramp: between the period's ends


def test_supply_loss_decays_with_its_own_time_constant_and_recovery_returns(bench):
    unit = HydraulicPowerUnit(bench)
    unit.fail()
    unit.request("low")  # a request while failed is kept, not obeyed
    n_loss = round(bench.tau_loss / DT)
    _steps(unit, n_loss)
    lost = bench.p_t + (bench.p_s - bench.p_t) * math.exp(-1.0)
    assert unit.failed and unit.level == "low"
    assert unit.p_s == pytest.approx(lost, rel=1e-12)
    unit.recover()
    _steps(unit, round(bench.tau_power / DT))
    recovered = bench.p_low + (lost - bench.p_low) * math.exp(-1.0)  # normal lag toward "low"
    assert not unit.failed and unit.p_s == pytest.approx(recovered, rel=1e-12)


def test_unknown_level_is_refused(bench):
    with pytest.raises(ValueError, match="medium"):
        HydraulicPowerUnit(bench).request("medium")
    with pytest.raises(ValueError, match="medium"):
        HydraulicPowerUnit(bench, level="medium")


# --- the plant fed by the unit --------------------------------------------------------------

def test_the_plant_reports_and_uses_the_units_pressure(bench):
    plant = PlantSimulator(bench, supply=HydraulicPowerUnit(bench, level="off"))
    assert plant.sample().p_s == bench.p_t
    plant.supply.request("high")
    for _ in range(300):
        sample = plant.step(0.0)
        assert sample.p_s == plant.supply.p_s
    assert sample.p_s == pytest.approx(bench.p_t + (1 - math.exp(-1)) * (bench.p_s - bench.p_t), rel=1e-12)


def test_default_supply_gives_the_same_bits_as_an_explicit_high_unit(bench):
    default, explicit = PlantSimulator(bench), PlantSimulator(bench, supply=HydraulicPowerUnit(bench, level="high"))
    for k in range(400):
        u = 0.3 * math.sin(k * 0.02)
        assert default.step(u) == explicit.step(u)
        assert default.step(u, p_s=bench.p_s) == explicit.step(u)  # the explicit p_S is the same value


def test_an_imposed_supply_overrides_the_unit_for_that_period(bench):
    plant = PlantSimulator(bench)
    plant.supply.request("low")
    sample = plant.step(0.0, p_s=100e5)
    assert sample.p_s == 100e5
    assert plant.supply.p_s == pytest.approx(bench.p_low + (bench.p_s - bench.p_low) * math.exp(-DT / bench.tau_power))


def test_open_valve_without_supply_drains_both_chambers_to_tank(no_load_bench):
    plant = PlantSimulator(no_load_bench)
    plant.supply.fail()
    for _ in range(800):
        sample = plant.step(0.2)
    assert sample.p_s == pytest.approx(no_load_bench.p_t, abs=1.0)
    assert sample.p_a < no_load_bench.p_t + 1e5 and sample.p_b < no_load_bench.p_t + 1e5
