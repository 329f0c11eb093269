"""``python -m hil console [--bus ...] [--sim]``: the operator's console in the browser.

The console is a bus participant of its own (the bench PC), in this process: the control loop
runs in the firmware's. ``--sim`` starts the simulated bench too (plant and firmware, lockstep,
on a fresh channel of the local bus, hydraulics off), so that the command alone is a demo:
open the printed address, switch the power on, enable, start a program. ``--mode realtime``
runs that bench at its 1 kHz on the wall clock instead, as ``hil run --mode realtime`` runs it
(plant and firmware SCHED_FIFO on a CPU each, their CPUs kept awake; the console stays a
normal process).
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bus", default="auto", help="auto (vcan0 if up, else a fresh local channel), "
                                                      "socketcan:CHANNEL, local:CHANNEL or remote:URL")
    parser.add_argument("--sim", action="store_true", help="start the simulated bench (plant + firmware) on the bus")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="with --sim: the simulated bench's pace (realtime: 1 kHz on the wall clock, "
                             "as hil run --mode realtime; default %(default)s)")
    parser.add_argument("--port", type=int, default=8080, help="HTTP port on 127.0.0.1 (0: any free one)")
    parser.add_argument("--config", help="the firmware's controller TOML (default: the firmware's own)")
    parser.add_argument("--programs", help="the test programs' directory the firmware loads (default: programs/)")
    parser.add_argument("--out-dir", default="out", help="where recordings go (default %(default)s)")
    parser.add_argument("--fault", action="append", default=[], metavar="NAME@T[:PARAMS]",
                        help="with --sim: a fault the plant injects at plant time T (as hil run --fault)")


def _fail(text: str, status: int = 2) -> int:
    print(f"console: error: {text}", file=sys.stderr)
    return status


def run(args: argparse.Namespace) -> int:
    import asyncio
    import threading
    from pathlib import Path

    import can
    from aiohttp import web

    from benchio.bus_spec import BusConfigError, open_bus
    from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, ConfigError, load_controller_config
    from firmware_py.program import DEFAULT_PROGRAMS_DIR, ProgramFileError, ProgramLibrary
    from firmware_py.resolved_config import write_resolved_config
    from hil.bus_run import resolve_bus
    from hil.console.bench_link import BenchLink
    from hil.console.server import ConsoleServer, Recorder
    from hil.console.station import Station
    from hil.processes import ChildDied, ProcessGroup
    from plant_sim.faults import FaultSchedule, FaultScheduleError

    try:
        config = load_controller_config(args.config or DEFAULT_CONTROLLER_CONFIG)
        programs_dir = Path(args.programs or DEFAULT_PROGRAMS_DIR)
        library = ProgramLibrary.from_paths([programs_dir], dt=config.dt)
        FaultSchedule.from_cli(list(args.fault))
        spec, why = resolve_bus(args.bus)
    except (ConfigError, ProgramFileError, FaultScheduleError, BusConfigError) as exc:
        return _fail(str(exc))
    if args.fault and not args.sim:
        return _fail("--fault needs --sim (the plant injects it)")
    if args.mode != "lockstep" and not args.sim:
        return _fail("--mode needs --sim (it is the simulated bench's pace)")
    if not 0 <= args.port <= 65535:
        return _fail(f"--port {args.port}: 0..65535")
    compiled = {pid: library.program(pid, dt=config.dt) for pid in library.ids}
    station = Station(law=config.law, switch=config.switch, feedback=config.feedback,
                      programs={pid: p.name for pid, p in compiled.items()},
                      parameters={pid: dict(p.parameters) for pid, p in compiled.items()}, dt=config.dt)
    lock = threading.Lock()
    with ProcessGroup() as children:
        resolved = write_resolved_config(config, children.path("controller.json"))
        try:
            bus = open_bus(spec)
        except can.CanError as exc:
            return _fail(f"the bus does not open: {exc}", 3)
        print(f"console: bus {why}", flush=True)
        if not (args.sim and args.mode == "lockstep"):  # beside a real-time bench: not starved by the browser
            from benchio.realtime import listener_priority

            print(f"console: {listener_priority()}", flush=True)
        link = BenchLink(bus, station, config, lock)
        link.start()
        try:
            if args.sim:
                realtime = args.mode == "realtime"  # the CPUs as hil run gives them (hil/bus_run.py)
                fw = ["--bus", str(spec), "--mode", args.mode, "--resolved-config", str(resolved),
                      "--programs", str(programs_dir), *(["--cpu", "1"] if realtime else [])]
                children.python("firmware", "firmware_py", *fw)
                faults = [a for f in args.fault for a in ("--fault", f)]
                inbox = children.path("fault-inbox.txt")
                plant = children.python("plant", "plant_sim", "serve", "--bus", str(spec), "--mode", args.mode,
                                        "--power", "off", "--fault-inbox", inbox, *faults, "--rate-hz",
                                        repr(1.0 / config.dt), *(["--cpu", "0"] if realtime else []))
                sim_plant = (plant.proc, inbox)
                print(f"console: the simulated bench (plant + firmware, {args.mode}) is running", flush=True)
            server = ConsoleServer(station, lock, Recorder(str(spec), Path(args.out_dir), str(resolved)), link=link,
                                   sim_plant=sim_plant if args.sim else None)
            asyncio.run(_serve(server, args.port, children if args.sim else None))
        except ChildDied as exc:
            return _fail(f"the simulated bench failed: {exc}", 1)
        except OSError as exc:
            return _fail(f"cannot serve on 127.0.0.1:{args.port}: {exc.strerror or exc}")
        except KeyboardInterrupt:
            pass
        finally:
            link.stop()
            bus.shutdown()
    return 0


async def _serve(server, port: int, children) -> None:
    import asyncio
    import signal

    from aiohttp import web

    runner = web.AppRunner(server.app)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", port)  # loopback only
    await site.start()
    bound = site._server.sockets[0].getsockname()[1]
    print(f"console: http://127.0.0.1:{bound}/", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        while not stop.is_set():
            if children is not None:
                children.check()  # a dead plant or firmware ends the console, named
            try:
                await asyncio.wait_for(stop.wait(), timeout=0.5)
            except asyncio.TimeoutError:
                pass
    finally:
        await runner.cleanup()
