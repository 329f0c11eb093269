"""µs per control step for every law, median and p99 (goal: float <= 20 µs, 2 % of 1 ms).

The inputs are a recorded closed-loop run (30 kN 1 Hz sine on the spring load, law "ff"), so the
branches, saturation and feed-forward paths are exercised as on the bench. Each step is timed
alone with ``perf_counter_ns`` (its own overhead, ~0.1 µs, is included).

Other implementations add themselves to ``CONTROLLERS``: (name, factory(config) -> controller
with the reset/step API), e.g. the fixed-point law.
"""

from __future__ import annotations

import math
import statistics
import time

from firmware_py import ForceController, SensorSample, load_controller_config
from firmware_py.fixed_point import FixedPointForceController
from benchio.bench_file import DEFAULT_BENCH, load_bench
from plant_sim.simulator import PlantSimulator

CONTROLLERS = [
    ("float", ForceController),
    ("fixed point", FixedPointForceController),
]
LAWS = ("pi", "comp1", "comp2", "ff")
STEPS = 3000  # 3 s at 1 kHz
REPEATS = 3


def recorded_inputs(config, steps: int = STEPS) -> list[tuple[SensorSample, float, float]]:
    """(sample, f_ref, f_ref_rate) of a closed-loop run with the float "ff" law."""
    plant = PlantSimulator(load_bench(DEFAULT_BENCH), dt=config.dt)
    controller = ForceController(config.with_law("ff"))
    measured, inputs = plant.sample(), []
    for k in range(steps):
        phase = 2.0 * math.pi * k * config.dt
        f_ref, rate = 30e3 * math.sin(phase), 30e3 * 2.0 * math.pi * math.cos(phase)
        s = SensorSample(p_a=measured.p_a, p_b=measured.p_b, p_s=measured.p_s, p_t=measured.p_t,
                         x_p=measured.x_p, v_p=measured.v_p, x_v=measured.x_v, f_cell=measured.f_cell)
        inputs.append((s, f_ref, rate))
        measured = plant.step(controller.step(s, f_ref, rate).u_v)
    return inputs


def step_times_us(controller, inputs) -> list[float]:
    clock = time.perf_counter_ns
    times = []
    for _ in range(REPEATS):
        controller.reset()
        step = controller.step
        for s, f_ref, rate in inputs:
            t0 = clock()
            step(s, f_ref, rate)
            times.append((clock() - t0) * 1e-3)
    return times


def main() -> None:
    config = load_controller_config()
    inputs = recorded_inputs(config)
    print(f"control step, {STEPS} recorded samples x {REPEATS}, T_s = {config.dt * 1e6:.0f} µs")
    print(f"{'implementation':16s} {'law':6s} {'median µs':>10s} {'p99 µs':>8s} {'% of T_s':>9s}")
    for name, factory in CONTROLLERS:
        for law in LAWS:
            times = sorted(step_times_us(factory(config.with_law(law)), inputs))
            median = statistics.median(times)
            p99 = times[int(0.99 * (len(times) - 1))]
            print(f"{name:16s} {law:6s} {median:10.2f} {p99:8.2f} {100 * median * 1e-6 / config.dt:8.2f}%")


if __name__ == "__main__":
    main()
