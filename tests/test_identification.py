"""Commissioning (hil/identification.py, ``python -m hil identify``).

Goal (issue 12, part 1): on plants whose true parameters differ from the datasheet (k_v 0.7x and
1.3x, sigma 0.85, b_v 2x, k_s 3x), every estimate within 5 % (omega_v within 15 %). The oracle is
the simulated plant's own parameters (the bench file times the factors), never the fit's.
The plant here has the model's structure exactly, so the fits are far inside the goal (measured:
0.45 % worst, F_c); a real rig adds model error, which the standard errors do not show.
"""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchio.bench_file import load_bench, with_factors
from hil.closed_loop import controller_config_for
from benchio.io_profile import load_profile
from hil.identification import CommissioningRecord, IdentificationError, fit_load, identify, readings_derived_by
from hil.identify_command import feed_forward_before_and_after
from hil.in_process import run_scenario
from hil.run_arguments import with_program
from hil.scenarios import get_scenario

ROOT = Path(__file__).resolve().parent.parent
PROGRAM = ROOT / "programs" / "identify.toml"


from hil.identification import true_parameters as _true


def _identified(factors: dict[str, float], profile=None, derived=None):
    scenario, problem = with_program(get_scenario("comp1-sine"), str(PROGRAM))
    assert problem is None
    scenario = dataclasses.replace(scenario, plant_factors=tuple(factors.items()))
    run = run_scenario(scenario, profile=profile)
    assert run.first_out.name == "NONE"
    start = int(np.flatnonzero(run.states == 4)[0])
    config = controller_config_for(scenario)
    derived = readings_derived_by(profile) if derived is None else derived
    return identify(CommissioningRecord.of_run(run, start=start, derived=derived), config), config


def test_a_valve_off_its_datasheet_and_a_stiffer_specimen_are_found_and_ff_then_tracks():
    factors = {"q_n": 0.7, "sigma": 0.85, "b_v": 2.0, "k_s": 3.0}
    ident, config = _identified(factors)
    for name, value in _true(with_factors(load_bench(), factors)).items():
        assert ident[name].value == pytest.approx(value, rel=0.01), name  # goal 5 % (omega_v 15 %)
        assert 0.0 < ident[name].stderr < 0.01 * abs(value), name  # the confidence is reported
    fragment = ident.controller_fragment(config)
    assert "nominal_flow_l_min = 70.0" in fragment and "flow_path_ratio = 0.850" in fragment
    # ff on this plant: 741 N with the datasheet, 12 N told the estimates (goal after identify: <= 40 N)
    before, after = feed_forward_before_and_after(ident, factors, None)
    assert before > 500.0 and after <= 25.0, (before, after)


def test_a_rig_without_spool_monitor_or_velocity_transducer_is_identified_from_what_it_measures():
    """The foreign rig (profiles/foreign_rig.toml) has neither: the firmware derives v_p from x_p
    and x_v from its valve model. The fits then differentiate x_p offline and fit the valve's lag
    with the chambers, from the pressures (a plant whose valve is 25 % faster and less damped than
    its datasheet, k_v 1.3x, beta 0.8x; measured: 1.3 % worst, zeta_v). Taken for measurements,
    the firmware's own estimates put zeta_v 35 % off, the mass 14 %, beta 10 %, F_c 8 %."""
    profile = load_profile(ROOT / "profiles" / "foreign_rig.toml")
    assert readings_derived_by(profile) == ("v_p", "x_v")
    factors = {"q_n": 1.3, "omega_v": 1.25, "zeta_v": 0.8, "beta": 0.8}
    true = _true(with_factors(load_bench(), factors))
    ident, _ = _identified(factors, profile)
    for name, value in true.items():
        assert ident[name].value == pytest.approx(value, rel=0.03), name  # goal 5 % (omega_v 15 %)
    naive, _ = _identified(factors, profile, derived=())
    off = {name: abs(naive[name].value / true[name] - 1.0) for name in ("zeta_v", "mass", "beta")}
    assert off["zeta_v"] > 0.2 and off["mass"] > 0.07 and off["beta"] > 0.05, off


def test_a_test_without_excitation_is_refused_not_fitted():
    n = 500
    still = CommissioningRecord(dt=1e-3, u_v=np.zeros(n), x_v=np.zeros(n), x_p=np.zeros(n), v_p=np.zeros(n),
                       p_a=np.full(n, 100e5), p_b=np.full(n, 130e5), p_s=np.full(n, 250e5), p_t=np.full(n, 1e5),
                       f_cell=np.zeros(n))
    config = controller_config_for(get_scenario("comp1-sine"))
    with pytest.raises(IdentificationError, match="zero throughout|usable samples|hardly moved"):
        identify(still, config)
    moving = dataclasses.replace(still, x_p=np.linspace(-0.01, 0.01, n), v_p=np.full(n, 0.02))
    moving = dataclasses.replace(moving, f_cell=300.0 - 4e5 * moving.x_p - 1e3 * moving.v_p
                                 + 0.0 * np.sin(np.arange(n)))
    with pytest.raises(IdentificationError):  # v_p constant: k_s and b_p are told apart, the offset is not
        fit_load(moving)


def test_identify_aborts_when_a_detector_trips(tmp_path):
    """30x the datasheet's friction: the load cell disagrees with the motion model and the
    supervisor trips (cell_plausibility) within the first steps; nothing is fitted or written."""
    done = subprocess.run([sys.executable, "-m", "hil", "identify", "--plant-factor", "f_c=30", "--plant-factor",
                           "f_s=30", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    assert "identification aborted: the supervisor latched cell_plausibility" in done.stderr
    assert not (tmp_path / "controller-fragment.toml").exists()


@pytest.mark.slow
def test_hil_identify_on_the_bus_fits_the_bench_pcs_recording(tmp_path):
    """On the local bus in lockstep, the fit reads the recorder's HDF5 file (daq): a plant with a
    valve at 1.3x its datasheet flow, every estimate within 1 % of it."""
    channel = f"local:identify-{tmp_path.name}"
    done = subprocess.run([sys.executable, "-m", "hil", "identify", "--bus", channel, "--plant-factor", "q_n=1.3",
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "identify.h5").stat().st_size > 100_000
    assert (tmp_path / "identify.png").stat().st_size > 10_000 and "<table" in (tmp_path / "report.html").read_text()
    fragment = (tmp_path / "controller-fragment.toml").read_text()
    q_n = float(re.search(r"nominal_flow_l_min = ([0-9.]+)", fragment).group(1))
    assert q_n == pytest.approx(130.0, rel=0.01)  # 1.3 x the datasheet's 100 l/min
    found = json.loads((tmp_path / "identification.json").read_text())
    for name, value in _true(with_factors(load_bench(), {"q_n": 1.3})).items():
        assert found[name]["value"] == pytest.approx(value, rel=0.01), name
