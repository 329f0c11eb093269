"""``python -m hil fuzz``: fuzz the firmware's frame handler and the valve driver (issue 8)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=100_000, help="fuzz frames per target (default 100000)")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from hil.fuzz import fuzz_firmware, fuzz_valve_driver

    ok = True
    for target in (fuzz_firmware, fuzz_valve_driver):
        r = target(args.frames, seed=args.seed)
        kinds = ", ".join(f"{k} {n}" for k, n in r.by_kind.items())
        print(f"{r.target}: {r.frames} frames ({kinds}) in {r.seconds:.1f} s = {r.frames_per_second:,.0f} frames/s "
              f"(with the closed loop running); passed every check by chance: {r.passed_checks}; "
              f"invalid frames that moved the valve: {r.moved_valve}; counter mismatch: {r.bucket_mismatch}; "
              f"exceptions: {r.exceptions} -> {'ok' if r.ok else 'FAILED'}")
        ok &= r.ok
    return 0 if ok else 1
