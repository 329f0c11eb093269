"""python-can-remote's server over python-can's ``virtual`` bus, loopback only (``--bus remote:URL``).

The local bus (``localcan``) replaced it as the bus of machines without SocketCAN; it stays for
comparison (``make bench``) and for tools that speak python-can-remote's websocket protocol.
``python -m hil.remote_server`` binds 127.0.0.1 on a free port (never 0.0.0.0), prints
``ws://127.0.0.1:PORT/`` on its first line of stdout, and serves until SIGTERM/SIGINT. Every client
gets its own virtual bus on one shared channel, so a frame one client sends reaches all others.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading

LOOPBACK = "127.0.0.1"


def serve(port: int = 0, channel: str = "hil") -> None:
    from can_remote.server import RemoteServer

    server = RemoteServer(LOOPBACK, port, interface="virtual", channel=channel)
    print(f"ws://{LOOPBACK}:{server.server_port}/", flush=True)

    def stop(signum, frame):  # serve_forever must be stopped from another thread
        threading.Thread(target=server.shutdown, daemon=True).start()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        server.serve_forever(poll_interval=0.05)
    finally:
        server.server_close()


def start_remote_server(timeout: float = 20.0) -> tuple[subprocess.Popen, str]:
    """Start the server as a child process; returns (process, url) once it listens."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.remote_server"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    line = result[0].strip() if result else ""
    if not line.startswith("ws://"):
        proc.kill()
        _, err = proc.communicate(timeout=5)
        raise RuntimeError(f"the python-can-remote server did not start: {err.strip() or 'no output'}")
    return proc, line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.remote_server", description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0 = a free one)")
    parser.add_argument("--channel", default="hil", help="virtual bus channel name")
    parser.add_argument("--realtime", action="store_true", help="raise the server's CPU priority (root)")
    args = parser.parse_args(argv)
    if args.realtime:
        from benchio.realtime import listener_priority

        print(f"can-server: {listener_priority()}", file=sys.stderr)
    import logging

    logging.getLogger("can_remote").setLevel(logging.WARNING)
    serve(args.port, args.channel)
    return 0


if __name__ == "__main__":
    sys.exit(main())
