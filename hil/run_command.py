"""``python -m hil run SCENARIO``: firmware and plant as processes on a CAN bus (the main job)."""

from __future__ import annotations

import argparse
import math
import sys

from hil.run_arguments import add_scenario_arguments, checked_scenario
from plant_sim.bench_file import BAR

DEFAULT_SCENARIO = "ff-sine"
_LOG_SUFFIXES = (".log", ".blf", ".asc")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser, default_scenario=DEFAULT_SCENARIO)
    parser.add_argument("--bus", default="auto",
                        help="auto (vcan0 if up, else the fallback bus), socketcan:CHANNEL or remote:URL")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--duration", type=float, help="run length [s] (default: the scenario's)")
    parser.add_argument("--json", help="write the metrics here")
    parser.add_argument("--log", help="record every frame here: candump .log, .blf or .asc by the suffix")
    parser.add_argument("--png", help="plot of the run (reference and force, error, valve, pressures)")


def _fail(message: str, status: int = 2) -> int:
    print(f"error: {message}", file=sys.stderr)
    return status


def _table(m: dict) -> str:
    rows = [
        ("bus", m["bus"]), ("mode", m["mode"]), ("controller", m["controller"]),
        ("rate", f"{m['rate_hz']:g} Hz (achieved {m['loop_rate_hz']:g} Hz)"),
        ("supply", f"{m['supply_bar']:g} bar"),
        ("mean |error|", f"{m['mean_abs_error_n']:.0f} N"), ("max |error|", f"{m['max_abs_error_n']:.0f} N"),
        ("peak pressure", f"{m['peak_pressure_bar']:.1f} bar"),
        ("saturated", f"{100 * m['saturated_fraction']:.2f} % of samples"),
        ("frames", f"{m['frames']} ({m['frame_errors']} bad)"), ("bus load", f"{m['bus_load_percent']:.1f} %"),
        ("latency", f"median {m['latency_ms_median']:.3f} ms, p99 {m['latency_ms_p99']:.3f} ms"),
        ("deadline misses", f"{m['deadline_misses']}" + (" (lockstep: the plant waits)" if m["mode"] == "lockstep"
                                                          else "") + f"; answers later than a period: {m['late_answers']}"),
    ]
    return "\n".join(f"  {name:<16} {value}" for name, value in rows)


def run(args: argparse.Namespace) -> int:
    from firmware_py.controller_config import ConfigError
    from hil.bus_config import BusConfigError
    from hil.processes import ChildDied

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
                            log_path=args.log)
    except (BusConfigError, ConfigError) as exc:
        return _fail(str(exc))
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
            print(f"  wrote {args.log} (decode: cantools decode dbc/bench.dbc < {args.log})")
        if args.png:
            from hil.plots import write_png

            write_png(result.trace, args.png, metrics=m, scored_window_s=scenario.scored_window_s())
            print(f"  wrote {args.png}")
    except OSError as exc:
        return _fail(f"cannot write {exc.filename}: {exc.strerror}")
    return 0
