"""A HIL run: firmware and plant as separate processes on a CAN bus, recorded and scored.

The runner starts the firmware and the plant as child processes on the bus (SocketCAN vcan0
where it is up, else a fresh channel of the local bus), plays the bench PC (BenchCommand +
BenchReference every 100 ms: hydraulic power, law, reference, enable; that frame is also the
heartbeat), records every frame with python-can's loggers, and stops everything at the end, on
an error, or when interrupted.

Order of a run: recorder -> firmware -> bench PC requests power and the loop -> the firmware
reports the request pending (no sample yet) -> plant. The plant starts last so that sample 0 is
the loop's first sample, as in ``hil sim``; in lockstep the whole run is then deterministic.

What the run reports beside the tracking figures: the firmware's latched faults (first-out,
when, the action), the valve driver's watchdog closures, the firmware's per-sample processing
time and late answers, the plant's deadline misses. :func:`run_problems` says what makes a run
a failed one (the CLI exits non-zero).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from benchio.bus_spec import BusSpec, open_bus, parse_bus, socketcan_status
from benchio.cpu_awake import check_idle_poller_mode
from benchio.realtime import no_gc_pauses
from dbc import BenchCodec, BenchCommand, BenchReference
from firmware_py.controller_config import ControllerConfig
from firmware_py.resolved_config import write_resolved_config
from hil.bench_pc import BenchPC
from hil.bus_log import BusRecord, bus_load_percent, read_record, trace_of
from hil.closed_loop import Trace, controller_config_for
from hil.metrics import compute_metrics
from hil.processes import ChildDied, ProcessGroup, RunError
from hil.recorder import BusRecorder
from hil.scenarios import Scenario
from benchio.bench_file import BAR, load_bench
from plant_sim.faults import FaultSchedule

__all__ = ["BusRunResult", "RunError", "resolve_bus", "run_on_bus", "run_problems", "write_json"]



@dataclass(frozen=True)
class BusRunResult:
    metrics: dict
    trace: Trace
    record: BusRecord
    plant_stats: dict
    firmware_stats: dict


def resolve_bus(text: str | None) -> tuple[BusSpec, str]:
    """``auto``: vcan0 when it exists and is up, else a fresh channel of the local bus."""
    spec = parse_bus(text or "auto")
    if spec is not None:
        return spec, f"{spec} (as asked)"
    ok, why = socketcan_status()
    if ok:
        return BusSpec("socketcan", "vcan0"), f"socketcan:vcan0 ({why})"
    channel = f"hil-{os.getpid()}-{time.monotonic_ns() % 1_000_000}"
    return BusSpec("local", channel), f"local:{channel} (the local bus; SocketCAN not usable: {why})"


def bench_frames(scenario: Scenario, cfg) -> tuple[BenchCommand, BenchReference]:
    """The bench PC's request for a scenario: power high, the loop ACTIVE on its test program."""
    pid = getattr(scenario.reference, "program_id", None)
    if pid is None:
        raise RunError(f"scenario {scenario.name}: its reference is not a test program file the firmware can load")
    command = BenchCommand(enable=True, law=cfg.law, switch=cfg.switch, feedback=cfg.feedback,
                           reference_mode="scenario", scenario_id=pid, hydraulic_request="high")
    return command, BenchReference(amplitude=0.0, frequency=1.0, offset=0.0)


def _pending(recorder: BusRecorder) -> bool:
    """The firmware has the bench PC's request and waits for the first sample (or has faulted)."""
    sup, status = recorder.supervisor, recorder.status
    if status is not None and status.state.startswith("fault"):
        return True
    return sup is not None and sup.refused_request == "enable" and sup.refusal_reason == "not_ready"


