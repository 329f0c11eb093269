"""``python -m hil list``: the scenarios and the test programs (``programs/``), one line each."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.scenarios import SCENARIOS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser  # no options


def run(args: argparse.Namespace) -> int:
    del args
    from firmware_py.program import default_library

    width = max(len(name) for name in SCENARIOS)
    for name, s in SCENARIOS.items():
        print(f"{name:<{width}}  {s.law:<5} {s.supply_bar:5.0f} bar {s.duration_s:5.2f} s  "
              f"{Path(s.bench_file).name:<22} {s.description}")
    library = default_library()
    print("\ntest programs (programs/; the bench PC selects one by its id, `hil sim SCENARIO --program FILE`):")
    for pid in library.ids:
        source, program = library.source(pid), library.program(pid, dt=1e-3)
        length = "endless" if program.length is None else f"{program.length * program.dt:.2f} s"
        print(f"  id {pid:<3} {source.path.name:<22} {length:>9}  {program.description or program.name}")
    return 0
