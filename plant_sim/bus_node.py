"""The plant as the bench on the bus: valve driver in, transducer frames out (``plant_sim serve``).

It receives ValveCommand frames, runs the model one period per sample, and publishes each sample
as the three sensor frames (quantised by the DBC's scaling, clipped at the transducers' ranges).
Two ways to keep time:

- :class:`LockstepPlantNode`: sample k+1 exists only once the command answering sample k has
  arrived; a run is then deterministic whatever the OS does. An unanswered sample is re-published
  after ``resend_s`` (before the controller is enabled, or if a frame was lost).
- :class:`RealtimePlantNode`: the wall clock sets the pace; a command that is late is not waited
  for: the valve driver holds the last one it got (and applies a late one when it comes), as a
  real one does, and the miss is counted.

A driver-disabled command (enable = 0) means a spring-centred valve: u_v = 0.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from dataclasses import asdict, dataclass, field

import can

from dbc import BenchCodec, FrameError, TransducerSample, ValveCommand
from dbc.frames import SAMPLE_INDEX_MODULO
from plant_sim.simulator import PlantSample, PlantSimulator


@dataclass
class PlantNodeStats:
    """What the plant saw of the controller: printed as JSON at exit (``--stats``)."""

    mode: str
    samples: int = 0  # periods simulated
    commands: int = 0  # commands that answered the current sample
    deadline_misses: int = 0  # realtime: periods whose command had not arrived in time
    resends: int = 0  # lockstep: samples re-published while waiting
    frame_errors: int = 0
    stale_commands: int = 0  # commands answering another sample than the current one
    overruns: int = 0  # realtime: periods where the plant itself started late
    driver_timeouts: int = 0  # realtime: times the valve driver closed the valve for lack of commands
    wall_s: float = 0.0
    loop_rate_hz: float = 0.0
    latencies_s: list[float] = field(default_factory=list, repr=False)


def transducer_sample(k: int, s: PlantSample) -> TransducerSample:
    """The plant's measurements as the sensor hub samples them (sample index mod 2**16)."""
    return TransducerSample(sample_index=k % SAMPLE_INDEX_MODULO, p_a=s.p_a, p_b=s.p_b, p_s=s.p_s, p_t=s.p_t,
                            x_p=s.x_p, v_p=s.v_p, x_v=s.x_v, f_cell=s.f_cell)


class _PlantNode:
    def __init__(self, bus: can.BusABC, plant: PlantSimulator, *, samples: int | None,
                 codec: BenchCodec | None = None, log=sys.stderr):
        self.bus = bus
        self.plant = plant
        self.samples = samples
        self.codec = BenchCodec() if codec is None else codec
        self.log = log
        self.u_v = 0.0
        self._stop = False

    def request_stop(self, *_args) -> None:
        self._stop = True

    def _install_signals(self) -> None:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)

    def publish(self, k: int) -> float:
        """Send sample k's three sensor frames; returns the send time (monotonic clock)."""
        for msg in self.codec.encode_sensors(transducer_sample(k, self.plant.sample()), saturate=True):
            self.bus.send(msg)
        return time.monotonic()

    def valve_command(self, msg: can.Message, stats: PlantNodeStats) -> ValveCommand | None:
        """The ValveCommand in ``msg`` if it is one and passes its checks; None otherwise."""
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            stats.frame_errors += 1
            if stats.frame_errors <= 20:
                print(f"plant: dropped a frame: {exc}", file=self.log)
            return None
        return frame if isinstance(frame, ValveCommand) else None

    def command_for(self, msg: can.Message, k: int, stats: PlantNodeStats) -> ValveCommand | None:
        """The ValveCommand in ``msg`` if it answers sample k; None for anything else."""
        frame = self.valve_command(msg, stats)
        if frame is not None and frame.sample_index != k % SAMPLE_INDEX_MODULO:
            stats.stale_commands += 1
            return None
        return frame

    @staticmethod
    def valve_signal(cmd: ValveCommand) -> float:
        return cmd.u_v if cmd.enable else 0.0


