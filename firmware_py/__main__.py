"""``python -m firmware_py``: the force-control firmware as a node on a CAN bus."""

from __future__ import annotations

import argparse
import os
import sys

from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, ConfigError, load_controller_config
from benchio.cpu_awake import IDLE_POLLER_MODES
from firmware_py.node import HOT_MARGIN_S


def _parse_change(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (a ControllerConfig field, SI), got {text!r}")
    try:
        return key, float(value)
    except ValueError:
        return key, value


def apply_changes(config, changes: list[tuple[str, object]]):
    """``key=value`` overrides of ControllerConfig fields; ``gains.field`` reaches into a PIGains."""
    from dataclasses import replace

    flat: dict[str, object] = {}
    for key, value in changes:
        name, _, sub = key.partition(".")
        if sub:
            base = flat.get(name, getattr(config, name, None))
            if base is None or not hasattr(base, sub):
                raise ConfigError(key, "unknown controller setting")
            flat[name] = replace(base, **{sub: value})
        else:
            flat[name] = value
    return config.with_changes(**flat)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m firmware_py", description=__doc__.splitlines()[0])
    parser.add_argument("--bus", required=True, help="socketcan:CHANNEL, local:CHANNEL or remote:URL")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="realtime",
                        help="timeouts: realtime = 3 periods; lockstep = the plant waits for us")
    parser.add_argument("--config", default=str(DEFAULT_CONTROLLER_CONFIG), help="controller TOML")
    parser.add_argument("--resolved-config", metavar="FILE",
                        help="a resolved configuration (JSON, SI) as a runner writes it; replaces --config and --bench")
    parser.add_argument("--bench", help="bench file whose datasheet values the controller is told "
                                        "(geometry, valve, fluid, friction); default: those in --config")
    parser.add_argument("--change", action="append", type=_parse_change, default=[], metavar="KEY=VALUE",
                        help="override a ControllerConfig field (SI), e.g. constant_p_a=10500000")
    parser.add_argument("--profile", help="the rig's I/O profile (TOML, profiles/): its own DBC's sensor and valve "
                                          "frames in place of dbc/bench.dbc's")
    parser.add_argument("--fixed-point", action="store_true", help="the integer control law")
    parser.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority in real time (1..99)")
    parser.add_argument("--cpu", type=int, help="pin the loop to this CPU (real time)")
    parser.add_argument("--idle-poller", choices=IDLE_POLLER_MODES, default="auto",
                        help="real time: keep the CPU from halting between periods with a spinning process of the idle "
                             "class (auto: only in a virtual machine without a cpuidle driver, where a halted vCPU "
                             "wakes late; benchio/cpu_awake.py; default %(default)s)")
    parser.add_argument("--hot-margin-us", type=float, default=HOT_MARGIN_S * 1e6,
                        help="real time: poll the bus without sleeping from this long before a sample is due "
                             "(0: always wait in the bus; default %(default)g)")
    parser.add_argument("--samples", type=int, help="answer the samples 0 .. SAMPLES-1, then stop as on SIGTERM "
                                                     "(a run of known length; default: until a signal)")
    parser.add_argument("--stats", help="write the run's figures (JSON) here at exit")
    parser.add_argument("--programs", action="append", default=[], metavar="DIR",
                        help="a directory of test programs (*.toml) the bench PC selects by id; repeatable; "
                             "default: the checkout's programs/")
    parser.add_argument("--program", action="append", default=[], metavar="FILE",
                        help="a test program file to load as well (with --programs) or alone; repeatable")
    return parser


def load_programs(args: argparse.Namespace, config):
    """The test programs of ``--programs`` / ``--program`` (or the checkout's programs/), read and
    checked before the loop starts; ProgramFileError names the file and key."""
    from firmware_py.program import ProgramFileError, ProgramLibrary, default_library

    paths = [*args.programs, *args.program]
    for path in args.programs:
        if not os.path.isdir(path):
            raise ProgramFileError(path, None, "--programs: no such directory")
    return ProgramLibrary.from_paths(paths, dt=config.dt) if paths else default_library()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["doctor"]:  # check the rig before the firmware moves it (firmware_py/doctor.py)
        from firmware_py.doctor import main as doctor

        return doctor(argv[1:])
    args = build_parser().parse_args(argv)
    from benchio.bus_spec import open_node_bus
    from benchio.realtime import die_with_parent, no_gc_pauses, realtime_setup
    from benchio.service import ServiceNotifier
    from benchio.stats_file import write_stats
    from firmware_py.node import FirmwareNode

    parent = os.environ.get("FORCE_BENCH_PARENT_PID")
    if parent:
        die_with_parent(int(parent))
    try:
        if args.resolved_config:  # a runner's whole configuration, as it built it (resolved_config.py)
            from firmware_py.resolved_config import read_resolved_config

            config = read_resolved_config(args.resolved_config)
        else:
            config = load_controller_config(args.config)
        if args.bench and not args.resolved_config:
            from benchio.bench_file import BenchFileError, load_bench

            try:
                config = config.with_bench(load_bench(args.bench))
            except BenchFileError as exc:
                raise ConfigError(None, str(exc)) from exc
        if args.change:
            config = apply_changes(config, args.change)
    except ConfigError as exc:
        print(f"firmware: error: {exc}", file=sys.stderr)
        return 2
    except TypeError as exc:
        print(f"firmware: error: --change: {exc}", file=sys.stderr)
        return 2
    from firmware_py.program import ProgramFileError

    try:
        programs = load_programs(args, config)
    except ProgramFileError as exc:
        print(f"firmware: error: {exc}", file=sys.stderr)
        return 2
    print(f"firmware: test programs loaded: {', '.join(map(str, programs.ids)) or 'none'}", file=sys.stderr)
    from benchio.io_profile import load_profile_or_report

    profile, ok = load_profile_or_report(args.profile, "firmware: ")
    if not ok:
        return 2
    bus, problem, status = open_node_bus(args.bus, "firmware")
    if bus is None:
        print(f"firmware: error: {problem}", file=sys.stderr)
        return status
    if args.mode == "realtime":
        try:
            print(f"firmware: {realtime_setup(priority=args.priority, cpu=args.cpu, idle_poller=args.idle_poller)}", file=sys.stderr)
        except ValueError as exc:
            print(f"firmware: error: --priority: {exc}", file=sys.stderr)
            return 2
    hot = args.hot_margin_us * 1e-6 if args.hot_margin_us > 0.0 else None
    service = ServiceNotifier()  # systemd Type=notify (deploy/); a no-op when run by hand
    node = FirmwareNode(bus, config, mode=args.mode, fixed_point=args.fixed_point, hot_margin_s=hot,
                        stop_after=args.samples, profile=profile, watchdog=service.watchdog_feeder(),
                        programs=programs)
    service.ready(f"{args.mode} on {args.bus}, law {config.law}" + (f", profile {profile.name}" if profile else ""))
    try:
        with no_gc_pauses():
            status = node.run()
    finally:
        service.stopping()
        service.close()
        bus.shutdown()
    if args.stats:
        write_stats(node.stats(), args.stats)
    return status


if __name__ == "__main__":
    sys.exit(main())
