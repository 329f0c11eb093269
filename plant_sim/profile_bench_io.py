"""The simulated bench speaking a rig's own DBC, through an I/O profile (benchio.io_profile).

:class:`ProfileBenchIO` is :class:`~plant_sim.bus_node.BenchIO` with the rig's transducer and
servo amplifier frames in place of the bench DBC's (the power unit still follows the firmware's
HydraulicCommand of dbc/bench.dbc):

- the transducers publish sample k in their own frames and units (clipped at their rails); in a
  SYNC profile they do so when the controller's SYNC arrives (``sync_requested``), otherwise on
  the bench's own clock;
- the servo amplifier applies the newest valve command at once (its frames carry no sample
  index unless the profile has an echo, which is then checked as on the bench DBC), and drives
  the valve only while its output enable is on; its watchdog is the bench's (3 periods).

The fault injector's frame names map to the rig's frames by role (:func:`fault_frame_map`):
SensorHydraulic = the frames of p_a, p_b, p_s; SensorMotion = of x_p (v_p, x_v); SensorForce = of
f_cell, p_t; ValveCommand = the servo amplifier's frames.
"""

from __future__ import annotations

import sys

import can

from benchio.io_profile import IOProfile
from dbc import FrameError
from dbc.frames import SAMPLE_INDEX_MODULO
from dbc.rig_codec import RigCodec
from plant_sim.bus_node import BenchIO
from plant_sim.faults import SENSOR_FRAME_OF, FaultInjector, FaultSchedule, bench_frame_map
from plant_sim.simulator import PlantSimulator


def fault_frame_map(rig: RigCodec) -> tuple[dict[str, frozenset[int]], dict[str, frozenset[int]]]:
    """(the fault injector's frame names -> the rig's ids, each reading -> the frames carrying it)."""
    frames = dict(bench_frame_map())
    by_reading = {r: frozenset(rig.frames_of(r)) for r in SENSOR_FRAME_OF}
    for role in set(SENSOR_FRAME_OF.values()):
        frames[role] = frozenset().union(*(by_reading[r] for r, f in SENSOR_FRAME_OF.items() if f == role))
    frames["ValveCommand"] = frozenset({rig.valve_id, rig.enable_id})
    return frames, by_reading


def profile_fault_injector(schedule: FaultSchedule, profile: IOProfile, *, dt: float, seed: int = 0) -> FaultInjector:
    """A fault injector acting on the rig's frames (see :func:`fault_frame_map`)."""
    frames, by_reading = fault_frame_map(RigCodec(profile))
    return FaultInjector(schedule, dt=dt, seed=seed, frames=frames, sensor_frames=by_reading)


class ProfileBenchIO(BenchIO):
    """See the module docstring."""

    def __init__(self, plant: PlantSimulator, profile: IOProfile, *, faults: FaultInjector | None = None,
                 realtime: bool = False, mode: str | None = None, log=sys.stderr):
        super().__init__(plant, faults=faults, realtime=realtime, mode=mode, log=log)
        if profile.closed_by == "index":
            raise ValueError("an index profile (the bench DBC's sample index) is BenchIO's")
        self.profile = profile
        self.rig = RigCodec(profile)
        self.on_sync = profile.closed_by == "sync"
        self.sync_requested = False  # a SYNC came: publish the current sample
        self._amp_ids = {self.rig.valve_id, self.rig.enable_id}
        self._amp_enabled = False  # the servo amplifier's output enable
        self._echo = profile.echo is not None

    def publish(self) -> list[can.Message]:
        """Sample k's frames in the rig's own, as they reach the bus."""
        k = self.k
        readings = self.plant.sample()
        self.sync_requested = False
        if self.faults is None:
            out = self.rig.encode_inputs(readings)
            self.unanswerable = False
        else:
            clean = self.rig.encode_inputs(self.faults.sensors(k, readings))
            out = self.faults.outgoing(k, clean)
            self.unanswerable = not all(any(m is c for m in out) for c in clean)
        self.answered = False
        return out

    def receive(self, msg: can.Message) -> bool:
        """One received frame; True when it is a valve command that answers sample k (lockstep)."""
        stats = self.stats
        stats.frames_in += 1
        fid = msg.arbitration_id
        if fid == self.rig.sync_id and not msg.is_error_frame:
            stats.sync_frames += 1
            self.sync_requested = True
            return False
        if self.faults is not None and (fid in self._amp_ids or fid == self._power_id):
            kept = self.faults.incoming(self.k, msg)
            if kept is None:
                stats.lost += 1
                if fid == self.rig.valve_id and not self.realtime and not self.answered:
                    self.unanswerable = True
                return False
            msg = kept
        if fid == self._power_id:
            return self.receive_power(msg)
        if fid not in self._amp_ids or msg.is_error_frame or msg.is_remote_frame:
            stats.ignored += 1
            return False
        try:
            values = self.rig.decode_command(msg)
        except FrameError as exc:
            return self._dropped(exc)
        if "enable" in values:
            self._amp_enabled = values["enable"]
            if "u_v" not in values:
                stats.enable_frames += 1
                if not self._amp_enabled:
                    self.u_v, self.enabled = 0.0, False
                return False
        if self._echo and values.get("sample_index", self.k) % SAMPLE_INDEX_MODULO != self.k % SAMPLE_INDEX_MODULO:
            stats.stale_commands += 1
            return False
        self._got_command = True
        if not self._amp_enabled:
            stats.disabled_commands += 1
            self.u_v, self.enabled = 0.0, False
        else:
            stats.enabled_commands += 1
            self.u_v, self.enabled = values["u_v"], True
        first = not self.answered
        if first:
            self.answered = True
            stats.commands += 1
        return first

