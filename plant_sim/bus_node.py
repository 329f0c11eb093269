"""The plant as the bench on the bus: transducers out, valve driver and power unit in.

:class:`BenchIO` is the bench's I/O without a bus or a clock (pure; time is the sample index k):
- the transducer hub publishes sample k as the three sensor frames (quantised by the DBC's
  scaling, clipped at the transducers' rails), after the fault injector's sensor and bus faults;
- the valve driver applies a command only if it answers the current sample (SampleIndexEcho = k,
  or k - 1 arriving late in real time); a disabling command (ValveEnable = 0) is applied whatever
  its index, since it can only close the valve. Without a valid command for 3 periods its
  watchdog closes the valve (u_v = 0);
- the power unit follows HydraulicCommand (none older than the last it took; a raise on two
  frames in a row); without one for 500 periods (0.5 s) it goes off.

Two ways to keep time around it:
- :class:`LockstepPlantNode`: sample k+1 exists only once the command answering sample k has
  arrived; a run is then deterministic whatever the OS does. An unanswered sample is re-published
  after ``resend_s``. A sample whose frames the fault injector removed or altered is not waited
  for (nothing could answer it): the driver holds, as in real time.
- :class:`RealtimePlantNode`: the wall clock sets the pace (absolute deadlines); a late command
  is not waited for, the miss is counted. It sleeps until ``hot_margin_s`` before each deadline
  and polls the bus without sleeping for the rest of the period (no wake-up latency at the
  deadline: sample k+1 goes out right after the step).

Per period the bench encodes its three sensor frames through the codec's hot path (no frame
objects), decodes the valve command straight to its values, and drops frames that are not for
it on their identifier before any decoding.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import asdict, dataclass, field

import can

from benchio import stats_file
from benchio.realtime import sleep_until
from dbc import BenchCodec, FrameError, TransducerSample, ValveCommand
from dbc.frames import SAMPLE_INDEX_MODULO, HydraulicCommand, transducer_sample_of
from plant_sim.faults import FaultInjector
from plant_sim.simulator import PlantSample, PlantSimulator

HOT_MARGIN_S = 150e-6  # real time: poll the bus without sleeping from this long before each deadline
_POWER_ORDER = {"off": 0, "low": 1, "high": 2}  # hydraulic power levels, lowest first
DRIVER_TIMEOUT_PERIODS = 3  # the valve driver's watchdog: no valid command for this long -> u_v = 0
POWER_TIMEOUT_PERIODS = 500  # the power unit's: no HydraulicCommand for this long -> off


@dataclass
class PlantNodeStats:
    """What the plant saw of the controller: printed as JSON at exit (``--stats``)."""

    mode: str
    samples: int = 0  # periods simulated
    commands: int = 0  # commands that answered their sample in time
    late_commands: int = 0  # realtime: answers to the previous sample, applied late
    deadline_misses: int = 0  # realtime: periods whose command had not arrived in time
    resends: int = 0  # lockstep: samples re-published while waiting
    frames_in: int = 0  # every frame received = ignored + lost + frame_errors + power + the valve commands
    ignored: int = 0  # frames that are not for the bench's I/O (sensor frames, statuses, the bench PC)
    lost: int = 0  # frames the fault injector removed on their way in
    power_commands: int = 0  # HydraulicCommand frames the power unit took (not older than the last)
    stale_power_commands: int = 0  # HydraulicCommand frames older than the last taken (a replay): ignored
    sync_frames: int = 0  # a rig profile's SYNC (the controller asking for a sample)
    early_syncs: int = 0  # lockstep SYNC profile: SYNCs that came while our last sample was unanswered
    enable_frames: int = 0  # a rig profile's output-enable frames of their own
    frame_errors: int = 0
    stale_commands: int = 0  # commands answering an older sample: ignored
    disabled_commands: int = 0  # commands with ValveEnable = 0
    enabled_commands: int = 0  # enabled commands applied on time
    unanswerable: int = 0  # lockstep: samples the fault injector made unanswerable (not waited for)
    overruns: int = 0  # realtime: periods where the plant itself started late
    driver_timeouts: int = 0  # times the valve driver's watchdog closed the valve
    power_timeouts: int = 0  # times the power unit went off for lack of commands
    power_level: str = ""  # the power unit's level at the end
    wall_s: float = 0.0
    loop_rate_hz: float = 0.0
    realtime: str = ""  # what the real-time set-up got
    latencies_s: list[float] = field(default_factory=list, repr=False)


def transducer_sample(k: int, s) -> TransducerSample:
    """The plant's measurements as the sensor hub samples them (sample index mod 2**16)."""
    return transducer_sample_of(s, k % SAMPLE_INDEX_MODULO)


