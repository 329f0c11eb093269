"""``python -m firmware_py``: the force-control firmware as a node on a CAN bus."""

from __future__ import annotations

import argparse
import sys

from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, ConfigError, load_controller_config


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
    parser.add_argument("--bus", required=True, help="socketcan:CHANNEL or remote:URL (the fallback bus)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="realtime",
                        help="timeouts: realtime = 3 periods; lockstep = the plant waits for us")
    parser.add_argument("--config", default=str(DEFAULT_CONTROLLER_CONFIG), help="controller TOML")
    parser.add_argument("--bench", help="bench file whose datasheet values the controller is told "
                                        "(geometry, valve, fluid); default: those in --config")
    parser.add_argument("--change", action="append", type=_parse_change, default=[], metavar="KEY=VALUE",
                        help="override a ControllerConfig field (SI), e.g. constant_p_a=10500000")
    parser.add_argument("--fixed-point", action="store_true", help="the integer control law")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    from firmware_py.node import FirmwareNode
    from hil.bus_config import open_node_bus
    from plant_sim.bench_file import BenchFileError, load_bench

    try:
        config = load_controller_config(args.config)
        if args.bench:
            config = config.with_bench(load_bench(args.bench))
        if args.change:
            config = apply_changes(config, args.change)
    except (ConfigError, BenchFileError) as exc:
        print(f"firmware: error: {exc}", file=sys.stderr)
        return 2
    except TypeError as exc:
        print(f"firmware: error: --change: {exc}", file=sys.stderr)
        return 2
    bus, problem, status = open_node_bus(args.bus, "firmware")
    if bus is None:
        print(f"firmware: error: {problem}", file=sys.stderr)
        return status
    from hil.scheduling import no_gc_pauses, raise_priority

    if args.mode == "realtime":
        print(f"firmware: {raise_priority()}", file=sys.stderr)
    try:
        with no_gc_pauses():
            return FirmwareNode(bus, config, mode=args.mode, fixed_point=args.fixed_point).run()
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
