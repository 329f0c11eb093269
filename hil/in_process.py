"""The firmware and the bench in one process, frame for frame, on a virtual clock.

The firmware's frame handler (:class:`~firmware_py.frame_io.FirmwareFrames`: codec, sample
assembly, supervisor, force loop) and the bench's I/O (:class:`~plant_sim.bus_node.BenchIO`:
transducers, valve driver, power unit, the fault injector) exchange the very CAN frames they
exchange on a bus, in lockstep order with no transport delay, at t_k = k dt. Nothing reads a
clock; the same inputs give the same bits. This is ``hil sim``, the fault campaign's in-process
matrix and what a lockstep bus run must equal sample for sample.

Per period k: the bench PC's frames (every 100 ms), the sensor frames of sample k (through the
fault injector), the firmware's answers routed to the bench, the firmware's timer, then one plant
step with what the valve driver holds.
"""

from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass, field

import can
import numpy as np

from dbc import BenchCodec, BenchCommand, BenchReference, ValveCommand
from dbc.vocabulary import BenchState, FaultCode
from firmware_py.controller_config import ControllerConfig
from firmware_py.frame_io import FirmwareFrames
from hil.closed_loop import Trace
from benchio.bench_file import BenchParameters
from plant_sim.bus_node import BenchIO
from plant_sim.faults import FaultInjector, FaultSchedule
from plant_sim.hydraulic_power import HydraulicPowerUnit
from plant_sim.simulator import PlantSimulator

BENCH_PC_PERIOD_S = 0.1  # BenchCommand / BenchReference cycle (DBC)


@dataclass
class InProcessRun:
    """A finished run: the trace (plant truth and the firmware's view), the states, the trips."""

    trace: Trace
    states: np.ndarray  # BenchState per sample (after the sample's step)
    received: dict[str, np.ndarray]  # the readings the firmware computed with (SI), per sample
    got_sample: np.ndarray  # bool: the firmware had a complete new sample in this period
    invalid: np.ndarray  # the supervisor's invalid-reading bits per sample
    present: np.ndarray  # the detectors' ActiveDetectors bits per sample
    enabled: np.ndarray  # bool: the valve driver held an enabled command over the period
    commanded: np.ndarray  # the u_v the firmware sent last, after the sample (0 when disabled)
    first_out: FaultCode
    trips: list  # the supervisor's TripRecords
    firmware_stats: dict
    plant_stats: dict
    log: str = ""
    frames: list[can.Message] = field(default_factory=list, repr=False)  # every frame, if recorded


class InProcessBench:
    """One bench and its firmware, stepped a period at a time; see the module docstring."""

    def __init__(self, config: ControllerConfig, bench: BenchParameters, *, command: BenchCommand,
                 reference: BenchReference, faults: FaultSchedule | None = None, fixed_point: bool = False,
                 seed: int = 0, power: str = "high", record_frames: bool = False, log=None, profile=None,
                 programs=None):
        self.dt = config.dt
        self.log = io.StringIO() if log is None else log
        plant = PlantSimulator(bench, dt=self.dt, supply=HydraulicPowerUnit(bench, level=power))
        faulty = faults is not None and bool(faults.faults)
        self.on_sync = profile is not None and profile.closed_by == "sync"
        if profile is None or profile.closed_by == "index":
            injector = FaultInjector(faults, dt=self.dt, seed=seed) if faulty else None
            self.bench = BenchIO(plant, faults=injector, realtime=False, mode="in-process", log=self.log)
            self.firmware = FirmwareFrames(config, mode="realtime", fixed_point=fixed_point, log=self.log,
                                           programs=programs)
        else:
            from firmware_py.profile_frames import ProfileFrames
            from plant_sim.profile_bench_io import ProfileBenchIO, profile_fault_injector

            injector = profile_fault_injector(faults, profile, dt=self.dt, seed=seed) if faulty else None
            self.bench = ProfileBenchIO(plant, profile, faults=injector, realtime=False, mode="in-process",
                                        log=self.log)
            self.firmware = ProfileFrames(config, profile, mode="realtime", fixed_point=fixed_point, log=self.log,
                                          programs=programs)
        self.pc_codec = BenchCodec()
        self.command, self.reference = command, reference
        self.record = [] if record_frames else None
        self.k = 0
        self._pc_every = round(BENCH_PC_PERIOD_S / self.dt)
        # The bench PC's start: Enable low first (the firmware arms only on a rise it has seen).
        self._to_firmware([self.pc_codec.encode(dataclasses.replace(command, enable=False))], 0.0)

    def _deliver(self, messages: list[can.Message], now: float) -> None:
        for msg in messages:
            msg.timestamp = now
            if self.record is not None:
                self.record.append(msg)
            self.bench.receive(msg)

    def _to_firmware(self, messages: list[can.Message], now: float) -> None:
        for msg in messages:
            msg.timestamp = now
            if self.record is not None:
                self.record.append(msg)
            self._deliver(self.firmware.on_message(msg, now), now)

    def set_command(self, command: BenchCommand, reference: BenchReference | None = None) -> None:
        """The bench PC's next request (sent at once, then every 100 ms)."""
        self.command = command
        if reference is not None:
            self.reference = reference
        self._send_bench_pc(self.k * self.dt)

    def _send_bench_pc(self, now: float) -> None:
        self._to_firmware([self.pc_codec.encode(self.reference), self.pc_codec.encode(self.command)], now)

    def step(self) -> ValveCommand:
        """One period; returns the command the valve driver holds over it."""
        now = self.k * self.dt
        if self.k % self._pc_every == 0:
            self._send_bench_pc(now)
        if self.on_sync:
            self._deliver(self.firmware.sync(now), now)  # the SYNC master's SYNC; the transducers answer
        self._to_firmware(self.bench.publish(), now)
        self._deliver(self.firmware.on_timer(now + 0.5 * self.dt), now + 0.5 * self.dt)
        held = self.bench.u_v
        self.bench.advance()
        self.k += 1
        return held


