"""References the firmware can play: a test program by id, or one shaped by the bench PC.

The bench PC selects a reference with BenchCommand.ReferenceMode (hold, sine, step, ramp,
scenario) and BenchReference's amplitude, frequency and offset (see ``dbc/bench.dbc``). Mode
"scenario" plays the test program (``programs/*.toml``, firmware_py/program.py) whose id is
ScenarioId, from the files the firmware loaded at start-up; the in-process simulation and the
runner's scenarios play the very same files, so a bus run and ``hil sim`` play the same
reference bit for bit. The seed's references are here as formulas too (:func:`seed_sine`,
:func:`seed_steps`, :func:`hold_30kn`): the files are tested against them.
"""

from __future__ import annotations

from firmware_py.program import Program, ProgramLibrary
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


class ReferenceSelectionError(ValueError):
    """A reference selection from the bench PC that the firmware cannot play."""


def reference_from_bench(mode: str, *, amplitude: float, frequency: float, offset: float,
                         cycles: float, ramp_time: float, scenario_id: int, dt: float,
                         programs: ProgramLibrary | None = None, program_parameters: bool = False
                         ) -> Reference | Program:
    """The reference the bench PC asks for (SI; the BenchCommand/BenchReference fields); for mode
    "scenario" the test program of that id from ``programs``, with its own parameters, or, with
    ``program_parameters``, with ``amplitude``, ``frequency`` and ``offset`` as the parameters of
    those names (those it declares)."""
    if mode == "scenario":
        overrides = ({"amplitude": amplitude, "frequency": frequency, "offset": offset} if program_parameters
                     else None)
        program = None if programs is None else programs.program(scenario_id, dt=dt, overrides=overrides)
        if program is None:
            loaded = ", ".join(map(str, programs.ids)) if programs is not None and programs.ids else "none"
            raise ReferenceSelectionError(f"no test program {scenario_id} is loaded (loaded: {loaded})")
        return program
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
