"""From the recorded frames of a bus run back to a trace, its timing and its load.

Everything is decoded with the DBC's codec (no byte is read by hand). Sample k's measurements are
its three sensor frames; the command that answers it is the first ValveCommand echoing k. Indices
travel mod 2**16 and are unwrapped here in arrival order. Timestamps are those of the bus (the
fallback server or the SocketCAN socket), so the latency is measured on one clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np

from dbc import BenchCodec, FrameError, SampleAssembler, TransducerSample, ValveCommand
from dbc.frames import AmplitudeControl, LawAdaptation, SampleIndexUnwrapper, SensorForce, SensorHydraulic, SensorMotion
from hil.busload import bus_load, frame_bits_worst_case
from firmware_py.controller_config import ControllerConfig
from firmware_py.force_loop import feedback_force
from hil.closed_loop import Trace
from hil.scenarios import Scenario


@dataclass(frozen=True)
class BusRecord:
    """The run as the bus saw it, per unwrapped sample index k (sorted)."""

    samples: dict[int, TransducerSample]  # measurements of sample k (its last publication)
    sample_time: dict[int, float]  # bus time of the last SensorForce of k before its answer [s]
    commands: dict[int, ValveCommand]  # the first command answering k
    command_time: dict[int, float]  # its bus time [s]
    frames: int
    loop_bits: int  # worst-case bits of the sensor frames and commands (repeats left out)
    other_bits: int  # worst-case bits of every other frame (status, bench PC, bad frames)
    frame_errors: int
    repeats: int  # samples published again (lockstep, while the answer was awaited)
    first_enabled: int | None  # the sample the loop started at
    kv_ratio: float | None = None  # the last LawAdaptation's k_v / k_vC estimate (None: none was sent)
    amplitude: AmplitudeControl | None = None  # the last AmplitudeControl frame (None: none was sent)

    def latencies_s(self) -> np.ndarray:
        keys = [k for k in self.commands if k in self.sample_time]
        return np.array([self.command_time[k] - self.sample_time[k] for k in keys])

    def longest_gaps_s(self) -> tuple[float, float]:
        """The longest bus-time gaps between consecutive samples and between consecutive commands
        [s] (0 with fewer than two): a process the machine stopped for several periods shows here."""
        def longest(times: dict[int, float]) -> float:
            t = np.sort(np.fromiter(times.values(), dtype=float))
            return float(np.diff(t).max()) if t.size > 1 else 0.0

        return longest(self.sample_time), longest(self.command_time)


def read_record(messages: list[can.Message], codec: BenchCodec | None = None) -> BusRecord:
    """Decode every recorded frame (E2E CRC checked; counters not, a recorder joins late)."""
    codec = BenchCodec() if codec is None else codec
    assembler = SampleAssembler()
    unwrap_sample, unwrap_command = SampleIndexUnwrapper(), SampleIndexUnwrapper()
    samples: dict[int, TransducerSample] = {}
    sample_time: dict[int, float] = {}
    commands: dict[int, ValveCommand] = {}
    command_time: dict[int, float] = {}
    bits = errors = 0
    first_enabled = None
    sensor_bits = repeats = other_bits = 0
    kv_ratio = amplitude = None
    for msg in messages:
        frame_bits = frame_bits_worst_case(len(msg.data), extended=msg.is_extended_id)
        try:
            frame = codec.decode(msg, check_counter=False)
        except FrameError:
            errors += 1
            other_bits += frame_bits
            continue
        if isinstance(frame, (SensorHydraulic, SensorMotion, SensorForce)):
            sensor_bits += frame_bits  # counted once the sample is known to be new
            try:
                sample = assembler.add(frame)
            except FrameError:
                errors += 1
                other_bits += sensor_bits
                sensor_bits = 0
                continue
            if sample is not None:
                k = unwrap_sample(sample.sample_index)
                if k in samples:
                    repeats += 1  # a lockstep plant re-publishing an unanswered sample
                else:
                    bits += sensor_bits
                if k not in commands:  # a re-publication before the answer replaces the earlier one
                    samples[k] = sample
                    sample_time[k] = msg.timestamp
                sensor_bits = 0
        elif isinstance(frame, ValveCommand):
            k = unwrap_command(frame.sample_index)
            if k not in commands:
                bits += frame_bits
                commands[k] = frame
                command_time[k] = msg.timestamp
                if frame.enable and first_enabled is None:
                    first_enabled = k
        else:
            other_bits += frame_bits
            if isinstance(frame, LawAdaptation):
                kv_ratio = frame.kv_ratio
            elif isinstance(frame, AmplitudeControl):
                amplitude = frame
    return BusRecord(samples=samples, sample_time=sample_time, commands=commands, command_time=command_time,
                     frames=len(messages), loop_bits=bits, other_bits=other_bits, frame_errors=errors,
                     repeats=repeats, first_enabled=first_enabled, kv_ratio=kv_ratio,
                     amplitude=amplitude)


def trace_of(record: BusRecord, scenario: Scenario, *, config: ControllerConfig, supply_pa: float,
             area_a: float, area_b: float, reference, fixed_point: bool = False) -> Trace:
    """The bus run as a :class:`Trace` from the loop's first sample on, as ``hil sim`` makes one.

    ``reference``: the scenario's reference (not yet started); it is started bumplessly from the
    force measured in the first enabled sample, exactly as the firmware does (``config``: the
    firmware's controller configuration). ``area_a``, ``area_b``: the plant's, for F_L (eq 4.25).
    Signals the bus does not carry (flows, integrator, ...) are NaN.
    """
    if record.first_enabled is None:
        raise ValueError("no enabled valve command was recorded: the loop never ran")
    k0, dt = record.first_enabled, config.dt
    ks = [k for k in sorted(record.samples) if k >= k0 and k in record.commands]
    s = [record.samples[k] for k in ks]
    p_a = np.array([x.p_a for x in s])
    p_b = np.array([x.p_b for x in s])
    f_l = p_a * area_a - p_b * area_b
    f_cell = np.array([x.f_cell for x in s])
    f_fb = np.array([feedback_force(x, config) for x in s])
    ref = reference.start_from(float(f_fb[0])) if ks else reference
    refs = [ref.value(k - k0) for k in ks]
    f_ref = np.array([r[0] for r in refs])
    u_v = np.array([record.commands[k].u_v if record.commands[k].enable else 0.0 for k in ks])
    nan = np.full(len(ks), np.nan)
    return Trace(
        scenario=scenario.name, law=config.law, dt=dt, supply_pa=supply_pa, fixed_point=fixed_point,
        t=np.array([(k - k0) * dt for k in ks]), f_ref=f_ref, f_ref_rate=np.array([r[1] for r in refs]),
        f_l=f_l, f_cell=f_cell, f_fb=f_fb, error=f_ref - f_fb, u_v=u_v, u_ctrl=u_v, u_unsat=u_v,
        x_v=np.array([x.x_v for x in s]), x_p=np.array([x.x_p for x in s]), v_p=np.array([x.v_p for x in s]),
        p_a=p_a, p_b=p_b, p_s=np.array([x.p_s for x in s]), q_a=nan, q_ref=nan, q_ff=nan, integrator=nan,
        branch=np.zeros(len(ks), dtype=np.int8), saturated=np.abs(u_v) >= 1.0,
        fault=np.array([0 if record.commands[k].enable else 1 for k in ks], dtype=np.int32),
    )


def bus_load_percent(record: BusRecord, *, dt: float, mode: str, bitrate: int = 1_000_000,
                     profile: bool = False) -> float:
    """Worst-case bus load of the run at the nominal loop rate [%].

    Realtime: every recorded frame over the run's bus time. Lockstep: the wall time is the host's,
    not the bench's, so the loop's frames count per control period and the frames that are sent
    on a clock (status, bench PC) at the rates the DBC gives them.
    """
    periods = len(record.commands)
    if periods == 0:
        return 0.0
    if mode == "realtime":
        times = list(record.sample_time.values()) + list(record.command_time.values())
        span = max(times) - min(times) + dt
        return 100.0 * (record.loop_bits + record.other_bits) / (span * bitrate)
    clocked = sum(f.percent for f in bus_load().frames if f.cycle_s > dt * 1.0001 and not
                  (profile and f.name in ("SensorHydraulic", "SensorMotion", "SensorForce", "ValveCommand")))
    return 100.0 * record.loop_bits / (periods * dt * bitrate) + clocked