def _run_processes(scenario: Scenario, spec: BusSpec, mode: str, supply: float, n_samples: int,
                   fixed_point: bool, recorder: BusRecorder, command: BenchCommand,
                   reference: BenchReference, faults: list[str], seed: int, cfg: ControllerConfig,
                   profile: str | None = None, record_path: str | None = None,
                   idle_poller: str = "auto") -> tuple[dict, dict]:
    """Start recorder, firmware, bench PC and plant; run; stop them all. (plant stats, firmware stats)."""
    dt = cfg.dt
    # Real time on a 2-core bench PC: firmware and plant each on a core of its own (the runner,
    # a normal-priority process, takes what is left); both poll the bus without sleeping shortly
    # before their deadlines (their defaults). The figures: benchmarks/bench_hil.py.
    # Each keeps its CPU awake between periods as --idle-poller says (benchio/cpu_awake.py).
    awake = ("--idle-poller", idle_poller)
    realtime_firmware_args, realtime_plant_args = ("--cpu", "1", *awake), ("--cpu", "0", *awake)
    with ProcessGroup() as children:
        notifier = rec_bus = bench_pc = None
        try:
            bus_arg = str(spec)
            rec_bus = open_bus(spec)
            notifier = can.Notifier(rec_bus, [recorder], timeout=0.05)

            fw_stats_path = children.path("firmware-stats.json")
            # The firmware gets the configuration this run was built with, as a file (resolved_config.py).
            resolved = write_resolved_config(cfg, children.path("controller.json"))
            recorder_child = None
            if record_path is not None:  # the bench PC's data acquisition, a listener of its own (daq/)
                recorder_child = children.python("recorder", "daq", "record", "--bus", bus_arg, "--out",
                                                 str(record_path), "--resolved-config", str(resolved),
                                                 "--program", scenario.reference.path, "--until-firmware-stops",
                                                 "--mode", mode, *(["--profile", str(profile)] if profile else []))
                _wait_for(lambda: "recording" in recorder_child.stderr_tail(), children, timeout=30.0,
                          what="the recorder to open the bus")
            fw_args = ["--bus", bus_arg, "--mode", mode, "--resolved-config", str(resolved), "--stats", fw_stats_path,
                       "--program", scenario.reference.path]  # the test program it plays, by its id
            profile_args = ["--profile", str(profile)] if profile else []
            fw_args += profile_args
            if fixed_point:
                fw_args.append("--fixed-point")
            if mode == "realtime":  # it stops after the plant's last sample (the bus then goes silent)
                fw_args += ["--samples", str(n_samples), *realtime_firmware_args]
            firmware = children.python("firmware", "firmware_py", *fw_args)
            firmware.expected_exit = mode == "realtime"
            bench_pc = BenchPC(rec_bus, command, reference, recorder)
            bench_pc.start()
            _wait_for(lambda: _pending(recorder), children, timeout=30.0,
                      what="the firmware to report the bench PC's request pending", also=bench_pc.check)
            if recorder.status is not None and recorder.status.state.startswith("fault"):
                raise RunError(f"the firmware faulted before the plant started (fault "
                               f"{recorder.status.fault_code}): {firmware.stderr_tail()}")

            stats_path = children.path("plant-stats.json")
            plant_args = ["--bus", bus_arg, "--mode", mode, "--bench", scenario.bench_file,
                          "--supply-bar", repr(supply / BAR), "--rate-hz", repr(1.0 / dt),
                          "--samples", str(n_samples), "--stats", str(stats_path), "--seed", str(seed), *faults,
                          *profile_args]
            for name, factor in scenario.plant_factors:  # the plant's deviations from its datasheet
                plant_args += ["--plant-factor", f"{name}={factor!r}"]
            if mode == "realtime":
                plant_args += realtime_plant_args
            plant = children.python("plant", "plant_sim", "serve", *plant_args)
            limit = 60.0 + n_samples * (0.05 if mode == "lockstep" else 2.0 * dt)
            try:
                children.wait(plant, timeout=limit, also=bench_pc.check)
            except TimeoutError as exc:
                raise RunError(f"{exc}: {plant.stderr_tail()}") from exc
            children.stop(firmware)
            if firmware.proc.returncode != 0:
                raise ChildDied(firmware)
            # The firmware's last frame is its 'stopped' status: once the recorder has it, it has
            # every frame before it too (one bus, one order). The bench PC's recorder ends at the
            # same frame and closes its file: from now on its exit (with status 0) is expected.
            if recorder_child is not None:
                recorder_child.expected_exit = True
            _wait_for(lambda: recorder.status is not None and recorder.status.state == "stopped",
                      children, timeout=20.0, what="the recorder to see the firmware's last frame")
            if recorder_child is not None:
                try:  # a listener may be behind by its backlog (an emulated VM: tens of seconds)
                    children.wait(recorder_child, timeout=30.0 + n_samples * 0.05)
                except TimeoutError as exc:
                    raise RunError(f"{exc}: {recorder_child.stderr_tail()}") from exc
            return json.loads(Path(stats_path).read_text()), json.loads(Path(fw_stats_path).read_text())
        finally:
            if bench_pc is not None:
                bench_pc.stop()
            if notifier is not None:
                notifier.stop()
            recorder.stop()
            if rec_bus is not None:
                rec_bus.shutdown()