class BenchIO:
    """Transducer hub, valve driver and power unit of one plant; see the module docstring."""

    def __init__(self, plant: PlantSimulator, *, codec: BenchCodec | None = None,
                 faults: FaultInjector | None = None, realtime: bool = False, mode: str | None = None,
                 log=sys.stderr):
        self.plant = plant
        self.codec = BenchCodec() if codec is None else codec
        self.faults = faults
        self.realtime = realtime
        self.log = log
        self.stats = PlantNodeStats(mode=mode or ("realtime" if realtime else "lockstep"))
        self.k = 0  # the sample published last (or about to be)
        self.u_v = 0.0  # what the valve driver outputs
        self.enabled = False  # the driver's output stage is on
        self.applied = (0.0, False)  # (u_v, enabled) held over the last period closed by advance()
        self.answered = False  # the command answering sample k has arrived
        self.unanswerable = False  # sample k's frames did not all reach the bus intact
        self._got_command = False  # a valid command arrived this period (the watchdog)
        self._silent = 0
        self._power_silent = 0
        self._got_power = False  # a HydraulicCommand arrived this period (the power unit's watchdog)
        self._raise_asked: tuple[str, int] | None = None  # (a higher level, the index of the frame asking for it)
        self._power_index: int | None = None  # the sample index of the last HydraulicCommand taken
        self._valve_id = self.codec.frame_id(ValveCommand)
        self._power_id = self.codec.frame_id(HydraulicCommand)
        self._decode_valve = self.codec.values_decoder(ValveCommand)

    def sample(self) -> PlantSample:
        return self.plant.sample()

    def publish(self) -> list[can.Message]:
        """Sample k's frames, as they reach the bus."""
        k = self.k
        readings = self.plant.sample()
        if self.faults is None:  # encode_sensors(transducer_sample(k, readings)), without building it
            out = list(self.codec.encode_sensor_readings(k % SAMPLE_INDEX_MODULO, readings, saturate=True))
            self.unanswerable = False
        else:
            readings = self.faults.sensors(k, readings)
            clean = list(self.codec.encode_sensors(transducer_sample(k, readings), saturate=True))
            out = self.faults.outgoing(k, clean)
            self.unanswerable = not all(any(m is c for m in out) for c in clean)
        self.answered = False
        return out

    def receive(self, msg: can.Message) -> bool:
        """One received frame; True when it is the command that answers sample k.

        Valve commands (the valve driver's, disabled ones counted apart), stale commands, power
        commands, frames that fail a check, frames lost on the way and frames for others add up
        to ``frames_in``."""
        self.stats.frames_in += 1
        if self.faults is not None and msg.arbitration_id in (self._valve_id, self._power_id):
            lost = self.faults.incoming(self.k, msg)
            if lost is None:
                self.stats.lost += 1
                if msg.arbitration_id == self._valve_id and not self.realtime and not self.answered:
                    self.unanswerable = True  # lockstep: the answer was lost on the bus
                return False
            msg = lost
        if msg.arbitration_id not in (self._valve_id, self._power_id) or msg.is_error_frame or msg.is_remote_frame:
            self.stats.ignored += 1
            return False
        if msg.arbitration_id == self._power_id:
            return self.receive_power(msg)
        values = self._decode_valve(msg)  # the codec's hot path; None: decode names the failed check
        try:
            if values is None:  # the hot path refused it: the full decode raises, naming the check
                self.codec.decode(msg)  # (were it to accept, it took the counter: check_counter refuses the repeat)
            if not self.codec.counter_is_next(msg.arbitration_id, msg.data[1] & 0x0F):
                self.codec.check_counter(msg)
        except FrameError as exc:
            return self._dropped(exc)
        return self._valve_command(ValveCommand(u_v=values[0], enable=values[1], sample_index=values[2]))

    def receive_power(self, msg: can.Message) -> bool:
        """A HydraulicCommand frame (the power unit's); False."""
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            return self._dropped(exc)
        return self._power_command(frame)

    def _power_command(self, frame: HydraulicCommand) -> bool:
        """A frame whose sample index is older than the last one taken is a replay: ignored (and
        it does not feed the watchdog). Otherwise a lower (or the same) level at once; a higher one
        only when two frames in a row ask for it, the second of a newer sample (the controller
        sends a change twice): one stray frame that passed the alive counter cannot pressurise the
        rig. After the watchdog fired, the next frame's index is taken as the new start."""
        index = frame.sample_index
        if self._power_index is not None and _is_older(index, self._power_index):
            self.stats.stale_power_commands += 1
            return False
        self.stats.power_commands += 1
        self._got_power = True
        self._power_index = index
        level, asked = frame.level, self._raise_asked
        if _POWER_ORDER[level] <= _POWER_ORDER[self.plant.supply.level]:
            self._raise_asked = None
            if level != self.plant.supply.level:
                self.plant.supply.request(level)
        elif asked is not None and asked[0] == level and _is_older(asked[1], index):
            self._raise_asked = None
            self.plant.supply.request(level)
        else:
            self._raise_asked = (level, index)
        return False

    def _dropped(self, exc: FrameError) -> bool:
        self.stats.frame_errors += 1
        if self.stats.frame_errors <= 20:
            print(f"plant: dropped a frame: {exc}", file=self.log)
        return False

    def _valve_command(self, cmd: ValveCommand) -> bool:
        current = self.k % SAMPLE_INDEX_MODULO
        previous = (self.k - 1) % SAMPLE_INDEX_MODULO
        if not cmd.enable:
            self.stats.disabled_commands += 1
            self.u_v, self.enabled, self._got_command = 0.0, False, True
            if cmd.sample_index == current and not self.answered:
                self.answered = True
                self.stats.commands += 1
                return True
            return False
        if cmd.sample_index == current and not self.answered:
            self.u_v, self.enabled, self._got_command, self.answered = cmd.u_v, True, True, True
            self.stats.commands += 1
            self.stats.enabled_commands += 1
            return True
        if self.realtime and cmd.sample_index == previous and self.k > 0:
            self.u_v, self.enabled, self._got_command = cmd.u_v, True, True  # late: the newest word on the valve
            self.stats.late_commands += 1
            return False
        self.stats.stale_commands += 1
        return False

    def frames_accounted(self) -> int:
        """The sum that must equal frames_in (every frame in exactly one counter)."""
        s = self.stats
        return (s.ignored + s.lost + s.power_commands + s.stale_power_commands + s.frame_errors
                + s.stale_commands + s.late_commands
                + s.disabled_commands + s.enabled_commands + s.sync_frames + s.enable_frames)

    def advance(self) -> None:
        """Close period k: the watchdogs, the plant faults, one plant step; then k += 1."""
        if not self.answered:
            self.stats.deadline_misses += self.realtime
        self._silent = 0 if self._got_command else self._silent + 1
        self._got_command = False
        if self._silent == DRIVER_TIMEOUT_PERIODS:
            self.stats.driver_timeouts += 1
            print(f"plant: valve driver watchdog: no command for {self._silent} periods; valve to 0", file=self.log)
        if self._silent >= DRIVER_TIMEOUT_PERIODS:
            self.u_v, self.enabled = 0.0, False
        self._power_silent = 0 if self._got_power else self._power_silent + 1
        self._got_power = False
        if self._power_silent == POWER_TIMEOUT_PERIODS:
            self._power_index = self._raise_asked = None  # the next command starts afresh (a restarted controller)
            if self.plant.supply.level != "off":
                self.stats.power_timeouts += 1
                self.plant.supply.request("off")
                print(f"plant: power unit watchdog: no HydraulicCommand for {self._power_silent} periods; "
                      f"hydraulics off", file=self.log)
        self.applied = (self.u_v, self.enabled)
        u = self.u_v if self.faults is None else self.faults.before_step(self.k, self.plant, self.u_v)
        self.plant.step(u)
        self.k += 1
        self.stats.samples = self.k
        self.stats.power_level = self.plant.supply.level


