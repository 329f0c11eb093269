"""References the firmware can play: preloaded programs by id, or one shaped by the bench PC.

The bench PC selects a reference with BenchCommand.ReferenceMode (hold, sine, step, ramp,
scenario) and BenchReference's amplitude, frequency and offset (see ``dbc/bench.dbc``). A
preloaded program (mode "scenario", ScenarioId) is the very factory the in-process simulation
uses, so a bus run and ``hil sim`` play the same reference bit for bit.
"""

from __future__ import annotations

from typing import Callable

from firmware_py.reference import Ramp, Reference, SineReference, StepSequence

SEED_SINE_AMPLITUDE_N = 30e3  # seed fig. 5.11
SEED_SINE_FREQUENCY_HZ = 1.0
SEED_STEP_LEVELS_N = (20e3, -20e3, 40e3, -40e3)  # seed fig. 5.10 (each from and back to 0)
SEED_STEP_HOLD_S = 0.5
SEED_STEP_LEAD_S = 0.25
SEED_STEPS_DURATION_S = SEED_STEP_LEAD_S + 2 * SEED_STEP_HOLD_S * len(SEED_STEP_LEVELS_N)


def seed_sine(dt: float) -> Reference:
    """The seed's 30 kN, 1 Hz load-force sine (figs. 5.11, 6.5, 6.8, 7.1)."""
    return SineReference(amplitude=SEED_SINE_AMPLITUDE_N, frequency=SEED_SINE_FREQUENCY_HZ, dt=dt)


def seed_steps(dt: float) -> Reference:
    """The seed's +-20 kN and +-40 kN steps, each from and back to 0 (fig. 5.10)."""
    steps = [(SEED_STEP_LEAD_S, 0.0)]
    for level in SEED_STEP_LEVELS_N:
        steps += [(SEED_STEP_HOLD_S, level), (SEED_STEP_HOLD_S, 0.0)]
    return StepSequence(steps=tuple(steps), dt=dt)


HOLD_FORCE_N = 30e3  # the static hold of the fault campaign: the seed sine's amplitude, held


def hold_30kn(dt: float) -> Reference:
    """A static hold at +30 kN (reached by the bumpless start's blend), for holds and their faults."""
    return StepSequence(steps=((1.0, HOLD_FORCE_N),), dt=dt)


# ScenarioId -> (name, factory dt -> Reference). Ids are part of the bus contract: never renumber.
PROGRAMS: dict[int, tuple[str, Callable[[float], Reference]]] = {
    1: ("seed-sine", seed_sine),
    2: ("seed-steps", seed_steps),
    3: ("hold-30kn", hold_30kn),
}


class ReferenceSelectionError(ValueError):
    """A reference selection from the bench PC that the firmware cannot play."""


def program_id(factory: Callable[[float], Reference]) -> int:
    """The ScenarioId of a preloaded factory (ValueError if it is not one)."""
    for pid, (_, f) in PROGRAMS.items():
        if f is factory:
            return pid
    raise ValueError(f"{factory!r} is not a preloaded reference program")


def reference_from_bench(mode: str, *, amplitude: float, frequency: float, offset: float,
                         cycles: float, ramp_time: float, scenario_id: int, dt: float) -> Reference:
    """The reference the bench PC asks for (SI; the BenchCommand/BenchReference fields)."""
    if mode == "scenario":
        if scenario_id not in PROGRAMS:
            raise ReferenceSelectionError(f"no preloaded reference program {scenario_id}")
        return PROGRAMS[scenario_id][1](dt)
    if mode == "hold":
        return StepSequence(steps=((1.0, offset),), dt=dt)
    if mode == "sine":
        if frequency <= 0.0:
            raise ReferenceSelectionError("a sine reference needs a frequency > 0")
        return SineReference(amplitude=amplitude, frequency=frequency, offset=offset,
                             cycles=cycles if cycles > 0.0 else None, ramp_in=ramp_time, dt=dt)
    if mode == "step":
        return StepSequence(steps=((dt, offset), (1.0, offset + amplitude)), dt=dt)
    if mode == "ramp":
        if ramp_time <= 0.0:
            raise ReferenceSelectionError("a ramp needs a ramp time > 0")
        return Ramp(start=offset, end=offset + amplitude, duration=ramp_time, dt=dt)
    raise ReferenceSelectionError(f"unknown reference mode {mode!r}")