def run_on_bus(scenario: Scenario, *, bus: str | None = "auto", mode: str = "lockstep",
               duration_s: float | None = None, supply_pa: float | None = None, law: str | None = None,
               fixed_point: bool = False, log_path: Path | str | None = None, faults: list[str] = (),
               fault_file: str | None = None, seed: int = 0, announce=print,
               profile: str | None = None, record_path: Path | str | None = None,
               idle_poller: str = "auto") -> BusRunResult:
    """Run ``scenario`` with firmware and plant as processes on a bus; see the module docstring.
    ``idle_poller`` (real time): the nodes' --idle-poller (auto, on, off; benchio/cpu_awake.py)."""
    check_idle_poller_mode(idle_poller)
    supply = scenario.supply_pa if supply_pa is None else float(supply_pa)
    cfg = controller_config_for(scenario, law=law, supply_pa=supply)
    dt = cfg.dt
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    n_samples = round(duration / dt)
    if n_samples < 1:
        raise RunError(f"duration {duration} s is shorter than one control period")
    FaultSchedule.from_cli(list(faults))  # refuse a bad --fault here, naming it
    if fault_file:
        FaultSchedule.from_toml(fault_file)
    command, reference = bench_frames(scenario, cfg)
    spec, why = resolve_bus(bus)
    announce(f"bus: {why}")

    codec = BenchCodec()
    recorder = BusRecorder(codec, log_path)
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)  # cleanup runs on SIGTERM too
    try:
        fault_args = [a for f in faults for a in ("--fault", f)] + (["--fault-file", str(fault_file)]
                                                                      if fault_file else [])
        # In real time this process's own garbage collector must not pause it: a full collection of
        # a large heap (a test session's: 0.5 s for 8 million objects) would hold the bench PC's
        # heartbeat thread off the GIL long enough for the firmware's bench_pc_timeout.
        with no_gc_pauses() if mode == "realtime" else contextlib.nullcontext():
            plant_stats, fw_stats = _run_processes(scenario, spec, mode, supply, n_samples, fixed_point, recorder,
                                                   command, reference, fault_args, seed, cfg, profile,
                                                   None if record_path is None else str(record_path), idle_poller)
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    if profile:
        from benchio.io_profile import load_profile
        from hil.profile_record import read_profile_record

        rig = load_profile(profile)
        record = read_profile_record(recorder.messages, rig, dt=dt, lockstep=mode == "lockstep")
    else:
        record = read_record(recorder.messages, codec)
    bench = load_bench(scenario.bench_file)
    if record.first_enabled is None:
        raise RunError("the loop never ran: no enabled valve command was recorded "
                       f"(firmware: {fw_stats.get('first_out')}, trips {fw_stats.get('trips')})")
    trace = trace_of(record, scenario, config=cfg, supply_pa=supply, area_a=bench.area_a,
                     area_b=bench.area_b, reference=scenario.reference(dt), fixed_point=fixed_point)
    trips = fw_stats.get("trips", [])
    loop_ended = trips[0]["sample"] * dt if trips else None
    metrics = compute_metrics(trace, scenario, loop_ended_at_s=loop_ended)
    latencies = record.latencies_s() * 1e3
    sample_gap_s, command_gap_s = record.longest_gaps_s()
    # A lockstep plant waits for every answer, so it misses no deadline by construction; how many
    # answers took longer than a period is reported beside it (late_answers), in both modes.
    metrics.update(
        bus=str(spec) if not spec.is_fallback else f"{spec} (no SocketCAN here)",
        mode=mode,
        frames=record.frames,
        frame_errors=record.frame_errors,
        bus_load_percent=round(bus_load_percent(record, dt=dt, mode=mode, bitrate=rig.bitrate if profile else
                                                1_000_000, profile=profile is not None), 3),
        deadline_misses=int(plant_stats["deadline_misses"]),
        late_answers=int(np.count_nonzero(latencies > dt * 1e3)),
        loop_rate_hz=round(plant_stats["loop_rate_hz"], 2),
        samples=plant_stats["samples"],
        wall_s=round(plant_stats["wall_s"], 3),
        driver_timeouts=int(plant_stats["driver_timeouts"]),
        plant_overruns=int(plant_stats["overruns"]),
        longest_gap_ms={"samples": round(sample_gap_s * 1e3, 3), "commands": round(command_gap_s * 1e3, 3)},
        firmware_state=fw_stats["state"],
        first_out=fw_stats["first_out"],
        trips=trips,
        firmware_timing_us=fw_stats["timing"],
        faults_injected=list(faults) + ([f"file {fault_file}"] if fault_file else []),
    )
    if record.kv_ratio is not None and cfg.law == "ff" and cfg.kv_adaptation.enabled:
        metrics["kv_ratio_end"] = round(record.kv_ratio, 4)  # as the bus carried it (LawAdaptation)
    if record.amplitude is not None:  # as the bus carried them (AmplitudeControl)
        metrics["amplitude_control"] = record.amplitude.mode
        metrics["amplitude_gain_end"] = round(record.amplitude.amplitude_gain, 4)
        metrics["mean_correction_end_n"] = round(record.amplitude.mean_correction, 1)
        if record.amplitude.mode == "amplitude_phase":
            metrics["phase_lead_end_deg"] = round(math.degrees(record.amplitude.phase_lead), 3)
    if latencies.size:
        metrics.update(latency_ms_median=round(float(np.median(latencies)), 4),
                       latency_ms_p99=round(float(np.percentile(latencies, 99)), 4),
                       latency_ms_p999=round(float(np.percentile(latencies, 99.9)), 4),
                       latency_ms_max=round(float(latencies.max()), 4))
    else:
        metrics.setdefault("omitted", {})["latency_ms_median"] = "no command answered a recorded sample"
    return BusRunResult(metrics=metrics, trace=trace, record=record, plant_stats=plant_stats,
                        firmware_stats=fw_stats)


