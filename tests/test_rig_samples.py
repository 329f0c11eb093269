"""daq.rig_samples.RigSampleReader: a rig's samples counted from its own frames as the firmware
counts them (firmware_py.profile_frames), with scripted frame sequences of the foreign rig
(profiles/foreign_rig.toml: SYNC, six transducer frames, no velocity transducer, no spool monitor)
and of the same rig closed by its load cell's frame instead of SYNC."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import can
import pytest

from benchio.io_profile import load_profile
from daq.acquisition import Acquisition
from daq.rig_samples import RigFrame, RigSampleReader
from dbc import BenchCodec, ControllerStatus, TransducerSample
from dbc.frames import READINGS
from dbc.rig_codec import RigCodec
from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG, load_controller_config

ROOT = Path(__file__).resolve().parent.parent
FOREIGN = ROOT / "profiles" / "foreign_rig.toml"
DT = 1e-3
LOAD_CELL = "LoadCell_TPDO"


@pytest.fixture(scope="module")
def sync_rig():
    return load_profile(FOREIGN)


@pytest.fixture(scope="module")
def frame_rig(tmp_path_factory):
    """The foreign rig with its samples closed by the load cell's frame (no SYNC)."""
    path = tmp_path_factory.mktemp("rig") / "closed-by-frame.toml"
    text = FOREIGN.read_text().replace('"../dbc/foreign_rig.dbc"', f'"{ROOT / "dbc" / "foreign_rig.dbc"}"')
    path.write_text(text.replace('closed_by = "sync"\nsync = "SYNC"', f'closed_by = "frame"\nframe = "{LOAD_CELL}"'))
    return load_profile(path)


def readings(x_p: float) -> TransducerSample:
    return TransducerSample(p_a=100e5, p_b=60e5, p_s=250e5, p_t=2e5, x_p=x_p, v_p=0.0, x_v=0.0, f_cell=12e3,
                            sample_index=0)


def transducer_frames(profile, x_p: float, t: float, *, without: str | None = None) -> list[can.Message]:
    """One sample's transducer frames at bus times t, t + 10 us, ...; the load cell's last."""
    codec, db = RigCodec(profile), profile.database
    frames = sorted(codec.encode_inputs(readings(x_p)),
                    key=lambda m: m.arbitration_id == db.get_message_by_name(LOAD_CELL).frame_id)
    out = [m for m in frames if without is None or m.arbitration_id != db.get_message_by_name(without).frame_id]
    for i, m in enumerate(out):
        m.timestamp = t + i * 1e-5
    return out


def sync_at(profile, t: float) -> can.Message:
    msg = RigCodec(profile).sync()
    msg.timestamp = t
    return msg


def feed(reader: RigSampleReader, msgs) -> list[tuple[int, TransducerSample, float]]:
    """The samples the frames complete."""
    return [reader.sample for m in msgs if reader.add(m) is RigFrame.SAMPLE]


def test_a_sync_sample_lost_to_a_missing_transducer_restarts_the_derived_velocity(sync_rig):
    reader = RigSampleReader(sync_rig, dt=DT, lockstep=False)
    msgs = []
    for k, (x_p, without) in enumerate([(0.010, None), (0.0101, None), (0.0102, "LVDT_TPDO"), (0.0103, None),
                                        (0.0104, None)]):
        msgs += [sync_at(sync_rig, k * DT), *transducer_frames(sync_rig, x_p, k * DT + 1e-4, without=without)]
    done = feed(reader, msgs)
    assert [k for k, _, _ in done] == [0, 1, 3, 4] and reader.lost_samples == 1 and reader.errors == 0
    v = [s.v_p for _, s, _ in done]
    alpha = 1.0 - math.exp(-2.0 * math.pi * sync_rig.velocity_filter_hz * DT)
    assert v[0] == 0.0 and v[1] == pytest.approx(alpha * 0.0001 / DT, rel=1e-3)  # um resolution on the wire
    assert v[2] == 0.0  # restarted after the lost sample, as the firmware's DerivedVelocity.reset
    assert v[3] == pytest.approx(alpha * 0.0001 / DT, rel=1e-3)
    assert all(math.isnan(s.x_v) for _, s, _ in done)  # no spool monitor
    assert done[1][2] == pytest.approx(DT + 1e-4 + 5e-5)  # the completing (sixth) frame's bus time


def test_in_real_time_an_answer_after_the_window_loses_the_sample_in_lockstep_it_completes_it(sync_rig):
    late = sync_rig.window_s + 2e-4
    frames = transducer_frames(sync_rig, 0.01, 1e-4)
    frames[-1].timestamp = late  # the load cell answers after the window
    msgs = [sync_at(sync_rig, 0.0), *frames]
    realtime = RigSampleReader(sync_rig, dt=DT, lockstep=False)
    assert feed(realtime, msgs) == [] and realtime.lost_samples == 1 and realtime.errors == 1
    lockstep = RigSampleReader(sync_rig, dt=DT, lockstep=True)
    assert [k for k, _, _ in feed(lockstep, msgs)] == [0] and lockstep.errors == 0


