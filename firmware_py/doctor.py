"""``python -m firmware_py doctor``: check the rig before the firmware moves it.

A checklist, each line ok / FAIL / skip (with the reason), exit status 0 only without a FAIL:
- the CAN interface exists and is up (SocketCAN: /sys/class/net and ``ip -details -json link``);
- its bit rate is the database's (the DBC's Baudrate attribute; with ``--profile``, the rig's DBC);
- its controller is error-active (not error-passive, not bus-off);
- the bus opens, and every frame the transducers publish is seen at its DBC cycle (within 25 %)
  in the listening time, with valid E2E protection;
- no other node commands the valve (no enabled ValveCommand on the bus);
- the valve is at zero (the spool position monitor reads within 2 % of null);
- the controller configuration is valid;
- real-time privileges are granted (SCHED_FIFO and locked memory, tried in a child process);
- the PC wakes a real-time thread on time: a child set up as the firmware's loop (SCHED_FIFO,
  memory locked, its CPU kept awake) sleeps to absolute deadlines one control period apart for
  ``--latency-s``, and a wake-up later than the sensor timeout's margin (2 periods) fails: in the
  loop it would latch ``sensor_timeout``.
"""

from __future__ import annotations

import json
import multiprocessing
import subprocess
import sys
import time
from dataclasses import dataclass

import can

from benchio.bus_spec import BusConfigError, BusSpec, open_bus, parse_bus
from dbc import BenchCodec, FrameError, ValveCommand
from dbc.frames import SENSOR_FRAME_TYPES, SensorMotion
from firmware_py.frame_io import SENSOR_TIMEOUT_PERIODS

CYCLE_TOLERANCE = 0.25  # a frame's mean period within 25 % of its DBC cycle
NULL_TOLERANCE = 0.02  # |x_v| for "the valve is at zero"
WAKEUP_PRIORITY = 50  # the firmware's default --priority


@dataclass(frozen=True)
class Check:
    name: str
    outcome: str  # "ok" | "FAIL" | "skip"
    detail: str

    def __str__(self) -> str:
        return f"[{self.outcome:^4}] {self.name}: {self.detail}"


