"""The deployment kit (deploy/): systemd accepts the units as they are shipped."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
needs_systemd = pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed here "
                                   "(no systemd): the units are verified where it is")


def _installed(tmp_path: Path, name: str, edit=lambda text: text) -> Path:
    """The unit with its install paths pointed at this checkout (verify wants ExecStart executable)."""
    script = Path(sys.executable).parent / "force-bench-firmware"
    text = (DEPLOY / name).read_text()
    text = (text.replace("/opt/force-bench/bin/force-bench-firmware", str(script))
                .replace("/etc/force-bench/controller.toml", str(ROOT / "firmware_py" / "controller.toml"))
                .replace("/etc/force-bench/profile.toml", str(ROOT / "profiles" / "bench.toml")))
    path = tmp_path / name
    path.write_text(edit(text))
    return path


def _verify(*units: Path) -> subprocess.CompletedProcess:
    return subprocess.run([SYSTEMD_ANALYZE, "verify", *map(str, units)], capture_output=True, text=True, timeout=60)


@needs_systemd
def test_systemd_verifies_the_firmware_service_and_the_can0_unit_without_a_word(tmp_path):
    assert (Path(sys.executable).parent / "force-bench-firmware").exists(), "the console script is not installed"
    done = _verify(_installed(tmp_path, "force-bench-firmware.service"), _installed(tmp_path, "can0-up.service"))
    assert done.returncode == 0 and done.stdout + done.stderr == "", done.stdout + done.stderr


@needs_systemd
@pytest.mark.parametrize("old, new, words", [
    ("CPUSchedulingPolicy=fifo", "CPUSchedulingPolicy=fiffo", "scheduling policy"),
    ("WatchdogSec=2s", "WatchdoggSec=2s", "Unknown key"),
])
def test_a_broken_unit_is_reported_so_the_clean_verify_means_something(tmp_path, old, new, words):
    unit = _installed(tmp_path, "force-bench-firmware.service", lambda text: text.replace(old, new))
    assert words in _verify(unit).stderr


def test_the_service_is_a_notify_service_with_a_watchdog_real_time_limits_and_the_journal():
    """What the firmware's loop relies on (benchio/service.py, benchio/realtime.py)."""
    lines = set((DEPLOY / "force-bench-firmware.service").read_text().splitlines())
    assert {"Type=notify", "CPUSchedulingPolicy=fifo", "LimitMEMLOCK=infinity", "LimitRTPRIO=99",
            "StandardError=journal", "Restart=on-failure"} <= lines
    assert any(line.startswith("WatchdogSec=") for line in lines)
    exec_start = next(line for line in lines if line.startswith("ExecStart="))
    assert "--mode realtime" in exec_start and "--bus socketcan:can0" in exec_start
