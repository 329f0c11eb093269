"""The firmware on the bus: the one place in the firmware that reads a clock and does I/O.

:class:`FirmwareNode` receives frames from a python-can bus, hands each to the pure frame handler
(:class:`~firmware_py.frame_io.FirmwareFrames`: codec, sample assembly, supervisor, force loop)
and sends what it answers; between frames it runs the handler's timer (timeouts, periodic
status). It measures each sample's processing time (the first sensor frame's receive timestamp
to the command's send) and reports it back to the handler (LoopTiming, loop health).

Per sample, the command goes out first: the handler answers a sample with its ValveCommand
alone, and the frames that follow it (power, statuses, timing) are sent right after, then the
timer runs, in the period's slack. The timer (timeouts, idle status) also runs whenever no frame
came for a poll interval, and at least once per period while other frames keep coming. When the
timer falls due as a frame comes in, the frames already queued behind it are taken first (up to
``DRAIN_MAX_FRAMES``): a node that was itself held up (descheduled for a few ms) finds the samples
that arrived meanwhile before it judges the sensor timeout, rather than blame the sensors for its
own delay. Its late answers are counted as such (LoopTiming, loop health).

Waiting in real time (the plant publishes on absolute deadlines, one period apart): after a
sample is answered the node sleeps in the bus's wait until ``hot_margin_s`` before the next
sample is due, then polls the bus without sleeping until its frames are in (at most
``hot_after_s`` past the due time; then it waits as usual). The CPU is awake and its caches warm
when the frames come: no wake-up latency, and the poll phase is a fraction of the period, far
below the kernel's real-time throttling (a SCHED_FIFO task may not run more than
sched_rt_runtime_us per second). The due time follows the lower envelope of the first frames'
bus timestamps (a late sample does not delay the next wait). Lockstep keeps plain blocking
receives.

With a rig's I/O profile whose samples answer a SYNC (``profile``), the node is the SYNC master:
in real time it sends SYNC on its own absolute schedule, one period apart (sleeping until
``hot_margin_s`` before it, then polling), and polls for the answers for ``hot_after_s`` after
it; in lockstep the frame handler sends the next SYNC right after each command.

Safe state: u_v = 0 with the driver disabled whenever the loop is open, on every latched fault,
on any internal error, and on SIGINT/SIGTERM before a clean exit (then hydraulics off and a
'stopped' status are the last frames). A run of known length (``stop_after``: the plant's
``--samples``) ends the same way once the last sample is answered: in real time the bus going
silent under a closed loop would otherwise be a sensor timeout 3 periods later, before anyone
could stop the node.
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


HOT_MARGIN_S = 200e-6  # real time: poll without sleeping from this long before a sample is due ...
HOT_AFTER_S = 300e-6  # ... until this long after it (the plant's jitter), then wait as usual
DUE_CREEP_S = 5e-6  # per period: how fast the due-time estimate follows a later plant schedule
DRAIN_MAX_FRAMES = 16  # queued frames taken before a due timer (a babbling bus cannot hold it off longer)


class FirmwareNode:
    """The controller node: python-can bus in, python-can bus out, one supervisor step per sample.

    ``hot_margin_s``: real time only, see the module docstring (None: plain blocking receives)."""

    def __init__(self, bus: can.BusABC, config: ControllerConfig, *, mode: str = "realtime",
                 fixed_point: bool = False, codec: BenchCodec | None = None, log=sys.stderr, watchdog=None,
                 hot_margin_s: float | None = HOT_MARGIN_S, hot_after_s: float = HOT_AFTER_S,
                 stop_after: int | None = None, profile=None, programs=None):
        self.bus = bus
        self.mode = mode
        self.log = log
        if profile is None or profile.closed_by == "index":
            self.frames = FirmwareFrames(config, mode=mode, fixed_point=fixed_point, codec=codec, log=log,
                                         now=time.monotonic(), programs=programs)
            self._command_ids = {self.frames.codec.frame_id(ValveCommand)}
        else:
            from firmware_py.profile_frames import ProfileFrames

            self.frames = ProfileFrames(config, profile, mode=mode, fixed_point=fixed_point, log=log,
                                        now=time.monotonic(), programs=programs)
            self._command_ids = {self.frames.rig.valve_id, self.frames.rig.enable_id}
        # Real time with a SYNC profile: the next SYNC's time.monotonic() (None: not the SYNC master)
        self._sync_due = (time.monotonic() + config.dt if mode == "realtime" and profile is not None
                          and profile.closed_by == "sync" else None)
        self.frames.defer_follow_up = True  # a sample's command first, the rest after it
        self.watchdog = watchdog  # called once per sample (a service manager's keep-alive), or None
        self.send_errors = 0
        self._stop = False
        self._poll_s = min(0.05, self.frames.sensor_timeout_s / 2)
        self._dt = config.dt
        self._timer_due = 0.0  # time.monotonic() of the next timer run at the latest
        self._hot = mode == "realtime" and hot_margin_s is not None
        self._hot_margin, self._hot_after = (hot_margin_s or 0.0), hot_after_s
        self._next_due: float | None = None  # bus time (time.time()) the next sample is due
        self._answers_until = 0.0  # SYNC master: poll for the transducers' answers until then
        self.hot_polls = 0  # polls without sleeping (the figures)
        self.stop_after = stop_after  # answer samples 0 .. stop_after - 1, then stop (None: until a signal)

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
        frames = self.frames
        try:
            self.send(frames.on_timer(time.monotonic()))
            while not self._stop:
                msg = self._receive()
                now = time.monotonic()
                if msg is not None:
                    self._take(msg, now)
                    if now < self._timer_due:  # (an answer runs the timer itself)
                        continue
                    for _ in range(DRAIN_MAX_FRAMES):  # the frames that queued while we were held up
                        queued = None if self._stop else self.bus.recv(timeout=0.0)
                        if queued is None:
                            break
                        now = time.monotonic()
                        self._take(queued, now)
                    if now < self._timer_due:
                        continue
                self._timer(now)
        except Exception as exc:  # a bug must still end in the safe state, and say so
            self.sup.fault(FaultCode.INTERNAL, f"internal error: {exc.__class__.__name__}: {exc}", time.monotonic())
            status = 1
        finally:
            self.send(self.frames.shutdown(time.monotonic()))
        return status

    def _take(self, msg: can.Message, now: float) -> None:
        """One received frame through the handler; its answer sent (a sample's: :meth:`_answer`)."""
        out = self.frames.on_message(msg, now)
        if out:
            started = self.frames.sample_started_at
            if started is not None and out[0].arbitration_id in self._command_ids:
                self._answer(out, started, now)
                return
            self.send(out)

    def _answer(self, out: list[can.Message], started: float, now: float) -> None:
        """A sample's answer: the command out, its time taken, the frames that follow it, the
        timer; then the next sample's due time (from the first frame's bus timestamp)."""
        self.send(out)
        processing_s = time.time() - started
        self.send(self.frames.follow_up(now))
        self.send(self.frames.answered(processing_s, now))
        if self.watchdog is not None:
            self.watchdog()
        self._timer(now)
        if self.stop_after is not None and (self.frames.last_index or 0) >= self.stop_after - 1:
            self._stop = True
        due = started + self._dt
        if self._next_due is not None and self._next_due + self._dt + DUE_CREEP_S < due:
            due = self._next_due + self._dt + DUE_CREEP_S  # this sample came late: keep to the schedule
        self._next_due = due

    def _timer(self, now: float) -> None:
        self._timer_due = now + self._dt
        self.send(self.frames.on_timer(now))

    def _receive(self) -> can.Message | None:
        """The next frame, or None after a poll interval without one (see the module docstring)."""
        if self._sync_due is not None:
            return self._receive_sync()
        if not self._hot or self._next_due is None:
            return self.bus.recv(timeout=self._poll_s)
        now = time.time()
        hot_from = self._next_due - self._hot_margin
        if now < hot_from:  # sleep until shortly before the sample is due (any frame wakes us)
            return self.bus.recv(timeout=min(hot_from - now, self._poll_s))
        hot_until = self._next_due + self._hot_after
        if now < hot_until:
            recv, clock = self.bus.recv, time.time
            while not self._stop:
                self.hot_polls += 1
                msg = recv(timeout=0.0)
                if msg is not None or clock() >= hot_until:
                    return msg
            return None
        return self.bus.recv(timeout=self._poll_s)  # the sample is late: wait as usual

    def _receive_sync(self) -> can.Message | None:
        """SYNC master: the next frame, sending each SYNC when due (absolute schedule)."""
        recv, clock = self.bus.recv, time.monotonic
        now = clock()
        if now >= self._sync_due:
            self.send(self.frames.sync(now))
            self._sync_due += self._dt
            if self._sync_due < now:  # far behind (a stall): resume the schedule from now
                self._sync_due = now + self._dt
            self._answers_until = now + self._hot_after
        if self._hot and now < self._answers_until:  # the answers are coming: poll
            while not self._stop:
                self.hot_polls += 1
                msg = recv(timeout=0.0)
                if msg is not None or clock() >= self._answers_until:
                    return msg
            return None
        wait = self._sync_due - clock() - (self._hot_margin if self._hot else 0.0)
        if wait > 0.0:
            return recv(timeout=min(wait, self._poll_s))
        while not self._stop and clock() < self._sync_due:  # shortly before SYNC: poll
            self.hot_polls += 1
            msg = recv(timeout=0.0)
            if msg is not None:
                return msg
        return None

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
                "timing": self.frames.timing.summary(), "hot_polls": self.hot_polls}
