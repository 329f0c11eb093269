"""The firmware's processing time per sample (issue 9: p99 <= 100 µs on the bench PC).

(a) In process: the frames a closed loop fed the firmware (ff-sine, recorded in process) are
replayed into a fresh :class:`~firmware_py.frame_io.FirmwareFrames`; per sample, the time of
``on_message`` for its three sensor frames (the third answers with the ValveCommand; the frames
that follow it are deferred, as the node sends them after the command), hot (back to back),
with a 1 ms sleep before each sample (caches cold, as in a node that sleeps between samples), and
with that sleep as a real-time node runs its loop (SCHED_FIFO 50 pinned to CPU 1, memory locked,
the CPU kept awake as ``benchio.cpu_awake`` keeps it: on a VM without a cpuidle driver, an idle
poller, without which a vCPU that halts between samples comes back with cold caches).
Side by side, the same replay of the firmware before issue 9 (``BENCH_BASELINE_REF``, default
the commit before it, taken with ``git archive`` into a temporary directory and run in a
subprocess; skipped if that is not possible), and the decode of the three sensor frames by
cantools, by the codec, and by the codec's generated decoder.

(b) On the bus: the firmware node on the local bus against a real plant process in real time
(``python -m hil run ff-sine --mode realtime``, 10 s): the node's own LoopTiming histogram
(first sensor frame's bus timestamp -> the command sent), and the same run of the baseline.

Figures and ratios are printed, never asserted: the machine is shared and noisy (the load
average is printed with them).
"""

from __future__ import annotations

import json
import os
import pickle
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from benchio.cpu_awake import keep_cpu_awake, release_cpus

ROOT = Path(__file__).resolve().parent.parent
BASELINE_REF = os.environ.get("BENCH_BASELINE_REF", "880d679")
RECORD_S = 4.0
RT_CPU = 1  # the CPU the firmware's service pins its loop to (deploy/)
REALTIME_S = 10.0

# The replay, as a script that also runs against the baseline tree (only APIs both have).
_REPLAY = r'''
import gc, hashlib, io, json, pickle, sys, time
scenario, frames, sleep_s, defer, rt_cpu = pickle.load(open(sys.argv[1], "rb"))
rt = "plain"
if rt_cpu is not None:  # as a real-time node runs its loop (benchio.realtime.realtime_setup)
    import ctypes, os
    got = []
    for what, setup in ((f"pinned to CPU {rt_cpu}", lambda: os.sched_setaffinity(0, {rt_cpu})),
                        ("SCHED_FIFO 50", lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50)))):
        try:
            setup()
            got.append(what)
        except OSError as exc:
            got.append(f"not {what} ({exc.strerror})")
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(3) == 0:  # MCL_CURRENT | MCL_FUTURE; -1 and errno on a refusal
        got.append("memory locked")
    else:
        got.append(f"memory not locked ({os.strerror(ctypes.get_errno())})")
    rt = ", ".join(got)
from dbc import BenchCodec
from hil.closed_loop import controller_config_for
from hil.scenarios import get_scenario
config = controller_config_for(get_scenario(scenario))  # each tree's own config (its classes differ)
from dbc.frames import SensorForce, SensorHydraulic
from firmware_py.frame_io import FirmwareFrames
codec = BenchCodec()
first, last = codec.frame_id(SensorHydraulic), codec.frame_id(SensorForce)
fw = FirmwareFrames(config, mode="realtime", log=io.StringIO())
if defer and hasattr(fw, "defer_follow_up"):
    fw.defer_follow_up = True
clock, times, t0, out = time.perf_counter_ns, [], 0, hashlib.sha256()
gc.collect()
gc.freeze()
gc.disable()  # as the node runs (benchio.realtime.no_gc_pauses)
n_out = 0
for msg in frames:
    if msg.arbitration_id == first:
        if sleep_s:
            time.sleep(sleep_s)
        t0 = clock()
    answer = fw.on_message(msg, msg.timestamp)
    if msg.arbitration_id == last:
        times.append((clock() - t0) * 1e-3)
        if hasattr(fw, "follow_up"):
            answer = answer + fw.follow_up(msg.timestamp)
    for m in answer:
        out.update(b"%d:%s|" % (m.arbitration_id, bytes(m.data).hex().encode()))
    n_out += len(answer)
json.dump({"times": times, "frames": n_out, "digest": out.hexdigest()[:16], "samples": fw.samples, "rt": rt},
          sys.stdout)
'''


def _stats(times: list[float]) -> tuple[float, float, float]:
    t = sorted(times)
    return statistics.median(t), t[min(len(t) - 1, int(0.99 * len(t)))], t[-1]


def _recorded():
    """The frames the firmware received in an in-process ff-sine run."""
    from dbc import BenchCodec, BenchCommand, BenchReference
    from dbc.frames import SENSOR_FRAME_TYPES
    from hil.in_process import run_scenario
    from hil.scenarios import get_scenario

    scenario = get_scenario("ff-sine")
    run = run_scenario(scenario, duration_s=RECORD_S, record_frames=True)
    codec = BenchCodec()
    ids = {codec.frame_id(t) for t in (*SENSOR_FRAME_TYPES, BenchCommand, BenchReference)}
    return [m for m in run.frames if m.arbitration_id in ids]


def _baseline_tree(tmp: str) -> str | None:
    """The baseline's source (git archive of BASELINE_REF) in ``tmp``, or None."""
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", BASELINE_REF],
                                 capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        print(f"(no baseline: git archive {BASELINE_REF} failed: {exc})")
        return None
    path = os.path.join(tmp, "baseline")
    with tarfile.open(fileobj=__import__("io").BytesIO(archive)) as tar:
        tar.extractall(path, filter="data")
    return path


