"""One-way frame latency (µs) and throughput (frames/s) between two processes, side by side:
localcan (``local``), python-can-remote (its websocket server) and SocketCAN vcan0 where it is up.

Goal: local one-way p99 <= 150 µs and >= 3x better than python-can-remote.

Latency: ping-pong at ~1 kHz after a warm-up, so that it measures latency, not queueing. Each
frame carries ``time.perf_counter_ns()`` (CLOCK_MONOTONIC, system-wide on Linux) taken just
before ``send``; the receiver subtracts it from the same clock just after ``recv`` returns, in
both directions. Throughput: a burst of frames with at most ``WINDOW`` un-acknowledged (so a
receiver that lags never overflows a queue), timed from the first send to the final count. The
buses take turns in ROUNDS rounds, each against a fresh echo process.

Each bus is measured twice: with both ends at normal priority, and as the real-time nodes use it
(``, real time``): both ends in processes of their own with the nodes' set-up
(benchio.realtime.realtime_setup: memory locked, SCHED_FIFO 50, pinned to CPUs 0 and 1, the CPUs
kept awake as the nodes keep them). The goal is judged on the real-time rows.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field


import can

from benchio.bus_spec import socketcan_status
from hil.remote_server import start_remote_server

PING, WARM, PONG = 0x100, 0x101, 0x102
DATA, ACK, END, COUNT = 0x200, 0x201, 0x202, 0x203
ROUNDS = 3  # the buses take turns, so that a neighbour's load burst hits them alike
WARMUP, PINGS, PERIOD_S = 200, 1000, 1e-3  # per round
FRAMES, WINDOW, ACK_EVERY = 10_000, 1000, 100  # per round
REPLY_TIMEOUT_S = 2.0
GOAL_P99_US, GOAL_RATIO = 150.0, 3.0
RT_PRIORITY, PING_CPU, ECHO_CPU = 50, 0, 1  # the real-time rows: as hil runs the plant and the firmware


@dataclass(frozen=True)
class Target:
    """A bus to measure: python-can ``interface``, ``channel`` and extra keyword arguments."""

    label: str
    interface: str
    channel: str
    kwargs: tuple[tuple[str, str], ...] = ()
    realtime: bool = False  # both ends as the real-time nodes run (see the module docstring)

    def in_real_time(self) -> "Target":
        return Target(f"{self.label}, real time", self.interface, self.channel, self.kwargs, True)

    def open(self) -> can.BusABC:
        bus = can.Bus(interface=self.interface, channel=self.channel, **dict(self.kwargs))
        if self.interface == "remote":  # as the HIL nodes do: no Nagle delay on small frames
            bus.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return bus


@dataclass
class Result:
    """The rounds of one bus: one-way latencies (µs), throughput seconds and frame counts."""

    one_way_us: list[float] = field(default_factory=list)
    seconds: float = 0.0
    sent: int = 0
    received: int = 0

    @property
    def frames_per_s(self) -> float:
        return self.sent / self.seconds if self.seconds else float("nan")


def _stamp(msg: can.Message) -> can.Message:
    msg.data[:8] = time.perf_counter_ns().to_bytes(8, "little")
    return msg


def _frame(arbitration_id: int, value: int = 0) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=value.to_bytes(8, "little"))


def _value(msg: can.Message) -> int:
    return int.from_bytes(msg.data[:8], "little")


def _as_node(target: Target, cpu: int) -> None:
    if target.realtime:
        from benchio.realtime import realtime_setup

        realtime_setup(priority=RT_PRIORITY, cpu=cpu)


def _echo(target: Target, conn) -> None:
    """The second process: answers pings with pongs, counts and acknowledges data frames."""
    _as_node(target, ECHO_CPU)
    bus = target.open()
    conn.send("ready")
    one_way_ns, received, pong = [], 0, _frame(PONG)
    try:
        while (msg := bus.recv(10.0)) is not None:
            now = time.perf_counter_ns()
            kind = msg.arbitration_id
            if kind in (PING, WARM):
                if kind == PING:
                    one_way_ns.append(now - _value(msg))
                bus.send(_stamp(pong))
            elif kind == DATA:
                received += 1
                if received % ACK_EVERY == 0:
                    bus.send(_frame(ACK, received))
            elif kind == END:
                bus.send(_frame(COUNT, received))
                break
    finally:
        conn.send(one_way_ns)
        bus.shutdown()


def _await(bus: can.BusABC, kind: int, timeout: float = REPLY_TIMEOUT_S) -> can.Message | None:
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == kind:
            return msg
    return None


def _ping_pong(bus: can.BusABC) -> list[float]:
    """One-way latencies (ns) of the pongs; the echo process keeps those of the pings."""
    for _ in range(500):  # until the other end is there (joins, connections)
        bus.send(_frame(WARM))
        if _await(bus, PONG, 0.02):
            break
    while bus.recv(0.05) is not None:  # late pongs of the joining phase
        pass
    back_ns, ping, warm = [], _frame(PING), _frame(WARM)
    start = time.monotonic()
    for k in range(WARMUP + PINGS):
        time.sleep(max(0.0, start + k * PERIOD_S - time.monotonic()))
        bus.send(_stamp(warm if k < WARMUP else ping))
        reply = _await(bus, PONG)
        now = time.perf_counter_ns()
        if reply is not None and k >= WARMUP:
            back_ns.append(now - _value(reply))
    return back_ns


def _throughput(bus: can.BusABC) -> tuple[float, int]:
    """(seconds, frames the other end counted) of FRAMES data frames."""
    acked, data = 0, _frame(DATA)
    t0 = time.perf_counter()
    for sent in range(FRAMES):
        while sent - acked >= WINDOW:
            msg = _await(bus, ACK)
            if msg is None:
                break
            acked = _value(msg)
        bus.send(data)
        while sent % ACK_EVERY == 0 and (msg := bus.recv(0)) is not None:
            if msg.arbitration_id == ACK:
                acked = _value(msg)
    bus.send(_frame(END))
    count = _await(bus, COUNT, 10.0)
    return time.perf_counter() - t0, (_value(count) if count is not None else 0)


def _ping_and_burst(target: Target) -> tuple[list[float], float, int]:
    """This side of a round: (one-way ns of the pongs, burst seconds, frames counted)."""
    bus = target.open()
    try:
        back_ns = _ping_pong(bus)
        seconds, received = _throughput(bus)
    finally:
        bus.shutdown()
    return back_ns, seconds, received


def _pinger(target: Target, conn) -> None:
    """The first side in a process of its own (a real-time round): set up as a node, then measure."""
    _as_node(target, PING_CPU)
    conn.send(_ping_and_burst(target))


def measure(target: Target, result: Result) -> None:
    """One round of both tests between a fresh echo process on ``target`` and this process (a
    real-time round: a fresh process of its own)."""
    context = multiprocessing.get_context("spawn")
    ours, theirs = context.Pipe()
    echo = context.Process(target=_echo, args=(target, theirs), daemon=True)
    echo.start()
    pinger = None
    try:
        if not ours.poll(30) or ours.recv() != "ready":
            raise RuntimeError("the echo process did not open the bus")
        if target.realtime:
            mine, its = context.Pipe()
            pinger = context.Process(target=_pinger, args=(target, its), daemon=True)
            pinger.start()
            if not mine.poll(120):
                raise RuntimeError("the measuring process did not finish")
            back_ns, seconds, received = mine.recv()
        else:
            back_ns, seconds, received = _ping_and_burst(target)
        forth_ns = ours.recv() if ours.poll(10) else []
    finally:
        for process in (pinger, echo):
            if process is not None:
                process.join(10)
                if process.is_alive():
                    process.kill()
    result.one_way_us += [ns * 1e-3 for ns in forth_ns + back_ns]
    result.seconds += seconds
    result.sent += FRAMES
    result.received += received


def _quantile(values: list[float], q: float) -> float:
    return values[min(len(values) - 1, int(q * len(values)))]


def _row(label: str, r: Result) -> str:
    v = sorted(r.one_way_us) or [float("nan")]
    return (f"{label:33s} {len(r.one_way_us):6d} {_quantile(v, 0.5):9.1f} {_quantile(v, 0.99):8.1f} "
            f"{_quantile(v, 0.999):9.1f} {v[-1]:8.1f} {r.frames_per_s:10.0f} {r.received:6d}/{r.sent}")


def _start_remote_server() -> tuple[subprocess.Popen, str]:
    """(process, ws:// URL) of python-can-remote's server on 127.0.0.1, started as HIL runs do."""
    return start_remote_server()


def _vcan_absent(channel: str = "vcan0") -> str | None:
    """Why SocketCAN ``channel`` cannot be measured here, or None if it exists and is up."""
    ok, why = socketcan_status(channel)
    return None if ok else why


def _targets(local_dir: str, server_url: str | None) -> list[Target]:
    targets = [Target("local", "local", "bench", (("directory", local_dir),))]
    if server_url:
        targets.append(Target("python-can-remote", "remote", server_url))
    why = _vcan_absent()
    if why is None:
        targets.append(Target("socketcan vcan0", "socketcan", "vcan0"))
    else:
        print(f"socketcan vcan0: absent ({why})")
    return targets + [target.in_real_time() for target in targets]


def _summary(results: dict[str, Result]) -> None:
    def p99(label: str) -> float:
        return _quantile(sorted(results[label].one_way_us), 0.99)

    for suffix in ("", ", real time"):
        local, remote = results.get("local" + suffix), results.get("python-can-remote" + suffix)
        if local is None or not local.one_way_us:
            print(f"goal not judged: the local bus{suffix} was not measured")
            continue
        if remote is not None and remote.one_way_us:
            for q, name in ((0.5, "median"), (0.99, "p99"), (0.999, "p99.9")):
                ratio = _quantile(sorted(remote.one_way_us), q) / _quantile(sorted(local.one_way_us), q)
                print(f"remote / local one-way {name}{suffix}: {ratio:.1f}x")
            print(f"local / remote frames/s{suffix}: {local.frames_per_s / remote.frames_per_s:.1f}x")
            ratio_ok = p99("python-can-remote" + suffix) / p99("local" + suffix) >= GOAL_RATIO
        else:
            ratio_ok = False
        met = p99("local" + suffix) <= GOAL_P99_US and ratio_ok
        print(f"goal{' (judged here)' if suffix else ' (normal priority: not judged)'}: local one-way p99 <= "
              f"{GOAL_P99_US:.0f} µs and >= {GOAL_RATIO:.0f}x better than python-can-remote: "
              f"{'met' if met else 'NOT met'} (local{suffix} p99 {p99('local' + suffix):.1f} µs)")


def main() -> None:
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    print(f"{ROUNDS} rounds, the buses in turn; one round: {PINGS} ping-pongs at {1 / PERIOD_S:.0f} Hz after "
          f"{WARMUP} warm-up (one-way both ways), then {FRAMES} frames, at most {WINDOW} unacknowledged")
    local_dir = tempfile.mkdtemp(prefix="bench-localcan-")
    server, url = None, None
    try:
        try:
            server, url = _start_remote_server()
        except (OSError, RuntimeError) as exc:
            print(f"python-can-remote: not measured ({exc})")
        targets = _targets(local_dir, url)
        results = {target.label: Result() for target in targets}
        for _ in range(ROUNDS):
            for target in targets:
                try:
                    measure(target, results[target.label])
                except (OSError, RuntimeError, can.CanError) as exc:
                    print(f"{target.label}: a round failed: {exc}")
        print(f"{'bus':33s} {'n':>6s} {'median µs':>9s} {'p99 µs':>8s} {'p99.9 µs':>9s} {'max µs':>8s} "
              f"{'frames/s':>10s} {'counted':>13s}")
        for label, result in results.items():
            print(_row(label, result))
        _summary(results)
    finally:
        if server is not None:
            server.terminate()
            server.wait(10)
        shutil.rmtree(local_dir, ignore_errors=True)
        load = os.getloadavg()
        print(f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
