"""``python -m hil report [--out DIR] [--quick]``: the seed's experiments and ours, one HTML page."""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/report", help="directory of index.html and its plots "
                                                            "(default %(default)s)")
    parser.add_argument("--quick", action="store_true", help="a subset, for the test suite (about 15 s)")


def run(args: argparse.Namespace) -> int:
    from hil.report import ReportError, run_report

    print(f"hil report: every experiment runs now{' (quick)' if args.quick else ''}")
    try:
        rows = run_report(args.out, quick=args.quick)
    except ReportError as exc:
        print(f"FAILED: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: cannot write the report: {exc}", file=sys.stderr)
        return 2
    width = max(len(r.experiment) for r in rows)
    for r in rows:
        print(f"  {r.experiment:<{width}}  {r.where:<15} seed {r.seed:<28.28} ours {r.ours}")
    with open(f"{args.out}/figures.json", "w") as handle:
        json.dump([{"experiment": r.experiment, "where": r.where, "seed": r.seed, "ours": r.ours,
                    "measured": r.measured} for r in rows], handle, indent=1, default=str)
    print(f"  wrote {args.out}/index.html and {args.out}/figures.json")
    return 0