def _ip_link(channel: str) -> dict | None:
    try:
        out = subprocess.run(["ip", "-details", "-json", "link", "show", channel], capture_output=True, text=True,
                             timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    try:
        return json.loads(out.stdout)[0]
    except (ValueError, IndexError):
        return None


def interface_checks(spec: BusSpec, bitrate: int) -> list[Check]:
    """Existence, up, bit rate and controller state of a SocketCAN interface."""
    if spec.interface != "socketcan":
        why = f"{spec.interface} is not a SocketCAN interface"
        return [Check(n, "skip", why) for n in ("interface up", "bit rate", "controller state")]
    link = _ip_link(spec.channel)
    if link is None:
        return [Check("interface up", "FAIL", f"no network interface {spec.channel} (ip link show {spec.channel})"),
                Check("bit rate", "skip", "no interface"), Check("controller state", "skip", "no interface")]
    up = "UP" in link.get("flags", [])
    checks = [Check("interface up", "ok" if up else "FAIL",
                    f"{spec.channel} is {'up' if up else 'down (ip link set ' + spec.channel + ' up)'}")]
    info = link.get("linkinfo", {})
    data = info.get("info_data", {})
    if info.get("info_kind") == "vcan":
        checks += [Check("bit rate", "skip", "vcan: a virtual interface has no bit timing"),
                   Check("controller state", "skip", "vcan: no CAN controller")]
        return checks
    got = data.get("bittiming", {}).get("bitrate")
    checks.append(Check("bit rate", "ok" if got == bitrate else "FAIL",
                        f"{got} bit/s, the database's {bitrate}" if got else "no bit timing reported"))
    state = data.get("state", "unknown")
    checks.append(Check("controller state", "ok" if state == "ERROR-ACTIVE" else "FAIL", state.lower()))
    return checks


def traffic_checks(bus: can.BusABC, codec: BenchCodec, listen_s: float) -> list[Check]:
    """Listen for ``listen_s``: the transducers' frames at their cycles, no foreign valve
    commands, the spool at null."""
    seen: dict[int, list[float]] = {}
    bad: dict[int, int] = {}
    enabled_commands = 0
    spool = None
    end = time.monotonic() + listen_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is None:
            continue
        try:
            frame = codec.decode(msg, check_counter=False)
        except FrameError:
            bad[msg.arbitration_id] = bad.get(msg.arbitration_id, 0) + 1
            continue
        seen.setdefault(msg.arbitration_id, []).append(msg.timestamp)
        if isinstance(frame, ValveCommand) and frame.enable:
            enabled_commands += 1
        elif isinstance(frame, SensorMotion):
            spool = frame.x_v
    checks = []
    for frame_type in SENSOR_FRAME_TYPES:
        ident, cycle = codec.frame_id(frame_type), codec.cycle_time_s(frame_type)
        checks.append(_cycle_check(f"{frame_type.__name__} every {cycle * 1e3:g} ms", seen.get(ident, []), cycle,
                                   bad.get(ident, 0), listen_s))
    checks.append(Check("no other controller", "ok" if not enabled_commands else "FAIL",
                        "no enabled ValveCommand on the bus" if not enabled_commands
                        else f"{enabled_commands} enabled ValveCommands from another node"))
    checks.append(_spool_check(spool))
    return checks


def _cycle_check(label: str, times: list[float], cycle: float, bad: int, listen_s: float) -> Check:
    """A transducer frame seen at its cycle (within CYCLE_TOLERANCE) and none failing its checks."""
    if len(times) < 3:
        return Check(label, "FAIL", f"{len(times)} frames in {listen_s:g} s ({bad} failed their checks)")
    period = (times[-1] - times[0]) / (len(times) - 1)
    ok = abs(period - cycle) <= CYCLE_TOLERANCE * cycle and not bad
    return Check(label, "ok" if ok else "FAIL",
                 f"{len(times)} frames, mean period {period * 1e3:.3f} ms, {bad} failed their checks")


def _spool_check(spool: float | None) -> Check:
    if spool is None:
        return Check("valve at zero", "FAIL", "no spool position received")
    ok = abs(spool) <= NULL_TOLERANCE
    return Check("valve at zero", "ok" if ok else "FAIL", f"spool at {spool * 100:+.2f} %")


def profile_traffic_checks(bus: can.BusABC, profile, listen_s: float, period_s: float) -> list[Check]:
    """The rig's own frames (an I/O profile, benchio.io_profile): each transducer message at its
    profiled cycle with valid checks, no other controller enabling the servo amplifier, the spool
    at null where the rig has a spool monitor. On a SYNC rig the doctor is the SYNC master while it
    listens (a SYNC every ``period_s``; it never sends a valve command)."""
    from dbc.rig_codec import RigCodec

    rig = RigCodec(profile)
    seen: dict[str, list[float]] = {}
    bad: dict[str, int] = {}
    enabled_frames = 0
    spool = None
    sync = rig.sync_id is not None
    start = time.monotonic()
    end, next_sync = start + listen_s, start
    while (now := time.monotonic()) < end:
        if sync and now >= next_sync:
            bus.send(rig.sync())
            next_sync += period_s
        msg = bus.recv(timeout=max(0.0, min(end, next_sync if sync else end) - time.monotonic()))
        if msg is None:
            continue
        if msg.arbitration_id in rig.inputs:
            name = rig.inputs[msg.arbitration_id].name
            try:
                _, readings = rig.decode_inputs(msg, check_counter=False)
            except FrameError:
                bad[name] = bad.get(name, 0) + 1
                continue
            seen.setdefault(name, []).append(msg.timestamp)
            spool = readings.get("x_v", spool)
        elif msg.arbitration_id in (rig.valve_id, rig.enable_id):
            try:
                values = rig.decode_command(msg)
            except FrameError:
                continue
            enabled_frames += bool(values.get("enable"))
    checks = []
    for name in profile.input_messages:
        cycle = profile.frames[name].cycle_s if name in profile.frames else period_s
        label = f"{name} every {cycle * 1e3:g} ms" + (" (answering SYNC)" if sync else "")
        checks.append(_cycle_check(label, seen.get(name, []), cycle, bad.get(name, 0), listen_s))
    checks.append(Check("no other controller", "ok" if not enabled_frames else "FAIL",
                        "nobody enables the servo amplifier" if not enabled_frames
                        else f"{enabled_frames} frames from another node enable the servo amplifier"))
    checks.append(_spool_check(spool) if "x_v" in profile.inputs
                  else Check("valve at zero", "skip", "the rig has no spool position monitor"))
    return checks


def _try_realtime(queue) -> None:
    from benchio.realtime import realtime_setup

    report = realtime_setup(priority=10, idle_poller=None)  # what is granted, not a loop's set-up
    queue.put((report.memory_locked, report.policy, report.notes))


def realtime_check() -> Check:
    """SCHED_FIFO and mlockall, tried in a child process (this one stays as it is)."""
    queue = multiprocessing.get_context("fork").Queue()
    child = multiprocessing.get_context("fork").Process(target=_try_realtime, args=(queue,))
    child.start()
    child.join(20)
    try:
        locked, policy, notes = queue.get(timeout=1)
    except Exception:  # noqa: BLE001 - a child that could not report is a failed check
        return Check("real-time privileges", "FAIL", "the test process did not report")
    ok = locked and policy.startswith("SCHED_FIFO")
    detail = f"{policy}, memory {'locked' if locked else 'not locked'}" + (f" ({'; '.join(notes)})" if notes else "")
    return Check("real-time privileges", "ok" if ok else "FAIL", detail)


def judge_wakeups(late_s: list[float], period_s: float) -> Check:
    """The wake-up check from the lateness [s] of wake-ups to absolute deadlines one period apart:
    FAIL if one came SENSOR_TIMEOUT_PERIODS - 1 periods late or later (in the loop, a stall that
    long latches sensor_timeout), or if none was measured."""
    name = "wake-up latency"
    if not late_s:
        return Check(name, "FAIL", "no wake-up was measured")
    ordered = sorted(late_s)
    p99, worst = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))], ordered[-1]
    limit = (SENSOR_TIMEOUT_PERIODS - 1) * period_s
    late = sum(x >= limit for x in ordered)
    detail = (f"{len(ordered)} wake-ups at {1.0 / period_s:g} Hz: p99 {p99 * 1e6:.0f} µs, max {worst * 1e3:.2f} ms; "
              f"{late} of them {limit * 1e3:g} ms late or later")
    if late:
        detail += " (each would latch sensor_timeout: this PC does not hold the loop; README, 'Real time')"
    return Check(name, "FAIL" if late else "ok", detail)


