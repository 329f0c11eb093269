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
from benchio.bench_file import BAR

METRIC_KEYS = ("scenario", "controller", "rate_hz", "supply_bar", "mean_abs_error_n", "max_abs_error_n",
               "peak_pressure_bar", "saturated_fraction")  # the figures of a run that scored


def scored_mask(trace: Trace, scenario: Scenario) -> np.ndarray:
    """The samples whose time lies in the scenario's scored window [start, end) (by time, so a
    trace with a missing sample, as a bus run can have, is scored over the same window)."""
    start, end = scenario.scored_window_s()
    half = 0.5 * trace.dt
    return (trace.t >= start - half) & (trace.t < end - half)


def compute_metrics(trace: Trace, scenario: Scenario, *, loop_ended_at_s: float | None = None) -> dict:
    """scenario, controller, rate_hz, supply_bar, mean/max |error| [N], peak pressure [bar],
    saturated fraction; plus fixed_point, the scored window [s] and the fault count.

    A figure that cannot be computed is left out and named in ``omitted`` with the reason (never
    NaN): no sample in the scored window (a run too short to score), or ``loop_ended_at_s`` (the
    time a latched fault opened the loop) inside the window.
    """
    window = scored_mask(trace, scenario)
    metrics: dict = {
        "scenario": trace.scenario,
        "controller": trace.law,
        "rate_hz": round(trace.rate_hz, 6),
        "supply_bar": round(trace.supply_pa / BAR, 6),
        "fixed_point": trace.fixed_point,
        "delay_samples": trace.delay_samples,
        "faults": int(np.count_nonzero(trace.fault[window])),
    }
    if trace.kv_ratio is not None and trace.kv_ratio.size and np.any(trace.kv_ratio != 1.0):
        metrics["kv_ratio_end"] = round(float(trace.kv_ratio[-1]), 6)  # the adapting law's k_v / k_vC
    if scenario.plant_factors:
        metrics["plant_factors"] = dict(scenario.plant_factors)
    omitted: dict[str, str] = {}
    pressures = np.concatenate([trace.p_a, trace.p_b])
    if pressures.size:
        metrics["peak_pressure_bar"] = float(pressures.max() / BAR)
    else:
        omitted["peak_pressure_bar"] = "no sample was recorded"
    start, end = scenario.scored_window_s()
    reason = None
    if not np.any(window):
        reason = (f"the run is too short to score: the scored window is {start:g}-{end:g} s, the run has "
                  f"{trace.t.size} samples ({trace.t.size * trace.dt:g} s)")
    elif loop_ended_at_s is not None and loop_ended_at_s < end:
        reason = f"a latched fault opened the loop at {loop_ended_at_s:.3f} s, inside the scored window"
    if reason is None:
        error = np.abs(trace.f_ref[window] - trace.f_l[window])
        saturated = (np.abs(trace.u_unsat[window]) > 1.0) | trace.saturated[window]
        metrics.update(mean_abs_error_n=float(error.mean()), max_abs_error_n=float(error.max()),
                       saturated_fraction=float(saturated.mean()),
                       scored_from_s=float(trace.t[window][0]), scored_to_s=float(trace.t[window][-1] + trace.dt))
    else:
        for key in ("mean_abs_error_n", "max_abs_error_n", "saturated_fraction"):
            omitted[key] = reason
    if omitted:
        metrics["omitted"] = omitted
    return metrics


def sine_response_per_cycle(f: np.ndarray, dt: float, *, amplitude: float, frequency: float,
                            mean: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per whole cycle of the sine M + A sin(2 pi f t) (t = 0 at ``f[0]``): the measured force's
    fundamental against it, (amplitude ratio - 1 [-], phase lead [deg]), and the mean |F - the sine| [N]."""
    n = round(1.0 / frequency / dt)
    theta = 2.0 * np.pi * frequency * np.arange(len(f)) * dt
    sine = mean + amplitude * np.sin(theta)
    cycles = len(f) // n
    ratio, lead, error = np.empty(cycles), np.empty(cycles), np.empty(cycles)
    for c in range(cycles):
        w = slice(c * n, (c + 1) * n)
        z = 2.0 / n * np.sum((f[w] - mean) * np.exp(-1j * theta[w])) * 1j  # B sin(theta + psi) -> B e^(j psi)
        ratio[c], lead[c], error[c] = abs(z) / amplitude - 1.0, np.degrees(np.angle(z)), np.mean(np.abs(f[w] - sine[w]))
    return ratio, lead, error
