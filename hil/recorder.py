"""The run's recorder: every frame in memory for the metrics, and in a python-can log file."""

from __future__ import annotations

import threading
from pathlib import Path

import can

from dbc import BenchCodec, ControllerStatus, FrameError
from dbc.frames import SupervisorStatus


class BusRecorder(can.Listener):
    """Keeps every frame (for the metrics), writes the log, watches the controller's status.

    Frames come from two threads (the Notifier's, and the bench PC's own frames, which a bus does
    not hand back to their sender): one lock keeps the record. At :meth:`stop` the record is put
    in bus-time order (a stable sort by timestamp: the local bus delivers frames of different
    senders in that order only as far as a receiver can know it, see localcan/DESIGN.md) and
    the log is written.
    """

    def __init__(self, codec: BenchCodec, log_path: Path | str | None):
        self.messages: list[can.Message] = []
        self.codec = codec
        self.status: ControllerStatus | None = None
        self.supervisor: SupervisorStatus | None = None
        self.status_id = codec.frame_id(ControllerStatus)
        self.supervisor_id = codec.frame_id(SupervisorStatus)
        self.logger = None if log_path is None else can.Logger(str(log_path))
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.messages.append(msg)
        if msg.arbitration_id in (self.status_id, self.supervisor_id):
            try:
                frame = self.codec.decode(msg, check_counter=False)
            except FrameError:
                return
            if isinstance(frame, ControllerStatus):
                self.status = frame
            else:
                self.supervisor = frame

    def stop(self) -> None:
        with self._lock:
            self.messages.sort(key=lambda m: m.timestamp)
            if self.logger is not None:
                for msg in self.messages:
                    self.logger.on_message_received(msg)
                self.logger.stop()
                self.logger = None
