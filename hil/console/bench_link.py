"""The console's connection to the bench: a bus participant of its own, in the console's process.

One thread receives every frame (python-can), turns it into rows (daq.acquisition, the DBC's
codec) and hands them to the :class:`~hil.console.station.Station`; every 100 ms it sends the
station's BenchCommand and BenchReference (the bench PC's heartbeat: the firmware faults when it
stops). The control loop runs in the firmware's process; nothing here can slow it but the bus.
"""

from __future__ import annotations

import threading
import time

import can

from daq.acquisition import Acquisition
from dbc import BenchCodec, FrameError
from dbc.frames import AmplitudeControl, LawAdaptation, LoopTiming, ProgramStatus, SupervisorStatus
from firmware_py.controller_config import ControllerConfig
from hil.console.station import Station

HEARTBEAT_S = 0.1  # BenchCommand / BenchReference cycle time (DBC)


class BenchLink(threading.Thread):
    """Receive into ``station`` and send its heartbeat, until :meth:`stop`. ``lock`` guards the
    station (the web server reads it and applies the operator's requests from another thread)."""

    def __init__(self, bus: can.BusABC, station: Station, config: ControllerConfig, lock: threading.Lock):
        super().__init__(name="bench-link", daemon=True)
        self.bus, self.station, self.lock = bus, station, lock
        self.codec = BenchCodec()
        self.acquisition = Acquisition(config, codec=BenchCodec())
        self._decoded = {self.codec.frame_id(t)
                         for t in (SupervisorStatus, ProgramStatus, LoopTiming, LawAdaptation, AmplitudeControl)}
        self._stop_event = threading.Event()
        self.error: Exception | None = None
        self.frames_received = 0

    def run(self) -> None:
        next_beat = time.monotonic()
        try:
            while not self._stop_event.is_set():
                now = time.monotonic()
                if now >= next_beat:
                    self._heartbeat()
                    next_beat = now + HEARTBEAT_S
                msg = self.bus.recv(timeout=max(0.0, min(0.02, next_beat - time.monotonic())))
                if msg is not None:
                    self._take(msg)
        except Exception as exc:  # noqa: BLE001 - the page shows why the link ended
            self.error = exc
            with self.lock:
                self.station.message = f"the bus link ended: {exc}"

    def _heartbeat(self) -> None:
        with self.lock:
            if self.station.status is None:  # the firmware arms on an Enable rise it has seen itself
                self.station.requests.enable = False
            command, reference = self.station.frames()
        for value in (command, reference):
            msg = self.codec.encode(value)
            self.bus.send(msg)

    def _take(self, msg: can.Message) -> None:
        self.frames_received += 1
        rows = self.acquisition.add(msg)
        frame = None
        if msg.arbitration_id in self._decoded:
            try:
                frame = self.codec.decode(msg, check_counter=False)
            except FrameError:
                frame = None
        with self.lock:
            for table, row in rows:
                self.station.take_row(table, row)
            if frame is not None:
                self.station.take_frame(frame)

    def stop(self) -> None:
        self._stop_event.set()
        self.join(2.0)
