"""The firmware's frame handler for a rig's own DBC: an I/O profile whose samples close on a
named frame or on the answers to the firmware's SYNC (benchio.io_profile).

:class:`ProfileFrames` is :class:`~firmware_py.frame_io.FirmwareFrames` with the rig's frames in
place of the bench DBC's sensor frames and ValveCommand (the bench PC's frames and the firmware's
status frames stay those of dbc/bench.dbc). Per sample:

- closed by a frame: the readings of every transducer frame since the last sample are collected;
  the closing frame completes the sample if each of the others came, else the sample is dropped;
- closed by SYNC: the firmware sends SYNC each period (:meth:`ProfileFrames.sync`; in lockstep
  right after it answered the previous sample), each transducer answers once; the sample is
  complete when every transducer frame has come; one missing when the next SYNC goes is lost.

The sample index is the firmware's own count. Missing transducers: v_p is the backward difference
of x_p, low-passed (first order at ``velocity_filter_hz``); x_v is the valve model's (eq 4.11
driven by the commands sent). The valve command goes out in the rig's frames (u_v = +-1 is the
profile's full scale); an enable in a frame of its own goes with every change and every
100 samples. Timeouts, faults, statuses and the supervisor are FirmwareFrames'.
"""

from __future__ import annotations

import math
import sys

import can

from benchio.io_profile import IOProfile
from dbc import FrameError, ValveCommand
from dbc.frames import BENCH_IO_FRAME_TYPES, SAMPLE_INDEX_MODULO
from dbc.rig_codec import RigCodec
from firmware_py.controller_config import ControllerConfig
from firmware_py.detectors import SENSOR_NAMES, mask
from firmware_py.frame_io import LOG_FIRST_ERRORS, FirmwareFrames, _bucket_of

ENABLE_EVERY_SAMPLES = 100  # an enable frame of its own: every change, and at least this often
LOCKSTEP_SYNC_WAIT_S = 0.05  # lockstep: a sample incomplete this long after its SYNC is given up


class DerivedVelocity:
    """v_p from x_p: the backward difference, low-passed by a first-order filter at ``cutoff_hz``."""

    def __init__(self, dt: float, cutoff_hz: float):
        self.dt = dt
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
        self.x_prev: float | None = None
        self.v = 0.0

    def update(self, x_p: float) -> float:
        if self.x_prev is not None:
            self.v += self.alpha * ((x_p - self.x_prev) / self.dt - self.v)
        self.x_prev = x_p
        return self.v

    def reset(self) -> None:
        self.x_prev, self.v = None, 0.0


