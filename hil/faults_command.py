"""``python -m hil faults``: the fault campaign (issue 8) and its goals; exit 1 if a goal is missed."""

from __future__ import annotations

import argparse
import json
import sys
import time

from hil.fault_campaign import LAWS, MOMENTS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--laws", default=",".join(LAWS), help="comma-separated laws (default: all)")
    parser.add_argument("--moments", default=",".join(MOMENTS), help=f"comma-separated moments ({', '.join(MOMENTS)})")
    parser.add_argument("--only", help="only the cases whose label contains this text (e.g. 'dropout')")
    parser.add_argument("--bus", default=None,
                        help="also run the representative set on this bus in lockstep (auto: vcan0 or the local "
                             "bus); default: in process only")
    parser.add_argument("--workers", type=int, help="processes for the in-process matrix (default: the CPUs)")
    parser.add_argument("--json", help="write every case and the summary here")
    parser.add_argument("--profile", default="", help="run the matrix on a rig's I/O profile (profiles/*.toml)")


def _row(r) -> str:
    lat = "-" if r.detectable_k is None else ("missed" if r.latency is None else f"{r.latency:+d}")
    u = "-" if r.detected_k is None else f"{r.max_u_after:.3f}"
    return (f"{r.label:26s} {r.law:5s} {r.moment:13s} {lat:>6s} {r.cause:20.20s} {r.action:9s} "
            f"{r.final_state:14s} {u:>6s} {r.min_stop_distance_mm:7.1f} {r.peak_pressure_bar:6.1f} "
            f"{'ok' if r.passed else 'FAIL: ' + '; '.join(r.problems)}")


def run(args: argparse.Namespace) -> int:
    from hil.fault_campaign import all_cases, as_dicts, run_cases, summary

    laws = tuple(x for x in args.laws.split(",") if x)
    moments = tuple(x for x in args.moments.split(",") if x)
    unknown = [x for x in laws if x not in LAWS] + [x for x in moments if x not in MOMENTS]
    if unknown:
        print(f"error: unknown law or moment: {', '.join(unknown)}", file=sys.stderr)
        return 2
    if args.profile:
        from benchio.io_profile import ProfileError, load_profile

        try:
            load_profile(args.profile)
        except ProfileError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    cases = [c for c in all_cases(laws, moments, args.profile) if not args.only or args.only in c.label]
    if not cases:
        print("error: no case matches", file=sys.stderr)
        return 2
    print(f"fault campaign: {len(cases)} cases in process ({len(laws)} laws x {len(moments)} moments)", flush=True)
    start = time.perf_counter()
    results = run_cases(cases, workers=args.workers)
    wall = time.perf_counter() - start
    print(f"{'case':26s} {'law':5s} {'moment':13s} {'lat':>6s} {'first-out':20s} {'action':9s} {'state':14s} "
          f"{'|u|aft':>6s} {'stop mm':>7s} {'p bar':>6s}")
    for r in results:
        print(_row(r))
    s = summary(results)
    print(f"\n{s['passed']} of {s['cases']} cases meet every goal; {s['detected_in_time']} of {s['detectable']} "
          f"detectable cases detected in time (largest latency {s['max_latency']} periods); "
          f"{s['not_detectable']} not detectable ({s['tripped_though_not_detectable']} tripped anyway); "
          f"closest approach to an end stop {s['min_stop_distance_mm']:.1f} mm; peak chamber pressure "
          f"{s['peak_pressure_bar']:.1f} bar; valve commands from invalid data: {s['invalid_commands']}; "
          f"{wall:.0f} s wall")
    for why, n in s["not_detectable_cases"].items():
        print(f"  not detectable, {n} laws: {why}")
    record = {"summary": s, "cases": as_dicts(results), "wall_s": round(wall, 1)}
    if args.bus is not None:
        from hil.fault_bus import run_bus_set

        bus_rows = run_bus_set(args.bus, args.profile)
        record["bus"] = bus_rows
        for row in bus_rows:
            print(f"bus {row['label']:26s} {row['law']:5s} first-out {row['bus_first_out']:20s} "
                  f"(in process {row['in_process_first_out']}), trip at sample {row['bus_trip_sample']} "
                  f"(in process {row['in_process_trip_sample']}): {'same' if row['same'] else 'DIFFERENT'}"
                  + (f" ({row['error']})" if row.get("error") else ""))
        s["bus_cases"] = len(bus_rows)
        s["bus_same_as_in_process"] = sum(r["same"] for r in bus_rows)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(record, handle, indent=1, allow_nan=False, default=str)
        print(f"wrote {args.json}")
    ok = s["passed"] == s["cases"] and s.get("bus_same_as_in_process", 0) == s.get("bus_cases", 0)
    return 0 if ok else 1
