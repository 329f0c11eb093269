"""A rig's samples and the commands that answer them, from its own frames (an I/O profile).

The rig's frames carry no sample index, so :class:`RigSampleReader` counts samples as the
firmware counts them (firmware_py.profile_frames.ProfileFrames), from the frames and their bus
timestamps:

- closed by SYNC: sample k opens with the k-th SYNC (in lockstep a SYNC sent again before the
  first sample ever completed is the same sample); it is complete when every transducer has
  answered. A sample still incomplete at the next SYNC, or (real time) an answer later than the
  profile's window after its SYNC, loses the sample; an answer before any SYNC, or after its
  sample completed, is stale; a second answer of one transducer is a conflict. Those count as
  ``errors``, as the firmware counts them as frame errors.
- closed by a frame: the readings of every transducer frame since the last sample; the closing
  frame completes sample k (the count of samples completed) if each of the others came, else
  the sample is lost.

Readings are decoded by the profile's codec (SI; CRC checked, counters not: a listener may join
late). v_p is derived from x_p as the firmware derives it (restarted after a lost sample); x_v is
NaN when the rig has no spool monitor (the firmware's is its valve model's). The command that
answers sample k is the first valve frame after k completed; its enable is the servo
amplifier's as last seen (False until an enable frame came: the firmware sends one on every
change and every 100 samples, so a recorder that joins late may see the first ones disabled).
Without a sample index on the rig's frames, a listener that misses a SYNC counts the samples
after it one short: the bench DBC's samples show such a loss as a gap in ``k``, a rig's do not.

One reader serves the HIL runner's record of a run (hil/profile_record.py) and the bench PC's
recorder (daq/acquisition.py). No clock is read: times are the frames' bus timestamps [s].
"""

from __future__ import annotations

import math
from enum import Enum

import can

from benchio.io_profile import IOProfile
from dbc import BenchCodec, FrameError, TransducerSample, ValveCommand
from dbc.frames import BENCH_IO_FRAME_TYPES, SAMPLE_INDEX_MODULO
from dbc.rig_codec import RigCodec
from firmware_py.profile_frames import DerivedVelocity


class RigFrame(Enum):
    """What a frame was to the reader (:meth:`RigSampleReader.add`)."""

    SAMPLE = "completed a sample"  # RigSampleReader.sample holds it
    COMMAND = "answered the newest sample"  # RigSampleReader.command holds it
    LOOP = "a loop frame that completed nothing"  # a SYNC, a transducer frame, or one that failed
    DRIVER = "a valve driver frame that answered nothing"  # an enable, a repeated command, or one that failed
    BENCH_IO = "the bench DBC's sensor frames or ValveCommand"  # not this rig's: ignored, as the firmware does
    OTHER = "not a frame of the rig's I/O"  # the bench PC's, the firmware's statuses, ...


class RigSampleReader:
    """Frames in, samples and their commands out; see the module docstring.

    ``dt``: the control period [s] (the derived velocity's); ``lockstep``: the run's mode (how
    the firmware counts a SYNC sent again, and whether the answer window applies). A frame of the
    rig never has the id of a bench PC or status frame: load_profile refuses such a profile."""

    def __init__(self, profile: IOProfile, *, dt: float, lockstep: bool):
        self.codec = RigCodec(profile)
        bench = BenchCodec()
        self._bench_io = {bench.frame_id(t) for t in BENCH_IO_FRAME_TYPES}
        self._driver_ids = {self.codec.valve_id, self.codec.enable_id}
        self._on_sync = profile.closed_by == "sync"
        self._closing = profile.closing
        self._window_s = None if lockstep else profile.window_s
        self._needed = set(profile.input_messages)
        self._velocity = DerivedVelocity(dt, profile.velocity_filter_hz) if "v_p" not in profile.inputs else None
        self._lockstep = lockstep
        self._k = -1  # the sample being collected (SYNC), or the last one completed (closing frame)
        self._have: set[str] = set()
        self._partial: dict[str, float] = {}
        self._sync_t: float | None = None  # the bus time of the SYNC whose answers are awaited
        self._complete: int | None = None  # the newest complete sample
        self._answered: int | None = None  # the newest sample a command answered
        self._any_sample = False
        self.enabled = False  # the servo amplifier's output enable, as last seen
        self.errors = 0
        self.lost_samples = 0
        self.sample: tuple[int, TransducerSample, float] | None = None  # (k, readings, bus time [s])
        self.command: tuple[int, ValveCommand, float] | None = None  # (k answered, command, bus time [s])

    def add(self, msg: can.Message) -> RigFrame:
        fid = msg.arbitration_id
        if self._on_sync and fid == self.codec.sync_id:
            if self._have:
                self._lost()
            if not (self._lockstep and not self._any_sample and self._k >= 0):
                self._k += 1
            self._sync_t = msg.timestamp
            return RigFrame.LOOP
        if fid in self.codec.inputs:
            return self._input(msg)
        if fid in self._driver_ids:
            return self._driver(msg)
        return RigFrame.BENCH_IO if fid in self._bench_io else RigFrame.OTHER

    def _lost(self) -> None:
        self._have, self._partial = set(), {}
        self.lost_samples += 1
        if self._velocity is not None:
            self._velocity.reset()

    def _input(self, msg: can.Message) -> RigFrame:
        try:
            name, readings = self.codec.decode_inputs(msg, check_counter=False)
        except FrameError:
            self.errors += 1
            return RigFrame.LOOP
        if self._on_sync:
            if self._sync_t is not None and self._window_s is not None and msg.timestamp - self._sync_t > self._window_s:
                if self._have:
                    self._lost()
                self._sync_t = None  # the window is over: this answer and the rest are stale
            if self._sync_t is None or name in self._have:
                self.errors += 1  # stale (no SYNC awaits it), or a second answer of one transducer
                return RigFrame.LOOP
        elif name in self._have:
            self.errors += 1
            return RigFrame.LOOP
        self._have.add(name)
        self._partial.update(readings)
        if not self._on_sync:
            if name != self._closing:
                return RigFrame.LOOP
            if self._have != self._needed:
                self._lost()  # the closing frame came without the others
                return RigFrame.LOOP
            self._k += 1
        elif self._have != self._needed:
            return RigFrame.LOOP
        r, k = self._partial, self._k
        self._have, self._partial = set(), {}
        self._sync_t = None if self._on_sync else self._sync_t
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
        command = ValveCommand(u_v=values["u_v"], enable=self.enabled, sample_index=k % SAMPLE_INDEX_MODULO,
                               f_ref=math.nan)  # the rig's valve frame carries no reference
        self.command = (k, command, msg.timestamp)
        return RigFrame.COMMAND
