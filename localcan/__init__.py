"""A fast local CAN bus for python-can (interface ``local``): no server process in the path.

``can.Bus(interface="local", channel="hil")`` joins channel ``hil`` on this machine; see
``localcan/DESIGN.md``.
"""

from localcan.bus import LocalBus

__all__ = ["LocalBus"]
