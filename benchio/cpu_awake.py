"""Keep a real-time node's CPU awake between periods, so that its wake-ups come on time.

A loop that sleeps between its periods leaves its CPU idle. What the idle CPU does decides how
late the next wake-up (a timer, a frame from another CPU) comes:

- On a PC with a cpuidle driver (intel_idle, acpi_idle, haltpoll), a CPU in a deep C-state takes
  up to hundreds of µs to wake. A process that holds ``/dev/cpu_dma_latency`` at 0 keeps every
  CPU in the polling state (the kernel's PM QoS; cyclictest does the same), at the price of the
  power and heat of cores that never sleep. :func:`keep_cpu_awake` always asks for it (root only;
  else it says so).
- Without a cpuidle driver the kernel halts an idle CPU (HLT) and PM QoS cannot prevent it. On
  bare metal that wake-up is quick. In a virtual machine a halted vCPU gives its host CPU back,
  and the host runs it again when it gets round to it: on the 2-core KVM guest where this was
  written, a kernel trace of a failed HIL run showed the plant asleep on an idle CPU and woken
  7 ms after its deadline. Then :func:`keep_cpu_awake` starts an *idle poller* on the CPU: a
  process of the SCHED_IDLE class, pinned there, that spins. It runs only when nothing else wants
  the CPU (any other task preempts it at once), so the CPU never halts; it ends when the node ends
  (PR_SET_PDEATHSIG). The cost: the CPU shows 100 % busy. It makes late wake-ups rarer, not
  impossible: a host that stops the whole VM stops the poller too (README, "Real time", and
  ``make bench``'s bench_machine for the figures).

``python -m benchio.cpu_awake --cpu N --parent PID`` is the poller itself.
"""

from __future__ import annotations

import argparse
import os
import select
import stat
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

IDLE_POLLER_MODES = ("auto", "on", "off")
CPUIDLE_DRIVER = Path("/sys/devices/system/cpu/cpuidle/current_driver")
CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")
POLLER_START_S = 10.0  # the longest wait for a poller to say it runs

_held: list = []  # the open /dev/cpu_dma_latency's fd (the request lasts while it is open) and the pollers


def cpuidle_driver() -> str:
    """The kernel's cpuidle driver ("none" where there is none, or the file is absent)."""
    try:
        return CPUIDLE_DRIVER.read_text().strip() or "none"
    except OSError:
        return "none"


def under_hypervisor() -> bool:
    """True in a virtual machine (x86's ``hypervisor`` CPU flag, or /sys/hypervisor/type)."""
    try:
        if Path("/sys/hypervisor/type").read_text().strip():
            return True
    except OSError:
        pass
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("flags"):
                    return "hypervisor" in line.split()
    except OSError:
        pass
    return False


def check_idle_poller_mode(mode: str) -> str:
    """``mode`` if it is one of IDLE_POLLER_MODES, else ValueError naming them."""
    if mode not in IDLE_POLLER_MODES:
        raise ValueError(f"idle poller mode must be one of {', '.join(IDLE_POLLER_MODES)}, got {mode!r}")
    return mode


def wants_idle_poller(mode: str, driver: str, hypervisor: bool) -> bool:
    """Whether to start idle pollers: always for "on", never for "off"; for "auto" only where an
    idle CPU halts (no cpuidle driver) and a halted CPU wakes late (a virtual machine)."""
    check_idle_poller_mode(mode)
    return mode == "on" or (mode == "auto" and driver == "none" and hypervisor)


@dataclass(frozen=True)
class AwakeReport:
    """What :func:`keep_cpu_awake` got; ``str()`` is its part of the node's real-time line."""

    dma_latency_zero: bool
    poller_cpus: tuple[int, ...]
    poller_pids: tuple[int, ...]
    why: str

    def __str__(self) -> str:
        parts = ["cpu_dma_latency 0" if self.dma_latency_zero else "cpu_dma_latency not set"]
        if self.poller_cpus:
            parts.append("idle poller on CPU " + ", ".join(map(str, self.poller_cpus)))
        else:
            parts.append("no idle poller")
        return f"{', '.join(parts)} ({self.why})"


