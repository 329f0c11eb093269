"""Firmware and plant as processes on a real bus: the fallback bus here, vcan0 where it is up.

One behavioural suite, several backends (python-can's back2back idea): every test that takes the
``bus`` fixture runs on the fallback bus (python-can-remote on 127.0.0.1) and, where SocketCAN's
vcan0 is up, on socketcan:vcan0 too; elsewhere that variant is skipped with the reason.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import BenchCodec, ControllerStatus, ValveCommand
from firmware_py.force_loop import SensorSample
from hil.bus_config import open_bus, parse_bus, socketcan_status
from hil.bus_run import run_on_bus
from hil.closed_loop import run_closed_loop
from hil.fallback_bus import start_fallback_server
from hil.scenarios import get_scenario
from plant_sim.bench_file import load_bench

ROOT = Path(__file__).resolve().parent.parent
SOCKETCAN_OK, SOCKETCAN_WHY = socketcan_status("vcan0")

pytestmark = pytest.mark.slow

BUSES = [
    pytest.param("fallback", id="fallback"),
    pytest.param("socketcan:vcan0", id="vcan0", marks=[
        pytest.mark.socketcan,
        pytest.mark.skipif(not SOCKETCAN_OK, reason=f"SocketCAN vcan0 not usable here: {SOCKETCAN_WHY}"),
    ]),
]


@pytest.fixture(params=BUSES)
def bus(request):
    """The --bus value of a run: 'remote:URL' of a fresh fallback server, or socketcan:vcan0."""
    if request.param != "fallback":
        yield request.param
        return
    proc, url = start_fallback_server()
    try:
        yield f"remote:{url}"
    finally:
        proc.terminate()
        proc.wait(10)


def _quantised_sim(scenario, duration_s):
    codec = BenchCodec()
    return run_closed_loop(scenario, duration_s=duration_s,
                           sensor_transform=lambda s: codec.quantise_sensors(s, saturate=True),
                           command_transform=codec.quantise_u_v)


@pytest.mark.parametrize("name", ["pi-sine", "comp1-sine"])
def test_lockstep_bus_run_equals_in_process_run_sample_for_sample(bus, name):
    scenario = get_scenario(name)
    duration = 0.4
    result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=duration, announce=lambda _: None)
    sim = _quantised_sim(scenario, duration)
    bus_trace = result.trace
    assert len(bus_trace.t) == len(sim.t) == round(duration / sim.dt)
    # The commands the plant applied, bit for bit ...
    np.testing.assert_array_equal(bus_trace.u_v, sim.u_v)
    # ... and so what the transducers reported: the sim's plant samples through the DBC's scaling.
    bench = load_bench(scenario.bench_file)
    codec = BenchCodec()
    received = [codec.quantise_sensors(_sensors_at(sim, k, bench), saturate=True) for k in range(len(sim.t))]
    for name in ("p_a", "p_b", "p_s", "x_p", "v_p", "x_v", "f_cell"):
        np.testing.assert_array_equal(getattr(bus_trace, name), [getattr(s, name) for s in received], err_msg=name)
    np.testing.assert_array_equal(bus_trace.f_l, [s.p_a * bench.area_a - s.p_b * bench.area_b for s in received])
    m = result.metrics
    assert m["mode"] == "lockstep" and m["samples"] == len(sim.t)
    assert m["deadline_misses"] == 0  # the lockstep plant waits for every answer
    assert m["frame_errors"] == 0
    assert 40.0 < m["bus_load_percent"] <= 60.0


def _sensors_at(trace, k, bench):
    return SensorSample(p_a=trace.p_a[k], p_b=trace.p_b[k], p_s=trace.p_s[k], p_t=bench.p_t, x_p=trace.x_p[k],
                        v_p=trace.v_p[k], x_v=trace.x_v[k], f_cell=trace.f_cell[k])


def test_realtime_run_reports_its_timing(bus, capsys):
    result = run_on_bus(get_scenario("ff-sine"), bus=bus, mode="realtime", duration_s=1.0,
                        announce=lambda _: None)
    m = result.metrics
    with capsys.disabled():
        print(f"\n  realtime 1 s on {m['bus']}: loop {m['loop_rate_hz']} Hz, latency median "
              f"{m['latency_ms_median']} ms, p99 {m['latency_ms_p99']} ms, deadline misses {m['deadline_misses']}, "
              f"mean error {m['mean_abs_error_n']:.0f} N")
    assert m["mode"] == "realtime" and m["samples"] == 1000
    # Reported, not judged: a shared or emulated machine sets the figures (make bench records them).
    assert 0.0 < m["loop_rate_hz"] < 1100.0
    for key in ("latency_ms_median", "latency_ms_p99", "deadline_misses", "bus_load_percent", "frames"):
        assert key in m
    assert 0.0 < m["latency_ms_median"] <= m["latency_ms_p99"]


def _hil(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=240, **kwargs)


def test_hil_run_cli_writes_metrics_and_a_log_that_cantools_decodes(bus, tmp_path):
    log, metrics = tmp_path / "run.log", tmp_path / "run.json"
    result = _hil("run", "comp1-sine", "--bus", bus, "--duration", "0.3", "--json", str(metrics),
                  "--log", str(log))
    assert result.returncode == 0, result.stderr
    assert "bus:" in result.stdout and "latency" in result.stdout
    m = json.loads(metrics.read_text())
    for key in ("scenario", "controller", "rate_hz", "supply_bar", "mean_abs_error_n", "max_abs_error_n",
                "peak_pressure_bar", "saturated_fraction", "bus", "mode", "frames", "bus_load_percent",
                "latency_ms_median", "latency_ms_p99", "deadline_misses"):
        assert key in m
    assert m["scenario"] == "comp1-sine" and m["controller"] == "comp1"
    # An independent tool decodes our log with our DBC.
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "bench.dbc")],
                             stdin=log.open(), capture_output=True, text=True, timeout=120)
    assert decoded.returncode == 0, decoded.stderr
    assert "ValveCommand(" in decoded.stdout and "SensorHydraulic(" in decoded.stdout
    assert "PressureA:" in decoded.stdout and "Unknown" not in decoded.stdout
    # python-can's player replays it onto a bus.
    frames_in_log = sum(1 for _ in can.LogReader(str(log)))
    assert frames_in_log == m["frames"]
    proc, url = start_fallback_server()
    try:
        listener = can.Bus(interface="remote", channel=url)
        player = subprocess.run([sys.executable, "-m", "can.player", "-i", "remote", "-c", url, "--ignore-timestamps",
                                 str(log)], capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr
        received, deadline = 0, time.monotonic() + 20
        while received < frames_in_log and time.monotonic() < deadline:
            if listener.recv(0.5) is not None:
                received += 1
        listener.shutdown()
        assert received == frames_in_log
    finally:
        proc.terminate()
        proc.wait(10)


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-eo", "pid=,ppid=,args="], capture_output=True, text=True).stdout
    rows = [line.split(None, 2) for line in out.splitlines() if line.strip()]
    return [int(p) for p, pp, args in rows if int(pp) == pid]


def _our_processes() -> list[str]:
    out = subprocess.run(["ps", "-eo", "args="], capture_output=True, text=True).stdout
    return [a for a in out.splitlines() if ("firmware_py --bus" in a or "plant_sim serve" in a
                                             or "hil.fallback_bus" in a) and str(ROOT) not in a]


def _assert_none_left(before: set[str], timeout: float = 20.0) -> None:
    """The run's processes are all gone (polled: a loaded machine reaps them when it can)."""
    deadline = time.monotonic() + timeout
    while set(_our_processes()) - before and time.monotonic() < deadline:
        time.sleep(0.2)
    assert set(_our_processes()) <= before


