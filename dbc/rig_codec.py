"""A rig's own frames, through its I/O profile (benchio.io_profile): readings in SI, the valve command.

:class:`RigCodec` packs and unpacks with :class:`~dbc.compiled_message.CompiledMessage` (cantools'
encoding, compiled), converts with the profile's unit factors (pint, at load), and checks what the
profile asks: the length, the E2E profile-1 CRC and alive counter where a frame has them, the
signals' DBC ranges, and the transducers' status signals (a status other than 0 makes its reading
invalid: it is reported at the transducer's rail). The same object serves the firmware (readings
in, commands out) and the simulated bench (readings out, commands in).
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from benchio.io_profile import IOProfile, SignalRef
from dbc import e2e_protection as e2e
from dbc.compiled_message import CompiledMessage
from dbc.errors import E2ECrcError, EncodeError, FrameLengthError, SignalRangeError, UnknownFrameError


@dataclass(frozen=True)
class _Input:
    reading: str
    signal: str
    ref: SignalRef
    lo: float  # the DBC range in DBC units (the transducer's rails)
    hi: float
    half_step: float


@dataclass(frozen=True)
class _Frame:
    name: str
    frame_id: int
    length: int
    packer: CompiledMessage
    inputs: tuple[_Input, ...]
    status: tuple[tuple[str, str], ...]  # (reading, status signal)
    e2e: bool
    data_id: int | None
    signals: tuple[str, ...]


class RigCodec:
    """See the module docstring."""

    def __init__(self, profile: IOProfile):
        self.profile = profile
        db = profile.database
        self._counters = e2e.CounterCheck(max_lost=2)
        self._tx_counter: dict[int, int] = {}
        self.inputs: dict[int, _Frame] = {}
        for name in profile.input_messages:
            message = db.get_message_by_name(name)
            ins = []
            for reading, ref in profile.inputs.items():
                if ref.message == name:
                    s = message.get_signal_by_name(ref.signal)
                    ins.append(_Input(reading, ref.signal, ref, s.minimum, s.maximum, abs(s.conversion.scale) / 2))
            status = tuple((reading, ref.signal) for reading, ref in profile.status.items() if ref.message == name)
            spec = profile.frames[name]
            self.inputs[message.frame_id] = _Frame(name, message.frame_id, message.length, CompiledMessage(message),
                                                   tuple(ins), status, spec.e2e == "P01", spec.data_id,
                                                   tuple(s.name for s in message.signals))
        self._by_name = {f.name: f for f in self.inputs.values()}
        self._outputs = {}
        for name in profile.output_messages:
            message = db.get_message_by_name(name)
            spec = profile.frames[name]
            self._outputs[name] = (message, CompiledMessage(message), spec.e2e == "P01", spec.data_id)
        self.valve_id = self._outputs[profile.valve.message][0].frame_id
        self.enable_id = self._outputs[profile.enable.message][0].frame_id
        self.sync_id = db.get_message_by_name(profile.closing).frame_id if profile.closed_by == "sync" else None
        self.readings = tuple(profile.inputs)

    # -- the transducers' frames -----------------------------------------------------------------
    def rails(self) -> dict[str, tuple[float, float]]:
        """Per measured reading, the SI values at or beyond which it is at its transducer's rail."""
        out = {}
        for frame in self.inputs.values():
            for i in frame.inputs:
                a, b = i.ref.to_si(i.lo + i.half_step), i.ref.to_si(i.hi - i.half_step)
                out[i.reading] = (min(a, b), max(a, b))
        return out

    def decode_inputs(self, msg: can.Message, *, check_counter: bool = True) -> tuple[str, dict[str, float]]:
        """A transducer's frame -> (message name, {reading: SI}); a reading whose status is not 0
        comes at its upper rail. Raises a FrameError subclass for a frame that fails a check."""
        frame = self.inputs.get(msg.arbitration_id)
        if frame is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            raise UnknownFrameError(f"0x{msg.arbitration_id:03X}", "not a transducer frame of the profile")
        data = bytes(msg.data)
        if len(data) != frame.length:
            raise FrameLengthError(frame.name, expected=frame.length, received=len(data))
        if frame.e2e and not e2e.crc_is_valid(data, frame.data_id):
            raise E2ECrcError(frame.name, f"CRC 0x{data[0]:02X} is not that of the payload")
        values = frame.packer.decode(data)
        out = {}
        for i in frame.inputs:
            v = values[i.signal]
            if not i.lo - i.half_step <= v <= i.hi + i.half_step:
                raise SignalRangeError(frame.name, f"{i.signal} = {v} is outside the DBC range [{i.lo}, {i.hi}]")
            out[i.reading] = i.ref.to_si(float(v))
        for reading, signal in frame.status:
            if values[signal] != 0:
                for i in frame.inputs:
                    if i.reading == reading:
                        out[reading] = i.ref.to_si(float(i.hi))  # the transducer says it is broken
        if frame.e2e and check_counter:
            self._counters.check(frame.frame_id, frame.name, data[1] & 0x0F)
        return frame.name, out

    def encode_inputs(self, readings) -> list[can.Message]:
        """The transducers' frames of one sample (``readings``: an object with the reading
        attributes, SI), clipped at the rails, statuses 0; in DBC order."""
        out = []
        for frame in self.inputs.values():
            values = {name: 0 for name in frame.signals}
            for i in frame.inputs:
                x = i.ref.from_si(getattr(readings, i.reading))
                values[i.signal] = i.lo if not x > i.lo else (i.hi if x > i.hi else x)
            out.append(self._message(frame.frame_id, frame.packer, values, frame.e2e, frame.data_id))
        return out

    def frames_of(self, reading: str) -> set[int]:
        """The frame ids that carry a reading (a dropout of it removes them)."""
        return {f.frame_id for f in self.inputs.values() if any(i.reading == reading for i in f.inputs)}

    # -- the valve driver's frames ----------------------------------------------------------------
    def encode_command(self, u_v: float, enable: bool, *, with_enable: bool = True,
                       sample_index: int = 0) -> list[can.Message]:
        """The valve command (u_v = +-1 is +-full scale) and, if asked or in the same frame, enable."""
        p = self.profile
        by_message: dict[str, dict] = {}
        if with_enable or p.enable.message == p.valve.message:  # an enable of its own goes first
            enable_message = self._outputs[p.enable.message][0]
            by_message[p.enable.message] = {s.name: 0 for s in enable_message.signals}
            by_message[p.enable.message][p.enable.signal] = int(bool(enable))
        valve_message = self._outputs[p.valve.message][0]
        by_message.setdefault(p.valve.message, {s.name: 0 for s in valve_message.signals})
        by_message[p.valve.message][p.valve.signal] = p.valve.from_si(u_v if enable else 0.0)
        if p.echo is not None:
            by_message.setdefault(p.echo.message, {})[p.echo.signal] = sample_index
        out = []
        for name, values in by_message.items():
            message, packer, protected, data_id = self._outputs[name]
            try:
                out.append(self._message(message.frame_id, packer, values, protected, data_id))
            except EncodeError:
                out.append(self._message(message.frame_id, packer, {k: 0 for k in values}, protected, data_id))
        return out

    def decode_command(self, msg: can.Message) -> dict[str, float]:
        """A valve driver frame -> {'u_v': ..., 'enable': 0/1, 'sample_index': ...} (what it holds)."""
        p = self.profile
        out = {}
        for name, (message, packer, protected, data_id) in self._outputs.items():
            if message.frame_id != msg.arbitration_id:
                continue
            data = bytes(msg.data)
            if len(data) != message.length:
                raise FrameLengthError(name, expected=message.length, received=len(data))
            if protected and not e2e.crc_is_valid(data, data_id):
                raise E2ECrcError(name, "CRC mismatch")
            values = packer.decode(data)
            if name == p.valve.message:
                out["u_v"] = p.valve.to_si(float(values[p.valve.signal]))
            if name == p.enable.message:
                out["enable"] = bool(values[p.enable.signal])
            if p.echo is not None and name == p.echo.message:
                out["sample_index"] = int(values[p.echo.signal])
        if not out:
            raise UnknownFrameError(f"0x{msg.arbitration_id:03X}", "not a valve driver frame of the profile")
        return out

    def sync(self) -> can.Message:
        return can.Message(arbitration_id=self.sync_id, is_extended_id=False, data=b"")

    def _message(self, frame_id: int, packer: CompiledMessage, values: dict, protected: bool,
                 data_id: int | None) -> can.Message:
        if protected:
            counter = self._tx_counter.get(frame_id, 0)
            values = {**values, e2e.COUNTER_SIGNAL: counter, e2e.CRC_SIGNAL: 0}
            self._tx_counter[frame_id] = (counter + 1) % e2e.COUNTER_MODULO
            data = e2e.protect(packer.encode(values), data_id)
        else:
            data = packer.encode(values)
        return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)
