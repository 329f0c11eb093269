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

Two ways in, one logic: :meth:`SampleAssembler.add` takes decoded frame values (the dataclasses),
:meth:`SampleAssembler.add_values` a frame's kind and its field values as a tuple (what
:meth:`BenchCodec.values_decoder <dbc.codec.BenchCodec.values_decoder>` gives: the firmware's hot
path, which builds no frame objects).
"""

from __future__ import annotations

from dataclasses import fields
from operator import attrgetter, itemgetter

from dbc.errors import SampleMismatchError
from dbc.frames import (
    READINGS,
    SAMPLE_INDEX_LOW_MODULO,
    SensorForce,
    SensorHydraulic,
    SensorMotion,
    TransducerSample,
)

# Sensor frame kinds, in send order; a frame's field values start with its sample index.
HYDRAULIC, MOTION, FORCE = 0, 1, 2
KIND_OF = {SensorHydraulic: HYDRAULIC, SensorMotion: MOTION, SensorForce: FORCE}
_NAMES = ("SensorHydraulic", "SensorMotion", "SensorForce")


def index_low(frame) -> int:
    """The low 8 bits of a sensor frame's sample index."""
    if isinstance(frame, SensorForce):
        return frame.sample_index % SAMPLE_INDEX_LOW_MODULO
    return frame.sample_index_low % SAMPLE_INDEX_LOW_MODULO


_FIELDS = {t: tuple(f.name for f in fields(t)) for t in KIND_OF}  # each frame's fields, its sample index first
_VALUES = {t: attrgetter(*names) for t, names in _FIELDS.items()}
# The readings in READINGS order, picked from the three frames' values one after another (each
# frame's sample index first, left out): one tuple and one itemgetter per sample.
_IN_READINGS_ORDER = itemgetter(*(sum((_FIELDS[t] for t in KIND_OF), ()).index(r) for r in READINGS))


def _values(frame) -> tuple:
    """A sensor frame's field values in its dataclass order (sample index first)."""
    return _VALUES.get(type(frame), _VALUES[SensorForce])(frame)


class SampleAssembler:
    """Feed it every decoded sensor frame; it returns the sample when its SensorForce arrives."""

    __slots__ = ("_low", "_hydraulic", "_motion", "_conflict")

    def __init__(self):
        self._low: int | None = None  # index (mod 256) of the partial sample
        self._hydraulic: tuple | None = None  # (index low, p_a, p_b, p_s)
        self._motion: tuple | None = None  # (index low, x_p, v_p, x_v)
        self._conflict: str | None = None

    @property
    def empty(self) -> bool:
        """No partial sample: the next frame starts one."""
        return self._low is None

    def conflicts_with(self, frame) -> bool:
        """True if ``frame`` would fill a slot of the partial sample that is already filled."""
        return self.conflicts(KIND_OF.get(type(frame), FORCE), index_low(frame))

    def conflicts(self, kind: int, low: int) -> bool:
        """:meth:`conflicts_with` for a frame of ``kind`` and sample index ``low`` (mod 256)."""
        if self._low is None or low != self._low:
            return False
        return (kind == HYDRAULIC and self._hydraulic is not None) or (kind == MOTION and self._motion is not None)

    def add(self, frame) -> TransducerSample | None:
        values = self.add_values(KIND_OF.get(type(frame), FORCE), index_low(frame), _values(frame))
        if values is None:
            return None
        return TransducerSample(*values[1:], sample_index=values[0])

    def add_values(self, kind: int, low: int, values: tuple) -> tuple | None:
        """:meth:`add` of a frame given as its kind, its index mod 256 and its field values: the
        complete sample as (k, then the readings in dbc.frames.READINGS order), or None while it is incomplete; SampleMismatchError as :meth:`add`."""
        if self._low is not None and low != self._low:
            interrupted = self._low
            self.clear()
            if kind != FORCE:
                self._start(kind, low, values)
            raise SampleMismatchError(_NAMES[kind], f"a frame of sample ...{low} while sample "
                                                    f"...{interrupted} was incomplete", kind="interrupted")
        if kind != FORCE:  # (the _low test of conflicts() holds here: _low is None or low)
            if kind == HYDRAULIC:
                if self._low is not None and self._hydraulic is not None:
                    self._conflict = _NAMES[kind]
                else:
                    self._low, self._hydraulic = low, values
            elif self._low is not None and self._motion is not None:
                self._conflict = _NAMES[kind]
            else:
                self._low, self._motion = low, values
            return None
        hydraulic, motion, conflict = self._hydraulic, self._motion, self._conflict
        self.clear()
        k = values[0]
        if conflict:
            raise SampleMismatchError("SensorForce", f"sample {k}: two {conflict} frames (a replayed "
                                                     f"or repeated frame); sample dropped", kind="conflict")
        if hydraulic is None or motion is None:
            missing = [name for name, part in (("SensorHydraulic", hydraulic), ("SensorMotion", motion))
                       if part is None]
            raise SampleMismatchError("SensorForce", f"sample {k}: no {' and '.join(missing)}")
        return (k, *_IN_READINGS_ORDER((*hydraulic, *motion, *values)))

    def _start(self, kind: int, low: int, values: tuple) -> None:
        self._low = low
        if kind == HYDRAULIC:
            self._hydraulic = values
        else:
            self._motion = values

    def clear(self) -> None:
        """Drop the partial sample (after a bad frame or a restart)."""
        self._low = None
        self._hydraulic = self._motion = None
        self._conflict = None
