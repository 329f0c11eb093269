"""A rig's samples and the commands that answer them, from its own frames (an I/O profile).

The rig's frames carry no sample index, so :class:`RigSampleReader` counts samples as the
firmware counts them (firmware_py.profile_frames): a SYNC profile's sample k opens with the k-th
SYNC (in lockstep a SYNC nobody answered before the first complete sample is the same sample sent
again), a closing-frame profile's with the first transducer frame after the previous closing
frame. Sample k's readings are its transducers' frames (decoded by the profile's codec, SI; CRC
checked, counters not: a listener may join late); v_p is derived from x_p as the firmware derives
it, x_v is NaN when the rig has no spool monitor. The command that answers k is the first valve
frame after k is complete; its enable is the servo amplifier's.

One reader serves the HIL runner's record of a run (hil/profile_record.py) and the bench PC's
recorder (daq/acquisition.py). No clock is read: times are the frames' bus timestamps.
"""

from __future__ import annotations

import math
from enum import Enum

import can

from benchio.io_profile import IOProfile
from dbc import FrameError, TransducerSample, ValveCommand
from dbc.frames import SAMPLE_INDEX_MODULO
from dbc.rig_codec import RigCodec
from firmware_py.profile_frames import DerivedVelocity


class RigFrame(Enum):
    """What a frame was to the reader (:meth:`RigSampleReader.add`)."""

    SAMPLE = "completed a sample"  # RigSampleReader.sample holds it
    COMMAND = "answered the newest sample"  # RigSampleReader.command holds it
    LOOP = "a loop frame that completed nothing"  # a SYNC, a transducer frame, or one that failed
    DRIVER = "a valve driver frame that answered nothing"  # an enable, a repeated command, or one that failed
    OTHER = "not a frame of the rig's I/O"  # the bench PC's, the firmware's statuses, ...


class RigSampleReader:
    """Frames in, samples and their commands out; see the module docstring.

    ``dt``: the control period [s] (the derived velocity's); ``lockstep``: how the firmware
    counts an unanswered SYNC before the first sample. ``errors`` counts the rig's frames that
    failed their checks (they complete nothing)."""

    def __init__(self, profile: IOProfile, *, dt: float, lockstep: bool = True):
        self.codec = RigCodec(profile)
        self._on_sync = profile.closed_by == "sync"
        self._closing = profile.closing
        self._needed = set(profile.input_messages)
        self._velocity = DerivedVelocity(dt, profile.velocity_filter_hz) if "v_p" not in profile.inputs else None
        self._lockstep = lockstep
        self._driver_ids = {self.codec.valve_id, self.codec.enable_id}
        self._k = -1
        self._have: set[str] = set()
        self._partial: dict[str, float] = {}
        self._complete: int | None = None  # the newest complete sample
        self._answered: int | None = None  # the newest sample a command answered
        self._any_sample = False
        self.enabled = False  # the servo amplifier's output enable, as last seen
        self.errors = 0
        self.sample: tuple[int, TransducerSample, float] | None = None  # (k, readings, bus time [s])
        self.command: tuple[int, ValveCommand, float] | None = None  # (k answered, command, bus time [s])

    def add(self, msg: can.Message) -> RigFrame:
        fid = msg.arbitration_id
        if self._on_sync and fid == self.codec.sync_id:
            if not (self._lockstep and not self._any_sample and self._k >= 0):
                self._k += 1
            self._have, self._partial = set(), {}
            return RigFrame.LOOP
        if fid in self.codec.inputs:
            return self._input(msg)
        if fid in self._driver_ids:
            return self._driver(msg)
        return RigFrame.OTHER

    def _input(self, msg: can.Message) -> RigFrame:
        try:
            name, readings = self.codec.decode_inputs(msg, check_counter=False)
        except FrameError:
            self.errors += 1
            return RigFrame.LOOP
        if not self._on_sync and not self._have:
            self._k += 1
        self._have.add(name)
        self._partial.update(readings)
        if not self._on_sync and name != self._closing:
            return RigFrame.LOOP
        if self._have != self._needed:
            if not self._on_sync:
                self._have, self._partial = set(), {}  # the closing frame came without the others: dropped
            return RigFrame.LOOP
        r, k = self._partial, self._k
        self._have, self._partial = set(), {}
        if k < 0:
            return RigFrame.LOOP
        r["v_p"] = self._velocity.update(r["x_p"]) if self._velocity is not None else r["v_p"]
        r.setdefault("x_v", math.nan)
        self.sample = (k, TransducerSample(sample_index=k % SAMPLE_INDEX_MODULO, **r), msg.timestamp)
        self._complete, self._any_sample = k, True
        return RigFrame.SAMPLE

    def _driver(self, msg: can.Message) -> RigFrame:
        try:
            values = self.codec.decode_command(msg)
        except FrameError:
            self.errors += 1
            return RigFrame.DRIVER
        self.enabled = values.get("enable", self.enabled)
        k = self._complete
        if "u_v" not in values or k is None or k == self._answered:
            return RigFrame.DRIVER
        self._answered = k
        command = ValveCommand(u_v=values["u_v"], enable=self.enabled, sample_index=k % SAMPLE_INDEX_MODULO)
        self.command = (k, command, msg.timestamp)
        return RigFrame.COMMAND
