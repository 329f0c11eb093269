"""The service manager's protocol (systemd ``Type=notify``): readiness, the watchdog, a status line.

Written to the datagram socket named by $NOTIFY_SOCKET (a path, or an abstract name starting
with '@'), as sd_notify(3) does; without that variable every call is a no-op, so a node run by
hand behaves the same. The firmware's control loop itself sends WATCHDOG=1: a stalled loop, not
a live process, is what systemd's WatchdogSec= then catches (it restarts the service, which comes
back in DISABLED).
"""

from __future__ import annotations

import os
import socket
import time


class ServiceNotifier:
    """sd_notify over $NOTIFY_SOCKET; every method is a no-op when not run by systemd."""

    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address = "\0" + address[1:] if address.startswith("@") else address
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and mine else None  # systemd's WatchdogSec
        self._sock = None
        if self.address:
            # Non-blocking: a service manager that does not read must never stall the control loop.
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)

    @property
    def active(self) -> bool:
        return self._sock is not None

    def notify(self, *assignments: str) -> bool:
        """Send 'KEY=VALUE' lines; True if sent (False without a service manager or on error)."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(assignments).encode(), self.address)
            return True
        except OSError:
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def watchdog_feeder(self):
        """A callable for the control loop to call once per sample: it sends WATCHDOG=1 at most
        four times per WatchdogSec (one datagram per sample would cost the loop for nothing).
        None when systemd set no watchdog for this process."""
        if self._sock is None or self.watchdog_s is None:
            return None
        every, clock = self.watchdog_s / 4.0, time.monotonic
        last = [float("-inf")]

        def feed() -> None:
            now = clock()
            if now - last[0] >= every:
                last[0] = now
                self.watchdog()

        return feed

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
