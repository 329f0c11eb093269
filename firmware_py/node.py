"""The firmware on the bus: the one place in the firmware that reads a clock and does I/O.

:class:`FirmwareNode` receives frames from a python-can bus, hands each to the pure frame handler
(:class:`~firmware_py.frame_io.FirmwareFrames`: codec, sample assembly, supervisor, force loop)
and sends what it answers; between frames it runs the handler's timer (timeouts, periodic
status). It measures each sample's processing time (the first sensor frame's receive timestamp
to the command's send) and reports it back to the handler (LoopTiming, loop health).

Safe state: u_v = 0 with the driver disabled whenever the loop is open, on every latched fault,
on any internal error, and on SIGINT/SIGTERM before a clean exit (then hydraulics off and a
'stopped' status are the last frames).
"""

from __future__ import annotations

import signal
import sys
import time

import can

from dbc import BenchCodec, ValveCommand
from dbc.vocabulary import FaultCode
from firmware_py.controller_config import ControllerConfig
from firmware_py.frame_io import FirmwareFrames


class FirmwareNode:
    """The controller node: python-can bus in, python-can bus out, one supervisor step per sample."""

    def __init__(self, bus: can.BusABC, config: ControllerConfig, *, mode: str = "realtime",
                 fixed_point: bool = False, codec: BenchCodec | None = None, log=sys.stderr, watchdog=None):
        self.bus = bus
        self.mode = mode
        self.log = log
        self.frames = FirmwareFrames(config, mode=mode, fixed_point=fixed_point, codec=codec, log=log,
                                     now=time.monotonic())
        self.watchdog = watchdog  # called once per sample (a service manager's keep-alive), or None
        self.send_errors = 0
        self._stop = False
        self._poll_s = min(0.05, self.frames.sensor_timeout_s / 2)
        self._valve_id = self.frames.codec.frame_id(ValveCommand)

    @property
    def sup(self):
        return self.frames.sup

    def request_stop(self, *_args) -> None:
        self._stop = True

    def run(self) -> int:
        """Serve until SIGINT/SIGTERM; then the safe frames; exit status 0 (1 after an internal error)."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        status = 0
        try:
            self.send(self.frames.on_timer(time.monotonic()))
            while not self._stop:
                msg = self.bus.recv(timeout=self._poll_s)
                now = time.monotonic()
                if msg is not None:
                    out = self.frames.on_message(msg, now)
                    if out:
                        self.send(out)
                        started = self.frames.sample_started_at
                        if started is not None and out[0].arbitration_id == self._valve_id:
                            self._answered(time.time() - started, now)
                self.send(self.frames.on_timer(now))
        except Exception as exc:  # a bug must still end in the safe state, and say so
            self.sup.fault(FaultCode.INTERNAL, f"internal error: {exc.__class__.__name__}: {exc}", time.monotonic())
            status = 1
        finally:
            self.send(self.frames.shutdown(time.monotonic()))
        return status

    def _answered(self, processing_s: float, now: float) -> None:
        self.send(self.frames.answered(processing_s, now))
        if self.watchdog is not None:
            self.watchdog()

    def send(self, messages: list[can.Message]) -> None:
        for msg in messages:
            try:
                self.bus.send(msg)
            except can.CanError as exc:
                self.send_errors += 1
                if self.send_errors <= 20:
                    print(f"firmware: cannot send 0x{msg.arbitration_id:03X}: {exc}", file=self.log)

    def stats(self) -> dict:
        """The run's figures: frame counters, the state, the first-out fault, the timing."""
        sup = self.sup
        return {"state": sup.state.name.lower(), "first_out": sup.first_out.name.lower(),
                "trips": [{"code": FaultCode(t.code).name.lower(), "action": t.action.name.lower(),
                           "sample": t.sample, "detail": t.detail} for t in sup.trips],
                "samples": self.frames.samples, "send_errors": self.send_errors, **self.frames.stats,
                "timing": self.frames.timing.summary()}