def _wait_for_children(proc, names, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        kids = _children_of(proc.pid)
        cmdlines = {pid: Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                    for pid in kids if Path(f"/proc/{pid}/cmdline").exists()}
        if all(any(n in c for c in cmdlines.values()) for n in names):
            return cmdlines
        time.sleep(0.2)
    raise AssertionError(f"the runner did not start {names}")


def test_a_dead_child_ends_the_run_non_zero_naming_it_and_leaves_nothing_behind():
    before = set(_our_processes())
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "ff-sine", "--duration", "60"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        kids = _wait_for_children(proc, ["plant_sim serve", "firmware_py"])
        firmware = next(pid for pid, c in kids.items() if "firmware_py" in c)
        os.kill(firmware, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1
    assert "firmware" in err and "Traceback" not in err
    _assert_none_left(before)


def test_an_interrupted_run_stops_every_process():
    before = set(_our_processes())
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "pi-sine", "--duration", "60"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_children(proc, ["plant_sim serve"])
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    assert "Traceback" not in err
    _assert_none_left(before)


def test_firmware_on_sigterm_commands_valve_zero_and_reports_stopped(bus):
    codec = BenchCodec()
    listener = open_bus(parse_bus(bus))
    fw = subprocess.Popen([sys.executable, "-m", "firmware_py", "--bus", bus], cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        seen_status = False
        while not seen_status and time.monotonic() < deadline:
            msg = listener.recv(0.5)
            if msg is not None and msg.arbitration_id == codec.frame_id(ControllerStatus):
                seen_status = True
        assert seen_status, "the firmware never reported its status"
        fw.send_signal(signal.SIGTERM)
        frames = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            msg = listener.recv(0.5)
            if msg is None and fw.poll() is not None:
                break
            if msg is not None:
                frames.append(codec.decode(msg, check_counter=False))
        fw.wait(20)
    finally:
        if fw.poll() is None:
            fw.kill()
        listener.shutdown()
    assert fw.returncode == 0
    commands = [f for f in frames if isinstance(f, ValveCommand)]
    statuses = [f for f in frames if isinstance(f, ControllerStatus)]
    assert commands and commands[-1].u_v == 0.0 and not commands[-1].enable
    assert statuses and statuses[-1].state == "stopped"


def test_hil_run_refuses_a_bad_bus_with_status_2():
    result = _hil("run", "pi-sine", "--bus", "remote:10.1.2.3:5000")
    assert result.returncode == 2
    assert "loopback" in result.stderr


def test_hil_run_refuses_an_unknown_scenario_with_status_2():
    result = _hil("run", "no-such-scenario")
    assert result.returncode == 2 and "unknown scenario" in result.stderr
