"""The recorder (daq/): its cost per sample, and its memory over a long test.

(a) frames to rows: 10 s of a 1 kHz bus (3 sensor frames, a valve command per sample, the
    100 Hz status), encoded beforehand, through :class:`daq.acquisition.Acquisition`: µs per
    sample and the share of one core it takes at 1 kHz.
(b) one hour at 1 kHz (3.6 million samples of a 1 Hz, 30 kN sine) through the recorder's rows,
    cycle counter and HDF5 writer (the path every row takes after decoding): wall time, the
    resident memory after 5 minutes and after the hour, the file's size. Goal (issue 11): the
    recorder grows by under 50 MB over the hour.
"""

from __future__ import annotations

import math
import os
import resource
import tempfile
import time
from pathlib import Path

from daq.acquisition import Acquisition
from daq.cycle_counter import MeanCrossingCycleCounter
from daq.hdf5_recording import RecordingWriter, read_recording
from daq.recorder_node import RecorderNode
from dbc import BenchCodec, ControllerStatus, TransducerSample, ValveCommand
from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, load_controller_config

RATE_HZ = 1000
DECODE_SECONDS = 10
HOUR_SAMPLES = 3600 * RATE_HZ


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _frames(codec: BenchCodec, n: int) -> list:
    msgs = []
    for k in range(n):
        f = 30e3 * math.sin(2 * math.pi * k / RATE_HZ)
        sample = TransducerSample(p_a=100e5 + f / 8e-3, p_b=60e5, p_s=250e5, p_t=2e5, x_p=0.01, v_p=0.0, x_v=0.1,
                                  f_cell=f, sample_index=k % 65536)
        msgs.extend(codec.encode_sensors(sample))
        msgs.append(codec.encode(ValveCommand(u_v=0.1, sample_index=k % 65536)))
        if k % 10 == 0:
            msgs.append(codec.encode(ControllerStatus(state="active", law="ff", switch="spool", feedback="pressure",
                                                      saturated=False, branch=1, fault_code=0, error=0.0, f_ref=f)))
    for i, msg in enumerate(msgs):
        msg.timestamp = i * 2e-4
    return msgs


class _NoBus:
    def recv(self, timeout=None):
        return None


def main() -> None:
    config = load_controller_config(DEFAULT_CONTROLLER_CONFIG)
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    msgs = _frames(BenchCodec(), DECODE_SECONDS * RATE_HZ)
    acq = Acquisition(config)
    start = time.perf_counter()
    rows = sum(len(acq.add(m)) for m in msgs)
    wall = time.perf_counter() - start
    per_sample = wall / (DECODE_SECONDS * RATE_HZ)
    print(f"(a) frames to rows: {len(msgs)} frames, {rows} rows in {wall:.2f} s = {per_sample * 1e6:.1f} µs per "
          f"sample = {per_sample * RATE_HZ * 100:.1f} % of a core at {RATE_HZ} Hz; {acq.frame_errors} frame errors")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hour.h5"
        writer = RecordingWriter(path, {"program": "bench"})
        node = RecorderNode(_NoBus(), Acquisition(config), writer, MeanCrossingCycleCounter(mean=0.0,
                                                                                           hysteresis=300.0))
        start = time.perf_counter()
        rss_5min = None
        two_pi_dt = 2 * math.pi / RATE_HZ
        for k in range(HOUR_SAMPLES):
            f = 30e3 * math.sin(two_pi_dt * k)
            p_a, x_p = round(100e5 + f / 8e-3, -3), round(0.01 + f * 1e-8, 5)  # to the DBC's 0.01 bar, 0.02 mm
            node._append("samples", (k, k / RATE_HZ, p_a, 60e5, 250e5, 2e5, x_p, 0.0, round(f * 1e-5, 4),
                                     round(f * 2) / 2, f, round(f / 5) * 5, round(f / 5) * 5 - f,
                                     round(f * 1e-5, 4), 1, 1))
            if k % 10 == 0:
                node._append("status", (k / RATE_HZ, k, f, 0.0, 4, 0, 0))
            if k % RATE_HZ == 0:
                writer.flush()  # as the recorder does (every 0.2 s of wall time)
            if k == 300 * RATE_HZ:
                rss_5min = _rss_mb()
        node.finish()
        wall = time.perf_counter() - start
        rss_end = _rss_mb()
        size_mb = path.stat().st_size / 2**20
        rec = read_recording(path, tables=("cycles",))
        print(f"(b) one hour at {RATE_HZ} Hz ({HOUR_SAMPLES} samples, 1 Hz 30 kN sine) through the counter and the "
              f"writer: {wall:.1f} s wall = {3600 / wall:.0f}x real time; {node.stats.cycles_counted} cycles, "
              f"{len(rec['cycles']['cycle'])} records (log 1-2-5 and the last); file {size_mb:.0f} MB (gzip 1; 8 of 14 channels vary)")
        print(f"    resident memory: {rss_5min:.1f} MB after 5 min, {rss_end:.1f} MB after the hour: grew "
              f"{rss_end - rss_5min:+.1f} MB (goal < 50 MB); peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