def _measure_wakeups(queue, period_s: float, seconds: float) -> None:
    from benchio.realtime import no_gc_pauses, realtime_setup, sleep_until

    realtime_setup(priority=WAKEUP_PRIORITY)  # as the firmware's loop is set up (its CPU kept awake too)
    late, clock = [], time.monotonic
    with no_gc_pauses():
        start = clock() + period_s
        for k in range(max(1, round(seconds / period_s))):
            due = start + k * period_s
            sleep_until(due)
            late.append(clock() - due)
    queue.put(late)


def wakeup_check(period_s: float, seconds: float) -> Check:
    """How late the PC wakes a thread set up as the loop's, measured in a child process."""
    queue = multiprocessing.get_context("fork").Queue()
    child = multiprocessing.get_context("fork").Process(target=_measure_wakeups, args=(queue, period_s, seconds))
    child.start()
    try:
        late = queue.get(timeout=seconds + 30.0)
    except Exception:  # noqa: BLE001 - a child that could not report is a failed check
        return Check("wake-up latency", "FAIL", "the measuring process did not report")
    finally:
        child.join(10)
    return judge_wakeups(late, period_s)


def run_doctor(bus_text: str, *, config_path: str, listen_s: float = 2.0, out=sys.stdout,
               profile_path: str | None = None, latency_s: float = 3.0) -> int:
    """Print the checklist; 0 if nothing failed, else 1 (2: the bus specification or the profile
    is unusable). With ``profile_path`` the rig's own DBC and frames are checked."""
    from benchio.io_profile import load_profile_or_report
    from firmware_py.controller_config import ConfigError, load_controller_config

    profile, ok = load_profile_or_report(profile_path, "doctor: ")
    if not ok:
        return 2

    try:
        spec = parse_bus(bus_text)
    except BusConfigError as exc:
        print(f"doctor: error: {exc}", file=sys.stderr)
        return 2
    if spec is None:
        print("doctor: error: name the rig's bus (socketcan:can0), not auto", file=sys.stderr)
        return 2
    codec = BenchCodec()
    bench_frames = profile is None or profile.closed_by == "index"
    bitrate = profile.bitrate if profile is not None else int(codec.database.dbc.attributes["Baudrate"].value)
    checks = interface_checks(spec, bitrate)
    period_s = 1e-3
    try:
        period_s = load_controller_config(config_path).dt
        checks.append(Check("configuration", "ok", f"{config_path} is valid"))
    except ConfigError as exc:
        checks.append(Check("configuration", "FAIL", str(exc)))
    try:
        bus = open_bus(spec)
    except can.CanError as exc:
        checks.append(Check("bus opens", "FAIL", str(exc)))
    else:
        checks.append(Check("bus opens", "ok", str(spec)))
        try:
            checks += (traffic_checks(bus, codec, listen_s) if bench_frames
                       else profile_traffic_checks(bus, profile, listen_s, period_s))
        finally:
            bus.shutdown()
    checks.append(realtime_check())
    checks.append(wakeup_check(period_s, latency_s))
    for check in checks:
        print(check, file=out)
    failed = [c for c in checks if c.outcome == "FAIL"]
    print(f"{len(checks) - len(failed)} of {len(checks)} checks passed or skipped; "
          f"{'the rig is ready' if not failed else 'do not run the firmware on this rig yet'}", file=out)
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m firmware_py doctor --bus socketcan:can0``: the checklist; its exit status."""
    import argparse

    from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG

    parser = argparse.ArgumentParser(prog="python -m firmware_py doctor", description=__doc__.splitlines()[0])
    parser.add_argument("--bus", required=True, help="the rig's bus: socketcan:can0 (or local:CHANNEL, remote:URL)")
    parser.add_argument("--config", default=str(DEFAULT_CONTROLLER_CONFIG), help="controller TOML to check")
    parser.add_argument("--profile", help="the rig's I/O profile (TOML): its own DBC's frames and bit rate")
    parser.add_argument("--listen-s", type=float, default=2.0, help="how long to listen to the transducers [s]")
    parser.add_argument("--latency-s", type=float, default=3.0,
                        help="how long to measure the PC's wake-ups at the control period [s]")
    args = parser.parse_args(argv)
    if not args.listen_s > 0.0:
        parser.error("--listen-s must be > 0")
    if not args.latency_s > 0.0:
        parser.error("--latency-s must be > 0")
    return run_doctor(args.bus, config_path=args.config, listen_s=args.listen_s, profile_path=args.profile,
                      latency_s=args.latency_s)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
