"""``python -m plant_sim``: the plant's command line (bar, mm and kN at this edge only)."""

from __future__ import annotations

import argparse
import os
import sys

from benchio.bench_file import BAR, DEFAULT_BENCH, BenchFileError, load_bench, parse_plant_factors, with_factors
from benchio.cpu_awake import IDLE_POLLER_MODES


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


def _linear_command(args: argparse.Namespace) -> int:
    import control as ct

    from plant_sim import linear as lm

    bench = load_bench(args.bench)
    try:
        op = lm.operating_point(bench, x_p=args.x_p, v_p=args.v_p)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lin = lm.linearise(bench, op)
    seed = lm.linearise(bench, lm.seed_operating_point(bench, x_p=args.x_p))
    print(f"operating point (nonlinear steady state, no load, eq 5.10) at x_p = {op.x_p:+.3f} m, "
          f"v_p = {op.v_p:+.3f} m/s")
    print(f"  x_v0 = {op.x_v:+.4f}  (|x_v0| {abs(op.x_v):.3f}; seed 0.17, sign dropped)")
    print(f"  p_L0 = {op.p_l / BAR:+.2f} bar (seed -20.6 bar)   p_A = {op.p_a / BAR:.2f} bar   "
          f"p_B = {op.p_b / BAR:.2f} bar   F_L = {op.f_l / 1e3:+.3f} kN")
    print(f"  k_qx = {lin.k_qx:.4e} m^3/s   k_qp = {lin.k_qp:.4e} m^3/(s Pa)   C_H = {lin.c_h:.4e} Pa/m^3")
    print(f"  seed's point (x_v0 = +0.17, p_L0 = -20.6 bar, x_v >= 0 branch): k_qx = {seed.k_qx:.4e}, "
          f"k_qp = {seed.k_qp:.4e}")

    def roots(values) -> str:
        text = [f"{r.real:.1f}" if abs(r.imag) < 1e-6 * abs(r) else f"{r.real:.1f}{r.imag:+.1f}j" for r in values]
        return ", ".join(text) or "none"

    print("transfer functions (poles, zeros in 1/s; margins of the unity-feedback loop at gain 1)")
    for name, g in lin.transfer_functions().items():
        m = lm.continuous_margins(g)
        gm = (f"GM {m.gain_margin:.3e} ({m.gain_margin_db:+.1f} dB) at {m.phase_crossover_hz:.1f} Hz"
              if m.gain_margin != float("inf") else "GM inf (phase never -180 deg)")
        pm = f"PM {m.phase_margin_deg:+.1f} deg at {m.crossover_hz:.4g} Hz" if m.crossover_hz == m.crossover_hz else ""
        print(f"  {name:8s} DC gain {float(g.dcgain()):.4e}  poles [{roots(g.poles())}]  zeros [{roots(g.zeros())}]")
        print(f"  {'':8s} {gm}, {pm}".rstrip(", "))
    print(f"critical proportional gain of G_Fu : {lm.critical_gain(lin.g_fu):.3e} 1/N "
          f"(seed {lm.SEED_CRITICAL_GAIN:.1e}; at the seed's point {lm.critical_gain(seed.g_fu):.3e})")
    print(f"G_Fx -3 dB bandwidth              : {lm.bandwidth_hz(lin.g_fx):6.1f} Hz (seed 'about "
          f"{lm.SEED_BANDWIDTH_HZ:.0f} Hz' at x_p = 0)")
    print(f"G_Fx natural frequency |p|/2pi    : {lm.natural_frequency_hz(lin.g_fx):6.1f} Hz "
          f"(the seed's 25 Hz is this; see plant_sim/LINEAR.md)")
    print("seed's PI loops, sampled (zoh plant, PI kp + ki dt z/(z-1), one sample delay z^-1)")
    loops = (("PI on G_Fu (table 5.2)", lin.g_fu, lm.SEED_PI_GAINS),
             ("flow PI on G_Fqref (table 6.1)", lin.g_fqref, lm.SEED_FLOW_PI_GAINS))
    for label, g, (kp, ki) in loops:
        m = lm.continuous_margins(ct.tf([kp, ki], [1.0, 0.0]) * g)
        print(f"  {label}: kp {kp:.2g}, ki {ki:.2g}")
        print(f"    continuous     : GM {m.gain_margin_db:+6.1f} dB, PM {m.phase_margin_deg:+6.1f} deg, "
              f"crossover {m.crossover_hz:5.1f} Hz, {'stable' if m.stable else 'UNSTABLE'}")
        for dt in (1e-3, 5e-4):
            m = lm.discrete_loop_margins(g, (kp, ki), dt, delay_samples=1)
            print(f"    {1 / dt / 1e3:g} kHz, 1 delay : GM {m.gain_margin_db:+6.1f} dB, PM {m.phase_margin_deg:+6.1f} "
                  f"deg, crossover {m.crossover_hz:5.1f} Hz, {'stable' if m.stable else 'UNSTABLE'}")
    if args.png:
        try:
            paths = lm.write_bode_plots(bench, args.png, x_p=args.x_p, v_p=args.v_p)
        except OSError as exc:
            print(f"error: cannot write the Bode plots to {args.png}: {exc}", file=sys.stderr)
            return 2
        for path in paths:
            print(f"  wrote {path}")
    return 0


