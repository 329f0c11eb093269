"""What the machine itself allows a 1 kHz loop: cyclictest's wake-up latency, side by side without
and with the nodes' idle pollers (benchio/cpu_awake.py).

cyclictest (Debian's rt-tests, the field's measure of a real-time Linux machine) runs one
SCHED_FIFO thread per CPU, memory locked, that sleeps to absolute 1 ms deadlines and records how
late each wake-up is; it holds /dev/cpu_dma_latency at 0 itself. Nothing else of ours runs. The
rounds alternate (without pollers, with pollers), so that a neighbour's load burst hits both
alike. A wake-up later than the firmware's sensor timeout (3 periods) with nothing else running
is one that no node on this machine can hide: the HIL's real-time runs cannot hold their loop
when it happens.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field

ROUNDS, ROUND_S, PRIORITY = 3, 15, 80
LIMITS_US = (100, 500, 1000, 2000, 3000)
HISTOGRAM_US = 30000  # cyclictest -h: wake-ups later than this are counted as overflows


@dataclass
class Wakeups:
    """Per CPU, cyclictest's histogram {µs: count}, its overflows (later than HISTOGRAM_US) and max."""

    histograms: list[dict[int, int]] = field(default_factory=list)
    overflows: list[int] = field(default_factory=list)
    maxima: list[int] = field(default_factory=list)

    def add(self, other: "Wakeups") -> None:
        self.histograms += other.histograms
        self.overflows += other.overflows
        self.maxima += other.maxima

    def summary(self) -> str:
        merged: dict[int, int] = {}
        for h in self.histograms:
            for us, count in h.items():
                merged[us] = merged.get(us, 0) + count
        late = sum(self.overflows)
        n = sum(merged.values()) + late
        over = [sum(c for us, c in merged.items() if us > limit) + late for limit in LIMITS_US]
        return f"{n:8d} " + " ".join(f"{o:7d}" for o in over) + f" {max(self.maxima, default=0):8d}"


def _cyclictest(seconds: int) -> Wakeups | str:
    """One cyclictest run's wake-ups, or why it could not run."""
    with tempfile.TemporaryFile("w+") as out:
        done = subprocess.run(["cyclictest", "-m", "-q", "-t", str(os.cpu_count()), "-a",
                               ",".join(map(str, sorted(os.sched_getaffinity(0)))), "-p", str(PRIORITY),
                               "-i", "1000", "-D", str(seconds), "-h", str(HISTOGRAM_US)],
                              stdout=out, stderr=subprocess.PIPE, text=True, timeout=seconds + 60)
        if done.returncode != 0:
            return f"cyclictest exited with {done.returncode}: {done.stderr.strip()[-200:]}"
        out.seek(0)
        lines = out.read().splitlines()
    rows = [line.split() for line in lines if line[:1].isdigit()]
    tagged = {line.split(":")[0]: [int(v) for v in line.split(":", 1)[1].split()] for line in lines
              if line.startswith("# ") and ":" in line and line.split(":", 1)[1].split()
              and all(v.isdigit() for v in line.split(":", 1)[1].split())}
    n_cpus = len(rows[0]) - 1 if rows else 0
    return Wakeups([{int(r[0]): int(r[1 + c]) for r in rows if int(r[1 + c])} for c in range(n_cpus)],
                   tagged.get("# Histogram Overflows", [0] * n_cpus), tagged.get("# Max Latencies", []))


def main() -> None:
    if shutil.which("cyclictest") is None:
        print("cyclictest not installed (Debian's rt-tests; `make bench` installs it as root with apt): skipped")
        return
    from benchio.cpu_awake import keep_cpu_awake, release_cpus

    load = os.getloadavg()
    print(f"cyclictest: SCHED_FIFO {PRIORITY}, 1 kHz, one thread per CPU ({os.cpu_count()}), {ROUNDS} rounds of "
          f"{ROUND_S} s each way, alternating; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    rows = {"no idle poller": Wakeups(), "idle pollers": Wakeups()}
    for _ in range(ROUNDS):
        for label in rows:
            if label == "idle pollers":
                print(f"  {keep_cpu_awake(mode='on')}")
            try:
                result = _cyclictest(ROUND_S)
            finally:
                release_cpus()
            if isinstance(result, str):
                print(f"  {label}: {result}")
                return
            rows[label].add(result)
    header = " ".join(f"{'>' + str(limit) + 'us':>7s}" for limit in LIMITS_US)
    print(f"{'wake-ups':<16} {'n':>8s} {header} {'max us':>8s}")
    for label, wakeups in rows.items():
        print(f"{label:<16} {wakeups.summary()}")
    print("(a wake-up later than 3000 us is a sensor timeout of the firmware at 1 kHz, if it lands in its "
          "loop or the plant's)")
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
