"""The command-line arguments that ``hil sim`` and ``hil run`` share: declared and checked once."""

from __future__ import annotations

import argparse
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


def checked_scenario(args: argparse.Namespace) -> tuple[Scenario | None, str | None]:
    """(scenario, None) when the shared arguments are usable, else (None, the problem in words)."""
    scenario = SCENARIOS.get(args.scenario)
    if scenario is None:
        return None, f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}"
    if args.controller is not None and args.controller not in LAWS:
        return None, f"unknown controller {args.controller!r}; known: {', '.join(LAWS)}"
    if args.supply_bar is not None and not (math.isfinite(args.supply_bar) and args.supply_bar > 0.0):
        return None, f"--supply-bar must be a positive number of bar, got {args.supply_bar!r}"
    return scenario, None
