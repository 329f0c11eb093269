"""Keeping a real-time node's CPU awake (benchio/cpu_awake.py): the rule, and real pollers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from benchio import cpu_awake
from benchio.cpu_awake import IDLE_POLLER_MODES, check_idle_poller_mode, wants_idle_poller

ROOT = Path(__file__).resolve().parents[1]


@given(st.sampled_from(IDLE_POLLER_MODES), st.sampled_from(["none", "intel_idle", "acpi_idle", "haltpoll"])
       | st.text(max_size=12), st.booleans())
def test_pollers_only_on_for_on_or_where_a_halted_vcpu_would_wake_late(mode, driver, hypervisor):
    expected = {"on": True, "off": False, "auto": driver == "none" and hypervisor}[mode]
    assert wants_idle_poller(mode, driver, hypervisor) is expected


@pytest.mark.parametrize("mode", ["", "yes", "Auto", "poll"])
def test_an_unknown_mode_is_refused_naming_the_modes(mode):
    with pytest.raises(ValueError, match="auto, on, off"):
        check_idle_poller_mode(mode)
    with pytest.raises(ValueError, match="auto, on, off"):
        wants_idle_poller(mode, "none", True)


def _node(mode: str, cpus: str, before: str = "", after: str = "time.sleep(120)") -> subprocess.Popen:
    """A stand-in node: runs ``before``, keeps its CPUs awake, prints the report, runs ``after``
    (default: sleeps until killed)."""
    code = textwrap.dedent(f"""
        import json, os, sys, time
        from benchio.cpu_awake import keep_cpu_awake, release_cpus
        {before}
        r = keep_cpu_awake({cpus}, mode={mode!r})
        print(json.dumps([list(r.poller_cpus), list(r.poller_pids), r.dma_latency_zero, str(r)]), flush=True)
        {after}
    """)
    return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")  # a zombie has ended: only its parent's wait is missing


def _wait(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_an_idle_poller_spins_at_idle_class_on_its_cpu_and_ends_with_its_node():
    node = _node("on", "{0}")
    try:
        cpus, pids, zero, line = json.loads(node.stdout.readline())
        assert cpus == [0] and len(pids) == 1
        assert "idle poller on CPU 0" in line
        assert zero == (os.geteuid() == 0) and ("cpu_dma_latency 0" in line) == zero
        poller = pids[0]
        assert _wait(lambda: os.sched_getscheduler(poller) == os.SCHED_IDLE), "the poller never took SCHED_IDLE"
        assert os.sched_getaffinity(poller) == {0}
        with open(f"/proc/{poller}/stat") as handle:  # it spins: it is running or runnable, never asleep
            assert handle.read().rsplit(")", 1)[1].split()[0] == "R"
        node.send_signal(signal.SIGKILL)  # the node dies without any clean-up of its own
        node.wait(10)
        assert _wait(lambda: _gone(poller)), f"the idle poller {poller} outlived its node"
    finally:
        if node.poll() is None:
            node.kill()
            node.wait(10)


def test_off_starts_no_poller_and_says_so():
    node = _node("off", "{0, 1}")
    try:
        cpus, pids, _zero, line = json.loads(node.stdout.readline())
        assert cpus == [] and pids == []
        assert "no idle poller" in line and "idle poller off" in line
    finally:
        node.kill()
        node.wait(10)


def _report(node: subprocess.Popen):
    cpus, pids, _zero, line = json.loads(node.stdout.readline())
    return cpus, pids, line


@pytest.mark.skipif(os.geteuid() != 0, reason="a SCHED_FIFO node needs root here")
def test_a_sched_fifo_node_gets_an_idle_class_poller_never_one_at_its_own_priority():
    """As under systemd's CPUSchedulingPolicy=fifo: the node is SCHED_FIFO before it asks."""
    node = _node("on", "{0}", before="os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))")
    try:
        cpus, pids, line = _report(node)
        assert cpus == [0], line
        assert os.sched_getscheduler(pids[0]) == os.SCHED_IDLE
        assert os.sched_getparam(pids[0]).sched_priority == 0
    finally:
        node.kill()
        node.wait(10)


def test_a_cpu_the_node_may_not_use_gets_no_poller_and_the_report_says_so():
    node = _node("on", "{0, 4096}")
    try:
        cpus, pids, line = _report(node)
        assert cpus == [0] and len(pids) == 1
        assert "CPU 4096 is not one this process may use" in line
    finally:
        node.kill()
        node.wait(10)


def test_a_poller_that_cannot_start_is_reported_not_claimed(monkeypatch):
    monkeypatch.setattr(cpu_awake.sys, "executable", "/nonexistent/python")
    report = cpu_awake.keep_cpu_awake({0}, mode="on")
    try:
        assert report.poller_cpus == () and report.poller_pids == ()
        assert "idle poller on CPU 0 not started" in str(report) and "no idle poller" in str(report)
    finally:
        cpu_awake.release_cpus()


def test_release_and_a_normal_exit_both_end_the_pollers():
    released = _node("on", "{0}", after="release_cpus(); print('released', flush=True); time.sleep(120)")
    exiting = _node("on", "{1}" if 1 in os.sched_getaffinity(0) else "{0}", after="sys.exit(0)")
    try:
        _, (first,), _ = _report(released)
        assert released.stdout.readline().strip() == "released"
        assert _wait(lambda: _gone(first)), "release_cpus left its poller running"
        assert released.poll() is None  # the node itself goes on
        _, (second,), _ = _report(exiting)
        assert exiting.wait(10) == 0
        assert _wait(lambda: _gone(second)), "the poller outlived a node that exited normally"
    finally:
        for node in (released, exiting):
            if node.poll() is None:
                node.kill()
                node.wait(10)