def _hold_dma_latency_zero() -> bool:
    """Open /dev/cpu_dma_latency (the character device only: never create a file) and ask for 0 µs;
    the request lasts while the file is open."""
    try:
        fd = os.open(CPU_DMA_LATENCY, os.O_WRONLY)
    except OSError:
        return False
    try:
        if not stat.S_ISCHR(os.fstat(fd).st_mode) or os.write(fd, struct.pack("i", 0)) != 4:
            os.close(fd)
            return False
    except OSError:
        os.close(fd)
        return False
    _held.append(fd)
    return True


def _as_poller_child(cpu: int) -> None:
    """In the forked child, before exec: normal priority (not the node's SCHED_FIFO, which a process
    started under systemd's CPUSchedulingPolicy has from the start) and the poller's CPU."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.sched_setaffinity(0, {cpu})


def _start_poller(cpu: int) -> tuple[subprocess.Popen | None, str]:
    """(the poller on ``cpu``, "") once it says it runs at SCHED_IDLE there, else (None, why not)."""
    package_root = str(Path(__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
    try:
        proc = subprocess.Popen([sys.executable, "-m", "benchio.cpu_awake", "--cpu", str(cpu),
                                 "--parent", str(os.getpid())], env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=lambda: _as_poller_child(cpu))
    except (OSError, subprocess.SubprocessError) as exc:
        return None, f"idle poller on CPU {cpu} not started ({exc})"
    ready, _, _ = select.select([proc.stdout], [], [], POLLER_START_S)
    if ready and proc.stdout.readline().strip() == b"ready":
        return proc, ""
    proc.kill()
    proc.wait(10)
    why = proc.stderr.read().decode(errors="replace").strip().splitlines()
    return None, f"idle poller on CPU {cpu} not started ({why[-1] if why else f'not ready in {POLLER_START_S:g} s'})"


def keep_cpu_awake(cpus: set[int] | None = None, *, mode: str = "auto") -> AwakeReport:
    """Hold /dev/cpu_dma_latency at 0 and, where :func:`wants_idle_poller` says so, start an idle
    poller on each of ``cpus`` that this process may run on (default: all of those). Never raises
    for a refusal: the report says what was not done and why. The pollers end with this process."""
    driver, hypervisor = cpuidle_driver(), under_hypervisor()
    poll = wants_idle_poller(mode, driver, hypervisor)
    zero = _hold_dma_latency_zero()
    where = f"cpuidle driver {driver}, {'a virtual machine' if hypervisor else 'no hypervisor'}"
    if not poll:
        return AwakeReport(zero, (), (), f"{where}; idle poller {mode}")
    allowed = os.sched_getaffinity(0)
    notes = [f"CPU {cpu} is not one this process may use" for cpu in sorted(set(cpus or ()) - allowed)]
    started: list[tuple[int, int]] = []
    for cpu in sorted(allowed if cpus is None else set(cpus) & allowed):
        proc, why = _start_poller(cpu)
        if proc is None:
            notes.append(why)
        else:
            _held.append(proc)
            started.append((cpu, proc.pid))
    reason = ("forced (--idle-poller on)" if mode == "on" else
              f"{where}: an idle CPU halts" + (" and a halted vCPU wakes late" if hypervisor else ""))
    return AwakeReport(zero, tuple(c for c, _ in started), tuple(p for _, p in started),
                       "; ".join([reason, *notes]))


def release_cpus() -> None:
    """End the pollers that :func:`keep_cpu_awake` started and drop its cpu_dma_latency request
    (a node need not call it: both end with the process)."""
    while _held:
        held = _held.pop()
        try:
            if isinstance(held, subprocess.Popen):
                held.kill()
                held.wait(10)
            else:
                os.close(held)
        except (OSError, subprocess.SubprocessError):
            pass


def _poll_forever(cpu: int, parent: int) -> None:
    from benchio.realtime import die_with_parent

    die_with_parent(parent)
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    print("ready", flush=True)  # keep_cpu_awake waits for this line
    while True:
        pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchio.cpu_awake",
                                     description="an idle poller: keeps one CPU from halting while a node runs")
    parser.add_argument("--cpu", type=int, required=True)
    parser.add_argument("--parent", type=int, required=True, help="end when this process ends")
    args = parser.parse_args(argv)
    try:
        _poll_forever(args.cpu, args.parent)
    except (OSError, ValueError) as exc:
        print(f"idle poller: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
