"""The command-line arguments that ``hil sim`` and ``hil run`` share: declared and checked once."""

from __future__ import annotations

import argparse
import dataclasses
import math

from firmware_py.controller_config import LAWS
from hil.scenarios import SCENARIOS, Scenario


def add_scenario_arguments(parser: argparse.ArgumentParser, *, default_scenario: str | None = None) -> None:
    """SCENARIO, --supply-bar, --controller, --fixed-point."""
    if default_scenario is None:
        parser.add_argument("scenario", help="scenario name (`python -m hil list`)")
    else:
        parser.add_argument("scenario", nargs="?", default=default_scenario,
                            help="scenario name (`python -m hil list`); default %(default)s")
    parser.add_argument("--supply-bar", type=float, help="supply pressure p_S [bar]; default: the scenario's")
    parser.add_argument("--controller", help=f"control law ({', '.join(LAWS)}); default: the scenario's")
    parser.add_argument("--fixed-point", action="store_true", help="the integer (fixed-point) control law")
    parser.add_argument("--bench", help="bench file (TOML) of the plant and of the controller's datasheet values; "
                                        "default: the scenario's")
    parser.add_argument("--profile", help="the rig's I/O profile (TOML, profiles/): its own DBC's frames, units and "
                                          "sampling in place of dbc/bench.dbc's sensor and valve frames")
    parser.add_argument("--plant-factor", action="append", default=[], metavar="NAME=FACTOR",
                        help="the plant differs from its bench file by this factor (a BenchParameters name: "
                             "q_n=0.7 a valve passing 70 %% of its datasheet flow, sigma, beta, b_v, k_s, mass, "
                             "...); the controller keeps the datasheet; repeatable")
    parser.add_argument("--program", metavar="FILE",
                        help="a test program (TOML, programs/) in place of the scenario's reference: the scenario "
                             "gives the law, bench and supply; the run lasts the program (an endless one: "
                             "the scenario's duration, or --duration where there is one)")


def checked_profile(args: argparse.Namespace):
    """(the loaded --profile or None, None) or (None, the problem in words)."""
    if not getattr(args, "profile", None):
        return None, None
    from benchio.io_profile import ProfileError, load_profile

    try:
        profile = load_profile(args.profile)
    except ProfileError as exc:
        return None, str(exc)
    return (None if profile.closed_by == "index" else profile), None


def checked_scenario(args: argparse.Namespace) -> tuple[Scenario | None, str | None]:
    """(scenario, None) when the shared arguments are usable, else (None, the problem in words)."""
    scenario = SCENARIOS.get(args.scenario)
    if scenario is None:
        return None, f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}"
    if args.controller is not None and args.controller not in LAWS:
        return None, f"unknown controller {args.controller!r}; known: {', '.join(LAWS)}"
    if args.supply_bar is not None and not (math.isfinite(args.supply_bar) and args.supply_bar > 0.0):
        return None, f"--supply-bar must be a positive number of bar, got {args.supply_bar!r}"
    if getattr(args, "bench", None):
        scenario = dataclasses.replace(scenario, bench_file=str(args.bench))
    from benchio.bench_file import BenchFileError, load_bench, parse_plant_factors, with_factors

    try:
        bench = load_bench(scenario.bench_file)
        if args.supply_bar is not None:
            bench = bench.replace(p_s=args.supply_bar * 1e5)
        factors = parse_plant_factors(getattr(args, "plant_factor", []) or [])
        with_factors(bench, factors)
    except BenchFileError as exc:
        return None, str(exc)
    if factors:
        scenario = dataclasses.replace(scenario, plant_factors=tuple(factors.items()),
                                       description=f"{scenario.description}; plant "
                                                   + ", ".join(f"{n} x{f:g}" for n, f in factors.items()))
    args.loaded_profile, problem = checked_profile(args)
    if problem:
        return None, problem
    if getattr(args, "program", None):
        scenario, problem = with_program(scenario, args.program)
    return scenario, problem


def with_program(scenario: Scenario, path: str) -> tuple[Scenario | None, str | None]:
    """``scenario`` playing the test program ``path`` (its length; scored over the whole run)."""
    from firmware_py.program import ProgramFileError
    from hil.scenarios import ProgramFile

    program_file = ProgramFile(str(path))
    try:
        program = program_file.program(1e-3)
    except ProgramFileError as exc:
        return None, str(exc)
    duration = scenario.duration_s if program.length is None else program.length * program.dt
    return dataclasses.replace(scenario, name=f"{scenario.name}+{program_file.name}", reference=program_file,
                               duration_s=duration, period_s=None,
                               description=f"{scenario.description}; program {path}"), None


def add_fault_arguments(parser: argparse.ArgumentParser) -> None:
    """--fault, --fault-file, --seed, --expect-fault."""
    parser.add_argument("--fault", action="append", default=[], metavar="NAME@TIME[:PARAMS]",
                        help="inject a fault in the plant (plant_sim/faults.py), e.g. specimen_break@1.5 or "
                             "sensor_offset@1:sensor=p_a,offset_bar=30; repeatable")
    parser.add_argument("--fault-file", help="a fault schedule (TOML, [[fault]] tables)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the faults' noise and corruption")
    parser.add_argument("--expect-fault", action="append", default=None, metavar="CAUSE",
                        help="the run passes only if the firmware latches this first-out cause "
                             "(e.g. specimen_break); with --fault and without this, any latched fault passes")


def fault_schedule(args: argparse.Namespace):
    """The FaultSchedule of --fault and --fault-file (FaultScheduleError naming what is wrong)."""
    from plant_sim.faults import FaultSchedule

    schedule = FaultSchedule.from_cli(args.fault)
    if args.fault_file:
        schedule = FaultSchedule.from_toml(args.fault_file).merged(schedule)
    return schedule


def expected_faults(args: argparse.Namespace) -> set[str] | None:
    """None: no fault expected; an empty set: any fault; else the first-out causes that pass."""
    if args.expect_fault:
        return set(args.expect_fault)
    return set() if (args.fault or args.fault_file) else None


def fault_lines(metrics: dict) -> list[str]:
    """The table's lines on faults, watchdogs and omitted figures."""
    lines = []
    if "loop_never_closed" in metrics:
        lines.append(f"  LOOP NEVER CLOSED: {metrics['loop_never_closed']}")
    for trip in metrics.get("trips", []):
        lines.append(f"  FAULT {trip['code']} ({trip['action']}) at sample {trip['sample']}: {trip['detail']}")
    if metrics.get("driver_timeouts"):
        gaps = metrics.get("longest_gap_ms", {})
        lines.append(f"  the valve driver's watchdog closed the valve {metrics['driver_timeouts']} time(s); "
                     f"longest gap on the bus between samples {gaps.get('samples', '?')} ms, between commands "
                     f"{gaps.get('commands', '?')} ms; periods the plant started late: "
                     f"{metrics.get('plant_overruns', '?')}")
    for key, reason in metrics.get("omitted", {}).items():
        lines.append(f"  {key} omitted: {reason}")
    return lines


def outcome(args: argparse.Namespace, metrics: dict) -> int:
    """The exit status of a run: 0 if it held (or latched the fault it was expected to), else 1
    with the reasons on stderr."""
    import sys

    from hil.bus_run import run_problems

    problems = run_problems(metrics, expect_fault=expected_faults(args))
    for problem in problems:
        print(f"FAILED: {problem}", file=sys.stderr)
    return 1 if problems else 0
