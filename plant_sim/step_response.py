"""Open-loop valve step response (seed fig. 5.6) and its figures: steady load force, settling time."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from benchio.bench_file import BenchParameters
from plant_sim.simulator import PlantSample, PlantSimulator, rest_state

CSV_COLUMNS = ("t", "x_p", "v_p", "p_a", "p_b", "x_v", "f_l")
SETTLING_BAND = 0.02  # settled when within 2 % of the steady value for good
STEADY_WINDOW_S = 0.02  # steady value: mean F_L over the last 20 ms

# The seed's figures for the 10 % step without load (section 5.1.3, fig. 5.6).
SEED_STEADY_LOAD_FORCE_N = 6.7e3
SEED_LINEAR_STEADY_LOAD_FORCE_N = 7.4e3
SEED_SETTLING_TIME_S = 0.060
SEED_OVERSHOOT = 0.20


@dataclass(frozen=True)
class StepResponse:
    samples: list[PlantSample]
    steady_load_force: float  # N
    settling_time: float  # s, inf if never settled
    overshoot: float  # (peak - steady) / steady


def run_step(bench: BenchParameters, *, valve: float, t_end: float, dt: float = 1e-3,
             p_a: float | None = None, p_b: float | None = None) -> StepResponse:
    """Step u_v from 0 to ``valve`` at t = 0 and simulate to ``t_end`` [s]."""
    plant = PlantSimulator(bench, dt=dt, state=rest_state(bench, p_a=p_a, p_b=p_b))
    samples = [plant.sample()]
    for _ in range(round(t_end / dt)):
        samples.append(plant.step(valve))
    return analyse(samples, dt)


def analyse(samples: list[PlantSample], dt: float) -> StepResponse:
    forces = [s.f_l for s in samples]
    window = max(1, round(STEADY_WINDOW_S / dt))
    steady = sum(forces[-window:]) / window
    f0 = forces[0]
    span = abs(steady - f0)
    settled_at = float("inf")
    if span > 0.0:
        outside = [k for k, f in enumerate(forces) if abs(f - steady) > SETTLING_BAND * span]
        last_out = outside[-1] if outside else -1
        if last_out < len(forces) - window:
            settled_at = samples[last_out + 1].t
    peak = max(forces, key=lambda f: (f - f0) * (1 if steady >= f0 else -1))
    overshoot = (peak - steady) / (steady - f0) if span > 0.0 else 0.0
    return StepResponse(samples, steady, settled_at, overshoot)


def write_csv(path: Path | str, samples: list[PlantSample]) -> None:
    """Columns t,x_p,v_p,p_a,p_b,x_v,f_l in SI units, one row per sample."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for s in samples:
            writer.writerow([f"{getattr(s, c):.9g}" for c in CSV_COLUMNS])
