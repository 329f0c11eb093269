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

ROUNDS, ROUND_S, PRIORITY = 3, 15, 80
LIMITS_US = (100, 500, 1000, 2000, 3000)


def _cyclictest(seconds: int) -> list[dict[int, int]] | str:
    """Per CPU, the histogram {µs: count} of one cyclictest run; or why it could not run."""
    with tempfile.TemporaryFile("w+") as out:
        done = subprocess.run(["cyclictest", "-m", "-q", "-t", str(os.cpu_count()), "-a",
                               ",".join(map(str, sorted(os.sched_getaffinity(0)))), "-p", str(PRIORITY),
                               "-i", "1000", "-D", str(seconds), "-h", "30000"],
                              stdout=out, stderr=subprocess.PIPE, text=True, timeout=seconds + 60)
        if done.returncode != 0:
            return f"cyclictest exited with {done.returncode}: {done.stderr.strip()[-200:]}"
        out.seek(0)
        rows = [line.split() for line in out if line[:1].isdigit()]
    n_cpus = len(rows[0]) - 1 if rows else 0
    return [{int(r[0]): int(r[1 + c]) for r in rows if int(r[1 + c])} for c in range(n_cpus)]


def _summary(histograms: list[dict[int, int]]) -> str:
    merged: dict[int, int] = {}
    for h in histograms:
        for us, count in h.items():
            merged[us] = merged.get(us, 0) + count
    n = sum(merged.values())
    over = [sum(c for us, c in merged.items() if us > limit) for limit in LIMITS_US]
    worst = max(merged) if merged else float("nan")
    return f"{n:8d} " + " ".join(f"{o:7d}" for o in over) + f" {worst:8d}"


def main() -> None:
    if shutil.which("cyclictest") is None:
        print("cyclictest not installed (Debian's rt-tests; `make bench` installs it as root with apt): skipped")
        return
    from benchio.cpu_awake import keep_cpu_awake, release_cpus

    load = os.getloadavg()
    print(f"cyclictest: SCHED_FIFO {PRIORITY}, 1 kHz, one thread per CPU ({os.cpu_count()}), {ROUNDS} rounds of "
          f"{ROUND_S} s each way, alternating; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    rows: dict[str, list[dict[int, int]]] = {"no idle poller": [], "idle pollers": []}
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
            rows[label] += result
    header = " ".join(f"{'>' + str(limit) + 'us':>7s}" for limit in LIMITS_US)
    print(f"{'wake-ups':<16} {'n':>8s} {header} {'max us':>8s}")
    for label, histograms in rows.items():
        print(f"{label:<16} {_summary(histograms)}")
    print("(a wake-up later than 3000 us is a sensor timeout of the firmware at 1 kHz, if it lands in its "
          "loop or the plant's)")
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