def _replay(tree: str, inputs: str, tmp: str) -> dict:
    script = os.path.join(tmp, "replay.py")
    Path(script).write_text(_REPLAY)
    env = {**os.environ, "PYTHONPATH": tree}
    done = subprocess.run([sys.executable, script, inputs], capture_output=True, text=True, env=env, cwd=tree,
                          timeout=600)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout)


def _decode_times(frames) -> list[tuple[str, list[float]]]:
    """µs to decode the three sensor frames of a sample: cantools, the codec, its generated decoder."""
    from dbc import BenchCodec
    from dbc.frames import SENSOR_FRAME_TYPES

    codec = BenchCodec()
    db = codec.database
    ids = {codec.frame_id(t): t for t in SENSOR_FRAME_TYPES}
    sensor = [m for m in frames if m.arbitration_id in ids]
    triples = [sensor[i:i + 3] for i in range(0, len(sensor) - 2, 3)]
    decoders = {i: codec.values_decoder(t) for i, t in ids.items()}
    ways = {
        "cantools decode_message": lambda m: db.decode_message(m.arbitration_id, m.data, decode_choices=False),
        "BenchCodec.decode": lambda m: codec.decode(m, check_counter=False),
        "generated values decoder": lambda m: decoders[m.arbitration_id](m),
    }
    clock, out = time.perf_counter_ns, []
    for name, decode in ways.items():
        times = []
        for _ in range(2):
            for triple in triples:
                t0 = clock()
                for m in triple:
                    decode(m)
                times.append((clock() - t0) * 1e-3)
        out.append((name, times))
    return out


def _row(label: str, figures, reference=None) -> str:
    median, p99, worst = figures
    text = f"{label:<44} {median:8.1f} {p99:8.1f} {worst:9.1f}"
    if reference is not None:
        text += f"   {reference[0] / median:5.2f}x {reference[1] / p99:5.2f}x"
    return text


def main() -> None:
    load = os.getloadavg()
    print(f"firmware processing per sample [µs], load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    frames = _recorded()
    with tempfile.TemporaryDirectory(prefix="bench-firmware-") as tmp:
        baseline = _baseline_tree(tmp)
        print(f"\n(a) in process: {RECORD_S:g} s of ff-sine replayed; on_message of the 3 sensor frames of a sample")
        print(f"{'':<44} {'median':>8} {'p99':>8} {'max':>9}   ratio to before (median, p99)")
        conditions = ((0.0, None, "hot"), (1e-3, None, "1 ms sleep between samples"),
                      (1e-3, RT_CPU, "1 ms sleep, as a real-time node"))
        for sleep_s, rt_cpu, what in conditions:
            inputs = os.path.join(tmp, "inputs.pickle")
            with open(inputs, "wb") as handle:
                pickle.dump(("ff-sine", frames, sleep_s, True, rt_cpu), handle)
            awake = keep_cpu_awake({rt_cpu}) if rt_cpu is not None else None  # as realtime_setup does
            try:
                now = _replay(str(ROOT), inputs, tmp)
                before = _replay(baseline, inputs, tmp) if baseline else None
            finally:
                release_cpus()
            if awake is not None:
                print(f"  (as a real-time node: {now['rt']}; {awake})")
            ref = _stats(before["times"]) if before else None
            if before:
                print(_row(f"before ({BASELINE_REF}), {what}", ref))
            print(_row(f"now, {what}", _stats(now["times"]), ref))
            if before and (now["digest"], now["frames"]) != (before["digest"], before["frames"]):
                print(f"  (the answers differ from the baseline's: the control law and the frames have changed since "
                      f"{BASELINE_REF}; each tree runs its own ff-sine configuration)")
        print(f"\ndecode of the 3 sensor frames of a sample{'':<4} {'median':>8} {'p99':>8} {'max':>9}   "
              f"ratio to cantools")
        rows = _decode_times(frames)
        ref = _stats(rows[0][1])
        for name, times in rows:
            print(_row(name, _stats(times), ref if name != rows[0][0] else None))

        print(f"\n(b) on the bus: python -m hil run ff-sine --mode realtime --duration {REALTIME_S:g} (local bus, "
              f"firmware and plant SCHED_FIFO)")
        print(f"{'':<44} {'median':>8} {'p99':>8} {'max':>9}   late   misses  fault     load")
        for label, tree in (("before", baseline), ("now", str(ROOT))):
            if tree is None:
                continue
            out = os.path.join(tmp, f"{label}.json")
            env = {**os.environ, "PYTHONPATH": tree}
            load = os.getloadavg()[0]
            done = subprocess.run([sys.executable, "-m", "hil", "run", "ff-sine", "--mode", "realtime", "--bus",
                                   f"local:bench-fw-{os.getpid()}-{label}", "--duration", str(REALTIME_S), "--json",
                                   out], cwd=tree, env=env, capture_output=True, text=True, timeout=600)
            try:
                m = json.loads(Path(out).read_text())
            except (OSError, ValueError):
                why = (done.stderr.strip().splitlines() or ["?"])[-1][:160]
                print(f"{label:<44} (the run failed: {why})")
                continue
            t = m["firmware_timing_us"]
            print(f"{label:<44} {t['median_us']:8.1f} {t['p99_us']:8.1f} {t['max_us']:9.1f} {t['late']:6d} "
                  f"{m['deadline_misses']:8d}  {m['first_out']:<9} {load:5.2f}")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
