"""The recorder: a listener of its own on the bench's bus, writing a recording as the test runs.

It never sends a frame and never runs in the control loop's process: a slow disk or a reader of
the file cannot delay the loop. Its loop receives frames (python-can), turns them into rows
(:class:`~daq.acquisition.Acquisition`), counts the force's cycles
(:class:`~daq.cycle_counter.MeanCrossingCycleCounter`) and appends to the file
(:class:`~daq.hdf5_recording.RecordingWriter`), flushing every ``flush_every_s``: a crash of
the recorder, or of anything else, loses at most that much of the record. Only this outer loop
reads the clock.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass

import can

from daq.acquisition import Acquisition
from daq.channels import column
from daq.cycle_counter import CycleRecord, MeanCrossingCycleCounter, is_logged_cycle
from daq.hdf5_recording import RecordingWriter

_K, _T, _F = column("samples", "k"), column("samples", "t"), column("samples", "f_feedback")


@dataclass
class RecorderStats:
    frames: int = 0
    frame_errors: int = 0
    samples: int = 0
    unanswered: int = 0
    repeats: int = 0
    cycles_counted: int = 0
    cycles_logged: int = 0
    firmware_stopped: bool = False
    stopped_by: str = ""


class RecorderNode:
    """Record ``bus`` into ``writer`` until :meth:`request_stop` (SIGTERM, SIGINT), ``duration_s``
    of wall time, or, with ``until_firmware_stops``, the firmware's last status ('stopped').

    ``all_cycles``: keep every cycle's record, not only the log 1-2-5 pattern's (and the last).
    """

    def __init__(self, bus: can.BusABC, acquisition: Acquisition, writer: RecordingWriter,
                 counter: MeanCrossingCycleCounter, *, all_cycles: bool = False, flush_every_s: float = 0.2,
                 duration_s: float | None = None, until_firmware_stops: bool = False):
        self.bus = bus
        self.acquisition = acquisition
        self.writer = writer
        self.counter = counter
        self.all_cycles = all_cycles
        self.flush_every_s = flush_every_s
        self.duration_s = duration_s
        self.until_firmware_stops = until_firmware_stops
        self.stats = RecorderStats()
        self._stop = False
        self._last_cycle: CycleRecord | None = None
        self._last_logged = 0

    def request_stop(self, *_args) -> None:
        self._stop = True

    def run(self) -> RecorderStats:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        start = time.monotonic()
        next_flush = start + self.flush_every_s
        try:
            while not self._stop:
                msg = self.bus.recv(timeout=0.05)
                if msg is not None:
                    self.take(msg)
                now = time.monotonic()
                if now >= next_flush:
                    self.writer.flush()
                    next_flush = now + self.flush_every_s
                if self.until_firmware_stops and self.acquisition.state == "stopped":
                    self.stats.stopped_by = "the firmware stopped"
                    break
                if self.duration_s is not None and now - start >= self.duration_s:
                    self.stats.stopped_by = "duration"
                    break
            else:
                self.stats.stopped_by = "signal"
        finally:
            self.finish()
        return self.stats

    def take(self, msg: can.Message) -> None:
        """One frame: its rows into the file, a sample's force into the cycle counter."""
        for table, row in self.acquisition.add(msg):
            self._append(table, row)

    def finish(self) -> None:
        """The rows still held, the last cycle if it was not logged; the file closed."""
        for table, row in self.acquisition.finish():
            self._append(table, row)
        if self._last_cycle is not None and self._last_cycle.cycle != self._last_logged:
            self.writer.append("cycles", self._last_cycle.row())
            self.stats.cycles_logged += 1
        self.writer.close()
        a = self.acquisition
        self.stats.frames, self.stats.frame_errors = a.frames, a.frame_errors
        self.stats.unanswered, self.stats.repeats = a.unanswered, a.repeats
        self.stats.firmware_stopped = a.state == "stopped"

    def _append(self, table: str, row: tuple) -> None:
        self.writer.append(table, row)
        if table != "samples":
            return
        self.stats.samples += 1
        cycle = self.counter.add(row[_F], row[_K], row[_T])
        if cycle is None:
            return
        self.stats.cycles_counted += 1
        self._last_cycle = cycle
        if self.all_cycles or is_logged_cycle(cycle.cycle):
            self.writer.append("cycles", cycle.row())
            self.stats.cycles_logged += 1
            self._last_logged = cycle.cycle