def run_in_process(config: ControllerConfig, bench: BenchParameters, *, command: BenchCommand,
                   reference: BenchReference, n_samples: int, scenario: str = "", faults: FaultSchedule | None = None,
                   fixed_point: bool = False, seed: int = 0, record_frames: bool = False,
                   commands: dict[int, BenchCommand] | None = None, profile=None,
                   programs=None) -> InProcessRun:
    """Run ``n_samples`` periods; ``commands`` changes the bench PC's request at given samples;
    ``profile``: a rig's I/O profile (benchio.io_profile) in place of the bench DBC's frames."""
    rig = InProcessBench(config, bench, command=command, reference=reference, faults=faults,
                         fixed_point=fixed_point, seed=seed, record_frames=record_frames, profile=profile,
                         programs=programs)
    sup = rig.firmware.sup
    names = ("t", "f_ref", "f_ref_rate", "f_l", "f_cell", "f_fb", "error", "u_v", "u_ctrl", "u_unsat",
             "x_v", "x_p", "v_p", "p_a", "p_b", "p_s", "q_a", "q_ref", "q_ff", "integrator", "branch",
             "saturated", "fault", "kv_ratio")
    rows, states, seen, extra = [], [], [], []
    area_a, area_b = bench.area_a, bench.area_b
    from firmware_py.detectors import SENSOR_NAMES

    for k in range(n_samples):
        if commands and k in commands:
            rig.set_command(commands[k])
        truth = rig.bench.plant.sample()
        before = rig.firmware.samples
        u_v = rig.step()
        s = sup._inputs.s
        seen.append(tuple(getattr(s, n) for n in SENSOR_NAMES) if s is not None else (np.nan,) * len(SENSOR_NAMES))
        last = rig.firmware.last_command
        extra.append((rig.firmware.samples > before, sup.invalid, sup.present, rig.bench.applied[1],
                      last.u_v if last.enable else 0.0))
        out = sup.last_output if sup.machine.loop_closed else None
        f_fb = sup.last_force
        # the program's reference (before its amplitude control, as the bus run scores it)
        f_ref, f_ref_rate = sup.f_program, sup.f_program_rate
        rows.append((k * rig.dt, f_ref, f_ref_rate, truth.p_a * area_a - truth.p_b * area_b, truth.f_cell,
                     f_fb, f_ref - f_fb if out is not None else 0.0, u_v,
                     out.u_v if out is not None else 0.0, out.u_unsat if out is not None else 0.0,
                     truth.x_v, truth.x_p, truth.v_p, truth.p_a, truth.p_b, truth.p_s, truth.q_a,
                     out.q_ref if out is not None else 0.0, out.q_ff if out is not None else 0.0,
                     out.integrator if out is not None else 0.0, out.branch if out is not None else 0,
                     out.saturated if out is not None else False, int(sup.first_out),
                     getattr(sup.controller, "kv_ratio", 1.0)))
        states.append(int(sup.state))
    cols = {name: np.array(c, dtype=float) for name, c in zip(names, zip(*rows))} if rows else \
        {name: np.zeros(0) for name in names}
    cols["branch"] = cols["branch"].astype(np.int8)
    cols["saturated"] = cols["saturated"].astype(bool)
    cols["fault"] = cols["fault"].astype(np.int32)
    trace = Trace(scenario=scenario, law=command.law, dt=rig.dt, supply_pa=bench.p_s, fixed_point=fixed_point,
                  **cols)
    from dataclasses import asdict

    received = {n: np.array(c, dtype=float) for n, c in zip(SENSOR_NAMES, zip(*seen))} if seen else {}
    got, invalid, present, enabled, commanded = (np.array(c) for c in zip(*extra)) if extra else (np.zeros(0),) * 5
    return InProcessRun(trace=trace, states=np.array(states, dtype=np.int8), first_out=sup.first_out,
                        received=received, got_sample=got.astype(bool), invalid=invalid.astype(np.int64),
                        present=present.astype(np.int64), enabled=enabled.astype(bool),
                        commanded=commanded.astype(float),
                        trips=list(sup.trips), firmware_stats=dict(rig.firmware.stats),
                        plant_stats=asdict(rig.bench.stats), log=rig.log.getvalue(),
                        frames=rig.record or [])


def active_from_start(states: np.ndarray) -> bool:
    """True if the loop was ACTIVE from the first sample on and never left it."""
    return bool(states.size) and bool(np.all(states == BenchState.ACTIVE))


def run_scenario(scenario, *, supply_pa: float | None = None, law: str | None = None, fixed_point: bool = False,
                 faults: FaultSchedule | None = None, duration_s: float | None = None, seed: int = 0,
                 record_frames: bool = False, profile=None) -> InProcessRun:
    """A named scenario (hil.scenarios) in process: the bench PC asks for power and the loop."""
    from hil.bus_run import bench_frames
    from hil.closed_loop import controller_config_for
    from hil.scenarios import plant_bench, programs_of

    supply = scenario.supply_pa if supply_pa is None else float(supply_pa)
    config = controller_config_for(scenario, law=law, supply_pa=supply)
    bench = plant_bench(scenario, supply)
    command, reference = bench_frames(scenario, config)
    n = round((scenario.duration_s if duration_s is None else duration_s) / config.dt)
    return run_in_process(config, bench, command=command, reference=reference, n_samples=n, scenario=scenario.name,
                          faults=faults, fixed_point=fixed_point, seed=seed, record_frames=record_frames,
                          profile=profile, programs=programs_of(scenario))
