"""The recorded frames of a bus run on a rig's I/O profile, back to a :class:`~hil.bus_log.BusRecord`.

The rig's frames carry no sample index, so samples are counted as the firmware counts them
(firmware_py.profile_frames): a SYNC profile's sample k opens with the k-th SYNC (in lockstep a
SYNC nobody answered before the first complete sample is the same sample sent again), a
closing-frame profile's with the first transducer frame after the previous closing frame. Sample
k's readings are its transducers' frames (decoded by the profile's codec, SI); v_p is derived from
x_p as the firmware derives it, x_v is NaN when the rig has no spool monitor. The command that
answers k is the first valve frame after k is complete; its enable is the servo amplifier's.
"""

from __future__ import annotations

import math

import can

from benchio.io_profile import IOProfile
from dbc import FrameError, TransducerSample, ValveCommand
from dbc.frames import SAMPLE_INDEX_MODULO
from dbc.rig_codec import RigCodec
from firmware_py.profile_frames import DerivedVelocity
from hil.bus_log import BusRecord
from hil.busload import frame_bits_worst_case


def read_profile_record(messages: list[can.Message], profile: IOProfile, *, dt: float,
                        lockstep: bool = True) -> BusRecord:
    """Decode every recorded frame of a profile run (see the module docstring)."""
    rig = RigCodec(profile)
    on_sync = profile.closed_by == "sync"
    needed = set(profile.input_messages)
    velocity = DerivedVelocity(dt, profile.velocity_filter_hz) if "v_p" not in profile.inputs else None
    samples: dict[int, TransducerSample] = {}
    sample_time: dict[int, float] = {}
    commands: dict[int, ValveCommand] = {}
    command_time: dict[int, float] = {}
    k, have, partial = -1, set(), {}
    complete: int | None = None  # the sample awaiting its command
    enabled = False
    loop_bits = other_bits = errors = 0
    first_enabled = None
    amp_ids = {rig.valve_id, rig.enable_id}
    for msg in messages:
        bits = frame_bits_worst_case(len(msg.data), extended=msg.is_extended_id)
        fid = msg.arbitration_id
        if on_sync and fid == rig.sync_id:
            loop_bits += bits
            if not (lockstep and not samples and k >= 0):
                k += 1
            have, partial = set(), {}
            continue
        if fid in rig.inputs:
            loop_bits += bits
            try:
                name, readings = rig.decode_inputs(msg, check_counter=False)
            except FrameError:
                errors += 1
                continue
            if not on_sync and not have:
                k += 1
            have.add(name)
            partial.update(readings)
            if not on_sync and name != profile.closing:
                continue
            if have != needed:
                if not on_sync:
                    have, partial = set(), {}  # the closing frame came without the others: dropped
                continue
            if k >= 0:
                r = dict(partial)
                r["v_p"] = velocity.update(r["x_p"]) if velocity is not None else r["v_p"]
                r.setdefault("x_v", math.nan)
                samples[k] = TransducerSample(sample_index=k % SAMPLE_INDEX_MODULO, **r)
                sample_time[k] = msg.timestamp
                complete = k
            have, partial = set(), {}
            continue
        if fid in amp_ids:
            try:
                values = rig.decode_command(msg)
            except FrameError:
                errors += 1
                other_bits += bits
                continue
            enabled = values.get("enable", enabled)
            if "u_v" in values and complete is not None and complete not in commands:
                loop_bits += bits
                commands[complete] = ValveCommand(u_v=values["u_v"], enable=enabled,
                                                  sample_index=complete % SAMPLE_INDEX_MODULO)
                command_time[complete] = msg.timestamp
                if enabled and first_enabled is None:
                    first_enabled = complete
            else:
                other_bits += bits
            continue
        other_bits += bits
    return BusRecord(samples=samples, sample_time=sample_time, commands=commands, command_time=command_time,
                     frames=len(messages), loop_bits=loop_bits, other_bits=other_bits, frame_errors=errors,
                     repeats=0, first_enabled=first_enabled)
