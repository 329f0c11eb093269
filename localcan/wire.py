"""One CAN frame as one seqpacket: a 16-byte little-endian header, then 0..64 data bytes.

Header: kind (u8), flags (u8), dlc (u8), pad, arbitration_id (u32), the sender's timestamp (f64,
epoch seconds, taken once per frame before it is written to any peer: the frame's time on the
bus, the same for every receiver). A ``hello`` packet (kind 2, an 8-byte header without the
timestamp) names its sender and is the first packet a joiner sends on each connection it opens.
"""

from __future__ import annotations

import inspect
import struct

import can

HEADER = struct.Struct("<BBBxId")
HELLO_HEADER = struct.Struct("<BBBxI")
KIND_FRAME = 1
KIND_HELLO = 2
VERSION = 2
MAX_DATA = 64
MAX_PACKET = 256  # a frame is at most 80 bytes; a hello at most 8 + 1 + name

# flags <-> (extended, remote, error, fd, bitrate_switch, error_state_indicator): bits 0..5
_FLAGS = [tuple(bool(flags >> bit & 1) for bit in range(6)) for flags in range(256)]
_FLAGS_OF = {_FLAGS[flags]: flags for flags in range(64)}  # tables: this is the hot path
_Message = can.Message
_MESSAGE_PARAMETERS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
                       "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")
if tuple(inspect.signature(can.Message).parameters)[:len(_MESSAGE_PARAMETERS)] != _MESSAGE_PARAMETERS:
    raise ImportError("localcan.wire: can.Message's parameters are not in the order decode passes them")


def encode(msg: can.Message, timestamp: float) -> bytes:
    """The packet of ``msg`` sent at ``timestamp`` (epoch s); ValueError if it cannot be a CAN (FD) frame."""
    data = msg.data or b""
    if len(data) > MAX_DATA:
        raise ValueError(f"CAN frame data of {len(data)} bytes (at most {MAX_DATA})")
    bits = (msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd, msg.bitrate_switch,
            msg.error_state_indicator)
    try:
        flags = _FLAGS_OF[bits]
    except (KeyError, TypeError):  # truthy values other than True/1, False/0
        flags = _FLAGS_OF[tuple(map(bool, bits))]
    try:
        return HEADER.pack(KIND_FRAME, flags, msg.dlc, msg.arbitration_id, timestamp) + data
    except (struct.error, TypeError) as exc:
        raise ValueError(f"not a CAN frame (id {msg.arbitration_id!r}, dlc {msg.dlc!r}): {exc}") from exc


def decode(packet: bytes, channel: str, is_rx: bool) -> can.Message | None:
    """The frame in ``packet``, stamped with its sender's timestamp (None if it is no frame)."""
    if len(packet) < HEADER.size:
        return None
    kind, flags, dlc, arbitration_id, timestamp = HEADER.unpack_from(packet)
    if kind != KIND_FRAME:
        return None
    extended, remote, error, fd, brs, esi = _FLAGS[flags]
    # can.Message's parameters in their order (python-can 4.x): half the cost of keywords, per frame
    return _Message(timestamp, arbitration_id, extended, remote, error, channel, dlc, packet[HEADER.size:], fd,
                    is_rx, brs, esi)


def hello(name: str) -> bytes:
    """The packet that introduces participant ``name`` to a peer."""
    return HELLO_HEADER.pack(KIND_HELLO, VERSION, 0, 0) + name.encode()


def hello_name(packet: bytes) -> str | None:
    """The sender's name if ``packet`` is a hello of this protocol version, else None."""
    if len(packet) < HELLO_HEADER.size:
        return None
    kind, version, _, _ = HELLO_HEADER.unpack_from(packet)
    if kind != KIND_HELLO or version != VERSION:
        return None
    return packet[HELLO_HEADER.size:].decode(errors="replace")
