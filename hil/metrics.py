"""The figures of a closed-loop run, as the seed reports them (sections 5.1.5 and 6.3).

The tracking error is f_ref - F_L, with F_L = p_A A_A - p_B A_B of the plant (eq 4.25), over the
scenario's scored window: whole periods after the first for a periodic reference, else the whole
run. ``saturated_fraction`` counts the scored samples whose command is saturated (|u_unsat| > 1,
or the controller's saturated flag: the compensator's flow limit). ``peak_pressure_bar`` is the
highest chamber pressure of the whole run (start-up included: it is the safety figure).
"""

from __future__ import annotations

import numpy as np

from hil.closed_loop import Trace
from hil.scenarios import Scenario
from plant_sim.bench_file import BAR

METRIC_KEYS = ("scenario", "controller", "rate_hz", "supply_bar", "mean_abs_error_n", "max_abs_error_n",
               "peak_pressure_bar", "saturated_fraction")


def scored_mask(trace: Trace, scenario: Scenario) -> np.ndarray:
    """The samples whose time lies in the scenario's scored window [start, end) (by time, so a
    trace with a missing sample, as a bus run can have, is scored over the same window)."""
    start, end = scenario.scored_window_s()
    half = 0.5 * trace.dt
    return (trace.t >= start - half) & (trace.t < end - half)


def compute_metrics(trace: Trace, scenario: Scenario) -> dict:
    """scenario, controller, rate_hz, supply_bar, mean/max |error| [N], peak pressure [bar],
    saturated fraction; plus fixed_point, the scored window [s] and the fault count."""
    window = scored_mask(trace, scenario)
    error = np.abs(trace.f_ref[window] - trace.f_l[window])
    saturated = (np.abs(trace.u_unsat[window]) > 1.0) | trace.saturated[window]
    has_samples = error.size > 0
    pressures = np.concatenate([trace.p_a, trace.p_b])
    return {
        "scenario": trace.scenario,
        "controller": trace.law,
        "rate_hz": round(trace.rate_hz, 6),
        "supply_bar": round(trace.supply_pa / BAR, 6),
        "mean_abs_error_n": float(error.mean()) if has_samples else float("nan"),
        "max_abs_error_n": float(error.max()) if has_samples else float("nan"),
        "peak_pressure_bar": float(pressures.max() / BAR) if pressures.size else float("nan"),
        "saturated_fraction": float(saturated.mean()) if has_samples else float("nan"),
        "fixed_point": trace.fixed_point,
        "delay_samples": trace.delay_samples,
        "scored_from_s": float(trace.t[window][0]) if has_samples else float("nan"),
        "scored_to_s": float(trace.t[window][-1] + trace.dt) if has_samples else float("nan"),
        "faults": int(np.count_nonzero(trace.fault[window])),
    }
