"""`python -m firmware_py doctor`: the checklist before the firmware moves a rig, as processes on a bus."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.doctor import judge_wakeups
from firmware_py.frame_io import SENSOR_TIMEOUT_PERIODS

ROOT = Path(__file__).resolve().parent.parent


def _doctor(*args: str, latency_s: str = "0.3") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firmware_py", "doctor", "--latency-s", latency_s, *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)


def _lines(out: str) -> dict[str, str]:
    """check name -> outcome ('ok', 'FAIL', 'skip')"""
    got = {}
    for line in out.splitlines():
        if line.startswith("["):
            outcome, _, rest = line[1:].partition("]")
            got[rest.strip().split(":")[0]] = outcome.strip()
    return got


def test_a_bench_that_publishes_its_transducers_at_their_cycle_passes_the_traffic_checks():
    channel = f"local:doctor-{os.getpid()}"
    plant = subprocess.Popen([sys.executable, "-m", "plant_sim", "serve", "--bus", channel, "--mode", "realtime",
                              "--samples", "20000"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        time.sleep(2.0)
        assert plant.poll() is None, plant.stderr.read()
        result = _doctor("--bus", channel, "--listen-s", "1.0")
    finally:
        plant.terminate()
        plant.wait(timeout=20)
    checks = _lines(result.stdout)
    for name in ("SensorHydraulic every 1 ms", "SensorMotion every 1 ms", "SensorForce every 1 ms",
                 "no other controller", "valve at zero", "configuration", "bus opens"):
        assert checks[name] == "ok", result.stdout
    assert checks["interface up"] == "skip"  # not SocketCAN: nothing to ask the kernel
    # Exit 0 exactly when nothing failed (the real-time check depends on this machine's privileges).
    assert result.returncode == (1 if "FAIL" in checks.values() else 0), result.stdout


def test_a_silent_bus_fails_naming_every_missing_transducer_and_the_spool():
    result = _doctor("--bus", f"local:doctor-silent-{os.getpid()}", "--listen-s", "0.3")
    checks = _lines(result.stdout)
    assert result.returncode == 1
    machine = ("real-time privileges", "wake-up latency")  # this machine's, not the rig's
    assert [n for n, o in checks.items() if o == "FAIL" and n not in machine] == [
        "SensorHydraulic every 1 ms", "SensorMotion every 1 ms", "SensorForce every 1 ms", "valve at zero"]
    assert "do not run the firmware on this rig yet" in result.stdout


def test_a_missing_can_interface_is_a_failed_check_and_a_bad_bus_is_status_2():
    result = _doctor("--bus", "socketcan:nosuchcan7", "--listen-s", "0.2")
    assert result.returncode == 1 and _lines(result.stdout)["interface up"] == "FAIL"
    assert "no network interface nosuchcan7" in result.stdout
    bad = _doctor("--bus", "bogus")
    assert bad.returncode == 2 and "bus 'bogus'" in bad.stderr and "Traceback" not in bad.stderr


def test_with_the_foreign_rig_profile_the_doctor_is_the_sync_master_and_checks_the_rigs_own_frames():
    channel = f"local:doctor-rig-{os.getpid()}"
    profile = str(ROOT / "profiles" / "foreign_rig.toml")
    plant = subprocess.Popen([sys.executable, "-m", "plant_sim", "serve", "--bus", channel, "--mode", "realtime",
                              "--samples", "20000", "--profile", profile], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    try:
        time.sleep(2.0)
        assert plant.poll() is None, plant.stderr.read()
        result = _doctor("--bus", channel, "--listen-s", "1.0", "--profile", profile)
    finally:
        plant.terminate()
        plant.wait(timeout=20)
    checks = _lines(result.stdout)
    transducers = [n for n in checks if n.endswith("(answering SYNC)")]
    assert len(transducers) == 6 and all(checks[n] == "ok" for n in transducers), result.stdout
    assert checks["no other controller"] == "ok"
    assert checks["valve at zero"] == "skip"  # this rig has no spool position monitor


def test_a_broken_profile_is_status_2_naming_the_key(tmp_path):
    broken = tmp_path / "rig.toml"
    broken.write_text((ROOT / "profiles" / "foreign_rig.toml").read_text().replace("closed_by", "closed_byy", 1))
    result = _doctor("--bus", "local:doctor-x", "--profile", str(broken))
    assert result.returncode == 2 and "closed_by" in result.stderr and "Traceback" not in result.stderr


@settings(max_examples=200)
@given(st.lists(st.floats(0.0, 0.02), max_size=300), st.sampled_from([1e-3, 2e-3, 5e-4]))
def test_the_wake_up_check_fails_exactly_when_a_wake_up_came_two_periods_late(late, period):
    check = judge_wakeups(late, period)
    assert check.name == "wake-up latency"
    expected_fail = not late or max(late) >= (SENSOR_TIMEOUT_PERIODS - 1) * period
    assert (check.outcome == "FAIL") == expected_fail
    if late:
        assert f"{len(late)} wake-ups" in check.detail
        assert f"max {max(late) * 1e3:.2f} ms" in check.detail


def test_the_wake_up_check_measures_the_pc_at_the_control_period():
    result = _doctor("--bus", f"local:doctor-wake-{os.getpid()}", "--listen-s", "0.1", latency_s="0.5")
    line = next(x for x in result.stdout.splitlines() if "wake-up latency" in x)
    assert "500 wake-ups at 1000 Hz" in line, line
    assert line.startswith("[ ok ]") or line.startswith("[FAIL]")


def test_a_measuring_time_that_is_not_positive_is_refused_with_status_2():
    result = _doctor("--bus", "local:x", latency_s="0")
    assert result.returncode == 2 and "--latency-s must be > 0" in result.stderr
