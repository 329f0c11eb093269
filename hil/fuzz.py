"""Frame fuzzing of the firmware's frame handler and the bench's valve driver (issue 8, section 6).

A seeded generator makes frames of six kinds: random identifiers, lengths and payloads; valid
frames with 1-3 bits flipped; valid frames replayed (an old counter); valid frames protected
with another frame's data ID (a masquerade); valid-CRC frames with a signal beyond its DBC
range; and error, remote, extended-id and CAN FD frames. They are slipped between the frames
of a running closed loop (in process, the firmware ACTIVE on the seed sine).

Properties checked for every frame:
- no exception escapes the handler;
- a frame that fails a check never moves the valve: the firmware answers it with nothing but
  a safe command (u_v = 0, driver disabled), and the valve driver's output does not change;
- the counters add up: each frame in exactly one of the firmware's frame buckets, and in
  exactly one of the valve driver's.
Frames that pass every check by chance (a random payload whose CRC matches, 1 in 256) are
recognised independently (cantools + autosar-e2e, not the codec under test) and left out of the
second property.
"""

from __future__ import annotations

import dataclasses
import random
import time
from dataclasses import dataclass

import can
import cantools

from dbc import BenchCodec, ValveCommand
from dbc import e2e_protection as e2e
from dbc.database import load_database
from dbc.vocabulary import BenchState
from firmware_py.frame_io import FRAME_BUCKETS
from hil.in_process import InProcessBench
from hil.scenarios import get_scenario

KINDS = ("random", "bit_flip", "replay", "masquerade", "out_of_range", "odd_kind")


@dataclass
class FuzzReport:
    target: str
    frames: int
    by_kind: dict[str, int]
    passed_checks: int  # fuzz frames the independent check found valid (a random CRC match)
    moved_valve: int  # invalid frames after which the valve moved: must be 0
    bucket_mismatch: int  # frames_in minus the sum of the buckets: must be 0
    exceptions: int
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds else 0.0

    @property
    def ok(self) -> bool:
        return self.moved_valve == 0 and self.bucket_mismatch == 0 and self.exceptions == 0


