"""A HIL run: firmware and plant as separate processes on a CAN bus, recorded and scored.

The runner starts what the run needs (the fallback bus server where SocketCAN is absent, the
firmware, the plant) as child processes, plays the bench PC (BenchCommand + BenchReference every
100 ms: law, reference, enable; that frame is also the heartbeat), records every frame with
python-can's loggers, and stops everything at the end, on an error, or when interrupted.

Order of a run: bus -> recorder -> firmware -> bench PC enables the loop -> the firmware reports
'running' -> plant. The plant starts last so that sample 0 is the loop's first sample, as in
``hil sim``; in lockstep the whole run is then deterministic.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from dbc import BenchCodec, BenchCommand, BenchReference
from firmware_py.reference_programs import program_id
from hil.bench_pc import BenchPC
from hil.bus_config import BusSpec, open_bus, socketcan_status
from hil.bus_log import BusRecord, bus_load_percent, read_record, trace_of
from hil.closed_loop import Trace, controller_config_for
from hil.metrics import compute_metrics
from hil.processes import ChildDied, ProcessGroup, RunError
from hil.recorder import BusRecorder

__all__ = ["BusRunResult", "RunError", "resolve_bus", "run_on_bus", "write_json"]
from hil.scenarios import Scenario
from plant_sim.bench_file import BAR, load_bench

_PASSED_AS_FRAMES = ("law", "switch", "feedback")  # the bench PC selects these over the bus


@dataclass(frozen=True)
class BusRunResult:
    metrics: dict
    trace: Trace
    record: BusRecord
    plant_stats: dict


def resolve_bus(text: str | None) -> tuple[BusSpec | None, str]:
    """``auto``: vcan0 when it exists and is up, else the fallback bus (None: start one)."""
    from hil.bus_config import parse_bus

    spec = parse_bus(text or "auto")
    if spec is not None:
        return spec, f"{spec} (as asked)"
    ok, why = socketcan_status()
    if ok:
        return BusSpec("socketcan", "vcan0"), f"socketcan:vcan0 ({why})"
    return None, f"fallback bus: python-can-remote server on 127.0.0.1 (SocketCAN not usable: {why})"


def _bench_frames(scenario: Scenario, cfg) -> tuple[BenchCommand, BenchReference]:
    try:
        pid = program_id(scenario.reference)
    except ValueError as exc:
        raise RunError(f"scenario {scenario.name}: its reference is not one the firmware has preloaded") from exc
    command = BenchCommand(enable=True, law=cfg.law, switch=cfg.switch, feedback=cfg.feedback,
                           reference_mode="scenario", scenario_id=pid)
    return command, BenchReference(amplitude=0.0, frequency=1.0, offset=0.0)


def _changes_for_firmware(scenario: Scenario) -> list[str]:
    """The scenario's controller changes as the firmware's ``--change KEY=VALUE`` (SI; gains by field)."""
    args = []
    for key, value in scenario.controller_changes:
        if key in _PASSED_AS_FRAMES:
            continue
        if dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                args += ["--change", f"{key}.{f.name}={getattr(value, f.name)!r}"]
        else:
            args += ["--change", f"{key}={value!r}" if isinstance(value, float) else f"{key}={value}"]
    return args


def _run_processes(scenario: Scenario, spec: BusSpec | None, mode: str, cfg, supply: float, n_samples: int,
                   fixed_point: bool, recorder: BusRecorder, command: BenchCommand,
                   reference: BenchReference) -> tuple[dict, BusSpec]:
    """Start bus, recorder, firmware, bench PC and plant; run; stop them all. (stats, bus)."""
    dt = cfg.dt
    with ProcessGroup() as children:
        notifier = rec_bus = bench_pc = None
        try:
            if spec is None:
                server = children.python("can-server", "hil.fallback_bus",
                                         *(["--realtime"] if mode == "realtime" else []), stdout=_PIPE)
                url = _first_line(server.proc, timeout=20.0)
                if not url.startswith("ws://"):
                    children.check()
                    raise RunError(f"the fallback bus server did not start: {server.stderr_tail()}")
                spec = BusSpec("remote", url)
            bus_arg = str(spec)
            rec_bus = open_bus(spec)
            notifier = can.Notifier(rec_bus, [recorder], timeout=0.05)

            fw_args = ["--bus", bus_arg, "--mode", mode, "--bench", scenario.bench_file,
                       *_changes_for_firmware(scenario)]
            if fixed_point:
                fw_args.append("--fixed-point")
            firmware = children.python("firmware", "firmware_py", *fw_args)
            bench_pc = BenchPC(rec_bus, command, reference, recorder)
            bench_pc.start()
            _wait_for(lambda: recorder.status is not None and recorder.status.state in ("running", "fault"),
                      children, timeout=30.0, what="the firmware to report 'running'", also=bench_pc.check)
            if recorder.status.state == "fault":
                raise RunError(f"the firmware faulted on enable (fault code {recorder.status.fault_code}): "
                               f"{firmware.stderr_tail()}")

            stats_path = children.path("plant-stats.json")
            plant_args = ["--bus", bus_arg, "--mode", mode, "--bench", scenario.bench_file,
                          "--supply-bar", repr(supply / BAR), "--rate-hz", repr(1.0 / dt),
                          "--samples", str(n_samples), "--stats", str(stats_path)]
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
            # every frame before it too (one bus, one order).
            _wait_for(lambda: recorder.status is not None and recorder.status.state == "stopped",
                      children, timeout=20.0, what="the recorder to see the firmware's last frame")
            return json.loads(Path(stats_path).read_text()), spec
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
               fixed_point: bool = False, log_path: Path | str | None = None,
               announce=print) -> BusRunResult:
    """Run ``scenario`` with firmware and plant as processes on a bus; see the module docstring."""
    cfg = controller_config_for(scenario, law=law)
    dt = cfg.dt
    supply = scenario.supply_pa if supply_pa is None else float(supply_pa)
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    n_samples = round(duration / dt)
    if n_samples < 1:
        raise RunError(f"duration {duration} s is shorter than one control period")
    command, reference = _bench_frames(scenario, cfg)
    spec, why = resolve_bus(bus)
    announce(f"bus: {why}")

    codec = BenchCodec()
    recorder = BusRecorder(codec, log_path)
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)  # cleanup runs on SIGTERM too
    try:
        plant_stats, spec = _run_processes(scenario, spec, mode, cfg, supply, n_samples, fixed_point, recorder,
                                           command, reference)
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    record = read_record(recorder.messages, codec)
    bench = load_bench(scenario.bench_file)
    trace = trace_of(record, scenario, config=cfg, supply_pa=supply, area_a=bench.area_a,
                     area_b=bench.area_b, reference=scenario.reference(dt), fixed_point=fixed_point)
    metrics = compute_metrics(trace, scenario)
    latencies = record.latencies_s() * 1e3
    # A lockstep plant waits for every answer, so it misses no deadline by construction; how many
    # answers took longer than a period is reported beside it (late_answers), in both modes.
    late_answers = int(np.count_nonzero(latencies > dt * 1e3))
    metrics.update(
        bus=str(spec) if not spec.is_fallback else f"fallback ({spec})",
        mode=mode,
        frames=record.frames,
        frame_errors=record.frame_errors,
        bus_load_percent=round(bus_load_percent(record, dt=dt, mode=mode), 3),
        latency_ms_median=_round(float(np.median(latencies))) if latencies.size else math.nan,
        latency_ms_p99=_round(float(np.percentile(latencies, 99))) if latencies.size else math.nan,
        deadline_misses=int(plant_stats["deadline_misses"]),
        late_answers=late_answers,
        loop_rate_hz=round(plant_stats["loop_rate_hz"], 2),
        samples=plant_stats["samples"],
        wall_s=round(plant_stats["wall_s"], 3),
    )
    return BusRunResult(metrics=metrics, trace=trace, record=record, plant_stats=plant_stats)


_PIPE = -1  # subprocess.PIPE


def _round(x: float) -> float:
    return round(x, 4)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _first_line(proc, timeout: float) -> str:
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(proc.stdout.readline().decode().strip()), daemon=True)
    reader.start()
    reader.join(timeout)
    return result[0] if result else ""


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
        json.dump(metrics, handle, indent=2)
        handle.write("\n")


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: python -m hil run SCENARIO")
