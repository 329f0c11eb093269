"""``python -m hil sim SCENARIO``: firmware and plant in one process, no bus (bar only at this edge).

By default the whole firmware runs (frame handler, supervisor, force loop) against the bench's
I/O, frame for frame on a virtual clock (hil/in_process.py), with the faults of ``--fault``.
``--law-only`` runs the control law alone against the plant (no supervisor, no frames, optional
transport delay): the loop of the seed's studies.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from firmware_py.controller_config import ConfigError
from firmware_py.reference import CsvReferenceError
from hil.run_arguments import add_fault_arguments, add_scenario_arguments, checked_scenario, fault_schedule, outcome
from dbc.vocabulary import BenchState, FaultCode
from hil.run_arguments import fault_lines
from hil.scenarios import Scenario, SeedFigure, seed_figure
from benchio.bench_file import BAR, BenchFileError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--law-only", action="store_true",
                        help="the control law alone, no supervisor and no frames (the seed's studies)")
    parser.add_argument("--delay-samples", type=int, default=0,
                        help="with --law-only: transport delay controller -> valve in control periods")
    add_fault_arguments(parser)
    parser.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    parser.add_argument("--csv", metavar="PATH", help="write the trace (SI, one row per control period)")
    parser.add_argument("--png", metavar="PATH", help="write a figure: force, error, valve, pressures")


_LOOP_CLOSED = [int(s) for s in (BenchState.HOLD, BenchState.ACTIVE, BenchState.FAULT_REACTION,
                                  BenchState.FAULT_HOLD)]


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
    window = (f"scored {metrics['scored_from_s']:g}-{metrics['scored_to_s']:g} s" if "scored_from_s" in metrics
              else "not scored")
    head = (f"{scenario.name}: law {metrics['controller']}{fixed}, {metrics['rate_hz']:g} Hz, "
            f"p_S {metrics['supply_bar']:g} bar, {window}")
    seed_head = f"seed ({seed.where})" if seed else "seed"

    def ours(key: str, fmt: str, scale: float = 1.0) -> str:
        return format(metrics[key] * scale, fmt) if key in metrics else "-"

    rows = [
        ("mean |error| [N]", ours("mean_abs_error_n", ".0f"), f"{seed.mean_abs_error_n:.0f}" if seed else "-"),
        ("max |error| [N]", ours("max_abs_error_n", ".0f"),
         f"~{seed.max_abs_error_n:.0f}" if seed and seed.max_abs_error_n else "-"),
        ("peak pressure [bar]", ours("peak_pressure_bar", ".1f"),
         f"~{seed.peak_pressure_bar:.0f}" if seed and seed.peak_pressure_bar else "-"),
        ("saturated [%]", ours("saturated_fraction", ".1f", 100.0), "-"),
    ]
    if "kv_ratio_end" in metrics:
        rows.append(("k_v / k_vC estimate", ours("kv_ratio_end", ".3f"), "-"))
    if "plant_factors" in metrics:
        head += "; plant " + ", ".join(f"{name} x{factor:g}" for name, factor in metrics["plant_factors"].items())
    lines = [head, f"  {'':<20} {'ours':>9}  {seed_head}"]
    lines += [f"  {name:<20} {value:>9}  {theirs}" for name, value, theirs in rows]
    lines += fault_lines(metrics)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    scenario, problem = checked_scenario(args)
    if problem:
        return _fail(problem)
    if args.delay_samples < 0:
        return _fail(f"--delay-samples must be >= 0, got {args.delay_samples}")
    if args.delay_samples and not args.law_only:
        return _fail("--delay-samples needs --law-only (the firmware's frames have no transport delay)")
    if args.law_only and args.profile:
        return _fail("--profile needs the firmware's frames (leave out --law-only)")
    if args.law_only and (args.fault or args.fault_file):
        return _fail("--fault needs the firmware (leave out --law-only)")

    from hil.closed_loop import run_closed_loop
    from hil.metrics import compute_metrics
    from plant_sim.faults import FaultScheduleError

    supply_pa = None if args.supply_bar is None else args.supply_bar * BAR
    run = None
    try:
        if args.law_only:
            trace = run_closed_loop(scenario, supply_pa=supply_pa, law=args.controller,
                                    fixed_point=args.fixed_point, delay_samples=args.delay_samples)
        else:
            from hil.in_process import run_scenario

            schedule = fault_schedule(args)
            run = run_scenario(scenario, supply_pa=supply_pa, law=args.controller, fixed_point=args.fixed_point,
                               faults=schedule, seed=args.seed, profile=args.loaded_profile)
            trace = run.trace
    except (ConfigError, BenchFileError, CsvReferenceError, FaultScheduleError) as exc:
        return _fail(str(exc))
    loop_ended = run.trips[0].sample * trace.dt if run is not None and run.trips else None
    metrics = compute_metrics(trace, scenario, loop_ended_at_s=loop_ended)
    if run is not None:
        metrics.update(first_out=run.first_out.name.lower(), final_state=BenchState(int(run.states[-1])).name.lower()
                       if run.states.size else "none",
                       trips=[{"code": FaultCode(t.code).name.lower(), "action": t.action.name.lower(),
                               "sample": t.sample, "detail": t.detail} for t in run.trips],
                       faults_injected=list(args.fault) + ([f"file {args.fault_file}"] if args.fault_file else []),
                       driver_timeouts=run.plant_stats["driver_timeouts"])
        if not np.any(np.isin(run.states, _LOOP_CLOSED)):  # refused: its figures would be the open loop's
            refusals = [line for line in run.log.splitlines() if "refused" in line]
            metrics["loop_never_closed"] = refusals[-1].removeprefix("firmware: ") if refusals else "no enable came"
            for key in ("mean_abs_error_n", "max_abs_error_n", "saturated_fraction"):
                if metrics.pop(key, None) is not None:
                    metrics.setdefault("omitted", {})[key] = "the loop never closed"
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
    return outcome(args, metrics)
