"""The bench in software: the seed's nonlinear servo-actuator model (chapter 4), stepped."""

from benchio.bench_file import BenchFileError, BenchParameters, load_bench
from plant_sim.simulator import BatchPlant, PlantSample, PlantSimulator, rest_state

__all__ = [
    "BatchPlant", "BenchFileError", "BenchParameters", "PlantSample", "PlantSimulator",
    "load_bench", "rest_state",
]
