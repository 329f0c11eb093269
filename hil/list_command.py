"""``python -m hil list``: the scenarios, one line each."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.scenarios import SCENARIOS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser  # no options


def run(args: argparse.Namespace) -> int:
    del args
    width = max(len(name) for name in SCENARIOS)
    for name, s in SCENARIOS.items():
        print(f"{name:<{width}}  {s.law:<5} {s.supply_bar:5.0f} bar {s.duration_s:5.2f} s  "
              f"{Path(s.bench_file).name:<22} {s.description}")
    return 0
