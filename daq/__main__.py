"""``python -m daq``: the bench PC's data acquisition.

    python -m daq record --bus local:bench --out test.h5 [--program FILE] [--all-cycles] ...
    python -m daq show test.h5            # what a recording holds: metadata, tables, cycles
    python -m daq rainflow test.h5 [--bin-kn 1] [--csv OUT]

Exit status: 0 done; 1 the recording ended badly (frames that failed their checks, no sample);
2 a usage or file error (named); 3 the bus does not open.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

KN = 1e3  # N per kN: the command line's unit of force


def _record_parser(sub) -> None:
    p = sub.add_parser("record", help="record the bus into an HDF5 file until stopped (SIGTERM, Ctrl-C)")
    p.add_argument("--bus", required=True, help="socketcan:CHANNEL, local:CHANNEL or remote:URL")
    p.add_argument("--out", required=True, help="the recording (HDF5); overwritten")
    p.add_argument("--config", help="the firmware's controller TOML (default: the firmware's own)")
    p.add_argument("--resolved-config", metavar="FILE", help="a resolved configuration (JSON) as a runner writes it")
    p.add_argument("--program", help="the test program file being run: stored in the file's metadata")
    p.add_argument("--profile", help="the rig's I/O profile (TOML, profiles/): its own DBC's sample and valve "
                                     "frames (default: the bench DBC's)")
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                   help="the run's mode. Real time: this listener raises its priority where permitted (nice -10), "
                        "so that a browser or a shell beside it cannot starve it into losing frames. With --profile, "
                        "also how the rig's SYNC samples are counted, as the firmware counts them (lockstep: a SYNC "
                        "sent again; real time: the answer window); default %(default)s")
    p.add_argument("--cycle-mean-kn", type=float, help="the cycles' mean level [kN] (default: found from the force)")
    p.add_argument("--cycle-hysteresis-kn", type=float, help="the band a mean crossing must leave [kN] "
                                                             "(required with --cycle-mean-kn)")
    p.add_argument("--cycle-min-range-kn", type=float, default=1.0,
                   help="with a found mean: the range the force must span before cycles count [kN]")
    p.add_argument("--all-cycles", action="store_true", help="a record of every cycle (default: cycles 1, 2, 5, "
                                                             "10, 20, 50, ... and the last)")
    p.add_argument("--duration", type=float, help="stop after this many seconds of wall time")
    p.add_argument("--until-firmware-stops", action="store_true",
                   help="stop at the firmware's last status frame ('stopped')")
    p.add_argument("--flush-every", type=float, default=0.2, help="seconds between writes to disk (what a crash "
                                                                  "can lose; default %(default)g)")
    p.add_argument("--stats", help="write the recorder's counts (JSON) here at exit")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m daq", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _record_parser(sub)
    show = sub.add_parser("show", help="print what a recording holds")
    show.add_argument("file")
    rain = sub.add_parser("rainflow", help="rainflow-count (ASTM E1049) a recorded force")
    rain.add_argument("file")
    rain.add_argument("--signal", default="f_feedback", help="a channel of the samples table (default %(default)s)")
    rain.add_argument("--bin-kn", type=float, default=1.0, help="width of a range bin [kN] (default %(default)g)")
    rain.add_argument("--csv", help="also write the bins here (ranges in kN)")
    return parser


def _config(args, fail):
    from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, ConfigError, load_controller_config

    try:
        if args.resolved_config:
            from firmware_py.resolved_config import read_resolved_config

            return read_resolved_config(args.resolved_config)
        return load_controller_config(args.config or DEFAULT_CONTROLLER_CONFIG)
    except ConfigError as exc:
        fail(str(exc))


def record(args) -> int:
    from benchio.bus_spec import open_node_bus
    from benchio.io_profile import load_profile_or_report
    from benchio.realtime import die_with_parent
    from daq.acquisition import Acquisition
    from daq.rig_samples import RigSampleReader
    from daq.cycle_counter import MeanCrossingCycleCounter
    from daq.hdf5_recording import RecordingWriter
    from daq.recorder_node import RecorderNode
    from dbc.database import DBC_PATH
    from firmware_py.resolved_config import resolved_config_json

    parent = os.environ.get("FORCE_BENCH_PARENT_PID")
    if parent:
        die_with_parent(int(parent))

    class Usage(Exception):
        pass

    def fail(text):
        raise Usage(text)

    profile, ok = load_profile_or_report(args.profile, "daq record: ")
    if not ok:
        return 2
    if profile is not None and profile.closed_by == "index":
        profile = None  # the bench DBC's own frames (profiles/bench.toml)
    try:
        config = _config(args, fail)
        rig = None
        if profile is not None:
            try:
                rig = RigSampleReader(profile, dt=config.dt, lockstep=args.mode == "lockstep")
            except ValueError as exc:
                fail(f"--profile {args.profile}: {exc}")
        if (args.cycle_mean_kn is None) != (args.cycle_hysteresis_kn is None):
            fail("--cycle-mean-kn and --cycle-hysteresis-kn go together")
        try:
            counter = MeanCrossingCycleCounter(
                mean=None if args.cycle_mean_kn is None else args.cycle_mean_kn * KN,
                hysteresis=None if args.cycle_hysteresis_kn is None else args.cycle_hysteresis_kn * KN,
                min_range=args.cycle_min_range_kn * KN)
        except ValueError as exc:
            fail(f"--cycle-*: {exc}")
        program_text = ""
        if args.program:
            from firmware_py.program import ProgramFileError, read_program

            try:
                read_program(args.program, dt=config.dt)
                program_text = Path(args.program).read_text(encoding="utf-8")
            except ProgramFileError as exc:
                fail(str(exc))
        if args.flush_every <= 0.0:
            fail("--flush-every must be > 0 s")
    except Usage as exc:
        print(f"daq record: error: {exc}", file=sys.stderr)
        return 2
    bus, problem, status = open_node_bus(args.bus, "recorder")
    if bus is None:
        print(f"daq record: error: {problem}", file=sys.stderr)
        return status
    metadata = {
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "bus": args.bus,
        "dbc": DBC_PATH.name,
        "profile": profile.path.read_text(encoding="utf-8") if profile is not None else "",
        "rig_dbc": profile.dbc_path.name if profile is not None else "",
        "rig_dbc_text": profile.dbc_path.read_text(encoding="utf-8") if profile is not None else "",
        "mode": args.mode if profile is not None else "",
        "configuration": resolved_config_json(config),
        "program": program_text,
        "program_file": args.program or "",
        "cycle_counting": json.dumps({"mean_n": counter.fixed_mean, "hysteresis_n": counter.band if
                                      counter.fixed_mean is not None else None, "min_range_n": counter.min_range,
                                      "all_cycles": args.all_cycles}),
    }
    try:
        writer = RecordingWriter(args.out, metadata)
    except OSError as exc:
        bus.shutdown()
        print(f"daq record: error: --out {args.out}: {exc}", file=sys.stderr)
        return 2
    node = RecorderNode(bus, Acquisition(config, rig=rig), writer, counter, all_cycles=args.all_cycles,
                        flush_every_s=args.flush_every, duration_s=args.duration,
                        until_firmware_stops=args.until_firmware_stops)
    print(f"daq record: recording {args.bus} into {args.out}", file=sys.stderr)
    if args.mode == "realtime":  # beside a real-time bench: a browser must not starve it into losing frames
        from benchio.realtime import listener_priority

        print(f"daq record: {listener_priority()}", file=sys.stderr)
    try:
        stats = node.run()
    finally:
        bus.shutdown()
    print(f"daq record: {stats.samples} samples, {stats.cycles_counted} cycles ({stats.cycles_logged} recorded), "
          f"{stats.frames} frames, {stats.frame_errors} failed their checks, {stats.unanswered} unanswered; "
          f"stopped by {stats.stopped_by}", file=sys.stderr)
    if args.stats:
        from dataclasses import asdict

        Path(args.stats).write_text(json.dumps(asdict(stats), indent=1))
    if stats.samples == 0:
        print("daq record: FAILED: no sample was recorded", file=sys.stderr)
        return 1
    if stats.frame_errors:
        print(f"daq record: FAILED: {stats.frame_errors} frames failed their checks (not recorded)", file=sys.stderr)
        return 1
    return 0


def show(args) -> int:
    from daq.hdf5_recording import read_recording
    from dbc.vocabulary import BenchState, FaultCode

    rec = read_recording(args.file)
    print(f"{rec.path}: {rec.metadata.get('created_utc', '?')}, bus {rec.metadata.get('bus', '?')}, "
          f"program {rec.metadata.get('program_file') or 'none'}")
    for table, columns in rec.tables.items():
        n = len(next(iter(columns.values()), ()))
        print(f"  {table:8s} {n:9d} rows")
    samples = rec["samples"]
    if len(samples["k"]):
        span = samples["t"][-1] - samples["t"][0]
        gaps = int((samples["k"][1:] - samples["k"][:-1] > 1).sum())
        print(f"  samples k {samples['k'][0]}..{samples['k'][-1]} over {span:.3f} s, {gaps} gap(s), "
              f"{int((samples['answered'] == 0).sum())} unanswered")
    events = rec["events"]
    for t, k, state, fault in zip(events["t"], events["k"], events["state"], events["fault_code"]):
        cause = f", fault {FaultCode(int(fault)).name.lower()}" if fault else ""
        where = f"at sample {k}" if k >= 0 else "before the first sample"
        print(f"  event {where}: {BenchState(int(state)).name.lower()}{cause}")
    cycles = rec["cycles"]
    if len(cycles["cycle"]):
        print(f"  {'cycle':>9s} {'peak kN':>9s} {'valley kN':>9s} {'mean kN':>9s} {'ampl. kN':>9s}")
        for i in range(len(cycles["cycle"])):
            print(f"  {cycles['cycle'][i]:9d} {cycles['peak'][i] / KN:9.3f} {cycles['valley'][i] / KN:9.3f} "
                  f"{cycles['mean'][i] / KN:9.3f} {cycles['amplitude'][i] / KN:9.3f}")
    return 0


def rainflow_command(args) -> int:
    import h5py

    from daq.hdf5_recording import read_recording
    from daq.rainflow_count import rainflow_bins, reversals_of

    read_recording(args.file, tables=("events",))  # checks that it is a recording
    if args.bin_kn <= 0.0:
        print("daq rainflow: error: --bin-kn must be > 0", file=sys.stderr)
        return 2
    with h5py.File(args.file, "r", libver="latest", swmr=True) as f:
        if args.signal not in f["samples"]:
            print(f"daq rainflow: error: no channel {args.signal!r} in the samples table "
                  f"(channels: {', '.join(f['samples'])})", file=sys.stderr)
            return 2
        ds = f["samples"][args.signal]
        step = 1 << 16
        points = reversals_of(ds[i:i + step] for i in range(0, len(ds), step))
    bins = rainflow_bins(points, bin_size=args.bin_kn * KN)
    total = sum(b.count for b in bins)
    print(f"rainflow (ASTM E1049) of {args.signal}: {len(points)} reversals, {total:g} cycles")
    print(f"{'range kN':>17s} {'cycles':>10s} {'mean kN':>9s}")
    for b in bins:
        print(f"{b.low / KN:8.3f}-{b.high / KN:8.3f} {b.count:10g} {b.mean_of_means / KN:9.3f}")
    if args.csv:
        with open(args.csv, "w", encoding="utf-8") as out:
            out.write("range_low_kn,range_high_kn,cycles,mean_kn\n")
            for b in bins:
                out.write(f"{b.low / KN:.6g},{b.high / KN:.6g},{b.count:g},{b.mean_of_means / KN:.6g}\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.command == "record":
        return record(args)
    from daq.hdf5_recording import RecordingError

    try:
        return show(args) if args.command == "show" else rainflow_command(args)
    except RecordingError as exc:
        print(f"daq {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
