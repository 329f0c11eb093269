"""The console's and the recorder's resident memory over a long test (issue 11: under 50 MB of
growth in an hour at 1 kHz with the console attached).

    .venv/bin/python -m benchmarks.console_memory [--duration-s 3600] [--no-browser] [--mode realtime]

``python -m hil console --sim`` (plant and firmware in lockstep: the bench runs as fast as the
machine lets it, at least as many samples per hour as a 1 kHz loop where the machine keeps up;
``--mode realtime``: at 1 kHz on the wall clock, the nodes SCHED_FIFO),
the seed sine playing under the ff law, recording on (``daq record`` as the console's child),
headless Chromium showing the page. Every minute: the resident memory (VmRSS) of the console and
of the recorder, the samples so far, the bench's state. The growth is measured from the 5-minute
mark (imports, caches and the first file chunks are in by then) to the end. Exits 1 if the bench
left the active state (a fault latched) or the recorder died: then the figures are no result. In
real time a latched fault is reported and the hour goes on (the plant publishes its samples at
1 kHz and the firmware answers them with the safe command, so the console and the recorder take
the same traffic); the run still exits 1.
Not part of ``make bench`` (it takes the hour).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.bench_console import _browser, _drive, _stats, start_console

WARM_UP_S = 300.0


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _recorder_pid(console_pid: int) -> int | None:
    done = subprocess.run(["pgrep", "-P", str(console_pid), "-f", "daq record"], capture_output=True, text=True)
    pids = [int(p) for p in done.stdout.split()]
    return pids[0] if pids else None


async def _send(url: str, action: dict) -> dict:
    """One action; the view that follows it."""
    from aiohttp import ClientSession

    async with ClientSession() as session:
        async with session.ws_connect(url.replace("http", "ws") + "ws") as ws:
            await ws.receive()  # hello
            if action:
                await ws.send_str(json.dumps(action))
            for _ in range(20):
                data = json.loads((await ws.receive()).data)
                if "view" in data:
                    return data["view"]
    return {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--no-browser", action="store_true")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    args = parser.parse_args(argv)
    browser = not args.no_browser and bool(shutil.which("chromium") and shutil.which("chromedriver"))
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs; {args.duration_s:g} s; "
          f"browser: {'headless Chromium' if browser else 'none'}", flush=True)
    out_dir = Path(tempfile.mkdtemp(prefix="console-memory-"))
    proc, url = start_console("--out-dir", str(out_dir), "--mode", args.mode)
    driver = None
    failed = []
    rows = []
    try:
        asyncio.run(_drive(url))
        view = asyncio.run(_send(url, {"action": "record", "on": True}))
        time.sleep(2.0)
        recorder = _recorder_pid(proc.pid)
        if recorder is None:
            raise RuntimeError("the recorder did not start")
        if browser:
            driver = _browser(url)
        start = time.monotonic()
        baseline = None
        left_active = False
        next_row = start
        while True:
            now = time.monotonic()
            if now >= next_row:
                s = _stats(url)
                view = asyncio.run(_send(url, {}))
                row = (now - start, _rss_mb(proc.pid), _rss_mb(recorder), s["samples"], view.get("state", "?"),
                       s["browsers"])
                rows.append(row)
                print(f"  {row[0]:7.0f} s  console {row[1] or float('nan'):7.1f} MB  recorder "
                      f"{row[2] or float('nan'):7.1f} MB  samples {row[3]:>10}  state {row[4]}  browsers {row[5]}",
                      flush=True)
                if row[4] != "active" and not left_active:
                    left_active = True
                    failed.append(f"the bench left the active state at {row[0]:.0f} s: {row[4]}")
                if row[2] is None:
                    failed.append(f"the recorder died before {row[0]:.0f} s")
                    break
                if failed and args.mode == "lockstep":
                    break
                if baseline is None and row[0] >= WARM_UP_S:
                    baseline = row
                if row[0] >= args.duration_s:
                    break
                next_row = min(next_row + 60.0, start + args.duration_s)
            time.sleep(max(0.0, next_row - time.monotonic()))
    finally:
        if driver is not None:
            driver.quit()
        proc.terminate()
        proc.wait(timeout=30)
    files = sorted(out_dir.glob("*.h5"))
    size = files[-1].stat().st_size / 1e6 if files else 0.0
    end = rows[-1]
    print(f"console --sim, {args.mode}, seed sine under ff, recording and "
          f"{'a headless Chromium' if browser else 'no browser'} attached; {end[0]:.0f} s, {end[3]} samples "
          f"({(end[3] - rows[0][3]) / max(end[0] - rows[0][0], 1e-9):.0f} per second over the window); "
          f"the recording {size:.0f} MB")
    if baseline is not None:
        for name, i in (("console", 1), ("recorder", 2)):
            print(f"  {name:9s} resident {baseline[i]:.1f} MB at {baseline[0]:.0f} s, {end[i]:.1f} MB at {end[0]:.0f} s: "
                  f"grew {end[i] - baseline[i]:+.1f} MB (goal < 50 MB)")
    else:
        failed.append(f"shorter than the {WARM_UP_S:g} s warm-up: no growth measured")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    shutil.rmtree(out_dir, ignore_errors=True)
    for problem in failed:
        print(f"FAILED: {problem}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
