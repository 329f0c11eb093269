"""Frame fuzzing (hil.fuzz): seeded runs into both targets, and a property over any frame handed to
the firmware's frame handler in the middle of a running loop's sample."""

from __future__ import annotations

import copy

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import BenchCodec, SensorForce, ValveCommand
from dbc.vocabulary import BenchState
from hil.bus_run import bench_frames
from hil.closed_loop import controller_config_for
from hil.fuzz import KINDS, FrameFuzzer, fuzz_firmware, fuzz_valve_driver
from hil.in_process import InProcessBench
from hil.scenarios import get_scenario
from benchio.bench_file import load_bench

FRAMES = 5000


@pytest.mark.parametrize("fuzz", [fuzz_firmware, fuzz_valve_driver], ids=["firmware", "valve driver"])
def test_a_seeded_run_of_5000_frames_is_ok(fuzz):
    report = fuzz(FRAMES, seed=2024)
    assert (report.exceptions, report.moved_valve, report.bucket_mismatch) == (0, 0, 0)
    assert report.ok and report.frames == FRAMES
    assert sum(report.by_kind.values()) == FRAMES and set(report.by_kind) == set(KINDS)
    assert min(report.by_kind.values()) > FRAMES / len(KINDS) / 2  # every kind was tried, about equally


class MidSample:
    """A loop ACTIVE on the seed sine after 300 periods, the first two frames of the next sample in;
    its SensorForce (which completes the sample) kept aside, and the frames it exchanged."""

    def __init__(self):
        scenario = get_scenario("ff-sine")
        config = controller_config_for(scenario)
        command, reference = bench_frames(scenario, config)
        rig = InProcessBench(config, load_bench(scenario.bench_file), command=command, reference=reference,
                             record_frames=True)
        for _ in range(300):
            rig.step()
        hydraulic, motion, self.force = rig.bench.publish()
        self.now = rig.k * rig.dt
        for msg in (hydraulic, motion):
            assert rig.firmware.on_message(msg, self.now) == []
        self.firmware, self.k = rig.firmware, rig.k
        assert self.firmware.state == BenchState.ACTIVE
        self.valid = rig.record + [self.force]
        db = self.firmware.codec.database
        self._shared = {id(x): x for m in db.messages for x in (m, *m.signals)} | {id(db): db}

    def copy(self):
        """A copy of the firmware in this state (the DBC's messages, never changed, shared)."""
        return copy.deepcopy(self.firmware, dict(self._shared))


MID = None


def mid_sample() -> MidSample:
    global MID
    if MID is None:
        MID = MidSample()
    return MID


def _flipped(msg: can.Message, bits: list[int]) -> can.Message:
    data = bytearray(msg.data)
    for b in bits:
        if data:
            data[b % len(data)] ^= 1 << (b // 8 % 8)
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False)


ANY_FRAME = st.builds(
    lambda ident, data, extended, remote: can.Message(arbitration_id=ident, data=data, is_extended_id=extended,
                                                      is_remote_frame=remote),
    st.one_of(st.sampled_from([0x100, 0x110, 0x111, 0x112, 0x180, 0x200, 0x201, 0x202, 0x300, 0x301]),
              st.integers(0, 0x7FF)),
    st.binary(max_size=8), st.booleans(), st.booleans())
NEAR_VALID = st.builds(_flipped, st.integers(0, 10 ** 6).map(lambda i: mid_sample().valid[-1 - i % 400]),
                       st.lists(st.integers(0, 63), max_size=3))
CHECK = BenchCodec()
FUZZER = FrameFuzzer(0, [])


def completes_the_sample(msg: can.Message, k: int) -> bool:
    """Independently of the handler: a valid SensorForce frame (DBC, CRC, ranges) of sample k."""
    if msg.arbitration_id != CHECK.frame_id(SensorForce) or not FUZZER.passes_checks(msg):
        return False
    return FUZZER.messages[msg.arbitration_id].decode(bytes(msg.data))["SampleIndex"] == k % 65536


@settings(max_examples=60)
@given(st.one_of(ANY_FRAME, NEAR_VALID, st.just(None)))
def test_no_frame_but_the_one_completing_a_sample_opens_the_valve(msg):
    mid = mid_sample()
    msg = mid.force if msg is None else msg  # None: the genuine frame, which must open it
    firmware = mid.copy()
    answers = firmware.on_message(msg, mid.now)
    commands = [CHECK.decode(m, check_counter=False) for m in answers
                if m.arbitration_id == CHECK.frame_id(ValveCommand)]
    if completes_the_sample(msg, mid.k):
        assert len(commands) <= 1
    else:
        assert all((c.u_v, c.enable) == (0.0, False) for c in commands), commands
    if msg is mid.force:
        assert len(commands) == 1 and commands[0].enable and commands[0].sample_index == mid.k


def test_the_genuine_frame_completes_the_sample_with_an_enabled_command():
    mid = mid_sample()
    assert completes_the_sample(mid.force, mid.k)
    answers = mid.copy().on_message(mid.force, mid.now)
    command = CHECK.decode(answers[0], check_counter=False)
    assert isinstance(command, ValveCommand) and command.enable and command.u_v != 0.0