def test_stale_and_second_answers_are_errors_and_change_nothing(sync_rig):
    reader = RigSampleReader(sync_rig, dt=DT, lockstep=False)
    before_any_sync = transducer_frames(sync_rig, 0.02, 0.0)[:1]
    first = transducer_frames(sync_rig, 0.01, 1e-4)
    again = transducer_frames(sync_rig, 0.03, 2e-4)[:1]  # the same transducer a second time
    msgs = [*before_any_sync, sync_at(sync_rig, 5e-5), first[0], again[0], *first[1:], *again]  # then after it
    done = feed(reader, msgs)
    assert [k for k, _, _ in done] == [0] and reader.errors == 3
    assert done[0][1].x_p == pytest.approx(0.01, abs=1e-6)  # the first answers' readings


def test_in_lockstep_a_sync_sent_again_before_the_first_sample_is_the_same_sample(sync_rig):
    reader = RigSampleReader(sync_rig, dt=DT, lockstep=True)
    msgs = [sync_at(sync_rig, 0.0), sync_at(sync_rig, 0.05), *transducer_frames(sync_rig, 0.01, 0.0501),
            sync_at(sync_rig, 0.051), *transducer_frames(sync_rig, 0.01, 0.0511)]
    assert [k for k, _, _ in feed(reader, msgs)] == [0, 1]
    realtime = RigSampleReader(sync_rig, dt=DT, lockstep=False)
    assert [k for k, _, _ in feed(realtime, msgs)] == [1, 2]  # in real time every SYNC is a sample


def test_closed_by_a_frame_the_count_is_of_completed_samples_as_the_firmwares(frame_rig):
    reader = RigSampleReader(frame_rig, dt=DT, lockstep=False)
    msgs = (transducer_frames(frame_rig, 0.01, 0.0) + transducer_frames(frame_rig, 0.0101, DT, without="PressureA_TPDO")
            + transducer_frames(frame_rig, 0.0102, 2 * DT))
    done = feed(reader, msgs)
    assert [k for k, _, _ in done] == [0, 1] and reader.lost_samples == 1
    assert done[1][1].x_p == pytest.approx(0.0102, abs=1e-6) and done[1][1].v_p == 0.0  # restarted


def test_the_command_answers_the_newest_sample_once_with_the_amplifiers_enable(sync_rig):
    reader = RigSampleReader(sync_rig, dt=DT, lockstep=False)
    codec = RigCodec(sync_rig)
    assert feed(reader, [sync_at(sync_rig, 0.0), *transducer_frames(sync_rig, 0.01, 1e-4)])
    kinds = [reader.add(m) for m in codec.encode_command(0.25, True)]  # enable frame, then the command
    assert kinds == [RigFrame.DRIVER, RigFrame.COMMAND]
    k, command, _ = reader.command
    assert k == 0 and command.enable and command.u_v == pytest.approx(0.25, abs=1e-3)
    assert [reader.add(m) for m in codec.encode_command(0.3, True, with_enable=False)] == [RigFrame.DRIVER]


def test_the_bench_dbcs_own_io_on_a_rigs_bus_is_ignored_and_its_statuses_decoded(sync_rig):
    """As the firmware on a profile ignores them: the bench DBC's sensor frames and ValveCommand
    neither make rows nor count as errors; ControllerStatus still makes its row."""
    bench = BenchCodec()
    acquisition = Acquisition(load_controller_config(DEFAULT_CONTROLLER_CONFIG),
                              rig=RigSampleReader(sync_rig, dt=DT, lockstep=False))
    sample = readings(0.01)
    bench_io = [*bench.encode_sensors(TransducerSample(**{**{f: getattr(sample, f) for f in READINGS},
                                                          "sample_index": 7}))]
    assert all(acquisition.rig.add(m) is RigFrame.BENCH_IO for m in bench_io)
    assert [row for m in bench_io for row in acquisition.add(m)] == [] and acquisition.frame_errors == 0


def test_a_rig_frame_with_the_id_of_a_bench_status_frame_is_refused(tmp_path):
    dbc = (ROOT / "dbc" / "foreign_rig.dbc").read_text()
    status_id = BenchCodec().frame_id(ControllerStatus)
    sync_line = next(line for line in dbc.splitlines() if line.startswith("BO_ ") and " SYNC:" in line)
    (tmp_path / "rig.dbc").write_text(dbc.replace(sync_line, sync_line.replace(sync_line.split()[1], str(status_id))))
    profile = tmp_path / "rig.toml"
    profile.write_text(FOREIGN.read_text().replace('"../dbc/foreign_rig.dbc"', '"rig.dbc"'))
    with pytest.raises(ValueError, match=f"0x{status_id:03X}"):
        RigSampleReader(load_profile(profile), dt=DT, lockstep=False)
    out = tmp_path / "never.h5"
    done = subprocess.run([sys.executable, "-m", "daq", "record", "--bus", "local:never-opened", "--out", str(out),
                           "--profile", str(profile)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and f"0x{status_id:03X}" in done.stderr and "Traceback" not in done.stderr
    assert not out.exists()  # refused before the bus and the file were opened
