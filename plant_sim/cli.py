"""``python -m plant_sim``: the plant's command line (bar, mm and kN at this edge only)."""

from __future__ import annotations

import argparse
import sys

from plant_sim.bench_file import BAR, DEFAULT_BENCH, BenchFileError, load_bench


def _bench_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bench", default=str(DEFAULT_BENCH), help="bench file (TOML); default: %(default)s")


def _step_command(args: argparse.Namespace) -> int:
    from plant_sim import step_response as sr

    bench = load_bench(args.bench)
    if args.no_load:
        bench = bench.replace(k_s=0.0, b_p=0.0)
    p_a = None if args.p_a is None else args.p_a * BAR
    p_b = None if args.p_b is None else args.p_b * BAR
    response = sr.run_step(bench, valve=args.valve, t_end=args.t_end, p_a=p_a, p_b=p_b)
    if args.csv:
        sr.write_csv(args.csv, response.samples)
    settle = response.settling_time
    settle_txt = f"{settle * 1e3:.1f} ms" if settle != float("inf") else "not settled"
    print(f"valve step {args.valve:+.3f}, {'no load' if args.no_load else 'spring-damper load'}, "
          f"t_end {args.t_end:g} s")
    print(f"  steady load force : {response.steady_load_force / 1e3:8.2f} kN")
    print(f"  settling time (2%): {settle_txt:>11}")
    print(f"  overshoot         : {response.overshoot * 100:8.1f} %")
    if args.no_load and abs(args.valve - 0.1) < 1e-12:
        print(f"  seed (fig. 5.6)   : {sr.SEED_STEADY_LOAD_FORCE_N / 1e3:.1f} kN nonlinear, "
              f"{sr.SEED_LINEAR_STEADY_LOAD_FORCE_N / 1e3:.1f} kN linear, ~{sr.SEED_SETTLING_TIME_S * 1e3:.0f} ms "
              f"settling, ~{sr.SEED_OVERSHOOT * 100:.0f} % overshoot")
    if args.csv:
        print(f"  wrote {args.csv}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m plant_sim", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    step = sub.add_parser("step", help="open-loop valve step response (seed fig. 5.6)")
    step.add_argument("--valve", type=float, required=True, help="valve step, normalised (0.1 = 10 %%)")
    step.add_argument("--t-end", type=float, default=0.3, help="simulated time [s]")
    step.add_argument("--no-load", action="store_true", help="F_ext = 0 (no specimen)")
    step.add_argument("--csv", help="write t,x_p,v_p,p_a,p_b,x_v,f_l (SI), one row per ms")
    step.add_argument("--p-a", type=float, help="initial piston-side pressure [bar]")
    step.add_argument("--p-b", type=float, help="initial rod-side pressure [bar]")
    _bench_argument(step)
    step.set_defaults(handler=_step_command)

    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except BenchFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
