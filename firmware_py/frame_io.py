"""The firmware's frame handler: CAN messages in, CAN messages out, the time passed in.

:class:`FirmwareFrames` is everything the firmware does with frames, without a bus or a clock of
its own (the node in ``node.py`` adds those; the in-process runs and the fuzzer drive it
directly). Every frame is decoded and encoded by the DBC's codec. Sensor frames are tied to a
sample by their index before their alive counter is checked, so a stale frame (an index outside
[expected, expected + 8], or a second frame for a filled slot) is dropped without moving the
counter state or the partial sample of the good ones. A complete sample runs one supervisor
step and is answered by ValveCommand(sample_index=k); a repeat of the last sample (a lockstep
plant re-publishing it) gets the same answer without a second step.

Timeouts (realtime): no valid sensor sample for 3 periods while the loop is closed, no
BenchCommand for 0.5 s; lockstep: 3 missing sample indices, or a peer silent for 5 s. The fault
code says what happened in the silent interval: nothing arrived (timeout), frames failed their
CRC or counter (e2e), frames were stale or conflicting (sample_sequence); a reading outside its
DBC range with a valid CRC is sensor_range at once.

The per-sample path builds no frame objects: a sensor frame that passes its checks is decoded by
the codec's generated decoder straight to its field values (dbc/frame_values.py; any other frame,
and any frame that decoder refuses, takes the full decode, which names the failed check), joined
by the assembler as tuples, and the sample's SensorSample, ValveCommand and message are built
once. A node that wants its command out first sets ``defer_follow_up``: a sample's answer is then
the ValveCommand alone, and :meth:`FirmwareFrames.follow_up` gives the frames that follow it
(power, statuses, timing), the same frames in the same order as without.
"""

from __future__ import annotations

import sys

import can

from dbc import (
    BenchCodec,
    BenchCommand,
    BenchReference,
    ControllerStatus,
    E2ECounterError,
    E2ECrcError,
    EncodeError,
    FrameError,
    SampleAssembler,
    SampleMismatchError,
    SignalRangeError,
    ValveCommand,
)
from dbc.frames import (
    SAMPLE_INDEX_LOW_MODULO,
    SAMPLE_INDEX_MODULO,
    SENSOR_FRAME_TYPES,
    TIME_LEFT_ENDLESS,
    AmplitudeControl,
    HydraulicCommand,
    LawAdaptation,
    LoopTiming,
    ProgramStatus,
    SupervisorStatus,
)
from dbc.sample_assembly import KIND_OF
from dbc.vocabulary import BenchState, FaultCode, PowerLevel, name_of
from firmware_py.bench_states import Event
from firmware_py.controller_config import ControllerConfig
from firmware_py.detectors import mask
from firmware_py.force_loop import SensorSample
from firmware_py.loop_timing import LoopTimingHistogram
from firmware_py.program import ProgramLibrary, default_library
from firmware_py.records import record_maker
from firmware_py.supervisor import Supervisor

SENSOR_TIMEOUT_PERIODS = 3  # no valid sample for 3 periods -> fault
MAX_AHEAD = 8  # a sensor frame may run this many samples ahead of the expected one (lost samples)
STATUS_EVERY_SAMPLES = 10  # ControllerStatus + SupervisorStatus at 100 Hz with a 1 kHz loop
SLOW_EVERY_SAMPLES = 100  # LoopTiming, ProgramStatus and HydraulicCommand at 10 Hz
PROGRAM_CYCLES_MAX = (1 << 24) - 1  # ProgramStatus.ProgramCycles saturates here
FRAME_BUCKETS = ("accepted", "ignored", "crc_errors", "range_errors", "counter_errors", "unknown_frames",
                 "stale_frames", "conflicts")  # one per received frame
IDLE_STATUS_S = 0.1  # at least this often, also without samples
LOCKSTEP_PEER_TIMEOUT_S = 5.0  # lockstep: only a dead peer is a timeout
BENCH_PC_TIMEOUT_S = 0.5  # five BenchCommand periods
LOG_FIRST_ERRORS, LOG_EVERY_ERRORS = 20, 1000

# The FRAME_BUCKETS counter of a frame a decoder refused, by the check that refused it.
_REFUSAL_BUCKETS = ((SignalRangeError, "range_errors"), (E2ECrcError, "crc_errors"),
                    (E2ECounterError, "counter_errors"))