def _is_older(index: int, than: int) -> bool:
    """Sample index ``index`` comes before ``than`` (both modulo SAMPLE_INDEX_MODULO, less than
    half the range apart)."""
    return 0 < (than - index) % SAMPLE_INDEX_MODULO < SAMPLE_INDEX_MODULO // 2


class _PlantNode:
    """``fault_inbox``: a file of faults (one ``NAME[:PARAMS]`` per line, as ``--fault`` without
    the time) that SIGUSR1 injects from the next period on: the console's fault button in a
    simulated bench. The plant step stays deterministic: a fault is an input, taken between periods."""

    def __init__(self, bus: can.BusABC, io: BenchIO, *, samples: int | None, log=sys.stderr,
                 fault_inbox: str | None = None):
        self.bus, self.io, self.samples, self.log = bus, io, samples, log
        self.fault_inbox = fault_inbox
        self._stop = False
        self._inbox_signalled = False

    def request_stop(self, *_args) -> None:
        self._stop = True

    def _signal_inbox(self, *_args) -> None:
        self._inbox_signalled = True

    def _install_signals(self) -> None:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        if self.fault_inbox is not None:
            signal.signal(signal.SIGUSR1, self._signal_inbox)

    def _take_inbox(self) -> None:
        """The inbox's faults from period k on, added to the schedule (a bad line is reported, not run)."""
        from plant_sim.faults import FaultSchedule, FaultScheduleError

        self._inbox_signalled = False
        io = self.io
        now_s = io.k * io.plant.dt
        try:
            with open(self.fault_inbox, encoding="utf-8") as inbox:
                lines = [line.strip() for line in inbox if line.strip()]
            kinds = [line.partition(":") for line in lines]
            added = FaultSchedule.from_cli([f"{kind}@{now_s!r}{sep}{params}" for kind, sep, params in kinds])
            old = io.faults.schedule.faults if io.faults is not None else ()
            io.faults = FaultInjector(FaultSchedule(tuple(old) + tuple(added.faults)), dt=io.plant.dt,
                                      seed=io.faults.seed if io.faults is not None else 0)
        except (OSError, FaultScheduleError) as exc:
            print(f"plant: fault inbox {self.fault_inbox}: {exc}", file=self.log)
            return
        print(f"plant: injected at {now_s:.3f} s: {', '.join(lines)}", file=self.log)

    def _send(self, messages: list[can.Message]) -> float:
        for msg in messages:
            self.bus.send(msg)
        return time.monotonic()

    def _more(self) -> bool:
        if self._inbox_signalled:
            self._take_inbox()
        return not self._stop and (self.samples is None or self.io.k < self.samples)

    def _finish(self, start: float) -> PlantNodeStats:
        stats = self.io.stats
        stats.wall_s = time.monotonic() - start
        stats.loop_rate_hz = stats.samples / stats.wall_s if stats.wall_s > 0 else 0.0
        return stats


