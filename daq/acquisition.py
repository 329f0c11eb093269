"""From the bus's frames to the rows of a recording (daq/channels.py), decoded by the DBC's codec.

A sample's row is made when the ValveCommand echoing its index arrives (the sensors and the
command that answered them, in one row), or, without one, when the next sample completes (then
``answered`` is 0 and ``u_v`` NaN). A lockstep plant publishes an unanswered sample again: the
later publication replaces the earlier, as in the HIL runner's record (hil/bus_log.py).

Frames are decoded with their CRC checked and their alive counters not: the recorder is a
listener that may join late, and a sample lost on the bus shows as a gap in ``k``. A frame that
fails is counted (``frame_errors``), never recorded. No clock is read: a row's time is its
frame's bus timestamp.

On a rig with its own DBC (an I/O profile: ``rig``), the samples and their commands are the rig's
frames, counted as the firmware counts them (:class:`~daq.rig_samples.RigSampleReader`); the
firmware's statuses and the bench PC's frames stay those of dbc/bench.dbc.
"""

from __future__ import annotations

import math

import can

from daq.channels import AMPLITUDE_CONTROL_MODES
from daq.rig_samples import RigFrame, RigSampleReader
from dbc import BenchCodec, ControllerStatus, FrameError, SampleAssembler, ValveCommand
from dbc.frames import (SAMPLE_INDEX_MODULO, AmplitudeControl, LawAdaptation, ProgramStatus, SampleIndexUnwrapper,
                        SensorForce, SensorHydraulic, SensorMotion, readings_of)
from dbc.vocabulary import BenchState, ProgramState
from firmware_py.controller_config import ControllerConfig
from firmware_py.force_loop import feedback_force

_SENSOR_FRAMES = (SensorHydraulic, SensorMotion, SensorForce)


class Acquisition:
    """Turns frames into rows; :meth:`add` returns the ``(table, row)`` pairs a frame completes.

    ``config``: the firmware's controller configuration (the areas and alpha of the feedback
    force F_L, eq 4.25; its ``feedback`` until a ControllerStatus says which one is active).
    ``rig``: the reader of a rig's own sample and valve frames (None: the bench DBC's).
    """

    def __init__(self, config: ControllerConfig, codec: BenchCodec | None = None,
                 rig: RigSampleReader | None = None):
        self.codec = BenchCodec() if codec is None else codec
        self.rig = rig
        self._feedback_config = {name: config.with_changes(feedback=name) for name in ("pressure", "cell")}
        self.feedback = config.feedback
        self._assembler = SampleAssembler()
        self._unwrap_sample = SampleIndexUnwrapper()
        self._pending = None  # (k, t, sample) of the newest sample not yet in a row
        self._last_row_k: int | None = None
        self.newest_k = -1
        self.state: str | None = None
        self.fault_code = 0
        self.frames = 0
        self.frame_errors = 0
        self.unanswered = 0
        self.repeats = 0

    def add(self, msg: can.Message) -> list[tuple[str, tuple]]:
        self.frames += 1
        if self.rig is not None:
            rows = self._rig_frame(msg)
            if rows is not None:
                return rows
        try:
            frame = self.codec.decode(msg, check_counter=False)
        except FrameError:
            self.frame_errors += 1
            return []
        t = msg.timestamp
        if isinstance(frame, _SENSOR_FRAMES):
            return self._sensor(frame, t)
        if isinstance(frame, ValveCommand):
            return self._command(frame)
        if isinstance(frame, ControllerStatus):
            return self._status(frame, t)
        if isinstance(frame, ProgramStatus):
            return [("program", (t, ProgramState[frame.state.upper()], frame.program_id, frame.cycles,
                                 frame.time_left_s))]
        if isinstance(frame, LawAdaptation):
            return [("adaptation", (t, frame.kv_ratio, int(frame.kv_adapting)))]
        if isinstance(frame, AmplitudeControl):
            return [("amplitude_control", (t, AMPLITUDE_CONTROL_MODES.index(frame.mode) + 1, frame.amplitude_gain,
                                           frame.mean_correction, frame.phase_lead))]
        return []

    def finish(self) -> list[tuple[str, tuple]]:
        """The rows still held (the last sample, unanswered): at the end of a recording."""
        rows = []
        if self._pending is not None:
            rows.append(self._sample_row(None))
        return rows

    def _rig_frame(self, msg: can.Message) -> list[tuple[str, tuple]] | None:
        """The rows of a frame of the rig's I/O ([] for the bench DBC's sensor frames and
        ValveCommand, which are not this rig's); None for any other frame (the bench DBC's statuses)."""
        rig = self.rig
        errors = rig.errors
        kind = rig.add(msg)
        self.frame_errors += rig.errors - errors
        if kind is RigFrame.SAMPLE:
            k, sample, t = rig.sample
            return self._completed(k, t, sample)
        if kind is RigFrame.COMMAND:
            return self._command(rig.command[1])
        return None if kind is RigFrame.OTHER else []

    def _sensor(self, frame, t: float) -> list[tuple[str, tuple]]:
        try:
            sample = self._assembler.add(frame)
        except FrameError:
            self.frame_errors += 1
            return []
        if sample is None:
            return []
        return self._completed(self._unwrap_sample(sample.sample_index), t, sample)

    def _completed(self, k: int, t: float, sample) -> list[tuple[str, tuple]]:
        """Sample k complete at bus time t: the row of the one before it, if still held."""
        self.newest_k = max(self.newest_k, k)
        rows = []
        if self._pending is not None:
            if self._pending[0] == k:  # published again before its answer: the later one counts
                self.repeats += 1
                self._pending = (k, t, sample)
                return rows
            rows.append(self._sample_row(None))
        if self._last_row_k is not None and k <= self._last_row_k:
            self.repeats += 1  # a sample already recorded, published again
            return rows
        self._pending = (k, t, sample)
        return rows

    def _command(self, command: ValveCommand) -> list[tuple[str, tuple]]:
        if self._pending is None or (self._pending[0] - command.sample_index) % SAMPLE_INDEX_MODULO != 0:
            return []  # answers a sample already recorded (or one not seen)
        return [self._sample_row(command)]

    def _sample_row(self, command: ValveCommand | None) -> tuple[str, tuple]:
        k, t, sample = self._pending
        self._pending = None
        self._last_row_k = k
        f = feedback_force(sample, self._feedback_config[self.feedback])
        if command is None:
            self.unanswered += 1
            tail = (math.nan, math.nan, math.nan, 0, 0)
        else:
            f_ref = command.f_ref
            if math.isnan(f_ref):  # a rig's valve frame: no reference
                f_error = math.nan
            else:
                f_error = f_ref - f if command.enable else 0.0
            tail = (f_ref, f_error, command.u_v, int(command.enable), 1)
        return "samples", (k, t, *readings_of(sample), f, *tail)

    def _status(self, status: ControllerStatus, t: float) -> list[tuple[str, tuple]]:
        self.feedback = status.feedback
        state = BenchState[status.state.upper()]
        rows = [("status", (t, self.newest_k, status.f_ref, status.error, state, status.fault_code,
                            int(status.saturated)))]
        if status.state != self.state or status.fault_code != self.fault_code:
            rows.append(("events", (t, self.newest_k, state, status.fault_code)))
            self.state, self.fault_code = status.state, status.fault_code
        return rows