def _bucket_of(exc: FrameError) -> str:
    return next((bucket for kind, bucket in _REFUSAL_BUCKETS if isinstance(exc, kind)), "unknown_frames")


_sensor_sample = record_maker(SensorSample)  # SensorSample(*readings), built 2-3x faster
_valve_command = record_maker(ValveCommand)  # ValveCommand(u_v, enable, sample_index, f_ref)


def _clip(x: float, limit: float) -> float:
    """Status values only: keep a wild number inside the DBC range (a NaN shows as 0)."""
    if x != x:
        return 0.0
    return max(-limit, min(limit, x))


class FirmwareFrames:
    """See the module docstring. ``mode``: 'realtime' or 'lockstep' (timeouts)."""

    def __init__(self, config: ControllerConfig, *, mode: str = "realtime", fixed_point: bool = False,
                 codec: BenchCodec | None = None, log=sys.stderr, now: float = 0.0,
                 rails: dict[str, tuple[float, float]] | None = None, derived: int = 0,
                 programs: ProgramLibrary | None = None):
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode must be 'realtime' or 'lockstep', got {mode!r}")
        self.codec = BenchCodec() if codec is None else codec
        self.mode, self.dt, self.log = mode, config.dt, log
        self.sup = Supervisor(config, self.codec.sensor_rails() if rails is None else rails,
                              fixed_point=fixed_point, now=now, log=log, derived=derived,
                              programs=default_library() if programs is None else programs)
        realtime = mode == "realtime"
        self.sensor_timeout_s = SENSOR_TIMEOUT_PERIODS * config.dt if realtime else LOCKSTEP_PEER_TIMEOUT_S
        self.bench_pc_timeout_s = BENCH_PC_TIMEOUT_S if realtime else LOCKSTEP_PEER_TIMEOUT_S
        self.timing = LoopTimingHistogram(config.safety.loop_health.deadline_fraction * config.dt)
        self.assembler = SampleAssembler()
        # Frames far from the expected sample, kept apart (see _far_frame), with their messages
        self._far = SampleAssembler()
        self._far_msgs: dict[int, can.Message] = {}
        self._far_counted = 0  # far frames since the last good sample
        self.last_index: int | None = None  # unwrapped index of the last answered sample
        self.last_command = ValveCommand(u_v=0.0, enable=False, sample_index=0)
        self.samples = 0
        self.sample_started_at: float | None = None  # the first frame's bus timestamp [s]
        # Every received frame lands in exactly one of the FRAME_BUCKETS (they add up to frames_in);
        # frame_errors is the sum of the rejections; the rest count samples.
        self.stats = dict(frames_in=0, accepted=0, ignored=0, crc_errors=0, range_errors=0, counter_errors=0,
                          unknown_frames=0, stale_frames=0, conflicts=0, frame_errors=0,
                          incomplete_samples=0, stale_samples=0, repeats=0, bench_errors=0, resyncs=0)
        self._bad_e2e = self._bad_sequence = 0  # sensor frames failing E2E / out of sequence since the last good sample
        self._bad_bench = 0  # BenchCommand frames failing their checks since the last good one
        self._last_sample_time = now
        self._last_bench_time = now
        self._last_status_time = -1e9
        self._power_sent: PowerLevel | None = None
        self._power_confirm_due = False  # send the changed HydraulicCommand again after the next sample
        self._state_sent: BenchState | None = None
        self._first_out_sent = FaultCode.NONE
        self._refused_sent = None
        hydraulic, motion, force = (self.codec.frame_id(t) for t in SENSOR_FRAME_TYPES)
        self._frame_sensors = {hydraulic: mask("p_a", "p_b", "p_s"), motion: mask("x_p", "v_p", "x_v"),
                               force: mask("f_cell", "p_t")}
        self._sensor_ids = set(self._frame_sensors)
        self._bench_id = self.codec.frame_id(BenchCommand)
        # The hot path: per sensor frame id, its kind and the codec's decoder straight to its values.
        self._sensor_path = {self.codec.frame_id(t): (KIND_OF[t], self.codec.values_decoder(t))
                             for t in SENSOR_FRAME_TYPES}
        self._counter_is_next = self.codec.counter_check_fast
        self._encode_valve = self.codec.values_encoder(ValveCommand)
        self.defer_follow_up = False  # True: a sample's answer is its command; follow_up() the rest
        self._follow_up_due = False

    @property
    def state(self) -> BenchState:
        return self.sup.state

    # -- frames in ---------------------------------------------------------------------------------
    def on_message(self, msg: can.Message, now: float) -> list[can.Message]:
        """One received frame -> the frames to send in answer (often none)."""
        self.stats["frames_in"] += 1
        sensor = self._sensor_path.get(msg.arbitration_id)
        if sensor is not None:
            values = sensor[1](msg)
            if values is not None:  # a sensor frame that passed every check of decode
                return self._on_sensor_values(msg, sensor[0], values, now)
        try:
            frame = self.codec.decode(msg, check_counter=False)
        except FrameError as exc:
            return self._rejected(msg, exc, _bucket_of(exc), now)
        if isinstance(frame, SENSOR_FRAME_TYPES):
            return self._on_sensor_values(msg, KIND_OF[type(frame)], self.codec.field_values(frame), now)
        if isinstance(frame, (BenchCommand, BenchReference)):
            try:
                self.codec.check_counter(msg)
            except E2ECounterError as exc:
                return self._rejected(msg, exc, "counter_errors", now)
            self.stats["accepted"] += 1
            if isinstance(frame, BenchCommand):
                self._last_bench_time, self._bad_bench = now, 0
                self.sup.on_bench_command(frame, now)
                return self._status_if_changed()
            self.sup.on_bench_reference(frame)
            return []
        self.stats["ignored"] += 1  # our own kinds of frames from elsewhere: not ours to act on
        return []

    def _rejected(self, msg: can.Message, exc: FrameError, counter: str, now: float) -> list[can.Message]:
        self.stats["frame_errors"] += 1
        self.stats[counter] += 1
        n = self.stats["frame_errors"]
        if n <= LOG_FIRST_ERRORS or n % LOG_EVERY_ERRORS == 0:
            print(f"firmware: dropped a frame ({n} so far): {exc}", file=self.log)
        if msg.arbitration_id in self._sensor_ids:
            if isinstance(exc, SignalRangeError):
                self.sup.invalid |= self._frame_sensors[msg.arbitration_id]
                if self.sup.machine.loop_closed:
                    self.sup.fault(FaultCode.SENSOR_RANGE, str(exc), now)
                    return self._safe_now()
            else:
                self._bad_e2e += 1
        elif msg.arbitration_id == self._bench_id:
            self._bad_bench += 1
            self.stats["bench_errors"] += 1
        return []

    def _on_sensor_values(self, msg: can.Message, kind: int, values: tuple, now: float) -> list[can.Message]:
        """A sensor frame that passed its CRC and range checks, as its kind and field values."""
        stats = self.stats
        low = values[0] % SAMPLE_INDEX_LOW_MODULO
        if self.last_index is not None:
            repeat = low == self.last_index % SAMPLE_INDEX_LOW_MODULO
            ahead = (low - self.last_index - 1) % SAMPLE_INDEX_LOW_MODULO
            if not repeat and ahead > MAX_AHEAD:
                return self._far_frame(msg, kind, low, values, now)
        assembler = self.assembler
        if assembler.conflicts(kind, low):
            stats["conflicts"] += 1
            stats["frame_errors"] += 1
            self._bad_sequence += 1
            assembler.add_values(kind, low, values)  # marks the sample: it will be refused
            return []
        if not self._counter_is_next(msg.arbitration_id, msg.data[1] & 0x0F):  # else: the full check
            try:
                self.codec.check_counter(msg)
            except E2ECounterError as exc:
                return self._rejected(msg, exc, "counter_errors", now)
        stats["accepted"] += 1
        if assembler.empty:
            self.sample_started_at = msg.timestamp
        try:
            sample = assembler.add_values(kind, low, values)
        except SampleMismatchError as exc:
            stats["incomplete_samples"] += 1
            if exc.kind == "conflict":
                self._bad_sequence += 1
            self.sample_started_at = None
            if stats["incomplete_samples"] <= LOG_FIRST_ERRORS:
                print(f"firmware: dropped a sample: {exc}", file=self.log)
            return []
        if sample is None:
            return []
        return self._on_sample(sample, now)

    def _far_frame(self, msg: can.Message, kind: int, low: int, values: tuple, now: float) -> list[can.Message]:
        """A sensor frame of a sample more than MAX_AHEAD from the expected one: a stale frame (a
        replay, an old frame from a buffer) or the stream resuming after an outage. Counted stale
        and kept apart, so that the current sample's frames are not disturbed. A complete sample of
        such frames whose full index is ahead of the last is the resumed stream: it is taken (the
        index check then faults a closed loop for the samples missed), and the alive counters
        follow it. A lone replayed frame never completes a sample; an old sample replayed whole is
        behind the last and is dropped."""
        stats = self.stats
        stats["stale_frames"] += 1
        stats["frame_errors"] += 1
        self._bad_sequence += 1
        self._far_counted += 1
        far = self._far
        if far.empty:
            self._far_msgs.clear()
        try:
            sample = far.add_values(kind, low, values)
        except SampleMismatchError:
            self._far_msgs.clear()
            if not far.empty:  # the frame started a new partial sample
                self._far_msgs[kind] = msg
            return []
        self._far_msgs[kind] = msg
        if sample is None:
            return []
        msgs, self._far_msgs = self._far_msgs, {}
        resumed = self._unwrap(sample[0])
        if resumed <= self.last_index:
            return []
        stats["resyncs"] += 1
        if stats["resyncs"] <= LOG_FIRST_ERRORS:
            print(f"firmware: the sensor stream resumed at sample {resumed} after sample "
                  f"{self.last_index}", file=self.log)
        for m in msgs.values():  # the counters resynchronise on these frames
            try:
                self.codec.check_counter(m)
            except E2ECounterError:
                pass
        # The far frames since the last good sample were the stream going on without us, not out
        # of sequence: what happened is a timeout (the index check below names it).
        self._bad_sequence = max(0, self._bad_sequence - self._far_counted)
        self.assembler.clear()
        self.sample_started_at = msgs[min(msgs)].timestamp
        return self._on_sample(sample, now)

    def _on_sample(self, sample: tuple, now: float) -> list[can.Message]:
        """A complete sample (k, then the readings in dbc.frames.READINGS order) -> its answer."""
        k = sample[0]
        index = self._unwrap(k)
        if self.last_index is not None and index == self.last_index:
            self.stats["repeats"] += 1
            self.sample_started_at = None
            return self._command_frames(self.last_command)  # a repeat: same answer, no second step
        if self.last_index is not None:
            gap = index - self.last_index - 1
            if gap < 0:
                self.stats["stale_samples"] += 1
                self._bad_sequence += 1
                self.sample_started_at = None
                return []
            if gap >= SENSOR_TIMEOUT_PERIODS and self.sup.machine.loop_closed:
                self.sup.fault(self._sensor_cause(), f"{gap} sensor samples missing before sample {index}", now)
        self.last_index = index
        self._last_sample_time = now
        self._bad_e2e = self._bad_sequence = self._far_counted = 0
        self.samples += 1
        command = self.sup.on_sample(_sensor_sample(*sample[1:]), now)
        self.last_command = _valve_command(command.u_v, command.enable, k, _clip(command.f_ref, 150e3))
        out = self._command_frames(self.last_command)
        if self.defer_follow_up:
            self._follow_up_due = True
            return out
        return out + self._after_command(now)

    def follow_up(self, now: float) -> list[can.Message]:
        """With ``defer_follow_up``: the frames that follow the command just answered (power,
        statuses, timing), to send right after it; [] if there are none pending."""
        if not self._follow_up_due:
            return []
        self._follow_up_due = False
        return self._after_command(now)

    def _after_command(self, now: float) -> list[can.Message]:
        out = self._power_if_changed() or self._power_confirmation()
        if self.samples % STATUS_EVERY_SAMPLES == 0 or self.sup.machine.state != self._state_sent:
            out += self._statuses(now)
        if self.samples % SLOW_EVERY_SAMPLES == 0:
            out += self._slow()
        return out

    # -- time ----------------------------------------------------------------------------------------
    def on_timer(self, now: float) -> list[can.Message]:
        """Timeouts and the periodic frames when no samples come; call it every few periods."""
        out: list[can.Message] = []
        closed = self.sup.machine.loop_closed
        if closed and self.last_index is not None and now - self._last_sample_time > self.sensor_timeout_s:
            self.sup.fault(self._sensor_cause(), f"no valid sensor sample for {now - self._last_sample_time:.3f} s", now)
            out += self._safe_now()
        elif closed and now - self._last_bench_time > self.bench_pc_timeout_s:
            code = FaultCode.BENCH_PC_E2E if self._bad_bench else FaultCode.BENCH_PC_TIMEOUT
            self.sup.fault(code, f"no valid BenchCommand for {now - self._last_bench_time:.3f} s", now,
                           action=self.sup.config.safety.bench_pc_action)
            self._last_bench_time = now  # one trip per silence
            out += self._statuses(now)
        if now - self._last_status_time >= IDLE_STATUS_S:
            out += self._statuses(now) + self._slow()
        return out

    def answered(self, processing_s: float, now: float) -> list[can.Message]:
        """The node sent the answer to the last sample ``processing_s`` after its first frame
        arrived: count it; in realtime, too many late answers in a row are a fault."""
        self.sample_started_at = None
        self.timing.add(processing_s)
        limit = self.sup.config.safety.loop_health.late_in_a_row
        if self.mode == "realtime" and self.timing.late_in_a_row >= limit and self.sup.machine.loop_closed:
            self.sup.fault(FaultCode.LOOP_OVERRUN, f"{self.timing.late_in_a_row} answers in a row later than "
                                                   f"{self.timing.deadline_s * 1e3:.2f} ms", now)
            return self._safe_now()
        return []

    def shutdown(self, now: float) -> list[can.Message]:
        """Valve to 0 (driver disabled), hydraulics off, 'stopped': the last frames to send."""
        self.sup.machine.fire(Event.SHUTDOWN, now)
        self.sup._set_power(PowerLevel.OFF)
        return self._safe_now() + self._power_if_changed() + self._statuses(now)

    # -- frames out ----------------------------------------------------------------------------------
    def _sensor_cause(self) -> FaultCode:
        if self._bad_e2e:
            return FaultCode.SENSOR_E2E
        if self._bad_sequence:
            return FaultCode.SAMPLE_SEQUENCE
        return FaultCode.SENSOR_TIMEOUT

    def _safe_now(self) -> list[can.Message]:
        """Valve 0 with the driver disabled at once (a disabling command is applied whatever its
        index); also the answer to a repeat of the last sample."""
        index = 0 if self.last_index is None else self.last_index % SAMPLE_INDEX_MODULO
        self.last_command = ValveCommand(u_v=0.0, enable=False, sample_index=index)
        return self._command_frames(self.last_command) + self._power_if_changed() + self._statuses(0.0)

    def _power_if_changed(self) -> list[can.Message]:
        if self.sup.power == self._power_sent or not self._commands_power():
            return []
        self._power_confirm_due = True
        return [self._power_command()]

    def _power_confirmation(self) -> list[can.Message]:
        """The same HydraulicCommand once more, the sample after a change: the power unit raises
        its level only on two frames in a row asking for it, the second of a newer sample (a
        lone stray frame cannot pressurise the rig; a lower level is taken from one frame)."""
        if not self._power_confirm_due:
            return []
        self._power_confirm_due = False
        return [self._power_command()]

    def _commands_power(self) -> bool:
        """Not before the first valid sample: a firmware that is not ready does not command the
        power unit (whose own watchdog keeps it off without commands)."""
        return self.sup.state not in (BenchState.NOT_READY, BenchState.INIT) or self._power_sent is not None

    def _power_command(self) -> can.Message:
        """The power level, stamped with the newest sample's index: the power unit takes no
        command older than the last it took, so a replayed frame is refused."""
        self._power_sent = self.sup.power
        index = 0 if self.last_index is None else self.last_index % SAMPLE_INDEX_MODULO
        return self._encode(HydraulicCommand(level=name_of(self.sup.power), sample_index=index))

    def _status_if_changed(self) -> list[can.Message]:
        changed = (self.sup.state != self._state_sent or self.sup.first_out != self._first_out_sent
                   or self.sup.refused != self._refused_sent)
        return self._power_if_changed() + (self._statuses(None) if changed else [])

    def _statuses(self, now: float | None) -> list[can.Message]:
        sup = self.sup
        if now is not None:
            self._last_status_time = max(now, self._last_status_time)
        self._state_sent, self._first_out_sent, self._refused_sent = sup.state, sup.first_out, sup.refused
        out = sup.last_output if sup.machine.loop_closed else None
        cfg = sup.config
        controller = ControllerStatus(
            state=name_of(sup.state), law=cfg.law, switch=cfg.switch, feedback=cfg.feedback,
            saturated=bool(out.saturated) if out is not None else False,
            branch=int(out.branch) if out is not None else 0, fault_code=int(sup.first_out),
            error=_clip(sup.f_ref - sup.last_force if sup.machine.loop_closed else 0.0, 300e3),
            f_ref=_clip(sup.f_ref, 150e3))
        request, reason = sup.refused
        supervisor = SupervisorStatus(
            hydraulic_state=name_of(sup.power), refusal_reason=name_of(reason), refused_request=name_of(request),
            soft_limit_active=sup.soft_limit_active, trip_action=name_of(sup.trip_action),
            active_detectors=sup.present & 0xFFFFFFFF, invalid_sensors=sup.invalid & 0xFF)
        return [self._encode(controller), self._encode(supervisor)]

    def _slow(self) -> list[can.Message]:
        t = self.timing
        timing = LoopTiming(median_us=min(4095, round(t.quantile(0.5) * 1e6)),
                            p99_us=min(4095, round(t.quantile(0.99) * 1e6)),
                            max_us=min(4095, round(t.max_s * 1e6)), deadline_misses=min(65535, t.late))
        corrections = [c for c in (self._law_adaptation(), self._amplitude_control()) if c is not None]
        return ([self._encode(timing), self._encode(self._program_status())]
                + [self._encode(c) for c in corrections]
                + ([self._power_command()] if self._commands_power() else []))

    def _law_adaptation(self) -> LawAdaptation | None:
        """The ff law's k_v estimate while kv_adaptation is on, else None (not sent)."""
        sup = self.sup
        if not (sup.config.law == "ff" and sup.config.kv_adaptation.enabled):
            return None
        controller = sup.controller
        return LawAdaptation(kv_ratio=getattr(controller, "kv_ratio", 1.0),
                             kv_adapting=bool(getattr(controller, "kv_updated", False)) and sup.machine.loop_closed)

    def _amplitude_control(self) -> AmplitudeControl | None:
        """The program's amplitude control while it has one, else None (not sent)."""
        amplitude = self.sup.amplitude
        if amplitude is None:
            return None
        return AmplitudeControl(mode=amplitude.mode, amplitude_gain=amplitude.g,
                                mean_correction=_clip(amplitude.d, 150e3), phase_lead=amplitude.phase)

    def _program_status(self) -> ProgramStatus:
        runner = self.sup.runner
        if runner is None:
            return ProgramStatus(state="idle")
        left = runner.time_left_s
        return ProgramStatus(state=name_of(runner.state), program_id=self.sup.program_id,
                             cycles=min(runner.cycles, PROGRAM_CYCLES_MAX),
                             time_left_s=TIME_LEFT_ENDLESS if left is None else min(TIME_LEFT_ENDLESS, round(left)))

    def _encode(self, value) -> can.Message:
        try:
            return self.codec.encode(value)
        except EncodeError as exc:  # refused by the DBC's strict encoding: never a wrong value
            print(f"firmware: cannot encode {type(value).__name__}: {exc}", file=self.log)
            raise

    def _command_frames(self, command: ValveCommand) -> list[can.Message]:
        """The frames that carry ``command`` to the valve driver (here: the one ValveCommand)."""
        return [self._encode_command(command)]

    def _encode_command(self, command: ValveCommand) -> can.Message:
        """:meth:`_encode` of a ValveCommand, through the codec's hot path (the same message)."""
        try:
            return self._encode_valve((command.u_v, command.enable, command.sample_index, command.f_ref))
        except EncodeError as exc:  # refused by the DBC's strict encoding: never a wrong value
            print(f"firmware: cannot encode ValveCommand: {exc}", file=self.log)
            return self.codec.encode(ValveCommand(u_v=0.0, enable=False, sample_index=command.sample_index))

    def _unwrap(self, wire_index: int) -> int:
        if self.last_index is None:
            return wire_index
        delta = (wire_index - self.last_index) % SAMPLE_INDEX_MODULO
        if delta > SAMPLE_INDEX_MODULO // 2:
            delta -= SAMPLE_INDEX_MODULO
        return self.last_index + delta
