"""The shared layer of the bus nodes: TOML schemas, bus specifications, real-time set-up, loop timing."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchio import realtime
from benchio.bus_spec import BusConfigError, BusSpec, open_node_bus, parse_bus
from benchio.realtime import RealtimeReport, realtime_setup, sleep_until
from benchio.toml_schema import Key, check, flatten, read_toml
from firmware_py.controller_config import ConfigError, load_controller_config
from firmware_py.loop_timing import BIN_S, BINS, LoopTimingHistogram

ROOT = Path(__file__).resolve().parents[1]


class Problem(Exception):
    """What a schema's ``fail(key, problem)`` makes: the key and the problem kept apart."""

    def __init__(self, key, problem):
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def problem_of(call) -> Problem:
    with pytest.raises(Problem) as info:
        call()
    return info.value


# --- benchio.toml_schema ------------------------------------------------------------------------

PRESSURE = Key("p.upper_bar", scale=1e5, low=0.0, high=400e5, default=300.0, low_open=True)
COUNT = Key("p.persistence_samples", low=1, high=100, default=2, integer=True)
ACTION = Key("p.action", choices=("stop", "interlock"), default="stop")
OPTIONAL = Key("p.lower_bar", scale=1e5, low=-10e5, high=400e5, optional=True)
NEEDED = Key("p.stroke_mm", scale=1e-3, low=0.0, high=2.0, low_open=True)
SCHEMA = (PRESSURE, COUNT, ACTION, OPTIONAL, NEEDED)


def test_values_are_scaled_to_si_and_defaults_fill_absent_keys():
    values = check({"p.stroke_mm": 700, "other.key": "not ours"}, SCHEMA, Problem, prefix="p.")
    assert values == {"p.upper_bar": 300e5, "p.persistence_samples": 2, "p.action": "stop", "p.lower_bar": None,
                      "p.stroke_mm": pytest.approx(0.7)}
    assert isinstance(values["p.persistence_samples"], int)


