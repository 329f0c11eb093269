"""The firmware on the bus: sensor frames in, the force loop, the valve command out.

This is the outer layer: the one place in the firmware that reads a clock (for timeouts only) and
does I/O. Every frame is decoded and encoded by the DBC's codec (``dbc.BenchCodec``), E2E checks
included. What the node does, per received frame:

- SensorHydraulic / SensorMotion / SensorForce: assembled into one sample; a complete sample k
  runs one control step and sends ValveCommand(sample_index=k). A repeat of the last sample
  (a lockstep plant re-publishing it) is answered with the same command, without a second step.
- BenchCommand (the bench PC's heartbeat, 10 Hz) and BenchReference: enable/disable, law,
  compensator switching, feedback and the reference. Enabling starts the force loop at the next
  sample, bumplessly from the force measured in it.
- A frame that fails its checks (CRC, counter, length, range) is dropped and counted.

Safe state: u_v = 0 with the driver disabled whenever the node is not running the loop: in
standby, on a latched fault (non-finite or out-of-range sample, no valid sensor sample for 3
periods, bench PC silent for too long), and on SIGINT/SIGTERM before a clean exit.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from dataclasses import dataclass

import can

from dbc import (
    BenchCodec,
    BenchCommand,
    BenchReference,
    ControllerStatus,
    EncodeError,
    FrameError,
    SampleAssembler,
    TransducerSample,
    ValveCommand,
)
from dbc.frames import SAMPLE_INDEX_MODULO, SensorForce, SensorHydraulic, SensorMotion
from firmware_py.controller_config import ControllerConfig
from firmware_py.force_loop import (
    FAULT_NONE,
    FAULT_NOT_FINITE,
    FAULT_OUT_OF_RANGE,
    SensorSample,
    feedback_force,
    make_controller,
)
from firmware_py.reference_programs import ReferenceSelectionError, reference_from_bench

# Fault codes of the DBC's ControllerStatus.FaultCode value table.
FAULT_SENSOR_TIMEOUT = 1
FAULT_SENSOR_RANGE = 3
FAULT_NON_FINITE = 4
FAULT_BENCH_PC_TIMEOUT = 5
FAULT_CONFIG = 7
FAULT_OTHER = 255  # an internal error: out of sequence sample, an exception in the loop
_CONTROL_FAULTS = {FAULT_NOT_FINITE: FAULT_NON_FINITE, FAULT_OUT_OF_RANGE: FAULT_SENSOR_RANGE}

SENSOR_TIMEOUT_PERIODS = 3  # issue 4: no valid sample for 3 periods -> u_v = 0 and a fault
STATUS_EVERY_SAMPLES = 10  # ControllerStatus at 100 Hz with a 1 kHz loop (its DBC cycle time)
STATUS_IDLE_PERIOD_S = 0.1  # at least this often, also without samples (before the plant runs)
LOCKSTEP_PEER_TIMEOUT_S = 5.0  # lockstep: only a dead peer is a timeout
BENCH_PC_TIMEOUT_S = 0.5  # realtime: five BenchCommand periods
LOG_FIRST_ERRORS, LOG_EVERY_ERRORS = 20, 1000  # dropped-frame messages: the first ones, then a count


@dataclass(frozen=True, kw_only=True)
class Timeouts:
    """Wall-clock limits of the outer loop [s]."""

    sensor_s: float  # no valid sensor sample for this long while running -> fault
    bench_pc_s: float  # no valid BenchCommand for this long while running -> fault

    @classmethod
    def for_mode(cls, mode: str, dt: float) -> "Timeouts":
        if mode == "realtime":
            return cls(sensor_s=SENSOR_TIMEOUT_PERIODS * dt, bench_pc_s=BENCH_PC_TIMEOUT_S)
        # Lockstep: the plant waits for us, so time between samples is the host's, not the
        # bench's; only a dead peer is caught here (missing samples are caught by index).
        return cls(sensor_s=LOCKSTEP_PEER_TIMEOUT_S, bench_pc_s=LOCKSTEP_PEER_TIMEOUT_S)


def sensors_of(sample: TransducerSample) -> SensorSample:
    """The control step's input from the three sensor frames' sample (both SI)."""
    return SensorSample(p_a=sample.p_a, p_b=sample.p_b, p_s=sample.p_s, p_t=sample.p_t, x_p=sample.x_p,
                        v_p=sample.v_p, x_v=sample.x_v, f_cell=sample.f_cell)


class FirmwareNode:
    """The controller node: python-can bus in, python-can bus out, one control step per sample."""

    def __init__(self, bus: can.BusABC, base_config: ControllerConfig, *, mode: str = "realtime",
                 fixed_point: bool = False, codec: BenchCodec | None = None, log=sys.stderr):
        self.bus = bus
        self.base_config = base_config
        self.config = base_config
        self.mode = mode
        self.fixed_point = fixed_point
        self.codec = BenchCodec() if codec is None else codec
        self.timeouts = Timeouts.for_mode(mode, base_config.dt)
        self.log = log
        self.assembler = SampleAssembler()
        self.state = "standby"
        self.fault_code = 0
        self.controller = None
        self.reference = None
        self.k0: int | None = None  # sample index (unwrapped) at which the loop started
        self.last_index: int | None = None  # unwrapped index of the last answered sample
        self.last_command = ValveCommand(u_v=0.0, enable=False, sample_index=0)
        self.last_output = None
        self.bench_command: BenchCommand | None = None
        self.bench_reference = BenchReference(amplitude=0.0, frequency=1.0, offset=0.0)
        self.frame_errors = 0
        self.samples = 0
        self._stop = False
        self._enable_was_low = True  # arming needs a rising edge of Enable (none yet: armed by the first)
        now = time.monotonic()
        self._last_sample_time = now
        self._last_bench_time = now
        self._last_status_time = 0.0
        self._f_ref = 0.0

    # -- outer loop --------------------------------------------------------------------------------
    def request_stop(self, *_args) -> None:
        self._stop = True

    def run(self) -> int:
        """Serve until SIGINT/SIGTERM; then valve to 0, a last status frame, exit status 0."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        status = 0
        try:
            self._send_status()
            while not self._stop:
                msg = self.bus.recv(timeout=0.05 if self.state != "running" else self.timeouts.sensor_s / 2)
                now = time.monotonic()
                if msg is not None:
                    self.handle(msg, now)
                self.check_timeouts(now)
                if now - self._last_status_time >= STATUS_IDLE_PERIOD_S:  # no samples: keep reporting
                    self._send_status()
        except Exception as exc:  # a bug must still end in the safe state, and say so
            self._fault(FAULT_OTHER, f"internal error: {exc.__class__.__name__}: {exc}")
            status = 1
        finally:
            self.shutdown()
        return status

    def shutdown(self) -> None:
        """Valve to 0 (driver disabled) and a 'stopped' status, as the last frames sent."""
        self.state = "stopped"
        self._command_safe()
        self._send_status()

    # -- frames ------------------------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> None:
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            self.frame_errors += 1
            if self.frame_errors <= LOG_FIRST_ERRORS or self.frame_errors % LOG_EVERY_ERRORS == 0:
                print(f"firmware: dropped a frame ({self.frame_errors} so far): {exc}", file=self.log)
            if exc.frame in ("SensorHydraulic", "SensorMotion", "SensorForce"):
                self.assembler.clear()
            return
        if isinstance(frame, (SensorHydraulic, SensorMotion, SensorForce)):
            try:
                sample = self.assembler.add(frame)
            except FrameError as exc:
                self.frame_errors += 1
                print(f"firmware: dropped a sample: {exc}", file=self.log)
                return
            if sample is not None:
                self._last_sample_time = now
                self.on_sample(sample)
        elif isinstance(frame, BenchCommand):
            self._last_bench_time = now
            self.on_bench_command(frame, now)
        elif isinstance(frame, BenchReference):
            self.bench_reference = frame

    def on_bench_command(self, cmd: BenchCommand, now: float) -> None:
        """Enable arms on a rising edge only: after a fault reset (or a disable) the bench PC must
        send Enable = 0 once before Enable = 1 runs the loop again."""
        self.bench_command = cmd
        if cmd.reset_fault and self.state == "fault":
            self.state, self.fault_code = "standby", 0
            self._enable_was_low = False
            print("firmware: fault reset by the bench PC", file=self.log)
        if not cmd.enable:
            self._enable_was_low = True
            if self.state == "running":
                self._enter_standby("disabled by the bench PC")
        elif self.state == "standby" and self._enable_was_low:
            self._enable_was_low = False
            self._arm(cmd, now)

    def _enter_standby(self, why: str) -> None:
        self.state = "standby"
        print(f"firmware: {why}; valve to 0", file=self.log)
        self._command_safe()

    def _command_safe(self) -> None:
        """Valve to 0, driver disabled, now; also the answer to a repeat of the last sample."""
        index = 0 if self.last_index is None else self.last_index
        self.last_command = ValveCommand(u_v=0.0, enable=False, sample_index=index % SAMPLE_INDEX_MODULO)
        self._send(self.last_command)

    def _arm(self, cmd: BenchCommand, now: float) -> None:
        """Enable: build the law the bench PC selected; it starts at the next sample."""
        try:
            self.config = self.base_config.with_changes(law=cmd.law, switch=cmd.switch, feedback=cmd.feedback)
            self.controller = make_controller(self.config, fixed_point=self.fixed_point)
            ref = self.bench_reference
            self.reference = reference_from_bench(
                cmd.reference_mode, amplitude=ref.amplitude, frequency=ref.frequency, offset=ref.offset,
                cycles=cmd.cycles, ramp_time=cmd.ramp_time, scenario_id=cmd.scenario_id, dt=self.config.dt)
        except (ValueError, ReferenceSelectionError) as exc:
            self._fault(FAULT_CONFIG, f"cannot enable: {exc}")
            return
        self.k0 = None
        self.state = "running"
        self._last_sample_time = now
        print(f"firmware: enabled, law {cmd.law}, reference {cmd.reference_mode}", file=self.log)

    def on_sample(self, sample: TransducerSample) -> None:
        index = self._unwrap(sample.sample_index)
        if self.last_index is not None and index == self.last_index:
            self._send(self.last_command)  # a repeat: same answer, no second step
            return
        if self.state == "running" and self.k0 is not None and self.last_index is not None:
            gap = index - self.last_index - 1
            if gap < 0:
                self.last_index = index
                self._fault(FAULT_OTHER, f"sample {index} out of sequence after sample {index - gap - 1}")
            elif gap >= SENSOR_TIMEOUT_PERIODS:
                self._fault(FAULT_SENSOR_TIMEOUT, f"{gap} sensor samples missing before sample {index}")
        self.last_index = index
        self.samples += 1
        wire = sample.sample_index
        u_v = self._control(sample, index) if self.state == "running" else 0.0
        if self.state == "running":
            self.last_command = ValveCommand(u_v=u_v, enable=True, sample_index=wire)
            self._send(self.last_command)
        else:  # standby, or the step latched a fault
            self._command_safe()
        if self.samples % STATUS_EVERY_SAMPLES == 0:
            self._send_status()

    def _control(self, sample: TransducerSample, index: int) -> float:
        sensors = sensors_of(sample)
        if self.k0 is None:  # first sample after enable: bumpless start from the measured force
            self.k0 = index
            f_start = feedback_force(sensors, self.config)
            if not math.isfinite(f_start):
                self._fault(FAULT_NON_FINITE, "non-finite force in the first sample")
                return 0.0
            self.controller.reset(f_measured=f_start)
            self.reference = self.reference.start_from(f_start)
        f_ref, f_ref_rate = self.reference.value(index - self.k0)
        out = self.controller.step(sensors, f_ref, f_ref_rate)
        self.last_output, self._f_ref = out, f_ref
        if out.fault != FAULT_NONE:
            self._fault(_CONTROL_FAULTS.get(out.fault, FAULT_OTHER), f"control step fault {out.fault} at sample {index}")
            return 0.0
        if not -1.0 <= out.u_v <= 1.0:  # NaN fails this too: the last guard before the valve
            self._fault(FAULT_OTHER, f"control step gave u_v = {out.u_v!r} at sample {index}")
            return 0.0
        return out.u_v

    # -- timeouts and faults -----------------------------------------------------------------------
    def check_timeouts(self, now: float) -> None:
        if self.state != "running":
            return
        if self.k0 is not None and now - self._last_sample_time > self.timeouts.sensor_s:
            self._fault(FAULT_SENSOR_TIMEOUT, f"no valid sensor sample for {now - self._last_sample_time:.3f} s")
        elif now - self._last_bench_time > self.timeouts.bench_pc_s:
            self._fault(FAULT_BENCH_PC_TIMEOUT, f"no bench PC command for {now - self._last_bench_time:.3f} s")

    def _fault(self, code: int, why: str) -> None:
        """Latch a fault: valve to 0 now, 'fault' in the status until the bench PC resets it."""
        if self.state == "fault":
            return
        self.state, self.fault_code = "fault", code
        print(f"firmware: FAULT {code}: {why}; valve to 0", file=self.log)
        self._command_safe()
        self._send_status()

    # -- sending -----------------------------------------------------------------------------------
    def _unwrap(self, wire_index: int) -> int:
        if self.last_index is None:
            return wire_index
        delta = (wire_index - self.last_index) % SAMPLE_INDEX_MODULO
        if delta > SAMPLE_INDEX_MODULO // 2:
            delta -= SAMPLE_INDEX_MODULO
        return self.last_index + delta

    def _send(self, value) -> None:
        try:
            msg = self.codec.encode(value)
        except EncodeError as exc:  # refused by the DBC's strict encoding
            print(f"firmware: cannot encode {type(value).__name__}: {exc}", file=self.log)
            if not isinstance(value, ValveCommand) or (value.u_v == 0.0 and not value.enable):
                return
            value = ValveCommand(u_v=0.0, enable=False, sample_index=value.sample_index)
            msg = self.codec.encode(value)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            print(f"firmware: cannot send {type(value).__name__}: {exc}", file=self.log)

    def _send_status(self) -> None:
        self._last_status_time = time.monotonic()
        out = self.last_output
        running = self.state == "running" and out is not None
        status = ControllerStatus(
            state=self.state, law=self.config.law, switch=self.config.switch, feedback=self.config.feedback,
            saturated=bool(out.saturated) if running else False,
            branch=int(out.branch) if running else 0, fault_code=self.fault_code,
            error=_clip(out.error if running else 0.0, 300e3), f_ref=_clip(self._f_ref if running else 0.0, 150e3))
        self._send(status)


def _clip(x: float, limit: float) -> float:
    """Status values only: keep a wild number inside the DBC range (a NaN shows as 0)."""
    if x != x:
        return 0.0
    return max(-limit, min(limit, x))