class LockstepPlantNode(_PlantNode):
    """One period per answered sample: deterministic whatever the timing."""

    def __init__(self, *args, resend_s: float = 1.0, give_up_s: float = 60.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.resend_s = resend_s
        self.give_up_s = give_up_s

    def run(self) -> PlantNodeStats:
        self._install_signals()
        stats = PlantNodeStats(mode="lockstep")
        start = time.monotonic()
        k = 0
        sent_at = self.publish(k)
        waiting_since = sent_at
        while not self._stop and (self.samples is None or k < self.samples):
            msg = self.bus.recv(timeout=self.resend_s)
            now = time.monotonic()
            cmd = None if msg is None else self.command_for(msg, k, stats)
            if cmd is None:
                if now - waiting_since > self.give_up_s:
                    raise TimeoutError(f"no command answered sample {k} for {self.give_up_s:.0f} s")
                if now - sent_at >= self.resend_s:
                    stats.resends += 1
                    sent_at = self.publish(k)
                continue
            stats.commands += 1
            stats.latencies_s.append(now - sent_at)
            self.u_v = self.valve_signal(cmd)
            self.plant.step(self.u_v)
            k += 1
            stats.samples = k
            if self.samples is None or k < self.samples:
                sent_at = waiting_since = self.publish(k)
        stats.wall_s = time.monotonic() - start
        stats.loop_rate_hz = stats.samples / stats.wall_s if stats.wall_s > 0 else 0.0
        return stats


DRIVER_TIMEOUT_PERIODS = 3  # the valve driver's watchdog: no valid command for this long -> u_v = 0


class RealtimePlantNode(_PlantNode):
    """The wall clock sets the pace; late commands are not waited for (the driver holds them).

    The valve driver has a watchdog, as a real one does: without any valid command for
    ``DRIVER_TIMEOUT_PERIODS`` periods (a dead or hung controller) it closes the valve, u_v = 0.
    """

    def run(self) -> PlantNodeStats:
        self._install_signals()
        stats = PlantNodeStats(mode="realtime")
        dt = self.plant.dt
        start = time.monotonic()
        k = 0
        sent_at = self.publish(k)
        answered = False
        silent_periods = 0
        while not self._stop and (self.samples is None or k < self.samples):
            due = start + (k + 1) * dt
            got_command = False
            while True:  # read what arrives until the period is due (at least one look)
                remaining = due - time.monotonic()
                msg = self.bus.recv(timeout=max(remaining, 0.0))
                if msg is None:
                    if remaining <= 0.0:
                        break
                    continue
                cmd = self.valve_command(msg, stats)
                if cmd is None:
                    continue
                self.u_v = self.valve_signal(cmd)  # the driver applies the newest command it gets
                got_command = True
                if cmd.sample_index == k % SAMPLE_INDEX_MODULO and not answered:
                    answered = True
                    stats.commands += 1
                    stats.latencies_s.append(time.monotonic() - sent_at)
                else:
                    stats.stale_commands += 1
            if not answered:
                stats.deadline_misses += 1  # hold the last command, as the valve driver does
            silent_periods = 0 if got_command else silent_periods + 1
            if silent_periods == DRIVER_TIMEOUT_PERIODS:
                stats.driver_timeouts += 1
                print(f"plant: valve driver watchdog: no command for {silent_periods} periods; valve to 0",
                      file=self.log)
            if silent_periods >= DRIVER_TIMEOUT_PERIODS:
                self.u_v = 0.0
            if time.monotonic() - due > dt:
                stats.overruns += 1
            self.plant.step(self.u_v)
            k += 1
            stats.samples = k
            answered = False
            if self.samples is None or k < self.samples:
                sent_at = self.publish(k)
        stats.wall_s = time.monotonic() - start
        stats.loop_rate_hz = stats.samples / stats.wall_s if stats.wall_s > 0 else 0.0
        return stats


def write_stats(stats: PlantNodeStats, path: str | None) -> None:
    """The stats as one JSON object (latencies in ms), to ``path`` or stdout."""
    record = asdict(stats)
    record["latencies_ms"] = [round(x * 1e3, 4) for x in record.pop("latencies_s")]
    text = json.dumps(record)
    if path:
        with open(path, "w") as handle:
            handle.write(text + "\n")
    else:
        print(text)
