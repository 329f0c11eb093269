"""HIL on the local bus: a 60 s real-time run at the nominal 1 kHz, and a lockstep run's pace.

The real-time run is made twice, side by side: with the nodes' idle pollers (``--idle-poller
auto``, the default: benchio/cpu_awake.py) and without (``off``). The goals are judged on the
default.

Goals (issue 9): in real time, with plant, firmware, bench PC and recorder running: no fault,
deadline misses <= 0.1 % of the periods, mean |error| within 1.5x of the lockstep (in-process)
figure; the firmware's processing time per sample p99 <= 100 µs (benchmarks/bench_firmware.py
has the in-process side). Figures are measured and printed, never asserted: the machine is
shared (its load average is printed before and after each run).
"""

from __future__ import annotations

import os

from hil.bus_run import run_on_bus, run_problems
from hil.scenarios import get_scenario

REALTIME_S = float(os.environ.get("BENCH_HIL_REALTIME_S", "60"))
LOCKSTEP_S = 4.0
MISS_GOAL = 0.001  # of the periods
ERROR_GOAL = 1.5  # x the lockstep figure
FIRMWARE_P99_GOAL_US = 100.0


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.2f}/{five:.2f}"


def main() -> None:
    scenario = get_scenario("ff-sine")
    runs = []
    for mode, duration, poller in (("realtime", REALTIME_S, "off"), ("realtime", REALTIME_S, "auto"),
                                   ("lockstep", LOCKSTEP_S, "auto")):
        before = _load()
        result = run_on_bus(scenario, bus=f"local:bench-hil-{os.getpid()}-{mode}-{poller}", mode=mode,
                            duration_s=duration, announce=lambda _: None, idle_poller=poller)
        label = mode if mode == "lockstep" else f"rt, poller {poller}"
        runs.append((label, duration, result, before, _load()))
    print(f"{'run':<22} {'rate':>8} {'latency ms: median':>19} {'p99':>7} {'p99.9':>7} {'max':>7} "
          f"{'misses':>7} {'fw µs: median':>14} {'p99':>6} {'p99.9':>6} {'max':>7} {'late':>5} {'mean err':>9}"
          f"  load (1/5 min) before, after")
    for mode, duration, result, before, after in runs:
        m, t = result.metrics, result.metrics["firmware_timing_us"]
        err = f"{m['mean_abs_error_n']:.0f} N" if "mean_abs_error_n" in m else "-"
        print(f"{mode + f' {duration:g} s':<22} {m['loop_rate_hz']:6.0f}Hz {m['latency_ms_median']:19.3f} "
              f"{m['latency_ms_p99']:7.3f} {m['latency_ms_p999']:7.3f} {m['latency_ms_max']:7.3f} "
              f"{m['deadline_misses']:7d} {t['median_us']:14.1f} {t['p99_us']:6.0f} {t['p999_us']:6.0f} "
              f"{t['max_us']:7.0f} {t['late']:5d} {err:>9}  {before}, {after}")
    (_, _, without, _, _), (_, _, realtime, _, _), (_, _, lockstep, _, _) = runs
    print(f"without idle pollers: {'no fault' if not run_problems(without.metrics) else 'FAILED: ' + '; '.join(run_problems(without.metrics))}")
    m, lm = realtime.metrics, lockstep.metrics
    t = m["firmware_timing_us"]
    problems = run_problems(m)
    print(f"bus: {m['bus']}; real-time set-up: plant {realtime.plant_stats.get('realtime', '?')}; "
          f"plant overruns {realtime.plant_stats['overruns']}, valve-driver watchdog closures {m['driver_timeouts']}")
    print(f"real time {REALTIME_S:g} s, idle poller auto (judged): {'no fault' if not problems else 'FAILED: ' + '; '.join(problems)}")
    share = m["deadline_misses"] / max(1, m["samples"])
    print(f"  deadline misses {m['deadline_misses']} of {m['samples']} periods = {100 * share:.3f} % "
          f"(goal <= {100 * MISS_GOAL:g} %: {'met' if share <= MISS_GOAL else 'missed'})")
    if "mean_abs_error_n" in m and "mean_abs_error_n" in lm:
        ratio = m["mean_abs_error_n"] / lm["mean_abs_error_n"]
        verdict = ("not judged: the run failed" if problems else "met" if ratio <= ERROR_GOAL else "missed")
        print(f"  mean |error| {m['mean_abs_error_n']:.0f} N = {ratio:.2f}x the lockstep {lm['mean_abs_error_n']:.0f} N "
              f"(goal <= {ERROR_GOAL:g}x: {verdict})")
    else:
        print(f"  mean |error|: not scored ({m.get('omitted', {})})")
    print(f"  firmware processing p99 {t['p99_us']:.0f} µs (goal <= {FIRMWARE_P99_GOAL_US:g} µs: "
          f"{'met' if t['p99_us'] <= FIRMWARE_P99_GOAL_US else 'missed'}), {t['late']} answers later than "
          f"{t['deadline_us']:g} µs")
    print(f"lockstep pace: {lm['loop_rate_hz']:.0f} samples/s of wall time = {lm['loop_rate_hz'] / 1000.0:.2f}x real time")


if __name__ == "__main__":
    main()
