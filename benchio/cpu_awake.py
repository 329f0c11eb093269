"""Keep a real-time node's CPU awake between periods, so that its wake-ups come on time.

A loop that sleeps between its periods leaves its CPU idle. What the idle CPU does decides how
late the next wake-up (a timer, a frame from another CPU) comes:

- On a PC with a cpuidle driver (intel_idle, acpi_idle, haltpoll), a CPU in a deep C-state takes
  up to hundreds of µs to wake. A process that holds ``/dev/cpu_dma_latency`` at 0 keeps every
  CPU in the polling state (the kernel's PM QoS; cyclictest does the same). :func:`keep_cpu_awake`
  always asks for it (root only; else it says so).
- Without a cpuidle driver the kernel halts an idle CPU (HLT) and PM QoS cannot prevent it. On
  bare metal that wake-up is quick. In a virtual machine a halted vCPU gives its host CPU back,
  and the host runs it again when it gets round to it: on the 2-core KVM guest where this was
  written, cyclictest (SCHED_FIFO 80, 1 kHz, 30 s) saw wake-ups up to 11-12 ms late, and the HIL
  runs' faults were frames that waited 7 ms for a halted vCPU. Then :func:`keep_cpu_awake` starts
  an *idle poller* on the CPU: a process of the SCHED_IDLE class, pinned there, that spins. It
  runs only when nothing else wants the CPU (any other task preempts it at once), so the CPU never
  halts; it ends when the node ends (PR_SET_PDEATHSIG). The cost: the CPU shows 100 % busy.
  With pollers on both CPUs, the same cyclictest saw 3-4 ms at most and 26-37 wake-ups over
  100 µs instead of 256-436.

``python -m benchio.cpu_awake --cpu N --parent PID`` is the poller itself.
"""

from __future__ import annotations

import argparse
import os
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

IDLE_POLLER_MODES = ("auto", "on", "off")
CPUIDLE_DRIVER = Path("/sys/devices/system/cpu/cpuidle/current_driver")
CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")

_held: list = []  # the open /dev/cpu_dma_latency (the request lasts while it is open) and the pollers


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


def keep_cpu_awake(cpus: set[int] | None = None, *, mode: str = "auto") -> AwakeReport:
    """Hold /dev/cpu_dma_latency at 0 and, where :func:`wants_idle_poller` says so, start an idle
    poller on each of ``cpus`` (default: the CPUs this process may run on). Never raises for a
    refusal; the pollers end with this process."""
    driver, hypervisor = cpuidle_driver(), under_hypervisor()
    poll = wants_idle_poller(mode, driver, hypervisor)
    zero = False
    try:
        handle = open(CPU_DMA_LATENCY, "wb", buffering=0)
        handle.write(struct.pack("i", 0))
        _held.append(handle)
        zero = True
    except OSError:
        pass
    where = f"cpuidle driver {driver}, {'a virtual machine' if hypervisor else 'no hypervisor'}"
    if not poll:
        return AwakeReport(zero, (), (), f"{where}; idle poller {mode}")
    cpus = sorted(cpus if cpus is not None else os.sched_getaffinity(0))
    pids = []
    for cpu in cpus:
        proc = subprocess.Popen([sys.executable, "-m", "benchio.cpu_awake", "--cpu", str(cpu),
                                 "--parent", str(os.getpid())],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _held.append(proc)
        pids.append(proc.pid)
    return AwakeReport(zero, tuple(cpus), tuple(pids),
                       f"{where}: an idle CPU halts" + (" and a halted vCPU wakes late" if hypervisor else ""))


def release_cpus() -> None:
    """End the pollers that :func:`keep_cpu_awake` started and drop its cpu_dma_latency request
    (a node need not call it: both end with the process)."""
    while _held:
        held = _held.pop()
        if isinstance(held, subprocess.Popen):
            held.kill()
            held.wait(10)
        else:
            held.close()


def _poll_forever(cpu: int, parent: int) -> None:
    from benchio.realtime import die_with_parent

    die_with_parent(parent)
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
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
