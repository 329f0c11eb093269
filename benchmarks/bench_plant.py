"""Plant speed (issue 2, section 4): ours against real time, against scipy LSODA, and in batches.

(a) 10 s of plant time at 1 kHz, driven by a 1 Hz sine valve signal (amplitude 0.3) on the
    default bench (spring-damper load): wall time and multiple of real time (goal >= 20x).
(b) scipy ``solve_ivp`` LSODA on the same 10 s, restarted every period (the zero-order hold),
    at the loosest tolerances that keep F_L within 0.5 % of its range from the reference, and at
    tolerances that match our own accuracy; the speed ratios come from this same run.
(c) BatchPlant plant-seconds per wall-second for N = 1, 16, 256 members on the seed's section
    5.1.3 grid (beta 4000-12000 bar x b_v 50-200 kN s/m).

The 10 s reference is DOP853 at rtol 1e-10 (a 10 s Radau run at rtol 1e-9 takes over a minute
here); its agreement with Radau at rtol 1e-9 is measured on the first half second and printed. Run
with ``python -m benchmarks plant`` (or ``make bench``); the whole run takes about a minute.
"""

from __future__ import annotations

import math
import time

import numpy as np

from benchio.bench_file import BAR, load_bench
from plant_sim.ode_reference import (
    RADAU_ATOL,
    lsoda_run,
    plant_run,
    radau_reference,
    relative_error,
    solve_reference,
)
from plant_sim.simulator import BatchPlant, PlantSimulator

DT = 1e-3
SINE_SECONDS = 10.0
SINE_AMPLITUDE = 0.3
SINE_HZ = 1.0
ACCURACY = 0.005  # F_L within 0.5 % of its range
LOOSE_TOLERANCES = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 1e-4)  # searched loose -> tight
TIGHT_TOLERANCES = (1e-7, 1e-8, 1e-9)
REPEATS = 5
RADAU_CHECK_SECONDS = 0.5  # the reference is checked against Radau over this first stretch


def _sine(seconds: float) -> np.ndarray:
    k = np.arange(round(seconds / DT))
    return SINE_AMPLITUDE * np.sin(2.0 * math.pi * SINE_HZ * k * DT)


def _lsoda_atol(bench, rtol: float) -> tuple[float, ...]:
    """LSODA's absolute tolerances: rtol times each state's full scale (x_v, v_v, x_p, v_p, p_a, p_b)."""
    return tuple(rtol * size for size in (1.0, bench.slew_rate, bench.half_stroke, 1.0, bench.p_s, bench.p_s))


def _best_wall(run, repeats: int = REPEATS) -> tuple[float, float, object]:
    """Best-of-N wall and process time of ``run()`` [s], and its result."""
    best_wall = best_cpu = math.inf
    result = None
    for _ in range(repeats):
        wall0, cpu0 = time.perf_counter(), time.process_time()
        result = run()
        best_wall = min(best_wall, time.perf_counter() - wall0)
        best_cpu = min(best_cpu, time.process_time() - cpu0)
    return best_wall, best_cpu, result


def _ours(bench, u) -> None:
    plant = PlantSimulator(bench, dt=DT)
    step = plant.step
    for value in u.tolist():
        step(value)


def _grid(bench, n: int) -> list:
    side = round(math.sqrt(n))
    betas = np.linspace(4000 * BAR, 12000 * BAR, side)
    dampings = np.linspace(50e3, 200e3, side)
    return [bench.replace(beta=float(beta), b_v=float(b_v)) for beta in betas for b_v in dampings]


def _lsoda_search(bench, u, reference, tolerances, target):
    """First tolerance (in the given order) whose run is within ``target``: (rtol, wall, error)."""
    for rtol in tolerances:
        wall0 = time.perf_counter()
        trace = lsoda_run(bench, u, rtol=rtol, atol=_lsoda_atol(bench, rtol), dt=DT)
        wall = time.perf_counter() - wall0
        error = relative_error(trace, reference)
        print(f"    LSODA rtol {rtol:7.0e}: {wall:6.2f} s wall, F_L error {error * 100:.2e} % of range"
              f", {trace.evaluations} f-evaluations")
        if error <= target:
            return rtol, wall, error
    return None


