"""The bench PC of a HIL run: it selects law and reference, enables the loop, and is the heartbeat."""

from __future__ import annotations

import dataclasses
import threading
import time

import can

from dbc import BenchCodec, BenchCommand, BenchReference
from hil.processes import RunError
from hil.recorder import BusRecorder

BENCH_PC_PERIOD_S = 0.1  # BenchCommand / BenchReference cycle time (DBC)


class BenchPC(threading.Thread):
    """BenchCommand + BenchReference every 100 ms (the heartbeat), on the recorder's connection.

    A bus does not hand a node its own frames, so each one sent is also given to the recorder
    (and so to the log): the record holds every frame of the run. One connection fewer
    also spares the bus a participant.
    """

    def __init__(self, bus: can.BusABC, command: BenchCommand, reference: BenchReference,
                 recorder: BusRecorder):
        super().__init__(name="bench-pc", daemon=True)
        self.bus, self.command, self.reference, self.recorder = bus, command, reference, recorder
        self.codec = BenchCodec()
        self._stop_event = threading.Event()
        self.error: Exception | None = None

    def run(self) -> None:
        # Enable rises: the firmware arms only on a rise it has seen itself, so Enable stays low
        # until the firmware's first status shows it is on the bus, and once more after that.
        disabled = dataclasses.replace(self.command, enable=False)
        low_after_status = False
        while not self._stop_event.is_set():
            try:
                if self.recorder.status is None or not low_after_status:
                    low_after_status = self.recorder.status is not None
                    values = (self.reference, disabled)
                else:
                    values = (self.reference, self.command)
                for value in values:
                    msg = self.codec.encode(value)
                    msg.timestamp = time.time()  # the local bus's and SocketCAN's clock too
                    self.bus.send(msg)
                    self.recorder.on_message_received(msg)
            except Exception as exc:  # noqa: BLE001 - any failure ends the heartbeat: the run must know
                self.error = exc
                return
            self._stop_event.wait(BENCH_PC_PERIOD_S)

    def check(self) -> None:
        """Raise RunError if the heartbeat has stopped on an error."""
        if self.error is not None:
            raise RunError(f"the bench PC could not send: {self.error}") from self.error

    def stop(self) -> None:
        self._stop_event.set()
        self.join(2.0)
