"""The recorded frames of a bus run on a rig's I/O profile, back to a :class:`~hil.bus_log.BusRecord`.

The samples and their commands are counted and decoded as the firmware counts them, by
:class:`~daq.rig_samples.RigSampleReader` (the bench PC's recorder reads a rig the same way).
"""

from __future__ import annotations

import can

from benchio.io_profile import IOProfile
from daq.rig_samples import RigFrame, RigSampleReader
from dbc import TransducerSample, ValveCommand
from hil.bus_log import BusRecord
from hil.busload import frame_bits_worst_case


_LOOP_FRAMES = (RigFrame.SAMPLE, RigFrame.COMMAND, RigFrame.LOOP)  # their bits are the loop's


def read_profile_record(messages: list[can.Message], profile: IOProfile, *, dt: float,
                        lockstep: bool = True) -> BusRecord:
    """Decode every recorded frame of a profile run (see the module docstring)."""
    reader = RigSampleReader(profile, dt=dt, lockstep=lockstep)
    samples: dict[int, TransducerSample] = {}
    sample_time: dict[int, float] = {}
    commands: dict[int, ValveCommand] = {}
    command_time: dict[int, float] = {}
    loop_bits = other_bits = 0
    first_enabled = None
    for msg in messages:
        bits = frame_bits_worst_case(len(msg.data), extended=msg.is_extended_id)
        kind = reader.add(msg)
        if kind not in _LOOP_FRAMES:
            other_bits += bits
            continue
        loop_bits += bits
        if kind is RigFrame.SAMPLE:
            k, sample, t = reader.sample
            samples[k], sample_time[k] = sample, t
        elif kind is RigFrame.COMMAND:
            k, command, t = reader.command
            commands[k], command_time[k] = command, t
            if command.enable and first_enabled is None:
                first_enabled = k
    return BusRecord(samples=samples, sample_time=sample_time, commands=commands, command_time=command_time,
                     frames=len(messages), loop_bits=loop_bits, other_bits=other_bits, frame_errors=reader.errors,
                     repeats=0, first_enabled=first_enabled)
