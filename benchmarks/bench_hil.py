"""HIL on the fallback bus: a 10 s real-time run at the nominal 1 kHz, and a lockstep run's pace.

Goal (issue 4): p99 sensor-to-command latency <= 50 % of the period and no missed deadline in
10 s of real time. Figures are measured, printed, never asserted: the machine is shared.
"""

from __future__ import annotations

from hil.bus_run import run_on_bus
from hil.scenarios import get_scenario

REALTIME_S = 10.0
LOCKSTEP_S = 4.0


def _row(label: str, m: dict) -> str:
    return (f"{label:<22} {m['loop_rate_hz']:>9.1f} Hz {m['latency_ms_median']:>8.3f} {m['latency_ms_p99']:>8.3f}"
            f" {m['deadline_misses']:>7d} {m['bus_load_percent']:>7.1f} % {m['mean_abs_error_n']:>8.0f} N")


def main() -> None:
    scenario = get_scenario("ff-sine")
    period_ms = 1e3 / 1000.0
    print(f"{'run':<22} {'loop rate':>12} {'lat med':>8} {'lat p99':>8} {'misses':>7} {'bus load':>9}"
          f" {'mean err':>10}   (latency in ms: sensor frame -> its command)")
    realtime = run_on_bus(scenario, bus="auto", mode="realtime", duration_s=REALTIME_S, announce=lambda _: None)
    m = realtime.metrics
    print(_row(f"realtime {REALTIME_S:g} s", m))
    lockstep = run_on_bus(scenario, bus="auto", mode="lockstep", duration_s=LOCKSTEP_S, announce=lambda _: None)
    print(_row(f"lockstep {LOCKSTEP_S:g} s", lockstep.metrics))
    print(f"bus: {m['bus']}")
    print(f"realtime: p99 latency {m['latency_ms_p99']:.3f} ms = {100 * m['latency_ms_p99'] / period_ms:.0f} % "
          f"of the {period_ms:g} ms period (goal <= 50 %); {m['deadline_misses']} missed deadlines in "
          f"{m['samples']} periods (goal 0); plant overruns {realtime.plant_stats['overruns']}")
    print(f"lockstep pace: {lockstep.metrics['loop_rate_hz']:.0f} samples/s of wall time = "
          f"{lockstep.metrics['loop_rate_hz'] / 1000.0:.2f}x real time")
