"""Joining the three sensor frames of one sample into a :class:`TransducerSample`.

Every sensor frame carries the sample's index: SensorForce the full 16 bits, SensorHydraulic and
SensorMotion the low 8. The sample is complete when its SensorForce arrives and one frame of each
of the other two kinds with the same index was collected before it.

What the assembler refuses (raising :class:`SampleMismatchError`, the sample is dropped):
- a frame kind missing when SensorForce arrives;
- a frame of another sample's index (the partial sample it interrupts is dropped);
- a *conflict*: a second frame of one kind for the same index. A stale frame replayed with a
  matching index and an in-sequence alive counter (possible once in 3072 samples: 256 index
  values times the counter's window) fills a slot before the genuine frame arrives; the genuine
  frame then conflicts and the sample is refused instead of being computed from mixed data.
"""

from __future__ import annotations

from dbc.errors import SampleMismatchError
from dbc.frames import (
    SAMPLE_INDEX_LOW_MODULO,
    SensorForce,
    SensorHydraulic,
    SensorMotion,
    TransducerSample,
)


def index_low(frame) -> int:
    """The low 8 bits of a sensor frame's sample index."""
    if isinstance(frame, SensorForce):
        return frame.sample_index % SAMPLE_INDEX_LOW_MODULO
    return frame.sample_index_low % SAMPLE_INDEX_LOW_MODULO


class SampleAssembler:
    """Feed it every decoded sensor frame; it returns the sample when its SensorForce arrives."""

    def __init__(self):
        self._low: int | None = None  # index (mod 256) of the partial sample
        self._hydraulic: SensorHydraulic | None = None
        self._motion: SensorMotion | None = None
        self._conflict: str | None = None

    @property
    def empty(self) -> bool:
        """No partial sample: the next frame starts one."""
        return self._low is None

    def conflicts_with(self, frame) -> bool:
        """True if ``frame`` would fill a slot of the partial sample that is already filled."""
        if self._low is None or index_low(frame) != self._low:
            return False
        return (isinstance(frame, SensorHydraulic) and self._hydraulic is not None) or (
            isinstance(frame, SensorMotion) and self._motion is not None)

    def add(self, frame) -> TransducerSample | None:
        low = index_low(frame)
        if self._low is not None and low != self._low:
            interrupted = self._low
            self.clear()
            if not isinstance(frame, SensorForce):
                self._start(frame, low)
            raise SampleMismatchError(type(frame).__name__, f"a frame of sample ...{low} while sample "
                                                            f"...{interrupted} was incomplete", kind="interrupted")
        if isinstance(frame, (SensorHydraulic, SensorMotion)):
            if self.conflicts_with(frame):
                self._conflict = type(frame).__name__
            else:
                self._start(frame, low)
            return None
        hydraulic, motion, conflict = self._hydraulic, self._motion, self._conflict
        self.clear()
        k = frame.sample_index
        if conflict:
            raise SampleMismatchError("SensorForce", f"sample {k}: two {conflict} frames (a replayed "
                                                     f"or repeated frame); sample dropped", kind="conflict")
        missing = [name for name, part in (("SensorHydraulic", hydraulic), ("SensorMotion", motion))
                   if part is None]
        if missing:
            raise SampleMismatchError("SensorForce", f"sample {k}: no {' and '.join(missing)}")
        return TransducerSample(sample_index=k, p_a=hydraulic.p_a, p_b=hydraulic.p_b,
                                p_s=hydraulic.p_s, p_t=frame.p_t, x_p=motion.x_p,
                                v_p=motion.v_p, x_v=motion.x_v, f_cell=frame.f_cell)

    def _start(self, frame, low: int) -> None:
        self._low = low
        if isinstance(frame, SensorHydraulic):
            self._hydraulic = frame
        else:
            self._motion = frame

    def clear(self) -> None:
        """Drop the partial sample (after a bad frame or a restart)."""
        self._low = None
        self._hydraulic = self._motion = None
        self._conflict = None