def run_problems(metrics: dict, *, expect_fault: set[str] | None = None) -> list[str]:
    """Why a run failed, in words (empty: it passed).

    A run fails if the firmware latched a fault it was not expected to (``expect_fault``: the
    first-out names that make the run pass; None: no fault expected), if an expected fault did
    not come, or if the valve driver's watchdog closed the valve without a latched fault. A figure
    left out for another reason (a run too short to score) is reported, not a failure.
    """
    problems = []
    if "loop_never_closed" in metrics:
        problems.append(f"the loop never closed: {metrics['loop_never_closed']}")
    first_out = metrics.get("first_out", "none")
    trips = metrics.get("trips", [])
    if expect_fault is None:
        if first_out != "none":
            t = trips[0] if trips else {}
            problems.append(f"the firmware latched fault {first_out} ({t.get('action', '?')}) at sample "
                            f"{t.get('sample', '?')}: {t.get('detail', '')}")
    elif first_out == "none":
        problems.append(f"the expected fault ({', '.join(sorted(expect_fault)) or 'any'}) was not detected")
    elif expect_fault and first_out not in expect_fault:
        problems.append(f"the firmware latched {first_out}, not the expected {', '.join(sorted(expect_fault))}")
    if metrics.get("driver_timeouts") and first_out == "none":
        problems.append(f"the valve driver's watchdog closed the valve {metrics['driver_timeouts']} time(s)")
    return problems


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _wait_for(condition, children: ProcessGroup, *, timeout: float, what: str, also=None) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        children.check()
        if also is not None:
            also()
        if time.monotonic() > deadline:
            tails = "; ".join(f"{c.name}: {c.stderr_tail(5)}" for c in children.children if c.stderr_tail(5))
            raise RunError(f"timed out after {timeout:.0f} s waiting for {what}" + (f" ({tails})" if tails else ""))
        time.sleep(0.02)


def write_json(metrics: dict, path: Path | str) -> None:
    with open(path, "w") as handle:
        json.dump(metrics, handle, indent=2, allow_nan=False)
        handle.write("\n")


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: python -m hil run SCENARIO")