def _serve_command(args: argparse.Namespace) -> int:
    from benchio.bus_spec import open_node_bus
    from benchio.realtime import die_with_parent, no_gc_pauses, realtime_setup
    from plant_sim.bus_node import BenchIO, LockstepPlantNode, RealtimePlantNode, write_stats
    from plant_sim.faults import FaultInjector, FaultSchedule, FaultScheduleError
    from plant_sim.hydraulic_power import HydraulicPowerUnit
    from plant_sim.simulator import PlantSimulator

    parent = os.environ.get("FORCE_BENCH_PARENT_PID")
    if parent:
        die_with_parent(int(parent))
    bench = with_factors(load_bench(args.bench), parse_plant_factors(args.plant_factor))
    if args.supply_bar is not None:
        if not args.supply_bar > 0.0:
            print(f"error: --supply-bar must be > 0, got {args.supply_bar}", file=sys.stderr)
            return 2
        bench = bench.replace(p_s=args.supply_bar * BAR)
    if not 100.0 <= args.rate_hz <= 10000.0:
        print(f"error: --rate-hz must be within 100..10000, got {args.rate_hz}", file=sys.stderr)
        return 2
    try:
        schedule = FaultSchedule.from_cli(args.fault)
        if args.fault_file:
            schedule = FaultSchedule.from_toml(args.fault_file).merged(schedule)
    except FaultScheduleError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    dt = 1.0 / args.rate_hz
    plant = PlantSimulator(bench, dt=dt, supply=HydraulicPowerUnit(bench, level=args.power))
    from benchio.io_profile import load_profile_or_report

    profile, ok = load_profile_or_report(args.profile, "")
    if not ok:
        return 2
    profile = None if profile is None or profile.closed_by == "index" else profile
    try:
        if profile is None:
            injector = FaultInjector(schedule, dt=dt, seed=args.seed) if schedule.faults else None
        else:
            from plant_sim.profile_bench_io import profile_fault_injector

            injector = profile_fault_injector(schedule, profile, dt=dt, seed=args.seed) if schedule.faults else None
    except FaultScheduleError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    bus, problem, status = open_node_bus(args.bus, "plant")
    if bus is None:
        print(f"error: {problem}", file=sys.stderr)
        return status
    realtime = args.mode == "realtime"
    if profile is None:
        io = BenchIO(plant, faults=injector, realtime=realtime)
    else:
        from plant_sim.profile_bench_io import ProfileBenchIO

        io = ProfileBenchIO(plant, profile, faults=injector, realtime=realtime)
    if realtime:
        report = realtime_setup(priority=args.priority, cpu=args.cpu, idle_poller=args.idle_poller)
        io.stats.realtime = str(report)
        print(f"plant: {report}", file=sys.stderr)
    if args.fault_inbox and profile is not None:
        print("error: --fault-inbox: the bench DBC's plant only (not with --profile)", file=sys.stderr)
        return 2
    node = (RealtimePlantNode(bus, io, samples=args.samples, hot_margin_s=args.hot_margin_us * 1e-6,
                              fault_inbox=args.fault_inbox) if realtime
            else LockstepPlantNode(bus, io, samples=args.samples, fault_inbox=args.fault_inbox))
    try:
        with no_gc_pauses():
            stats = node.run()
    except TimeoutError as exc:
        print(f"plant: {exc}", file=sys.stderr)
        return 4
    finally:
        bus.shutdown()
    write_stats(stats, args.stats)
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

    linear = sub.add_parser("linear", help="linear model: operating point, transfer functions, margins")
    linear.add_argument("--x-p", type=float, default=0.0, help="piston position of the linearisation [m]")
    linear.add_argument("--v-p", type=float, default=0.1, help="piston velocity of the linearisation [m/s]")
    linear.add_argument("--png", help="write Bode plots (figs 5.3, 5.4, 6.4) into this directory")
    _bench_argument(linear)
    linear.set_defaults(handler=_linear_command)

    serve = sub.add_parser("serve", help="the plant as the bench on a CAN bus (valve driver + transducers)")
    serve.add_argument("--bus", required=True, help="socketcan:CHANNEL, local:CHANNEL or remote:URL")
    serve.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    serve.add_argument("--rate-hz", type=float, default=1000.0, help="sample rate = control rate [Hz]")
    serve.add_argument("--samples", type=int, help="stop after this many periods (default: until SIGTERM)")
    serve.add_argument("--supply-bar", type=float, help="supply pressure [bar] (default: the bench file's)")
    serve.add_argument("--stats", help="write the run's statistics (JSON) here instead of stdout")
    serve.add_argument("--power", choices=("off", "low", "high"), default="high",
                       help="the power unit's level at start (default: high, a pre-pressurised bench)")
    serve.add_argument("--fault", action="append", default=[], metavar="NAME@TIME[:PARAMS]",
                       help="inject a fault (plant_sim/faults.py), e.g. specimen_break@1.5 or "
                            "sensor_offset@1:sensor=p_a,offset_bar=30; repeatable")
    serve.add_argument("--fault-file", help="a fault schedule (TOML, [[fault]] tables)")
    serve.add_argument("--seed", type=int, default=0, help="seed of the faults' noise and corruption")
    serve.add_argument("--fault-inbox", metavar="FILE", help="on SIGUSR1, inject the faults of FILE (one "
                                                             "NAME[:PARAMS] per line) from the next period on")
    serve.add_argument("--profile", help="the rig's I/O profile (TOML, profiles/): speak its DBC's frames")
    serve.add_argument("--plant-factor", action="append", default=[], metavar="NAME=FACTOR",
                       help="multiply a bench parameter (BenchParameters name, e.g. q_n=0.7) of this plant; "
                            "repeatable")
    serve.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority in real time (1..99)")
    serve.add_argument("--cpu", type=int, help="pin the plant to this CPU (real time)")
    serve.add_argument("--idle-poller", choices=IDLE_POLLER_MODES, default="auto",
                       help="real time: keep the CPU from halting between periods with a spinning process of the idle "
                            "class (auto: only in a virtual machine without a cpuidle driver, where a halted vCPU "
                            "wakes late; benchio/cpu_awake.py; default %(default)s)")
    serve.add_argument("--hot-margin-us", type=float, default=150.0,
                       help="real time: poll the bus without sleeping from this long before each deadline "
                            "(0: sleep up to it; default %(default)g)")
    _bench_argument(serve)
    serve.set_defaults(handler=_serve_command)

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
    except BrokenPipeError:  # `... | head`: the reader has gone, nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