class ProfileFrames(FirmwareFrames):
    """See the module docstring."""

    def __init__(self, config: ControllerConfig, profile: IOProfile, *, mode: str = "realtime",
                 fixed_point: bool = False, log=sys.stderr, now: float = 0.0, programs=None):
        if profile.closed_by == "index":
            raise ValueError("an index profile (the bench DBC's sample index) is FirmwareFrames'")
        self.rig = RigCodec(profile)
        derived = mask(*(n for n in ("v_p", "x_v") if n not in profile.inputs))
        super().__init__(config, mode=mode, fixed_point=fixed_point, log=log, now=now, rails=self.rig.rails(),
                         derived=derived, programs=programs)
        self.profile = profile
        self._velocity = DerivedVelocity(config.dt, profile.velocity_filter_hz) if "v_p" not in profile.inputs else None
        self._spool_modelled = "x_v" not in profile.inputs
        self._needed = set(profile.input_messages)
        self._partial: dict[str, float] = {}
        self._have: set[str] = set()
        self._k = -1  # the firmware's sample count: the index of the sample being collected
        self._sync_sent_at: float | None = None
        self._enable_sent: bool | None = None
        self._sync_every = profile.closed_by == "sync"
        # FirmwareFrames' rejection path (range -> the readings invalid, E2E -> the sensor cause)
        # works on these: the rig's transducer frames in place of the bench DBC's sensor frames.
        self._frame_sensors = {fid: mask(*(i.reading for i in f.inputs)) for fid, f in self.rig.inputs.items()}
        self._sensor_ids = set(self._frame_sensors)
        self._foreign_ids = {self.codec.frame_id(t) for t in BENCH_IO_FRAME_TYPES}
        self._foreign_ids |= {self.rig.valve_id, self.rig.enable_id} | ({self.rig.sync_id} - {None})
        self._sensor_path = {}  # (a rig frame never has a bench PC or status frame's id: load_profile checks)

    # -- SYNC ----------------------------------------------------------------------------------------
    def sync(self, now: float) -> list[can.Message]:
        """The SYNC that opens the next sample (a sample still incomplete is lost). In lockstep,
        a SYNC nobody answered before the first sample ever completed is sent again for the
        same sample (the bench was not listening yet)."""
        if self._have:
            self._incomplete("the next SYNC came before every transducer had answered")
        if not (self.mode == "lockstep" and self.samples == 0 and self._k >= 0):
            self._k += 1
        self._partial, self._have = {}, set()
        self._sync_sent_at = now
        self.sample_started_at = None
        return [self.rig.sync()]

    def window_closed(self, now: float) -> None:
        """Real time: the answer window of the last SYNC is over; a sample still incomplete is lost."""
        if self._have and self._sync_sent_at is not None and now - self._sync_sent_at > self.profile.window_s:
            self._incomplete(f"not every transducer answered within {self.profile.window_s * 1e3:g} ms of SYNC")
            self._partial, self._have = {}, set()
            self._sync_sent_at = None

    # -- frames in ---------------------------------------------------------------------------------
    def on_message(self, msg: can.Message, now: float) -> list[can.Message]:
        if msg.arbitration_id not in self.rig.inputs:
            if msg.arbitration_id in self._foreign_ids:
                self.stats["frames_in"] += 1
                self.stats["ignored"] += 1  # ours, or the bench DBC's I/O: not this rig's to act on
                return []
            return super().on_message(msg, now)
        self.stats["frames_in"] += 1
        try:
            name, readings = self.rig.decode_inputs(msg)
        except FrameError as exc:
            return self._rejected(msg, exc, _bucket_of(exc), now)
        if self._sync_every and self._sync_sent_at is None:
            self.stats["stale_frames"] += 1  # an answer before any SYNC of ours
            self.stats["frame_errors"] += 1
            return []
        if name in self._have:
            self.stats["conflicts"] += 1  # a second answer of one transducer to one SYNC
            self.stats["frame_errors"] += 1
            self._bad_sequence += 1
            return []
        self.stats["accepted"] += 1
        if not self._have:
            self.sample_started_at = msg.timestamp
        self._have.add(name)
        self._partial.update(readings)
        closing = self.profile.closing
        if not self._sync_every:
            if name != closing:
                return []
            if self._have != self._needed:
                self._incomplete(f"{closing} came without {', '.join(sorted(self._needed - self._have))}")
                self._partial, self._have = {}, set()
                return []
            self._k += 1
        elif self._have != self._needed:
            return []
        return self._complete(now)

    def _incomplete(self, why: str) -> None:
        self.stats["incomplete_samples"] += 1
        if self.stats["incomplete_samples"] <= LOG_FIRST_ERRORS:
            print(f"firmware: dropped sample {self._k}: {why}", file=self.log)
        self.sample_started_at = None
        if self._velocity is not None:
            self._velocity.reset()

    def _complete(self, now: float) -> list[can.Message]:
        r = self._partial
        if self._velocity is not None:
            r["v_p"] = self._velocity.update(r["x_p"])
        if self._spool_modelled:
            r["x_v"] = self.sup.predicted_spool()
        self._partial, self._have = {}, set()
        self._sync_sent_at = None if self._sync_every else self._sync_sent_at
        k = self._k % SAMPLE_INDEX_MODULO
        return self._on_sample((k, *(r[n] for n in SENSOR_NAMES)), now)

    # -- frames out ----------------------------------------------------------------------------------
    def _command_frames(self, command: ValveCommand) -> list[can.Message]:
        enable = bool(command.enable)
        with_enable = enable != self._enable_sent or self.samples % ENABLE_EVERY_SAMPLES == 0
        self._enable_sent = enable
        return self.rig.encode_command(command.u_v, enable, with_enable=with_enable,
                                       sample_index=command.sample_index)

    def _after_command(self, now: float) -> list[can.Message]:
        out = super()._after_command(now)
        if self.mode == "lockstep" and self._sync_every:
            out += self.sync(now)  # lockstep: the firmware paces the bench, sample after sample
        return out

    def on_timer(self, now: float) -> list[can.Message]:
        out = super().on_timer(now)
        if self.mode == "realtime" and self._sync_every:
            self.window_closed(now)
        if self.mode == "lockstep" and self._sync_every:
            waited = None if self._sync_sent_at is None else now - self._sync_sent_at
            # The first SYNC, or a sample given up; before the first sample never while an answer
            # is coming in (a bench that starts late answers a SYNC it found queued).
            if self._k < 0 or (waited is not None and waited > LOCKSTEP_SYNC_WAIT_S
                               and (self.samples > 0 or not self._have)):
                out += self.sync(now)
        return out