class FrameFuzzer:
    """Seeded fuzz frames built from recorded valid frames of the bench DBC."""

    def __init__(self, seed: int, valid: list[can.Message]):
        self.rng = random.Random(seed)
        self.valid = [m for m in valid if len(m.data) > 1]
        self.db = load_database()
        self.data_ids = {m.frame_id: int(m.dbc.attributes["E2EDataID"].value) for m in self.db.messages}
        self.messages = {m.frame_id: m for m in self.db.messages}

    def frame(self, kind: str) -> can.Message:
        rng = self.rng
        if kind == "random":
            ident = rng.choice([rng.randrange(0x800), rng.choice(list(self.messages))])
            return can.Message(arbitration_id=ident, is_extended_id=False,
                               data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
        base = rng.choice(self.valid)
        data = bytearray(base.data)
        if kind == "bit_flip":
            for _ in range(rng.randrange(1, 4)):
                bit = rng.randrange(8 * len(data))
                data[bit // 8] ^= 1 << (bit % 8)
        elif kind == "replay":
            pass  # an old frame, counter and all
        elif kind == "masquerade":
            other = rng.choice([i for i in self.data_ids if i != base.arbitration_id])
            data = bytearray(e2e.protect(bytes([0]) + bytes(data[1:]), self.data_ids[other]))
        elif kind == "out_of_range":
            data = bytearray(self._out_of_range(base))
        else:  # odd_kind
            flavour = rng.randrange(4)
            return can.Message(arbitration_id=base.arbitration_id, data=bytes(data),
                               is_extended_id=flavour == 0, is_remote_frame=flavour == 1,
                               is_error_frame=flavour == 2, is_fd=flavour == 3)
        return can.Message(arbitration_id=base.arbitration_id, is_extended_id=False, data=bytes(data))

    def _out_of_range(self, base: can.Message) -> bytes:
        """``base`` with one scaled signal's raw value set beyond its [min, max], CRC made valid."""
        message = self.messages[base.arbitration_id]
        def top(s):  # the largest raw value of the signal's bits
            return (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1

        candidates = [s for s in message.signals if not s.name.startswith("E2E") and s.maximum is not None
                      and s.conversion.raw_to_scaled(top(s), decode_choices=False) > s.maximum]
        if not candidates:
            return bytes(base.data)
        signal = self.rng.choice(candidates)
        raw = message.decode(bytes(base.data), decode_choices=False, scaling=False)
        raw[signal.name] = top(signal)
        payload = message.encode(raw, scaling=False, strict=False)
        payload = bytes([0]) + payload[1:]
        return e2e.protect(payload, self.data_ids[message.frame_id])

    def may_be_valid(self, kind: str, msg: can.Message) -> bool:
        """A replay, a masquerade, an out-of-range signal and an odd kind of frame are invalid by
        construction; a random or bit-flipped frame is valid only if it passes every check."""
        return kind in ("random", "bit_flip") and self.passes_checks(msg)

    def passes_checks(self, msg: can.Message) -> bool:
        """Independently of the codec: a standard data frame of the DBC, of its length, whose CRC
        matches and whose signals lie within their ranges."""
        message = self.messages.get(msg.arbitration_id)
        if message is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return False
        if len(msg.data) != message.length or not e2e.crc_is_valid(bytes(msg.data), self.data_ids[message.frame_id]):
            return False
        try:
            values = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        except (cantools.database.errors.DecodeError, ValueError):
            return False
        for s in message.signals:
            v = values[s.name]
            half = abs(s.conversion.scale) / 2
            if s.minimum is not None and not s.minimum - half <= v <= s.maximum + half:
                return False
        return True


def _closed_loop(seed: int, record: bool = True) -> InProcessBench:
    from hil.bus_run import bench_frames
    from hil.closed_loop import controller_config_for
    from benchio.bench_file import load_bench

    scenario = get_scenario("ff-sine")
    config = controller_config_for(scenario)
    command, reference = bench_frames(scenario, config)
    return InProcessBench(config, load_bench(scenario.bench_file), command=command, reference=reference,
                          seed=seed, record_frames=record)


def _rearm(rig: InProcessBench) -> None:
    """Reset the fault (once its cause has cleared) and enable again, as an operator would."""
    command = rig.command
    rig.set_command(dataclasses.replace(command, enable=False, reset_fault=True))
    rig.step()
    rig.set_command(dataclasses.replace(command, enable=True, reset_fault=False))


def _feed(rig: InProcessBench, fuzzer: FrameFuzzer, frames: int, per_period: int, deliver,
          before_period=None) -> tuple[dict[str, int], int, int, int, float]:
    """``frames`` fuzz frames, ``per_period`` between two periods of the closed loop, each into
    ``deliver(msg) -> bool`` (True: the valve moved). (by kind, passed checks, invalid frames that
    moved the valve, exceptions, seconds)."""
    by_kind = dict.fromkeys(KINDS, 0)
    passed = moved = exceptions = 0
    start = time.perf_counter()
    for i in range(frames):
        if i % per_period == 0:
            if before_period is not None:
                before_period()
            rig.step()
        kind = fuzzer.rng.choice(KINDS)
        by_kind[kind] += 1
        msg = fuzzer.frame(kind)
        valid = fuzzer.may_be_valid(kind, msg)
        passed += valid
        try:
            moved_valve = deliver(msg)
        except Exception:  # noqa: BLE001 - the property under test
            exceptions += 1
            continue
        moved += moved_valve and not valid
    return by_kind, passed, moved, exceptions, time.perf_counter() - start


def _warmed_up(seed: int) -> tuple[InProcessBench, list[can.Message]]:
    """The loop ACTIVE on the sine after 300 periods, and the valid frames it exchanged."""
    rig = _closed_loop(seed)
    for _ in range(300):
        rig.step()
    frames, rig.record = rig.record, None
    return rig, frames


def fuzz_firmware(frames: int, *, seed: int = 0, per_period: int = 20) -> FuzzReport:
    """``frames`` fuzz frames into the firmware's handler, ``per_period`` between two samples."""
    rig, valid = _warmed_up(seed)
    fw, valve_id, check = rig.firmware, rig.firmware.codec.frame_id(ValveCommand), BenchCodec()

    def deliver(msg: can.Message) -> bool:
        answers = [check.decode(m, check_counter=False) for m in fw.on_message(msg, rig.k * rig.dt)
                   if m.arbitration_id == valve_id]
        return any(a.enable or a.u_v != 0.0 for a in answers)

    def keep_running() -> None:
        if fw.sup.machine.faulted and fw.sup.state != BenchState.FAULT_REACTION:
            _rearm(rig)  # fuzz a running loop, not an interlocked one

    by_kind, passed, moved, exceptions, seconds = _feed(rig, FrameFuzzer(seed, valid), frames, per_period,
                                                        deliver, keep_running)
    mismatch = fw.stats["frames_in"] - sum(fw.stats[b] for b in FRAME_BUCKETS)
    return FuzzReport("firmware frame handler", frames, by_kind, passed, moved, mismatch, exceptions, seconds)


def fuzz_valve_driver(frames: int, *, seed: int = 0, per_period: int = 20) -> FuzzReport:
    """``frames`` fuzz frames into the bench's I/O (valve driver, power unit), a sample at a time."""
    rig, valid = _warmed_up(seed)
    io = rig.bench
    before_in = io.stats.frames_in - io.frames_accounted()

    def deliver(msg: can.Message) -> bool:
        held = (io.u_v, io.enabled, io.plant.supply.level)
        io.receive(msg)
        return (io.u_v, io.enabled, io.plant.supply.level) != held

    by_kind, passed, moved, exceptions, seconds = _feed(rig, FrameFuzzer(seed + 1, valid), frames, per_period,
                                                        deliver)
    mismatch = io.stats.frames_in - io.frames_accounted() - before_in
    return FuzzReport("valve driver and power unit", frames, by_kind, passed, moved, mismatch, exceptions, seconds)