class LockstepPlantNode(_PlantNode):
    """One period per answered sample: deterministic whatever the timing."""

    def __init__(self, bus: can.BusABC, io: BenchIO, *, samples: int | None, resend_s: float = 1.0,
                 give_up_s: float = 60.0, log=sys.stderr, fault_inbox: str | None = None):
        super().__init__(bus, io, samples=samples, log=log, fault_inbox=fault_inbox)
        self.resend_s, self.give_up_s = resend_s, give_up_s

    def run(self) -> PlantNodeStats:
        self._install_signals()
        if getattr(self.io, "on_sync", False):
            return self._run_on_sync()
        io, stats = self.io, self.io.stats
        start = time.monotonic()
        sent_at = waiting_since = self._send(io.publish())
        while self._more():
            if io.unanswerable:
                stats.unanswerable += 1
                io.advance()
                if self._more():
                    sent_at = waiting_since = self._send(io.publish())
                continue
            msg = self.bus.recv(timeout=self.resend_s)
            now = time.monotonic()
            if msg is None or not io.receive(msg):
                if now - waiting_since > self.give_up_s:
                    raise TimeoutError(f"no command answered sample {io.k} for {self.give_up_s:.0f} s")
                if now - sent_at >= self.resend_s and not io.unanswerable:
                    stats.resends += 1
                    sent_at = self._send(io.publish())
                continue
            stats.latencies_s.append(now - sent_at)
            io.advance()
            if self._more():
                sent_at = waiting_since = self._send(io.publish())
        return self._finish(start)

    def _run_on_sync(self) -> PlantNodeStats:
        """A SYNC profile in lockstep: the controller's SYNC paces the bench. Each SYNC closes the
        period of the sample published last (one plant step with what the driver holds) and
        publishes the next; nothing is re-sent (a lost answer is the controller's to give up).

        One sample in flight: a SYNC that comes while the sample published last is still
        unanswered (a start-up SYNC the controller sent again before our answer reached it) opens
        nothing, or the bench would run a sample ahead of the controller's commands; unless the
        fault injector made that sample unanswerable (then the controller gives it up and SYNCs)."""
        io, stats = self.io, self.io.stats
        start = waiting_since = sent_at = time.monotonic()
        published = False
        while not self._stop and (self.samples is None or io.k < self.samples or not published):
            msg = self.bus.recv(timeout=self.resend_s)
            now = time.monotonic()
            if msg is None:
                if now - waiting_since > self.give_up_s:
                    raise TimeoutError(f"no SYNC for {self.give_up_s:.0f} s after sample {io.k}")
                continue
            if io.receive(msg):
                stats.latencies_s.append(now - sent_at)
            if not io.sync_requested:
                continue
            if published and not (io.answered or io.unanswerable):
                io.sync_requested = False
                stats.early_syncs += 1
                continue
            if published:
                io.advance()
                if self.samples is not None and io.k >= self.samples:
                    break
            sent_at = waiting_since = self._send(io.publish())
            published = True
        return self._finish(start)


