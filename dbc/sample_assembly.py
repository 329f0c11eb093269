"""Joining the three sensor frames of one sample into a :class:`TransducerSample`."""

from __future__ import annotations

from dbc.errors import SampleMismatchError
from dbc.frames import (
    SAMPLE_INDEX_LOW_MODULO,
    SensorForce,
    SensorHydraulic,
    SensorMotion,
    TransducerSample,
)


class SampleAssembler:
    """Feed it every decoded frame; it returns the sample when its last sensor frame arrives.

    The sensor hub sends SensorHydraulic, SensorMotion, SensorForce in that order (also their
    priority order on the bus). The sample is complete when SensorForce arrives and the two
    before it carry the low 4 bits of its SampleIndex; otherwise :class:`SampleMismatchError`
    names what is missing or which frame belongs to another sample. Other frames give None.
    """

    def __init__(self):
        self._hydraulic: SensorHydraulic | None = None
        self._motion: SensorMotion | None = None

    def add(self, frame) -> TransducerSample | None:
        if isinstance(frame, SensorHydraulic):
            self._hydraulic = frame
            return None
        if isinstance(frame, SensorMotion):
            self._motion = frame
            return None
        if not isinstance(frame, SensorForce):
            return None
        hydraulic, motion = self._hydraulic, self._motion
        self.clear()
        k = frame.sample_index
        parts = (("SensorHydraulic", hydraulic), ("SensorMotion", motion))
        missing = [name for name, part in parts if part is None]
        if missing:
            raise SampleMismatchError("SensorForce", f"sample {k}: no {' and '.join(missing)}")
        low = k % SAMPLE_INDEX_LOW_MODULO
        foreign = [f"{name} of a sample ending in {part.sample_index_low}" for name, part in parts
                   if part.sample_index_low != low]
        if foreign:
            raise SampleMismatchError("SensorForce", f"sample {k} (index mod 16 = {low}): "
                                                     f"{', '.join(foreign)}")
        return TransducerSample(sample_index=k, p_a=hydraulic.p_a, p_b=hydraulic.p_b,
                                p_s=hydraulic.p_s, p_t=frame.p_t, x_p=motion.x_p,
                                v_p=motion.v_p, x_v=motion.x_v, f_cell=frame.f_cell)

    def clear(self) -> None:
        """Drop the partial sample (after a bad frame or a restart)."""
        self._hydraulic = self._motion = None
