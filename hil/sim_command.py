"""``python -m hil sim SCENARIO``: firmware and plant in one process, no bus (bar only at this edge)."""

from __future__ import annotations

import argparse
import json
import sys

from firmware_py.controller_config import ConfigError
from firmware_py.reference import CsvReferenceError
from hil.run_arguments import add_scenario_arguments, checked_scenario
from hil.scenarios import Scenario, SeedFigure, seed_figure
from plant_sim.bench_file import BAR, BenchFileError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--delay-samples", type=int, default=0,
                        help="transport delay controller -> valve in control periods (0: lockstep bus)")
    parser.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    parser.add_argument("--csv", metavar="PATH", help="write the trace (SI, one row per control period)")
    parser.add_argument("--png", metavar="PATH", help="write a figure: force, error, valve, pressures")


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _seed_for(scenario: Scenario, metrics: dict) -> SeedFigure | None:
    """The seed's figure for this run, if the seed ran this scenario with this law at this supply."""
    if metrics["controller"] != scenario.law:
        return None
    return seed_figure(scenario.name, metrics["supply_bar"])


def _table(scenario: Scenario, metrics: dict, seed: SeedFigure | None) -> str:
    fixed = " (fixed point)" if metrics["fixed_point"] else ""
    if metrics["delay_samples"]:
        fixed += f", {metrics['delay_samples']} sample(s) transport delay"
    head = (f"{scenario.name}: law {metrics['controller']}{fixed}, {metrics['rate_hz']:g} Hz, "
            f"p_S {metrics['supply_bar']:g} bar, "
            f"scored {metrics['scored_from_s']:g}-{metrics['scored_to_s']:g} s")
    seed_head = f"seed ({seed.where})" if seed else "seed"
    rows = [
        ("mean |error| [N]", f"{metrics['mean_abs_error_n']:.0f}",
         f"{seed.mean_abs_error_n:.0f}" if seed else "-"),
        ("max |error| [N]", f"{metrics['max_abs_error_n']:.0f}",
         f"~{seed.max_abs_error_n:.0f}" if seed and seed.max_abs_error_n else "-"),
        ("peak pressure [bar]", f"{metrics['peak_pressure_bar']:.1f}",
         f"~{seed.peak_pressure_bar:.0f}" if seed and seed.peak_pressure_bar else "-"),
        ("saturated [%]", f"{100 * metrics['saturated_fraction']:.1f}", "-"),
    ]
    lines = [head, f"  {'':<20} {'ours':>9}  {seed_head}"]
    lines += [f"  {name:<20} {ours:>9}  {theirs}" for name, ours, theirs in rows]
    if metrics["faults"]:
        lines.append(f"  faults in the scored window: {metrics['faults']} samples")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    scenario, problem = checked_scenario(args)
    if problem:
        return _fail(problem)
    if args.delay_samples < 0:
        return _fail(f"--delay-samples must be >= 0, got {args.delay_samples}")

    from hil.closed_loop import run_closed_loop
    from hil.metrics import compute_metrics

    supply_pa = None if args.supply_bar is None else args.supply_bar * BAR
    try:
        trace = run_closed_loop(scenario, supply_pa=supply_pa, law=args.controller,
                                fixed_point=args.fixed_point, delay_samples=args.delay_samples)
    except (ConfigError, BenchFileError, CsvReferenceError) as exc:
        return _fail(str(exc))
    metrics = compute_metrics(trace, scenario)
    seed = _seed_for(scenario, metrics)
    print(_table(scenario, metrics, seed))
    try:
        if args.json:
            record = dict(metrics, seed_mean_abs_error_n=None if seed is None else seed.mean_abs_error_n)
            with open(args.json, "w") as handle:
                json.dump(record, handle, indent=2)
                handle.write("\n")
            print(f"  wrote {args.json}")
        if args.csv:
            trace.write_csv(args.csv)
            print(f"  wrote {args.csv}")
        if args.png:
            from hil.plots import write_png

            write_png(trace, args.png, metrics=metrics, scored_window_s=scenario.scored_window_s())
            print(f"  wrote {args.png}")
    except OSError as exc:
        return _fail(f"cannot write {exc.filename}: {exc.strerror}")
    return 0
