"""The console's web server (aiohttp): the page, its script, and one WebSocket per browser.

Every ``1 / UPDATE_HZ`` s the server takes the station's scope buckets (the envelope of every
signal over the samples since the last update, one more bucket after each gap of lost samples:
:class:`~hil.console.station.ScopeBuckets`) and its view, and sends them to every browser; a
browser sends the operator's actions (``{"action": "power", "level": "high"}``...), applied to
the station under its lock, refused with a message the page shows. Served on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import json
import math
import resource
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from aiohttp import WSMsgType, web

from hil.console.station import SCOPE_SIGNALS, UNITS_SHOWN, ConsoleRequestError, Station

STATIC = Path(__file__).resolve().parent / "static"
VENDOR = STATIC / "node_modules" / "uplot" / "dist"  # installed by the Makefile (npm), not committed
UPDATE_HZ = 30.0
SIM_FAULTS = ("specimen_break", "supply_loss", "sensor_stuck:sensor=p_b", "sensor_dropout:sensor=p_a",
              "spool_stuck")  # what the simulated bench's fault button offers (plant_sim/faults.py)


def _finite(value):
    """JSON without NaN (the page gets null for a value not known yet)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


@dataclass
class Recorder:
    """The bench PC's data acquisition (``python -m daq record``) as a child, on and off."""

    bus: str
    out_dir: Path
    config_path: str | None = None
    proc: subprocess.Popen | None = None
    path: Path | None = None
    last: str = ""

    def start(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / f"console-{datetime.now():%Y%m%d-%H%M%S}.h5"
        args = [sys.executable, "-m", "daq", "record", "--bus", self.bus, "--out", str(self.path)]
        if self.config_path:
            args += ["--resolved-config", self.config_path]
        from benchio.realtime import die_with_parent
        import os

        parent = os.getpid()
        self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True, preexec_fn=lambda: die_with_parent(parent))

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        self.last = (err or "").strip().splitlines()[-1] if err and err.strip() else ""
        self.proc = None

    def view(self) -> dict:
        on = self.proc is not None and self.proc.poll() is None
        return {"on": on, "file": str(self.path) if self.path else "", "last": self.last}


class ConsoleServer:
    """The web application around a station (its bench link runs in a thread of this process)."""

    def __init__(self, station: Station, lock: threading.Lock, recorder: Recorder, *, link=None, sim_plant=None):
        """``sim_plant``: (the simulated plant's Popen, its fault inbox path) with ``--sim``."""
        self.station, self.lock, self.recorder, self.link = station, lock, recorder, link
        self.sim_plant = sim_plant
        self.sockets: set[web.WebSocketResponse] = set()
        self.updates_sent = 0
        self.started = time.monotonic()
        self.app = web.Application()
        self.app.add_routes([web.get("/", self.index), web.get("/ws", self.websocket), web.get("/stats", self.stats),
                             web.static("/static", STATIC, follow_symlinks=False),
                             web.get("/vendor/{name}", self.vendor)])
        self.app.on_startup.append(self._start_pushing)
        self.app.on_shutdown.append(self._close_sockets)

    async def index(self, request):
        return web.FileResponse(STATIC / "index.html")

    async def vendor(self, request):
        name = request.match_info["name"]
        path = VENDOR / name
        if name not in ("uPlot.iife.min.js", "uPlot.min.css") or not path.exists():
            raise web.HTTPNotFound(text=f"{name}: the browser's plotting library is installed by `make console-deps`")
        return web.FileResponse(path)

    async def stats(self, request):
        usage = resource.getrusage(resource.RUSAGE_SELF)
        with self.lock:
            view = self.station.view()
        return web.json_response({"samples": view["samples"], "samples_lost": view["samples_lost"],
                                  "firmware_timing": view["timing"],
                                  "state": view["state"], "first_out": view["first_out"],
                                  "cpu_s": usage.ru_utime + usage.ru_stime, "wall_s": time.monotonic() - self.started,
                                  "updates_sent": self.updates_sent, "browsers": len(self.sockets),
                                  "frames_received": getattr(self.link, "frames_received", 0),
                                  "max_rss_mb": usage.ru_maxrss / 1024})

    async def websocket(self, request):
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        with self.lock:
            hello = {"hello": {"signals": list(SCOPE_SIGNALS), "units": UNITS_SHOWN,
                               "programs": {str(k): v for k, v in sorted(self.station.programs.items())},
                               "parameters": {str(k): {n: x * (1.0 if n == "frequency" else 1e-3) for n, x in v.items()}
                                              for k, v in self.station.parameters.items()},
                               "update_hz": UPDATE_HZ, "sim_faults": list(SIM_FAULTS) if self.sim_plant else []}}
        await ws.send_str(json.dumps(hello))
        self.sockets.add(ws)
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                await self._action(ws, msg.data)
        finally:
            self.sockets.discard(ws)
        return ws

    async def _action(self, ws, text: str) -> None:
        try:
            data = json.loads(text)
            action = data.pop("action")
        except (ValueError, KeyError, AttributeError):
            await ws.send_str(json.dumps({"error": "not an action"}))
            return
        try:
            if action == "record":
                self.recorder.start() if data.get("on") else await asyncio.to_thread(self.recorder.stop)
            elif action == "inject":
                self._inject(str(data.get("fault", "")))
            else:
                with self.lock:
                    self.station.request(action, **data)
        except (ConsoleRequestError, TypeError, ValueError) as exc:
            await ws.send_str(json.dumps({"error": str(exc)}))

    def _inject(self, fault: str) -> None:
        """A fault into the simulated plant, now (plant_sim serve --fault-inbox, SIGUSR1)."""
        if self.sim_plant is None:
            raise ConsoleRequestError("fault injection is for the simulated bench (--sim) only")
        if fault not in SIM_FAULTS:
            raise ConsoleRequestError(f"fault {fault!r}: one of {', '.join(SIM_FAULTS)}")
        proc, inbox = self.sim_plant
        Path(inbox).write_text(fault + "\n", encoding="utf-8")
        proc.send_signal(signal.SIGUSR1)
        with self.lock:
            self.station.message = f"injected into the simulated plant: {fault}"

    async def _start_pushing(self, app):
        app["pusher"] = asyncio.create_task(self._push())

    async def _push(self) -> None:
        period = 1.0 / UPDATE_HZ
        next_t = time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if not self.sockets:
                with self.lock:
                    self.station.scope.take()  # nobody looks: drop the bucket
                continue
            with self.lock:
                update = {"scope": self.station.scope.take(), "view": self.station.view()}
            update["recording"] = self.recorder.view()
            text = json.dumps(_finite(update))
            for ws in list(self.sockets):
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    self.sockets.discard(ws)
            self.updates_sent += 1

    async def _close_sockets(self, app):
        app["pusher"].cancel()
        for ws in list(self.sockets):
            await ws.close()
        await asyncio.to_thread(self.recorder.stop)
