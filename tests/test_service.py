"""The firmware as a systemd Type=notify service (deploy/force-bench-firmware.service): READY once
its bus is open, WATCHDOG=1 fed by its control loop (not by a thread), STOPPING on the way out."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from benchio.service import ServiceNotifier

ROOT = Path(__file__).resolve().parent.parent


def _datagrams(sock: socket.socket, seconds: float, *, first: bool = False) -> list[str]:
    """The datagrams received within ``seconds`` (``first``: return on the first one)."""
    got, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            got.append(sock.recv(4096).decode())
        except TimeoutError:
            break
        if first:
            break
    return got


def test_without_a_service_manager_every_call_is_a_no_op():
    notifier = ServiceNotifier(environ={})
    assert not notifier.active and notifier.watchdog_feeder() is None
    assert notifier.ready("x") is False and notifier.watchdog() is False


def test_the_feeder_sends_at_most_four_watchdogs_per_watchdog_period(tmp_path):
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as manager:
        manager.bind(str(path))
        notifier = ServiceNotifier(environ={"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"})
        feed = notifier.watchdog_feeder()
        start = time.monotonic()
        while time.monotonic() - start < 0.45:  # a 1 kHz loop calls it every sample
            feed()
            time.sleep(0.001)
        notifier.close()
        got = _datagrams(manager, 0.1)
    assert set(got) == {"WATCHDOG=1"} and 2 <= len(got) <= 6  # every 0.1 s, not every sample


def test_the_firmware_reports_ready_feeds_the_watchdog_from_its_loop_and_says_stopping(tmp_path):
    path = tmp_path / "notify"
    channel = f"local:service-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as manager:
        manager.bind(str(path))
        env = dict(os.environ, NOTIFY_SOCKET=str(path), WATCHDOG_USEC="200000")
        firmware = subprocess.Popen([sys.executable, "-m", "firmware_py", "--bus", channel, "--mode", "lockstep"],
                                    cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            ready = _datagrams(manager, 10.0, first=True)
            assert ready and ready[0].startswith("READY=1\nSTATUS=lockstep on " + channel), ready
            idle = _datagrams(manager, 0.5)
            assert "WATCHDOG=1" not in idle  # no samples, no loop turning: nothing to vouch for
            plant = subprocess.run([sys.executable, "-m", "plant_sim", "serve", "--bus", channel, "--mode",
                                    "lockstep", "--samples", "3000"], cwd=ROOT, capture_output=True, text=True,
                                   timeout=120)
            assert plant.returncode == 0, plant.stderr
            running = _datagrams(manager, 0.2)
        finally:
            firmware.send_signal(signal.SIGTERM)
            firmware.wait(timeout=20)
        last = _datagrams(manager, 1.0)
    assert firmware.returncode == 0, firmware.stderr.read()
    assert "STOPPING=1" in last
    # 3000 samples, a watchdog every 50 ms of loop: tens of them (1000 samples gave only 9 on an
    # idle VM, under 0.5 s of loop), all from the loop (none came while it had no samples)
    assert running.count("WATCHDOG=1") >= 10, running