class RealtimePlantNode(_PlantNode):
    """The wall clock sets the pace; late commands are not waited for (the driver holds).

    ``hot_margin_s``: poll without sleeping from this long before each deadline (0: sleep in the
    bus's wait up to the deadline)."""

    def __init__(self, bus: can.BusABC, io: BenchIO, *, samples: int | None, log=sys.stderr,
                 hot_margin_s: float = HOT_MARGIN_S, fault_inbox: str | None = None):
        super().__init__(bus, io, samples=samples, log=log, fault_inbox=fault_inbox)
        self.hot_margin_s = max(0.0, hot_margin_s)

    def run(self) -> PlantNodeStats:
        self._install_signals()
        io, stats = self.io, self.io.stats
        dt = io.plant.dt
        self._on_sync = getattr(io, "on_sync", False)  # the transducers answer the controller's SYNC
        start = time.monotonic()
        self._sent_at = start if self._on_sync else self._send(io.publish())
        while self._more():
            due = start + (io.k + 1) * dt
            self._receive_until(due)
            if time.monotonic() - due > dt:
                stats.overruns += 1
            io.advance()
            if self._more() and not self._on_sync:
                sleep_until(due)
                self._sent_at = self._send(io.publish())
        return self._finish(start)

    def _receive_until(self, due: float) -> None:
        """Read what arrives until the period is due (absolute deadline), and what is queued then."""
        io, stats, recv, clock, margin = self.io, self.io.stats, self.bus.recv, time.monotonic, self.hot_margin_s
        while True:
            remaining = due - clock()
            if remaining > margin:  # sleep in the bus's wait: a frame or the start of the poll phase
                msg = recv(timeout=remaining - margin)  # margin 0: up to the deadline
                if msg is None:
                    continue
            else:
                msg = recv(timeout=0.0)
                if msg is None:
                    if remaining <= 0.0:
                        break
                    continue
            if io.receive(msg):
                stats.latencies_s.append(clock() - self._sent_at)
            elif self._on_sync and io.sync_requested:
                self._sent_at = self._send(io.publish())  # the transducers' answer to SYNC


def write_stats(stats: PlantNodeStats, path: str | None) -> None:
    """The stats as one JSON object (latencies in ms), to ``path`` or stdout."""
    record = asdict(stats)
    record["latencies_ms"] = [round(x * 1e3, 4) for x in record.pop("latencies_s")]
    stats_file.write_stats(record, path)