def main() -> None:
    bench = load_bench()
    no_load = bench.replace(k_s=0.0, b_p=0.0)
    u = _sine(SINE_SECONDS)
    print(f"plant: default bench, {SINE_SECONDS:g} s at {1 / DT:g} Hz, valve {SINE_AMPLITUDE:g} sin(2 pi"
          f" {SINE_HZ:g} Hz t), spring-damper load")

    # (a) ours
    wall, cpu, _ = _best_wall(lambda: _ours(bench, u))
    print(f"(a) PlantSimulator (RK4, state-chosen sub-steps), best of {REPEATS}:")
    print(f"    {wall:6.3f} s wall ({cpu:6.3f} s CPU) = {SINE_SECONDS / wall:5.1f}x real time"
          f" ({SINE_SECONDS / cpu:5.1f}x on CPU time), {wall / u.size * 1e6:5.1f} us per period;"
          f" goal >= 20x")

    # The reference and our accuracy on the same run.
    wall0 = time.perf_counter()
    reference = solve_reference(bench, u, method="DOP853", rtol=1e-10, atol=RADAU_ATOL, dt=DT)
    ref_wall = time.perf_counter() - wall0
    head = round(RADAU_CHECK_SECONDS / DT)
    wall0 = time.perf_counter()
    radau_head = radau_reference(bench, u[:head], dt=DT)
    radau_wall = time.perf_counter() - wall0
    ref_head_error = float(np.max(np.abs(reference.f_l[:head + 1] - radau_head.f_l)))
    ref_head_error /= float(np.ptp(radau_head.f_l))
    ours = plant_run(bench, u, dt=DT)
    our_error = relative_error(ours, reference)
    print(f"    reference: DOP853 rtol 1e-10 on 10 s ({ref_wall:.1f} s wall); against Radau rtol 1e-9"
          f" on the first {RADAU_CHECK_SECONDS:g} s ({radau_wall:.1f} s wall):"
          f" {ref_head_error * 100:.1e} % of range")
    print(f"    our F_L error on the 10 s sine: {our_error * 100:.2e} % of range"
          f" (range {np.ptp(reference.f_l) / 1e3:.1f} kN); criterion 0.5 %")

    # (b) LSODA at the loosest tolerances meeting 0.5 %, and at tolerances matching our accuracy.
    print("(b) scipy solve_ivp LSODA, restarted each period (zero-order hold), atol = rtol x full scale:")
    loose = _lsoda_search(bench, u, reference, LOOSE_TOLERANCES, ACCURACY)
    if loose is None:
        print("    no tolerance tried met 0.5 %")
    else:
        rtol, lsoda_wall, error = loose
        print(f"    -> loosest tried meeting 0.5 %: rtol {rtol:g}, atol {_lsoda_atol(bench, rtol)}")
        print(f"       LSODA {lsoda_wall:.2f} s vs ours {wall:.3f} s: ours is {lsoda_wall / wall:.1f}x faster"
              f" (at error {error * 100:.1e} % vs ours {our_error * 100:.1e} %)")
    matched = _lsoda_search(bench, u, reference, TIGHT_TOLERANCES, max(our_error, 1e-12))
    if matched is None:
        print("    no tolerance tried matched our accuracy")
    else:
        rtol, lsoda_wall, error = matched
        print(f"    -> matching our accuracy: rtol {rtol:g}; LSODA {lsoda_wall:.2f} s,"
              f" ours is {lsoda_wall / wall:.1f}x faster")

    # Accuracy on the two test cases (also asserted in tests/test_plant_accuracy.py).
    step_u = np.full(300, 0.1)
    step_error = relative_error(plant_run(no_load, step_u), radau_reference(no_load, step_u))
    segments = ((0.0, 200), (0.02, 1000), (0.0, 500), (-0.02, 1000), (0.0, 500))  # (valve, periods)
    seq = np.concatenate([np.full(n, v) for v, n in segments])
    seq_error = relative_error(plant_run(bench, seq), radau_reference(bench, seq))
    print(f"    accuracy vs Radau rtol 1e-9: 10 % step no load {step_error * 100:.1e} %,"
          f" +-2 % sequence (spring-damper) {seq_error * 100:.1e} % of the F_L range")

    # (c) batches on the section 5.1.3 grid.
    print("(c) BatchPlant on the beta 4000-12000 bar x b_v 50-200 kN s/m grid, same sine:")
    for n, seconds in ((1, 1.0), (16, 1.0), (256, 1.0)):
        benches = [bench] if n == 1 else _grid(bench, n)
        u_batch = _sine(seconds).tolist()

        def run_batch(benches=benches, u_batch=u_batch):
            batch = BatchPlant(benches, dt=DT)
            for value in u_batch:
                batch.step(value)

        batch_wall, _, _ = _best_wall(run_batch, repeats=2)
        throughput = n * seconds / batch_wall
        print(f"    N = {n:3d}: {batch_wall:6.3f} s wall for {seconds:g} s each -> {throughput:8.1f}"
              f" plant-s per wall-s ({throughput / (SINE_SECONDS / wall):6.2f}x the single-bench path)")


if __name__ == "__main__":
    main()