@pytest.mark.parametrize("flat, key, words", [
    ({"p.stroke_mm": 700, "p.uper_bar": 1.0}, "p.uper_bar", "unknown key"),
    ({}, "p.stroke_mm", "missing"),
    ({"p.stroke_mm": "700"}, "p.stroke_mm", "must be a number"),
    ({"p.stroke_mm": True}, "p.stroke_mm", "must be a number"),
    ({"p.stroke_mm": 0.0}, "p.stroke_mm", "out of range"),  # low_open: 0 itself is out
    ({"p.stroke_mm": 2001.0}, "p.stroke_mm", "out of range"),
    ({"p.stroke_mm": math.inf}, "p.stroke_mm", "out of range"),
    ({"p.stroke_mm": math.nan}, "p.stroke_mm", "out of range"),
    ({"p.stroke_mm": 700, "p.persistence_samples": 2.5}, "p.persistence_samples", "whole number"),
    ({"p.stroke_mm": 700, "p.persistence_samples": 0}, "p.persistence_samples", "out of range"),
    ({"p.stroke_mm": 700, "p.action": "halt"}, "p.action", "not one of"),
    ({"p.stroke_mm": 700, "p.action": 3}, "p.action", "not one of"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_every_error_names_the_key(flat, key, words):
    p = problem_of(lambda: check(flat, SCHEMA, Problem, prefix="p."))
    assert p.key == key and words in p.problem


def test_the_range_message_gives_the_bounds_in_file_units():
    p = problem_of(lambda: PRESSURE.si(500.0, Problem))
    assert p.key == "p.upper_bar" and "> 0" in p.problem and "<= 400" in p.problem


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_a_number_is_accepted_exactly_when_its_si_value_is_in_range(x):
    inside = math.isfinite(x) and 0.0 < x * 1e5 <= 400e5
    try:
        value = PRESSURE.si(x, Problem)
    except Problem as p:
        assert not inside and p.key == "p.upper_bar"
    else:
        assert inside and value == x * 1e5


def test_inclusive_bounds_accept_their_ends():
    assert (COUNT.si(1, Problem), COUNT.si(100, Problem)) == (1, 100)
    assert PRESSURE.si(400.0, Problem) == 400e5


def test_flatten_gives_dotted_keys():
    assert flatten({"a": {"b": 1, "c": {"d": "x"}}, "e": 2}) == {"a.b": 1, "a.c.d": "x", "e": 2}


def test_read_toml_problems_name_the_file_not_a_key(tmp_path):
    assert problem_of(lambda: read_toml(tmp_path / "absent.toml", Problem)).key is None
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety\nstop_taper_s = 1\n")
    p = problem_of(lambda: read_toml(bad, Problem))
    assert p.key is None and "not valid TOML" in p.problem


@pytest.mark.parametrize("table, key", [
    ("[safety.cell_plausibility]\npersistence_samples = 0", "safety.cell_plausibility.persistence_samples"),
    ("[safety.motion_consistency]\ntolerance_m = 0.001", "safety.motion_consistency.tolerance_m"),
    ("[safety.frozen_sensor]\naction = \"explode\"", "safety.frozen_sensor.action"),
    ("[safety.supply_window]\nsettle_s = -1.0", "safety.supply_window.settle_s")])
def test_the_controller_file_names_a_bad_safety_key(tmp_path, table, key):
    path = tmp_path / "controller.toml"
    path.write_text((ROOT / "firmware_py" / "controller.toml").read_text() + f"\n{table}\n")
    with pytest.raises(ConfigError) as info:
        load_controller_config(path)
    assert info.value.key == key


# --- benchio.bus_spec ------------------------------------------------------------------------------

@pytest.mark.parametrize("text, spec", [
    ("socketcan:vcan0", BusSpec("socketcan", "vcan0")),
    ("socketcan:can1", BusSpec("socketcan", "can1")),
    ("local:bench-7", BusSpec("local", "bench-7")),
    ("remote:127.0.0.1:54701", BusSpec("remote", "ws://127.0.0.1:54701")),
    ("remote:localhost:80", BusSpec("remote", "ws://localhost:80")),
    ("remote:ws://127.0.0.1:9000/bus", BusSpec("remote", "ws://127.0.0.1:9000/bus")),
    ("remote:[::1]:80", BusSpec("remote", "ws://[::1]:80")),
])
def test_parse_bus(text, spec):
    assert parse_bus(text) == spec
    assert spec.is_fallback == (spec.interface != "socketcan")
    assert parse_bus(str(spec)) == spec


def test_auto_is_left_to_the_runner():
    assert parse_bus("auto") is None


@pytest.mark.parametrize("text", ["", "vcan0", "socketcan", "socketcan:", "usb:can0", "local:",
                                  "remote:", "remote:192.168.1.5:80", "remote:example.com:80",
                                  "remote:127.0.0.1.example.com:80", "remote:ws://10.0.0.1:80/x"])
def test_parse_bus_refuses_what_it_cannot_use_naming_the_text(text):
    with pytest.raises(BusConfigError) as info:
        parse_bus(text)
    assert repr(text) in str(info.value)


def test_remote_is_loopback_only():
    with pytest.raises(BusConfigError, match="loopback"):
        parse_bus("remote:10.0.0.1:54701")


@pytest.mark.parametrize("text", ["auto", "bogus", "remote:10.0.0.1:1"])
def test_open_node_bus_exit_status_2_for_a_specification_it_cannot_use(text):
    bus, problem, status = open_node_bus(text, "firmware")
    assert (bus, status) == (None, 2) and problem


def test_open_node_bus_exit_status_3_for_a_bus_that_does_not_open(tmp_path, monkeypatch):
    not_a_directory = tmp_path / "file"
    not_a_directory.write_text("")
    monkeypatch.setenv("LOCALCAN_DIR", str(not_a_directory))
    for text in ("local:bench", "remote:127.0.0.1:1"):
        bus, problem, status = open_node_bus(text, "plant")
        assert (bus, status) == (None, 3) and problem, text


def test_open_node_bus_opens_a_usable_bus(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALCAN_DIR", str(tmp_path))
    bus, problem, status = open_node_bus("local:bench", "firmware")
    try:
        assert (problem, status) == ("", 0) and bus is not None
    finally:
        bus.shutdown()


# --- benchio.realtime ------------------------------------------------------------------------------

def _child(code: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    """Python code in a child process (real-time set-up must not touch the test process)."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_realtime_setup_reports_what_it_got():
    done = _child("""
        import json
        from benchio.realtime import realtime_setup
        r = realtime_setup(priority=10, cpu=0, idle_poller="off")
        print(json.dumps([r.memory_locked, r.policy, r.cpu, list(r.notes), str(r)]))
    """)
    assert done.returncode == 0, done.stderr
    locked, policy, cpu, notes, line = json.loads(done.stdout)
    assert "no idle poller" in line and "idle poller off" in line
    assert locked == (not any(n.startswith("mlockall refused") for n in notes))
    assert (policy == "SCHED_FIFO 10") == (not any(n.startswith("SCHED_FIFO refused") for n in notes))
    assert (cpu == 0) == (not any(n.startswith("cannot pin") for n in notes))
    assert line.startswith("real time: memory ") and policy in line


def test_realtime_setup_never_raises_for_a_refusal(monkeypatch):
    """Every step refused (stubbed, so the test process is left alone): the report says so."""
    class NoLibc:
        @staticmethod
        def mlockall(flags):
            return -1

    def refuse(*_args):
        raise PermissionError("not permitted")

    monkeypatch.setattr(realtime, "_libc", NoLibc)
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "nice", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    report = realtime_setup(priority=42, cpu=3, idle_poller=None)
    assert report == RealtimeReport(memory_locked=False, policy="normal priority", cpu=None, notes=report.notes)
    assert [n.split(" ")[0] for n in report.notes] == ["mlockall", "SCHED_FIFO", "cannot"]
    assert str(report).startswith("real time: memory not locked, normal priority, not pinned; mlockall refused")


@pytest.mark.parametrize("priority", [0, 100, -5])
def test_a_priority_outside_1_to_99_raises(priority):
    with pytest.raises(ValueError, match="1..99"):
        realtime_setup(priority=priority, lock_memory=False)


@settings(max_examples=25)
@given(st.floats(-0.01, 0.004))
def test_sleep_until_returns_at_or_after_the_deadline(offset):
    deadline = time.monotonic() + offset
    sleep_until(deadline)
    assert time.monotonic() >= deadline


def test_sleep_until_survives_signals_during_the_sleep():
    caught = []
    previous = signal.signal(signal.SIGALRM, lambda *_: caught.append(1))
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.005, 0.005)
        deadline = time.monotonic() + 0.05
        sleep_until(deadline)
        assert time.monotonic() >= deadline
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    assert caught


def _ended(pid: int) -> bool:
    """Gone, or a zombie waiting for a reaper that is not us."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def test_a_child_of_a_process_group_ends_when_its_parent_is_killed():
    runner = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import sys, time
        from hil.processes import ProcessGroup
        group = ProcessGroup()
        child = group.start("sleeper", [sys.executable, "-c", "import time; time.sleep(120)"])
        print(child.proc.pid, group.path(""), flush=True)
        time.sleep(120)
    """)], cwd=ROOT, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    grandchild = None
    try:
        pid, folder = runner.stdout.readline().split()
        grandchild = int(pid)
        assert not _ended(grandchild)
        runner.kill()  # SIGKILL: the runner cleans nothing up
        runner.wait(10)
        deadline = time.monotonic() + 10.0
        while not _ended(grandchild) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _ended(grandchild)
        shutil.rmtree(folder, ignore_errors=True)
    finally:
        if runner.poll() is None:
            runner.kill()
        if grandchild is not None and not _ended(grandchild):
            os.kill(grandchild, signal.SIGKILL)
        runner.stdout.close()


def test_die_with_parent_ends_at_once_if_the_parent_is_already_gone():
    done = _child("""
        import os, time
        from benchio.realtime import die_with_parent
        die_with_parent(os.getppid() + 1_000_000)  # not our parent: it has "gone"
        time.sleep(30)
    """)
    assert done.returncode == -signal.SIGTERM


def test_die_with_parent_leaves_a_child_of_a_live_parent_running():
    done = _child("""
        import os
        from benchio.realtime import die_with_parent
        die_with_parent(os.getppid())
        print("alive")
    """)
    assert (done.returncode, done.stdout) == (0, "alive\n")


# --- firmware_py.loop_timing ----------------------------------------------------------------------

QUANTILES = (0.0, 0.25, 0.5, 0.9, 0.99, 0.999, 1.0)


@given(st.lists(st.floats(0.0, (BINS - 1) * BIN_S), min_size=1, max_size=400))
def test_quantiles_are_numpys_to_the_bin_and_the_maximum_is_exact(times):
    h = LoopTimingHistogram(deadline_s=0.9e-3)
    for t in times:
        h.add(t)
    for q in QUANTILES:
        expected = np.quantile(times, q, method="inverted_cdf")
        assert expected - 1e-12 <= h.quantile(q) <= expected + BIN_S + 1e-12, q
    assert h.max_s == max(times) and h.n == len(times)


def test_quantiles_of_random_processing_times_against_numpy():
    rng = np.random.default_rng(3)
    times = np.concatenate([rng.gamma(4.0, 60e-6, 20000), rng.uniform(1e-3, 16e-3, 50)])
    h = LoopTimingHistogram(deadline_s=0.9e-3)
    for t in times:
        h.add(float(t))
    for q in (0.5, 0.99, 0.999):
        assert abs(h.quantile(q) - np.quantile(times, q, method="inverted_cdf")) <= BIN_S
    assert h.max_s == times.max()
    assert h.late == int(np.sum(times > 0.9e-3))
    summary = h.summary()
    assert summary["median_us"] == round(h.quantile(0.5) * 1e6, 1) and summary["samples"] == times.size
    assert summary["max_us"] == round(times.max() * 1e6, 1) and summary["late"] == h.late


def test_times_beyond_the_last_bin_land_in_it_with_their_maximum_kept():
    h = LoopTimingHistogram(deadline_s=0.9e-3)
    for t in (20e-3, 30e-3, -1e-6):
        h.add(t)
    assert h.max_s == 30e-3
    assert h.quantile(1.0) == BINS * BIN_S  # the last bin's upper edge
    assert h.quantile(0.2) == BIN_S  # a negative time counts in the first bin


def test_an_empty_histogram_has_quantiles_zero():
    assert LoopTimingHistogram(1e-3).quantile(0.5) == 0.0


def test_late_answers_are_counted_and_runs_of_them():
    h = LoopTimingHistogram(deadline_s=0.9e-3)
    late = [h.add(t) for t in (0.5e-3, 0.9e-3, 0.91e-3, 1.5e-3, 0.2e-3, 2e-3, 3e-3, 4e-3)]
    assert late == [False, False, True, True, False, True, True, True]  # "later than": 0.9 ms itself is on time
    assert (h.late, h.late_in_a_row) == (5, 3)


def test_a_listener_raises_its_priority_where_permitted_and_says_what_it_got():
    done = _child("""
        import os
        from benchio.realtime import listener_priority
        line = listener_priority()
        print(line, os.nice(0), os.sched_getscheduler(0) == os.SCHED_OTHER)
    """)
    assert done.returncode == 0, done.stderr
    words = done.stdout.split()
    assert words[-1] == "True"  # never SCHED_FIFO: a listener is not in the loop
    if os.geteuid() == 0:
        assert done.stdout.startswith("listener priority: nice -10") and words[-2] == "-10"
    else:  # CAP_SYS_NICE without root also gets it
        assert done.stdout.startswith("listener priority: nice -10") or "needs root" in done.stdout


def test_daq_record_raises_its_priority_in_real_time_only(tmp_path):
    lines = {}
    for mode in ("realtime", "lockstep"):
        done = subprocess.run([sys.executable, "-m", "daq", "record", "--bus", f"local:prio-{os.getpid()}-{mode}",
                               "--out", str(tmp_path / f"{mode}.h5"), "--duration", "0.2", "--mode", mode],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        lines[mode] = [x for x in done.stderr.splitlines() if "listener priority" in x]
    assert len(lines["realtime"]) == 1 and lines["lockstep"] == []
