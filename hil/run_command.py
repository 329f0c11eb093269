"""``python -m hil run SCENARIO``: firmware and plant as processes on a CAN bus (the main job)."""

from __future__ import annotations

import argparse
import math
import sys

from benchio.bench_file import BAR
from benchio.cpu_awake import IDLE_POLLER_MODES
from hil.run_arguments import add_fault_arguments, add_scenario_arguments, checked_scenario, fault_lines, outcome

DEFAULT_SCENARIO = "ff-sine"
_LOG_SUFFIXES = (".log", ".blf", ".asc")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser, default_scenario=DEFAULT_SCENARIO)
    parser.add_argument("--bus", default="auto",
                        help="auto (vcan0 if up, else a fresh channel of the local bus), socketcan:CHANNEL, "
                             "local:CHANNEL or remote:URL")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--idle-poller", choices=IDLE_POLLER_MODES, default="auto",
                        help="real time: how the firmware and the plant keep their CPUs from halting between "
                             "periods (auto: an idle-class spinning process only in a virtual machine without a "
                             "cpuidle driver; benchio/cpu_awake.py; default %(default)s)")
    parser.add_argument("--duration", type=float, help="run length [s] (default: the scenario's)")
    parser.add_argument("--json", help="write the metrics here")
    parser.add_argument("--log", help="record every frame here: candump .log, .blf or .asc by the suffix")
    parser.add_argument("--png", help="plot of the run (reference and force, error, valve, pressures)")
    parser.add_argument("--record", metavar="FILE.h5", help="the bench PC's data acquisition: every sample's "
                                                            "signals (SI) and the cycles, HDF5 (python -m daq)")
    add_fault_arguments(parser)


def _fail(message: str, status: int = 2) -> int:
    print(f"error: {message}", file=sys.stderr)
    return status


def _table(m: dict) -> str:
    def fig(key: str, fmt: str, unit: str = "", scale: float = 1.0) -> str:
        return f"{m[key] * scale:{fmt}}{unit}" if key in m else "-"

    timing = m.get("firmware_timing_us", {})
    rows = [
        ("bus", m["bus"]), ("mode", m["mode"]), ("controller", m["controller"]),
        ("rate", f"{m['rate_hz']:g} Hz (achieved {m['loop_rate_hz']:g} Hz)"),
        ("supply", f"{m['supply_bar']:g} bar"),
        ("mean |error|", fig("mean_abs_error_n", ".0f", " N")), ("max |error|", fig("max_abs_error_n", ".0f", " N")),
        ("peak pressure", fig("peak_pressure_bar", ".1f", " bar")),
        ("saturated", fig("saturated_fraction", ".2f", " % of samples", 100.0)),
        ("frames", f"{m['frames']} ({m['frame_errors']} bad)"), ("bus load", f"{m['bus_load_percent']:.1f} %"),
        ("latency", f"median {fig('latency_ms_median', '.3f')} ms, p99 {fig('latency_ms_p99', '.3f')} ms, "
                    f"max {fig('latency_ms_max', '.3f')} ms (sensor frame -> its command, bus clock)"),
        ("firmware", f"processing median {timing.get('median_us', 0):g} us, p99 {timing.get('p99_us', 0):g} us, "
                     f"max {timing.get('max_us', 0):g} us; {timing.get('late', 0)} answers later than "
                     f"{timing.get('deadline_us', 0):g} us"),
        ("deadline misses", f"{m['deadline_misses']}" + (" (lockstep: the plant waits)" if m["mode"] == "lockstep"
                                                          else f" of {m['samples']} periods")
         + f"; answers later than a period: {m['late_answers']}"),
        ("state at end", f"{m['firmware_state']}, first-out fault {m['first_out']}"),
    ]
    if "amplitude_gain_end" in m:
        lead = f", phase lead {m['phase_lead_end_deg']:+.2f} deg" if "phase_lead_end_deg" in m else ""
        rows.insert(8, (m["amplitude_control"].replace("_", " / "),
                        f"gain {m['amplitude_gain_end']:.4f}{lead}, mean correction "
                        f"{m['mean_correction_end_n']:.0f} N (the corrections at the end)"))
    if "kv_ratio_end" in m:
        rows.insert(8, ("k_v / k_vC", f"{m['kv_ratio_end']:.4f} (the law's estimate, LawAdaptation)"))
    if "plant_factors" in m:
        rows.insert(3, ("plant", ", ".join(f"{name} x{factor:g}" for name, factor in m["plant_factors"].items())))
    return "\n".join([f"  {name:<16} {value}" for name, value in rows] + fault_lines(m))


def run(args: argparse.Namespace) -> int:
    import can

    from benchio.bus_spec import BusConfigError
    from firmware_py.controller_config import ConfigError
    from hil.processes import ChildDied
    from benchio.bench_file import BenchFileError
    from plant_sim.faults import FaultScheduleError

    scenario, problem = checked_scenario(args)
    if problem:
        return _fail(problem)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        return _fail(f"--duration must be a positive number of seconds, got {args.duration!r}")
    if args.log and not args.log.endswith(_LOG_SUFFIXES):
        return _fail(f"--log {args.log}: the suffix picks the format: one of {', '.join(_LOG_SUFFIXES)}")

    from hil.bus_run import RunError, run_on_bus, write_json

    supply_pa = None if args.supply_bar is None else args.supply_bar * BAR
    print(f"HIL run {scenario.name}: {scenario.description}")
    try:
        result = run_on_bus(scenario, bus=args.bus, mode=args.mode, duration_s=args.duration,
                            supply_pa=supply_pa, law=args.controller, fixed_point=args.fixed_point,
                            log_path=args.log, faults=args.fault, fault_file=args.fault_file, seed=args.seed,
                            profile=args.profile if args.loaded_profile is not None else None,
                            record_path=args.record, idle_poller=args.idle_poller)
    except (BusConfigError, ConfigError, BenchFileError, FaultScheduleError) as exc:
        return _fail(str(exc))
    except can.CanError as exc:
        return _fail(f"the bus does not open: {exc}", 3)
    except ChildDied as exc:
        return _fail(f"the run failed: {exc}", 1)
    except RunError as exc:
        return _fail(f"the run failed: {exc}", 1)
    except KeyboardInterrupt:
        print("interrupted: every process of the run was stopped", file=sys.stderr)
        return 130
    m = result.metrics
    print(_table(m))
    try:
        if args.json:
            write_json(m, args.json)
            print(f"  wrote {args.json}")
        if args.log:
            dbc = args.loaded_profile.dbc_path if args.loaded_profile is not None else "dbc/bench.dbc"
            print(f"  wrote {args.log} (decode: cantools decode {dbc} < {args.log})")
        if args.record:
            print(f"  wrote {args.record} (python -m daq show {args.record})")
        if args.png:
            from hil.plots import write_png

            write_png(result.trace, args.png, metrics=m, scored_window_s=scenario.scored_window_s())
            print(f"  wrote {args.png}")
    except OSError as exc:
        return _fail(f"cannot write {exc.filename}: {exc.strerror}")
    return outcome(args, m)
