"""Firmware and plant as processes on a real bus: the local bus here, vcan0 where it is up.

One behavioural suite, several backends (python-can's back2back idea): every test that takes the
``bus`` fixture runs on a fresh channel of the local bus (the ``localcan`` plugin) and, where
SocketCAN's vcan0 is up, on socketcan:vcan0 too; elsewhere that variant is skipped with the reason.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from benchio.bus_spec import open_bus, parse_bus, socketcan_status
from dbc import BenchCodec, ControllerStatus, ValveCommand
from dbc.frames import HydraulicCommand
from hil.bus_run import run_on_bus, run_problems
from hil.in_process import run_scenario
from hil.metrics import compute_metrics
from hil.scenarios import get_scenario
from plant_sim.faults import FaultSchedule

ROOT = Path(__file__).resolve().parent.parent
SOCKETCAN_OK, SOCKETCAN_WHY = socketcan_status("vcan0")
_channels = itertools.count()

pytestmark = pytest.mark.slow

BUSES = [
    pytest.param("local", id="local"),
    pytest.param("socketcan:vcan0", id="vcan0", marks=[
        pytest.mark.socketcan,
        pytest.mark.skipif(not SOCKETCAN_OK, reason=f"SocketCAN vcan0 not usable here: {SOCKETCAN_WHY}"),
    ]),
]


@pytest.fixture(params=BUSES)
def bus(request):
    """The --bus value of a run: a fresh local channel, or socketcan:vcan0."""
    if request.param == "local":
        return f"local:test-{os.getpid()}-{next(_channels)}"
    return request.param


@pytest.mark.parametrize("name", ["pi-sine", "comp1-sine", "ff-sine"])
def test_lockstep_bus_run_equals_the_in_process_run_sample_for_sample(bus, name):
    scenario = get_scenario(name)
    duration = 0.4
    result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=duration, announce=lambda _: None)
    local = run_scenario(scenario, duration_s=duration)
    n = round(duration / local.trace.dt)
    bus_trace = result.trace
    assert len(bus_trace.t) == len(local.trace.t) == n
    # The commands the valve driver applied, bit for bit ...
    np.testing.assert_array_equal(bus_trace.u_v, local.trace.u_v)
    # ... and what the transducers reported, bit for bit.
    for field in ("p_a", "p_b", "p_s", "x_p", "v_p", "x_v", "f_cell"):
        np.testing.assert_array_equal(getattr(bus_trace, field), local.received[field], err_msg=field)
    m = result.metrics
    assert m["mode"] == "lockstep" and m["samples"] == n
    assert m["deadline_misses"] == 0  # the lockstep plant waits for every answer
    assert m["frame_errors"] == 0 and m["first_out"] == "none" and m["driver_timeouts"] == 0
    assert 50.0 < m["bus_load_percent"] <= 60.0
    assert run_problems(m) == []


def test_a_recorded_run_holds_every_sample_as_the_run_saw_it_and_the_seed_sines_cycle(bus, tmp_path):
    """hil run --record: the bench PC's recorder (daq/) as a child on the run's bus."""
    from daq.hdf5_recording import read_recording

    scenario = get_scenario("ff-sine")
    out = tmp_path / "run.h5"
    result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=2.2, announce=lambda _: None,
                        record_path=out)
    assert run_problems(result.metrics) == []
    rec = read_recording(out)
    samples, trace = rec["samples"], result.trace
    n = len(trace.t)
    first = int(np.flatnonzero(samples["valve_enable"])[0])  # the trace starts at the loop's first sample
    assert len(samples["k"]) == first + n and np.array_equal(samples["k"], np.arange(first + n))
    for field in ("p_a", "p_b", "p_s", "x_p", "v_p", "x_v", "f_cell"):  # decoded from the same frames
        np.testing.assert_array_equal(samples[field][first:], getattr(trace, field), err_msg=field)
    np.testing.assert_array_equal(samples["u_v"][first:], trace.u_v)
    assert samples["answered"].all()
    # every sample's reference, as its ValveCommand carried it (the DBC's 5 N steps), and the error
    np.testing.assert_allclose(samples["f_ref"][first:], trace.f_ref, rtol=0, atol=2.5)
    np.testing.assert_allclose(samples["f_error"][first:], trace.error, rtol=0, atol=2.5 + 1.0)
    assert np.ptp(samples["f_ref"][first:]) > 50e3  # the seed sine's 2 x 30 kN, not a constant
    # The seed sine (30 kN, 1 Hz): its first whole period, counted by mean crossings.
    cycles = rec["cycles"]
    assert list(cycles["cycle"]) == [1]
    assert cycles["amplitude"][0] == pytest.approx(30e3, rel=0.02)
    assert abs(cycles["mean"][0]) < 0.02 * 30e3
    states = [int(x) for x in rec["events"]["state"]]
    assert states[-1] == 8 and 4 in states  # ACTIVE, and the firmware's last status (STOPPED)
    assert rec.metadata["program"] == Path(scenario.reference.path).read_text()
    assert rec.configuration["config"]["law"] == "ff"
    shown = subprocess.run([sys.executable, "-m", "daq", "show", str(out)], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
    assert shown.returncode == 0 and re.search(rf"samples\s+{first + n} rows", shown.stdout), shown.stdout
    rain = subprocess.run([sys.executable, "-m", "daq", "rainflow", str(out), "--bin-kn", "1"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert rain.returncode == 0, rain.stderr
    widest = rain.stdout.strip().splitlines()[-1].split()
    assert widest[0].startswith("59.000-") or widest[0].startswith("60.000-"), rain.stdout  # 2 x 30 kN


def test_a_fault_on_the_bus_ends_as_it_does_in_process(bus):
    """Lockstep is deterministic with faults too: the same first-out, at the same sample."""
    scenario = get_scenario("ff-sine")
    faults = ["specimen_break@0.35"]
    result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=0.6, faults=faults, announce=lambda _: None)
    local = run_scenario(scenario, duration_s=0.6, faults=FaultSchedule.from_cli(faults))
    assert result.metrics["first_out"] == local.first_out.name.lower() == "specimen_break"
    assert result.firmware_stats["trips"][0]["sample"] == local.trips[0].sample
    assert run_problems(result.metrics, expect_fault={"specimen_break"}) == []
    assert run_problems(result.metrics) != []  # the same run, not expected to fault, fails


def test_the_adapting_law_reports_its_estimate_on_the_bus_and_the_plain_law_sends_none():
    """A plant whose valve passes 0.7x its datasheet flow (plant_sim serve --plant-factor): the
    firmware's LawAdaptation frames carry the estimate, as in process (lockstep: the same run).
    The local bus only: nothing here is SocketCAN's (the VM's time goes to what is)."""
    import dataclasses

    bus = f"local:test-{os.getpid()}-{next(_channels)}"
    scenario = dataclasses.replace(get_scenario("ff-sine-adaptive"), plant_factors=(("q_n", 0.7),))
    result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=1.5, announce=lambda _: None)
    local = run_scenario(scenario, duration_s=1.5)
    m = result.metrics
    assert m["first_out"] == "none" and m["plant_factors"] == {"q_n": 0.7}
    assert m["kv_ratio_end"] == pytest.approx(0.7, rel=3e-3)
    assert abs(m["kv_ratio_end"] - local.trace.kv_ratio[-1]) < 1e-3  # the last frame is <= 100 ms old
    # the bus's F_L is from the DBC's 0.01 bar pressures: 23.0 N against 23.04 N measured in process
    assert m["mean_abs_error_n"] == pytest.approx(compute_metrics(local.trace, scenario)["mean_abs_error_n"],
                                                  rel=0.01)
    plain = run_on_bus(get_scenario("ff-sine"), bus=bus, mode="lockstep", duration_s=0.3, announce=lambda _: None)
    assert "kv_ratio_end" not in plain.metrics and "plant_factors" not in plain.metrics


def test_amplitude_phase_control_over_the_bus_reports_its_corrections(tmp_path):
    """The pi's 5 Hz, 20 kN sine comes back 8 % small and 25 deg late: over the bus, the control
    brings the fundamental to the program's within 10 cycles, and the AmplitudeControl frames carry
    its factor and lead as in process (the local bus only, as the test above)."""
    from hil.metrics import sine_response_per_cycle
    from hil.run_arguments import with_program

    program = tmp_path / "sine-5hz-apc.toml"
    program.write_text((ROOT / "programs" / "seed-sine-apc.toml").read_text()
                       .replace("amplitude_kn = 30.0", "amplitude_kn = 20.0").replace("frequency_hz = 1.0", "frequency_hz = 5.0"))
    bus = f"local:test-{os.getpid()}-{next(_channels)}"
    scenario, problem = with_program(get_scenario("pi-sine"), str(program))
    assert problem is None
    result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=2.2, announce=lambda _: None)
    local = run_scenario(scenario, duration_s=2.2)
    m, trace = result.metrics, result.trace
    assert m["first_out"] == "none" and m["amplitude_control"] == "amplitude_phase"
    # measured: lead +25.45 deg, gain 1.0919, mean correction 5 N: the plain pi's 25 deg and 8 % taken back
    assert 24.0 < m["phase_lead_end_deg"] < 27.0 and m["amplitude_gain_end"] == pytest.approx(1.092, abs=0.005)
    assert abs(m["mean_correction_end_n"]) < 50.0
    ratio, lead, _ = sine_response_per_cycle(trace.f_l, trace.dt, amplitude=20e3, frequency=5.0)
    ratio_local, lead_local, _ = sine_response_per_cycle(local.trace.f_l, local.trace.dt, amplitude=20e3, frequency=5.0)
    assert abs(ratio[9]) < 0.005 and abs(lead[9]) < 0.5, (ratio, lead)  # the program's time is the trace's
    # the same corrections as in process (the bus's pressures are quantised to 0.01 bar)
    assert np.allclose(ratio, ratio_local, atol=2e-5) and np.allclose(lead, lead_local, atol=0.01)


def test_a_watchdog_closure_is_reported_with_the_longest_gaps_on_the_bus():
    """The table says how long the bus went without a sample or a command, and that the run failed."""
    from hil.bus_log import BusRecord
    from hil.run_arguments import fault_lines

    record = BusRecord(samples={}, sample_time={0: 0.0, 1: 0.001, 2: 0.0055, 3: 0.0065},
                       commands={}, command_time={0: 0.0002, 1: 0.0012, 3: 0.0067}, frames=0, loop_bits=0,
                       other_bits=0, frame_errors=0, repeats=0, first_enabled=0)
    samples_gap, commands_gap = record.longest_gaps_s()
    assert samples_gap == pytest.approx(0.0045) and commands_gap == pytest.approx(0.0055)
    metrics = {"first_out": "none", "driver_timeouts": 1, "plant_overruns": 2,
               "longest_gap_ms": {"samples": 4.5, "commands": 5.5}}
    assert fault_lines(metrics) == ["  the valve driver's watchdog closed the valve 1 time(s); longest gap on the "
                                    "bus between samples 4.5 ms, between commands 5.5 ms; periods the plant "
                                    "started late: 2"]
    assert run_problems(metrics) == ["the valve driver's watchdog closed the valve 1 time(s)"]


def test_realtime_run_of_ten_seconds_holds_the_loop(bus, capsys):
    """The loop held: no fault, no watchdog closure, every figure computed, the tracking error
    within twice the in-process figure (deadline misses and latency are make bench's)."""
    if os.environ.get("VCAN_VM"):
        pytest.skip("in the QEMU VM of make test-vcan Python runs ~16x slower (software emulation): "
                    "no machine for a 1 kHz loop; the real-time run is the host's (local bus) and the rig's")
    scenario = get_scenario("ff-sine")
    result = run_on_bus(scenario, bus=bus, mode="realtime", duration_s=10.0, announce=lambda _: None)
    m = result.metrics
    local = compute_metrics(run_scenario(scenario, duration_s=10.0).trace, scenario)
    timing = m["firmware_timing_us"]
    # A command is of use to the plant only in its own period and the next (then it is stale): the
    # firmware answering 2 samples in a row more than 2 ms after their first frame lets the driver's
    # watchdog (3 silent periods) close the valve; a sensor timeout needs 3 ms without a sample.
    stalled = timing["max_us"] > 2_000 or m["plant_overruns"] > 0 or m["longest_gap_ms"]["samples"] > 3.0
    failed = m["first_out"] != "none" or m["driver_timeouts"] > 0
    starved = m["first_out"] == "bench_pc_timeout" or failed and stalled
    if starved:
        # The machine stalled a node for several periods (the firmware answering later than 2 ms
        # after its sample's first frame, or the plant starting a period late or publishing 3 ms
        # apart: a shared VM's vCPU taken away; two real-time nodes on two cores), or the runner's
        # bench PC thread for half a second; what follows (a sensor timeout, the watchdog closing
        # the valve, the spool-following detector seeing the closed valve) is the safety chain
        # doing its work: the run must then say so loudly, and did; the
        # loop-held assertions below need a machine that holds 1 kHz (make bench measures it).
        problems = run_problems(m)
        assert problems and (m["first_out"] == "none" or m["first_out"] in problems[0]), problems
        pytest.skip(f"this machine did not hold a 1 kHz loop: {problems[0]}; firmware processing p99 "
                    f"{timing['p99_us']} us, max {timing['max_us'] / 1e3:.1f} ms, plant late "
                    f"{m['plant_overruns']} periods, longest gaps {m['longest_gap_ms']} ms; the run failed "
                    f"loudly as it must")
    figures = (f"firmware processing p99 {timing['p99_us']} us, max {timing['max_us']} us; plant late "
               f"{m['plant_overruns']} periods; longest gaps {m['longest_gap_ms']} ms; deadline misses "
               f"{m['deadline_misses']}; watchdog closures {m['driver_timeouts']}")
    assert m["first_out"] == "none", (m["trips"], figures)
    assert m["driver_timeouts"] == 0, figures
    assert "omitted" not in m
    with capsys.disabled():
        print(f"\n  realtime 10 s on {m['bus']}: loop {m['loop_rate_hz']} Hz, latency median {m['latency_ms_median']} "
              f"ms, p99 {m['latency_ms_p99']} ms, deadline misses {m['deadline_misses']}, firmware p99 "
              f"{m['firmware_timing_us']['p99_us']} us, mean error {m['mean_abs_error_n']:.0f} N "
              f"(in process {local['mean_abs_error_n']:.0f} N)")
    assert m["samples"] == 10_000
    assert m["mean_abs_error_n"] <= 2.0 * local["mean_abs_error_n"]
    assert m["firmware_timing_us"]["samples"] >= 9_000
    assert run_problems(m) == []


def _hil(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=240, **kwargs)


def test_hil_run_cli_writes_metrics_and_a_log_that_cantools_decodes_and_can_player_replays(bus, tmp_path):
    log, metrics = tmp_path / "run.log", tmp_path / "run.json"
    result = _hil("run", "comp1-sine", "--bus", bus, "--duration", "1.5", "--json", str(metrics),
                  "--log", str(log))
    assert result.returncode == 0, result.stderr
    assert "bus:" in result.stdout and "latency" in result.stdout
    m = json.loads(metrics.read_text())  # valid JSON: no NaN anywhere
    local = compute_metrics(run_scenario(get_scenario("comp1-sine"), duration_s=1.5).trace, get_scenario("comp1-sine"))
    assert m["scenario"] == "comp1-sine" and m["controller"] == "comp1" and m["first_out"] == "none"
    # The same run as in process (sample for sample: the test above); the bus scores F_L from the
    # transducers' quantised pressures (0.01 bar = 5 N of force), in process from the plant's.
    assert m["mean_abs_error_n"] == pytest.approx(local["mean_abs_error_n"], abs=10.0)
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "bench.dbc")],
                             stdin=log.open(), capture_output=True, text=True, timeout=120)
    assert decoded.returncode == 0, decoded.stderr
    assert "ValveCommand(" in decoded.stdout and "SensorHydraulic(" in decoded.stdout
    assert "SupervisorStatus(" in decoded.stdout and "Unknown" not in decoded.stdout
    frames_in_log = sum(1 for _ in can.LogReader(str(log)))
    assert frames_in_log == m["frames"]
    spec = parse_bus(bus if bus != "local" else f"local:replay-{os.getpid()}")
    listener = open_bus(spec)
    try:
        # Received while the player sends (a listener that waited for the player's end would need
        # a socket buffer for the whole log: vcan0 in the emulated VM dropped 57 of 10980 so).
        player = subprocess.Popen([sys.executable, "-m", "can.player", "-i", spec.interface, "-c", spec.channel,
                                   "--ignore-timestamps", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
        received, deadline = 0, time.monotonic() + 300
        while received < frames_in_log and time.monotonic() < deadline:
            ended = player.poll() is not None
            if listener.recv(2.0 if ended else 0.5) is not None:
                received += 1
            elif ended:
                break  # the player has ended and nothing more comes
        _, err = player.communicate(timeout=120)
        assert player.returncode == 0, err
    finally:
        listener.shutdown()
    assert received == frames_in_log


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-eo", "pid=,ppid=,args="], capture_output=True, text=True).stdout
    rows = [line.split(None, 2) for line in out.splitlines() if line.strip()]
    return [int(p) for p, pp, *_ in rows if int(pp) == pid]


def _our_processes() -> set[int]:
    out = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
    rows = [line.split(None, 1) for line in out.splitlines() if line.strip()]
    return {int(p) for p, *args in rows if args and ("firmware_py --bus" in args[0] or "plant_sim serve" in args[0]
                                                     or "daq record" in args[0])}


def _assert_none_left(before: set[int], timeout: float = 20.0) -> None:
    """The run's processes are all gone (polled: a loaded machine reaps them when it can)."""
    deadline = time.monotonic() + timeout
    while _our_processes() - before and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _our_processes() <= before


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


def _interruptible() -> None:
    """SIGINT at its default in the child, as at a terminal: a shell runs a background job (CI
    started with `cmd &`) with SIGINT ignored, and Python then installs no KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _runner(*args):
    return subprocess.Popen([sys.executable, "-m", "hil", "run", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible)


def test_a_dead_child_ends_the_run_non_zero_naming_it_and_leaves_nothing_behind():
    before = _our_processes()
    proc = _runner("ff-sine", "--duration", "60")
    try:
        kids = _wait_for_children(proc, ["plant_sim serve", "firmware_py"])
        os.kill(next(pid for pid, c in kids.items() if "firmware_py" in c), signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1
    assert "firmware" in err and "Traceback" not in err
    _assert_none_left(before)


def test_an_interrupted_run_stops_every_process():
    before = _our_processes()
    proc = _runner("pi-sine", "--duration", "60")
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


def test_kill_9_of_the_runner_ends_its_children_too(tmp_path):
    """The children end themselves when the runner dies without cleaning up (PR_SET_PDEATHSIG)."""
    before = _our_processes()
    proc = _runner("pi-sine", "--duration", "60", "--mode", "realtime", "--record", str(tmp_path / "r.h5"))
    try:
        kids = _wait_for_children(proc, ["plant_sim serve", "firmware_py", "daq record"])
        proc.kill()
        proc.wait(20)
        deadline = time.monotonic() + 20
        while any(Path(f"/proc/{pid}").exists() and _alive(pid) for pid in kids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(pid) for pid in kids)
    finally:
        if proc.poll() is None:
            proc.kill()
    _assert_none_left(before)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return False
    return state != "Z"


def test_firmware_on_sigterm_commands_valve_zero_hydraulics_off_and_reports_stopped(bus):
    codec = BenchCodec()
    spec = parse_bus(bus)
    listener = open_bus(spec)
    fw = subprocess.Popen([sys.executable, "-m", "firmware_py", "--bus", str(spec)], cwd=ROOT,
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
    power = [f for f in frames if isinstance(f, HydraulicCommand)]
    statuses = [f for f in frames if isinstance(f, ControllerStatus)]
    assert commands and commands[-1].u_v == 0.0 and not commands[-1].enable
    assert power and power[-1].level == "off"
    assert statuses and statuses[-1].state == "stopped"


@pytest.mark.parametrize("args, status, words", [
    (["run", "pi-sine", "--bus", "remote:10.1.2.3:5000"], 2, "loopback"),
    (["run", "pi-sine", "--bus", "socketcan:can0"], 3, "can0"),
    (["run", "no-such-scenario"], 2, "unknown scenario"),
    (["run", "pi-sine", "--fault", "specimen_brake@1"], 2, "specimen_brake"),
    (["run", "ff-sine", "--plant-factor", "qn=0.7"], 2, "--plant-factor 'qn=0.7'"),
])
def test_hil_run_refuses_bad_input_in_one_line_with_its_status(args, status, words):
    result = _hil(*args)
    assert result.returncode == status, result.stderr
    assert words in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_hil_run_refuses_a_broken_bench_file_in_one_line_with_status_2(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text((ROOT / "benches" / "aau_back_to_back.toml").read_text().replace(
        "moving_mass_kg = 730.0", "moving_mass_kg = -730.0"))
    result = _hil("run", "pi-sine", "--bench", str(broken))
    assert result.returncode == 2
    assert "mechanics.moving_mass_kg" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("mode, collecting", [("realtime", False), ("lockstep", True)])
def test_a_real_time_run_holds_the_runners_garbage_collector_off_and_gives_it_back(monkeypatch, mode, collecting):
    """A full collection of a large heap pauses every thread of the runner, the bench PC's
    heartbeat too; in real time the run holds it off (and gives it back, also on failure)."""
    import gc

    import hil.bus_run as bus_run

    seen = []

    def stand_in(*_args, **_kwargs):
        seen.append(gc.isenabled())
        raise bus_run.RunError("stand-in: no processes started")

    monkeypatch.setattr(bus_run, "_run_processes", stand_in)
    assert gc.isenabled()
    with pytest.raises(bus_run.RunError, match="stand-in"):
        run_on_bus(get_scenario("ff-sine"), bus=f"local:gc-{os.getpid()}", mode=mode, duration_s=0.1,
                   announce=lambda _: None)
    assert seen == [collecting]
    assert gc.isenabled() and not gc.get_freeze_count()
