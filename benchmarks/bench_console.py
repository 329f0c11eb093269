"""The operator console's cost, and its effect on the loop: with no browser, then with one.

``python -m hil console --sim`` (lockstep: the simulated bench runs as fast as the machine lets
it, so the pace of its samples is the loop's measure here), the seed sine playing under the ff
law; then, side by side in this run, WINDOW_S seconds with no browser attached and WINDOW_S
seconds with headless Chromium showing the page: the console's CPU use (its own process), the
samples per second of wall time, the samples the console lost (it fell behind and the local bus
dropped its frames: gaps in the sample index), and the firmware's per-sample processing time
(LoopTiming).
Then the same two windows with the bench in real time (``--mode realtime``: 1 kHz on the wall
clock, plant and firmware SCHED_FIFO on a CPU each, the console a normal process on either): the
firmware's processing time and deadline misses (its LoopTiming, cumulative since it started) are
the loop's measure there, and a fault latched in a window is printed with it (on a machine that
stalls its vCPUs for milliseconds, make bench's bench_machine, the real-time loop may not hold
with or without a browser: such a window is marked FAILED, never taken for a figure).
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WINDOW_S = 15.0
BROWSER_SETTLE_S = 5.0  # after the page is loaded, before its window
LOOP_TIMING_CEILING_US = 4095  # dbc/bench.dbc LoopTiming.Processing*: 12 bits of µs


def _stats(url: str) -> dict:
    with urllib.request.urlopen(url + "stats", timeout=10) as response:
        return json.loads(response.read())


async def _drive(url: str) -> None:
    from aiohttp import ClientSession

    async with ClientSession() as session:
        async with session.ws_connect(url.replace("http", "ws") + "ws") as ws:
            await ws.receive()  # hello
            for action in ({"action": "law", "law": "ff"}, {"action": "power", "level": "high"}):
                await ws.send_str(json.dumps(action))
            deadline = time.monotonic() + 60
            state, view = "", {}
            while time.monotonic() < deadline:
                view = json.loads((await ws.receive()).data).get("view", {})
                state = view.get("state", "")
                if (view.get("supply_bar") or 0.0) > 240.0 and not view["requests"]["enable"]:
                    await ws.send_str(json.dumps({"action": "enable"}))
                if state == "hold":
                    await ws.send_str(json.dumps({"action": "start", "program_id": 1}))
                if state == "active":
                    return
            raise RuntimeError(f"the simulated bench did not become active (state {state!r}, hydraulics "
                               f"{view.get('hydraulics')}, p_S {view.get('supply_bar')} bar)")


def _window(url: str) -> dict:
    a = _stats(url)
    time.sleep(WINDOW_S)
    b = _stats(url)
    wall = b["wall_s"] - a["wall_s"]
    return {"cpu_percent": 100 * (b["cpu_s"] - a["cpu_s"]) / wall, "samples_per_s": (b["samples"] - a["samples"]) / wall,
            "lost_per_s": (b["samples_lost"] - a["samples_lost"]) / wall,
            "updates_per_s": (b["updates_sent"] - a["updates_sent"]) / wall, "timing": b["firmware_timing"],
            "timing_before": a["firmware_timing"], "rss_mb": b["max_rss_mb"], "state": b["state"],
            "first_out": b["first_out"]}


def start_console(*args: str) -> tuple[subprocess.Popen, str]:
    """``python -m hil console --sim --port 0 ARGS`` started; (its process, the address it serves)."""
    proc = subprocess.Popen([sys.executable, "-m", "hil", "console", "--sim", "--port", "0", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    while True:
        line = proc.stdout.readline()
        if not line:
            proc.kill()
            raise RuntimeError("the console did not start")
        found = re.search(r"http://127\.0\.0\.1:\d+/", line)
        if found:
            return proc, found.group(0)


def _browser(url: str):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1300"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.get(url)
    return driver


def _side_by_side(*console_args: str) -> tuple[dict, dict]:
    """(the window without a browser, the window with headless Chromium) of one console --sim;
    a fault latched while the browser started is printed apart."""
    proc, url = start_console(*console_args)
    driver = None
    try:
        asyncio.run(_drive(url))
        time.sleep(2.0)
        alone = _window(url)
        driver = _browser(url)
        time.sleep(BROWSER_SETTLE_S)
        after_start = _stats(url)
        if after_start["state"] != "active":  # the window below is then marked FAILED too
            print(f"  while the browser started: {after_start['state']}, first-out {after_start['first_out']}")
        watched = _window(url)
    finally:
        if driver is not None:
            driver.quit()
        proc.terminate()
        proc.wait(timeout=20)
    return alone, watched


def _misses(w: dict) -> str:
    """The firmware's deadline misses inside the window (LoopTiming counts them since it started)."""
    a, b = w["timing_before"] or {}, w["timing"] or {}
    if "deadline_misses" not in a or "deadline_misses" not in b:
        return "-"
    return str(b["deadline_misses"] - a["deadline_misses"])


def _us(value) -> str:
    """A LoopTiming figure: its 12-bit fields end at 4095 µs (that is: at least 4.1 ms)."""
    return "-" if value is None else f">={value}" if value >= LOOP_TIMING_CEILING_US else str(value)


def _table(mode: str, alone: dict, watched: dict) -> None:
    print(f"console --sim --mode {mode}, seed sine under ff; {WINDOW_S:g} s each, side by side")
    print(f"{'':22s} {'console CPU':>12s} {'samples/s':>10s} {'lost/s':>7s} {'updates/s':>10s} {'fw p99 µs':>10s} "
          f"{'fw max µs':>10s} {'misses':>7s}  state at the end")
    for name, w in (("no browser", alone), ("headless Chromium", watched)):
        t = w["timing"] or {}
        state = w["state"] if w["state"] == "active" else f"{w['state']}, first-out {w['first_out']}: FAILED"
        print(f"{name:22s} {w['cpu_percent']:11.1f}% {w['samples_per_s']:10.0f} {w['lost_per_s']:7.0f} "
              f"{w['updates_per_s']:10.1f} "
              f"{_us(t.get('p99_us')):>10} {_us(t.get('max_us')):>10} {_misses(w):>7s}  {state}")
    print(f"loop pace with a browser / without: {watched['samples_per_s'] / alone['samples_per_s']:.2f}x; console "
          f"resident {watched['rss_mb']:.0f} MB")


def main() -> None:
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        print("skipped: chromium and chromedriver are not installed (make test installs them)")
        return
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    for mode in ("lockstep", "realtime"):
        _table(mode, *_side_by_side("--mode", mode))
        print(f"load average {os.getloadavg()[0]:.2f}")
