"""``python -m hil busload``: worst-case load of the bench DBC's frames on its CAN bus.

Frame time with worst-case bit stuffing, classic CAN, n data bytes (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised",
Real-Time Systems 35(3):239-272, 2007, section 3):

    C = g + 8n + 13 + floor((g + 8n - 1) / 4)   bit times,  g = 34 (11-bit id) or 54 (29-bit id)

i.e. 47 + 8n + floor((34 + 8n - 1) / 4) for our standard frames: g + 8n bits are exposed to
stuffing (at worst one stuff bit per 4 after the first), 13 are not (CRC delimiter, ACK, EOF and
the 3-bit interframe space). Tindell and Burns' earlier floor((34 + 8n) / 5) undercounts.

Rates come from the DBC's GenMsgCycleTime; the frames at the fastest cycle are the loop-rate
frames, and ``--loop-rate`` rescales only those (the slower frames keep their DBC cycle).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass

from dbc import load_database

LIMIT_PERCENT = 60.0  # issue 4: bus load at the nominal loop rate at most 60 % of the bus


@dataclass(frozen=True, kw_only=True, slots=True)
class FrameLoad:
    name: str
    frame_id: int
    dlc: int
    cycle_s: float  # s
    bits: int  # worst-case bit times per frame
    rate_hz: float
    percent: float  # of the bus bit rate


@dataclass(frozen=True, kw_only=True, slots=True)
class BusLoad:
    bitrate: int  # bit/s
    loop_rate_hz: float
    frames: tuple[FrameLoad, ...]
    total_percent: float


def frame_bits_worst_case(dlc: int, *, extended: bool = False) -> int:
    """Bit times of a classic CAN data frame of ``dlc`` bytes, worst-case stuffing (Davis 2007)."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {dlc}")
    g = 54 if extended else 34
    return g + 8 * dlc + 13 + (g + 8 * dlc - 1) // 4


def bus_load(database=None, *, loop_rate_hz: float | None = None,
             bitrate: int | None = None) -> BusLoad:
    """The worst-case load of every cyclic frame of the DBC (default: the bench DBC)."""
    db = load_database() if database is None else database
    cyclic = [m for m in db.messages if m.cycle_time]
    if not cyclic:
        raise ValueError("the DBC has no frame with a GenMsgCycleTime")
    fd = [m.name for m in cyclic if m.is_fd]
    if fd:
        raise ValueError(f"CAN FD frames {fd}: this computation covers classic CAN only")
    if bitrate is None:
        bitrate = db.buses[0].baudrate if db.buses and db.buses[0].baudrate else None
        if bitrate is None:
            raise ValueError("the DBC gives no Baudrate; pass a bit rate")
    loop_cycle_s = min(m.cycle_time for m in cyclic) / 1000.0
    nominal_loop_hz = 1.0 / loop_cycle_s
    loop_hz = nominal_loop_hz if loop_rate_hz is None else loop_rate_hz
    if not loop_hz > 0.0:
        raise ValueError(f"loop rate must be > 0 Hz, got {loop_hz}")
    frames = []
    for m in sorted(cyclic, key=lambda m: m.frame_id):
        cycle_s = m.cycle_time / 1000.0
        rate = loop_hz if cycle_s == loop_cycle_s else 1.0 / cycle_s
        bits = frame_bits_worst_case(m.length, extended=m.is_extended_frame)
        frames.append(FrameLoad(name=m.name, frame_id=m.frame_id, dlc=m.length,
                                cycle_s=1.0 / rate, bits=bits, rate_hz=rate,
                                percent=100.0 * bits * rate / bitrate))
    return BusLoad(bitrate=bitrate, loop_rate_hz=loop_hz, frames=tuple(frames),
                   total_percent=sum(f.percent for f in frames))


def format_table(load: BusLoad, *, limit_percent: float = LIMIT_PERCENT) -> str:
    lines = [f"{'frame':<18}{'id':>7}{'dlc':>5}{'cycle ms':>10}{'bits':>6}{'rate Hz':>9}"
             f"{'load %':>9}"]
    for f in load.frames:
        lines.append(f"{f.name:<18}{f'0x{f.frame_id:03X}':>7}{f.dlc:>5}{f.cycle_s * 1e3:>10.3f}"
                     f"{f.bits:>6}{f.rate_hz:>9.1f}{f.percent:>9.2f}")
    verdict = "ok" if load.total_percent <= limit_percent else "OVER"
    lines.append(f"{'total':<55}{load.total_percent:>9.2f}")
    lines.append(f"{load.total_percent:.2f} % of {load.bitrate / 1e6:g} Mbit/s at a loop rate of "
                 f"{load.loop_rate_hz:g} Hz, worst-case bit stuffing; limit {limit_percent:g} %: "
                 f"{verdict}")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--loop-rate", type=float, default=None, metavar="HZ",
                        help="control loop rate (default: the DBC's fastest cycle, 1000 Hz)")
    parser.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                        help="also write the figures as JSON to PATH (no PATH: stdout only)")
    parser.add_argument("--limit", type=float, default=LIMIT_PERCENT, metavar="PERCENT",
                        help=f"exit status 1 above this load (default {LIMIT_PERCENT:g} %%)")


def run(args: argparse.Namespace) -> int:
    try:
        load = bus_load(loop_rate_hz=args.loop_rate)
    except ValueError as exc:
        print(f"busload: {exc}", file=sys.stderr)
        return 2
    report = {**asdict(load), "limit_percent": args.limit,
              "within_limit": load.total_percent <= args.limit}
    if args.json == "-":
        print(json.dumps(report, indent=2))
    else:
        print(format_table(load, limit_percent=args.limit))
        if args.json is not None:
            try:
                with open(args.json, "w", encoding="utf-8") as out:
                    json.dump(report, out, indent=2)
            except OSError as exc:
                print(f"busload: cannot write {args.json}: {exc}", file=sys.stderr)
                return 2
    return 0 if load.total_percent <= args.limit else 1
