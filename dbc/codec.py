"""BenchCodec: every frame of the bench encoded and decoded through cantools, E2E protected.

SI values at the API (Pa, m, m/s, N, normalised u_v and x_v); the DBC's scaling and units
(bar, mm, kN, %, V) do the conversion, cantools packs every bit, and ``autosar-e2e`` computes
and checks the profile-1 CRC. Encoding is strict: a value outside the DBC's range, not finite or
not in a value table raises :class:`EncodeError` naming the signal, and consumes no counter.
Decoding checks, in order: identifier, length, CRC (with the frame's data ID), signal ranges,
alive counter; the first failure raises a :class:`FrameError` subclass and leaves the counter
state untouched (except a 'skipped' counter, which resynchronises).

One codec per process and direction of use: its sender counters advance per encoded frame, its
receiver state tracks the last counter per frame id. :meth:`BenchCodec.quantise` and friends
encode and decode without touching either, so an in-process run can see exactly what the bus
carries.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import numbers
import operator
from dataclasses import dataclass

import can
import cantools

from dbc import e2e_protection as e2e
from dbc.compiled_message import CompiledMessage
from dbc.database import load_database
from dbc.frame_values import compile_values_codec
from dbc.errors import (
    E2ECrcError,
    EncodeError,
    FrameLengthError,
    SignalRangeError,
    UnexpectedFrameError,
    UnknownFrameError,
)
from dbc.frames import (
    READINGS,
    SENSOR_FRAME_TYPES,
    AmplitudeControl,
    BenchCommand,
    BenchReference,
    ControllerStatus,
    HydraulicCommand,
    LawAdaptation,
    LoopTiming,
    ProgramStatus,
    SensorForce,
    SensorHydraulic,
    SensorMotion,
    SupervisorStatus,
    TransducerSample,
    ValveCommand,
    transducer_sample_of,
)
from dbc.units import Unit, unit_of
from dbc.vocabulary import check_value_tables

_Message = can.Message
if tuple(inspect.signature(can.Message).parameters)[:8] != (
        "timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc", "data"):
    raise ImportError("dbc.codec: can.Message's parameters are not in the order _sealed passes them")

# Field kinds: how a dataclass field maps to its signal.
SI = "si"  # float, SI <-> DBC unit, range-checked
BOOL = "bool"  # 1-bit flag
CHOICE = "choice"  # str, a name of the signal's value table
INT = "int"  # integer count, range-checked
INDEX = "index"  # integer taken modulo 2**length (sample indices)

# frame type -> (DBC message, ((field, signal, kind), ...)). Every non-E2E signal appears once.
LAYOUTS = {
    ValveCommand: ("ValveCommand", (
        ("u_v", "ValveVoltage", SI),
        ("enable", "ValveEnable", BOOL),
        ("sample_index", "SampleIndexEcho", INDEX),
        ("f_ref", "ForceReference", SI),
    )),
    SensorHydraulic: ("SensorHydraulic", (
        ("sample_index_low", "SampleIndexLow", INDEX),
        ("p_a", "PressureA", SI),
        ("p_b", "PressureB", SI),
        ("p_s", "PressureSupply", SI),
    )),
    SensorMotion: ("SensorMotion", (
        ("sample_index_low", "SampleIndexLow", INDEX),
        ("x_p", "PistonPosition", SI),
        ("v_p", "PistonVelocity", SI),
        ("x_v", "SpoolPosition", SI),
    )),
    SensorForce: ("SensorForce", (
        ("sample_index", "SampleIndex", INDEX),
        ("f_cell", "CellForce", SI),
        ("p_t", "PressureTank", SI),
    )),
    HydraulicCommand: ("HydraulicCommand", (
        ("level", "PowerLevel", CHOICE),
        ("sample_index", "SampleIndexEcho", INDEX),
    )),
    ControllerStatus: ("ControllerStatus", (
        ("state", "ControllerState", CHOICE),
        ("law", "ActiveLaw", CHOICE),
        ("switch", "ActiveSwitch", CHOICE),
        ("feedback", "ActiveFeedback", CHOICE),
        ("saturated", "Saturated", BOOL),
        ("branch", "CompensatorBranch", INT),
        ("fault_code", "FaultCode", INT),
        ("error", "ForceError", SI),
        ("f_ref", "ForceReference", SI),
    )),
    SupervisorStatus: ("SupervisorStatus", (
        ("hydraulic_state", "HydraulicState", CHOICE),
        ("refusal_reason", "RefusalReason", CHOICE),
        ("refused_request", "RefusedRequest", CHOICE),
        ("soft_limit_active", "SoftLimitActive", BOOL),
        ("trip_action", "TripAction", CHOICE),
        ("active_detectors", "ActiveDetectors", INT),
        ("invalid_sensors", "InvalidSensors", INT),
    )),
    ProgramStatus: ("ProgramStatus", (
        ("state", "ProgramState", CHOICE),
        ("program_id", "ProgramId", INT),
        ("cycles", "ProgramCycles", INT),
        ("time_left_s", "ProgramTimeLeft", INT),
    )),
    LoopTiming: ("LoopTiming", (
        ("median_us", "ProcessingMedian", INT),
        ("p99_us", "ProcessingP99", INT),
        ("max_us", "ProcessingMax", INT),
        ("deadline_misses", "DeadlineMisses", INT),
    )),
    LawAdaptation: ("LawAdaptation", (
        ("kv_ratio", "KvRatio", SI),
        ("kv_adapting", "KvAdapting", BOOL),
    )),
    AmplitudeControl: ("AmplitudeControl", (
        ("mode", "AmplitudeControlMode", CHOICE),
        ("amplitude_gain", "AmplitudeGain", SI),
        ("mean_correction", "MeanCorrection", SI),
        ("phase_lead", "PhaseLead", SI),
    )),
    BenchCommand: ("BenchCommand", (
        ("enable", "Enable", BOOL),
        ("reset_fault", "ResetFault", BOOL),
        ("hold", "Hold", BOOL),
        ("hydraulic_request", "HydraulicRequest", CHOICE),
        ("law", "ControllerLaw", CHOICE),
        ("switch", "ControllerSwitch", CHOICE),
        ("feedback", "ControllerFeedback", CHOICE),
        ("reference_mode", "ReferenceMode", CHOICE),
        ("scenario_id", "ScenarioId", INT),
        ("cycles", "ReferenceCycles", SI),
        ("ramp_time", "ReferenceRampTime", SI),
        ("stop_program", "ProgramStop", BOOL),
        ("program_parameters", "ProgramParameters", BOOL),
    )),
    BenchReference: ("BenchReference", (
        ("amplitude", "ReferenceAmplitude", SI),
        ("frequency", "ReferenceFrequency", SI),
        ("offset", "ReferenceOffset", SI),
    )),
}

# Each reading (dbc.frames.READINGS) -> the sensor frame type that carries it, from LAYOUTS.
SENSOR_FIELDS = {name: frame_type for frame_type in SENSOR_FRAME_TYPES
                 for name, _, kind in LAYOUTS[frame_type][1] if kind != INDEX}
if sorted(SENSOR_FIELDS) != sorted(READINGS):  # a reading no sensor frame carries, or one too many
    raise ImportError(f"dbc.codec: the sensor frames carry {sorted(SENSOR_FIELDS)}, the readings are "
                      f"{sorted(READINGS)} (dbc.frames.SensorSample)")


class _Field:
    """One dataclass field and its signal, with its encoder and decoder built once.

    ``encode(x)`` -> the DBC value cantools packs (every check of strict encoding; EncodeError);
    ``decode(v)`` -> the field's value from the decoded DBC value (SignalRangeError)."""

    __slots__ = ("name", "signal", "kind", "unit", "tolerance", "encode", "decode")

    def __init__(self, frame: str, name: str, signal: cantools.database.can.Signal, kind: str, unit: Unit):
        self.name, self.signal, self.kind, self.unit = name, signal, kind, unit
        self.tolerance = abs(signal.conversion.scale) * 1e-6  # cantools' strict slack on the bounds
        self.encode = _encoder(frame, self)
        self.decode = _decoder(frame, self)


def _encoder(frame: str, f: _Field):
    s, unit = f.signal, f.unit
    if f.kind == SI:
        lo, hi = s.minimum - f.tolerance, s.maximum + f.tolerance
        to_dbc = unit.to_dbc

        def encode(x):
            t = type(x)
            if (t is not float and t is not int) and (not isinstance(x, numbers.Real) or isinstance(x, bool)):
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} is not a finite number")
            if not math.isfinite(x):
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} is not a finite number")
            v = to_dbc(float(x))
            if not lo <= v <= hi:
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} ({v!r}{_unit(s)}) is outside the DBC range "
                                                 f"[{s.minimum}, {s.maximum}]{_unit(s)}")
            return v
    elif f.kind in (INT, INDEX):
        lo, hi = s.minimum - f.tolerance, s.maximum + f.tolerance
        modulo = 1 << s.length

        def encode(x):
            try:
                v = operator.index(x)
            except TypeError:
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} is not an integer") from None
            if f.kind == INDEX:
                return v % modulo
            if not lo <= v <= hi:
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} is outside the DBC range "
                                                 f"[{s.minimum}, {s.maximum}]{_unit(s)}")
            return v
    elif f.kind == BOOL:
        def encode(x):
            if x not in (0, 1) or not isinstance(x, (bool, int)):
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} is not a bool")
            return int(x)
    else:  # CHOICE
        numbers_of = {str(name): int(number) for number, name in s.conversion.choices.items()}

        def encode(x):
            v = numbers_of.get(x) if isinstance(x, str) else None
            if v is None:
                raise EncodeError(frame, s.name, f"{f.name} = {x!r} is not one of {list(numbers_of)}")
            return v
    return encode


def _decoder(frame: str, f: _Field):
    s, unit = f.signal, f.unit
    if f.kind == CHOICE:
        names = {int(number): str(name) for number, name in s.conversion.choices.items()}

        def decode(v):
            name = names.get(v)
            if name is None:
                raise SignalRangeError(frame, f"{s.name} = {v} is not in its value table")
            return name
        return decode
    if f.kind in (SI, INT):
        half = abs(s.conversion.scale) / 2
        lo, hi = s.minimum - half, s.maximum + half
        to_si = unit.to_si

        def decode(v):
            if not lo <= v <= hi:
                raise SignalRangeError(frame, f"{s.name} = {v} is outside the DBC range [{s.minimum}, {s.maximum}]")
            return to_si(float(v)) if f.kind == SI else int(v)
        return decode
    if f.kind == BOOL:
        return bool
    return int


@dataclass(frozen=True, slots=True)
class _Frame:
    type: type
    message: cantools.database.can.Message
    packer: CompiledMessage  # cantools' pack/unpack of this message, compiled (bit-for-bit equal)
    data_id: int
    fields: tuple[_Field, ...]  # in LAYOUTS order (the order of the checks)
    decode_values: object  # msg -> field values (tuple) | None: dbc.frame_values
    encode_values: object  # (field values, counter) -> payload | None
    frame_id: int
    value_fields: tuple[_Field, ...]  # the fields in the frame type's dataclass order (the values')

    @property
    def name(self) -> str:
        return self.message.name


class BenchCodec:
    """Encode/decode of the bench's frames; see the module docstring.

    ``max_lost_frames``: frames of one id that may be lost between two received ones before the
    receiver raises ``E2ECounterError(kind='skipped')`` (default 2: the firmware's 3-period
    sensor timeout then decides).
    """

    def __init__(self, *, database: cantools.database.can.Database | None = None,
                 max_lost_frames: int = 2):
        if database is None:  # the bench DBC, parsed and compiled once per process
            self.database, self._frames = _bench_frames()
        else:
            self.database, self._frames = database, _frames_of(database)
        self._by_id = {f.message.frame_id: f for f in self._frames.values()}
        data_ids = [f.data_id for f in self._frames.values()]
        if len(set(data_ids)) != len(data_ids):
            raise ValueError(f"DBC: E2E data IDs are not unique: {data_ids}")
        self._tx_counter = {frame_id: 0 for frame_id in self._by_id}
        self._rx_counters = e2e.CounterCheck(max_lost=max_lost_frames)
        self._hydraulic, self._motion, self._force = (self._frames[t] for t in
                                                      (SensorHydraulic, SensorMotion, SensorForce))
        self._sensor_readings = operator.attrgetter(*SENSOR_FIELDS)
        self._sensor_ranges = tuple(self.sensor_range(name) for name in SENSOR_FIELDS)

    # -- identification ------------------------------------------------------------------------
    def frame_id(self, frame_type: type) -> int:
        """The CAN identifier of a frame type (e.g. ``codec.frame_id(ValveCommand)``)."""
        return self._frames[frame_type].message.frame_id

    def frame_ids(self) -> set[int]:
        """The ids of every frame of the database."""
        return set(self._by_id)

    def frame_name(self, frame_id: int) -> str:
        """The DBC name of a frame id ('0x123' if not in the DBC)."""
        frame = self._by_id.get(frame_id)
        return frame.name if frame else f"0x{frame_id:03X}"

    def cycle_time_s(self, frame_type: type) -> float:
        """The frame's nominal cycle time from the DBC's GenMsgCycleTime [s]."""
        return self._frames[frame_type].message.cycle_time / 1000.0

    def data_id(self, frame_type: type) -> int:
        """The frame's E2E data ID (DBC attribute E2EDataID)."""
        return self._frames[frame_type].data_id

    # -- sending ---------------------------------------------------------------------------------
    def encode(self, value) -> can.Message:
        """One frame value -> its E2E-protected CAN message; advances that frame's counter."""
        frame = self._frame_of(value)
        signals = _signal_values(frame, value)
        return self._protected_message(frame, signals)

    def encode_valve_command(self, command: ValveCommand) -> can.Message:
        return self.encode(command)

    def encode_controller_status(self, status: ControllerStatus) -> can.Message:
        return self.encode(status)

    def encode_bench_command(self, command: BenchCommand) -> can.Message:
        return self.encode(command)

    def encode_bench_reference(self, reference: BenchReference) -> can.Message:
        return self.encode(reference)

    def encode_sensors(self, sample: TransducerSample, *, saturate: bool = False
                       ) -> tuple[can.Message, can.Message, can.Message]:
        """A transducer sample -> (SensorHydraulic, SensorMotion, SensorForce), in send order.

        ``saturate=True`` clips each reading to its DBC range first, as a transducer at the end
        of its range reads; otherwise an out-of-range value raises EncodeError. All three frames
        are checked before any counter advances.
        """
        return self.encode_sensor_readings(sample.sample_index, sample, saturate=saturate)

    def encode_sensor_readings(self, k: int, readings, *, saturate: bool = False
                               ) -> tuple[can.Message, can.Message, can.Message]:
        """``encode_sensors`` of sample index ``k`` and the eight readings of any object with the
        attributes p_a, p_b, p_s, p_t, x_p, v_p, x_v, f_cell (SI): the same frames, counters and
        errors, without building a TransducerSample and the frames' dataclasses first."""
        values = self._sensor_readings(readings)  # in SENSOR_FIELDS order
        if saturate:
            values = [lo if x < lo else hi if x > hi else x for x, (lo, hi) in zip(values, self._sensor_ranges)]
        p_a, p_b, p_s, x_p, v_p, x_v, f_cell, p_t = values
        counters = self._tx_counter
        parts = ((self._hydraulic, (k, p_a, p_b, p_s)), (self._motion, (k, x_p, v_p, x_v)),
                 (self._force, (k, f_cell, p_t)))
        payloads = [frame.encode_values(v, counters[frame.frame_id]) for frame, v in parts]
        if None not in payloads:
            return tuple(self._sealed(frame, counters[frame.frame_id], payload)
                         for (frame, _), payload in zip(parts, payloads))
        # not the plain case (an unusual type, a value the strict encoding refuses): step by step
        sample = dataclasses.replace(_transducer_sample(readings), sample_index=k)
        if saturate:
            sample = self.saturate_sensors(sample)
        parts = _sensor_frames(sample)
        checked = [(self._frames[type(p)], _signal_values(self._frames[type(p)], p))
                   for p in parts]
        return tuple(self._protected_message(frame, signals) for frame, signals in checked)

    # -- receiving -------------------------------------------------------------------------------
    def decode(self, msg: can.Message, *, check_counter: bool = True):
        """A received CAN message -> its frame value (ValveCommand, SensorForce, ...).

        Raises UnknownFrameError, FrameLengthError, E2ECrcError, SignalRangeError or
        E2ECounterError (the latter only with ``check_counter``), all FrameError.
        """
        frame = self._checked_frame(msg)
        signals = frame.packer.decode(msg.data)
        values = _field_values(frame, signals)
        if check_counter:
            self._rx_counters.check(frame.message.frame_id, frame.name,
                                    int(signals[e2e.COUNTER_SIGNAL]))
        return frame.type(**values)

    def decode_valve_command(self, msg: can.Message) -> ValveCommand:
        return self._decode_as(msg, ValveCommand)

    def decode_sensor_hydraulic(self, msg: can.Message) -> SensorHydraulic:
        return self._decode_as(msg, SensorHydraulic)

    def decode_sensor_motion(self, msg: can.Message) -> SensorMotion:
        return self._decode_as(msg, SensorMotion)

    def decode_sensor_force(self, msg: can.Message) -> SensorForce:
        return self._decode_as(msg, SensorForce)

    def decode_controller_status(self, msg: can.Message) -> ControllerStatus:
        return self._decode_as(msg, ControllerStatus)

    def decode_bench_command(self, msg: can.Message) -> BenchCommand:
        return self._decode_as(msg, BenchCommand)

    def decode_bench_reference(self, msg: can.Message) -> BenchReference:
        return self._decode_as(msg, BenchReference)

    # -- the hot path: field values without the frames' dataclasses (dbc/frame_values.py) -----
    def values_decoder(self, frame_type: type):
        """The generated decoder of one frame type: ``decoder(msg)`` -> the frame's field values (a
        tuple in the dataclass's field order) exactly as ``decode(msg, check_counter=False)``
        gives them, or None where that raises (call it then for the error). Counters untouched."""
        return self._frames[frame_type].decode_values

    def field_values(self, value) -> tuple:
        """A frame value's fields as a tuple in the dataclass's order (what values_decoder gives)."""
        return tuple(getattr(value, f.name) for f in self._frame_of(value).value_fields)

    def encode_values(self, frame_type: type, values: tuple) -> can.Message:
        """``encode(frame_type(**fields))`` for the field values in the dataclass's order, without
        building the value: the same message, the same counter step, the same errors."""
        frame = self._frames[frame_type]
        counter = self._tx_counter[frame.frame_id]
        payload = frame.encode_values(values, counter)
        if payload is None:  # not the plain case: the full strict encoding raises or packs it
            return self.encode(frame_type(**{f.name: v for f, v in zip(frame.value_fields, values)}))
        return self._sealed(frame, counter, payload)

    def values_encoder(self, frame_type: type):
        """:meth:`encode_values` of one frame type as a function of the values alone."""
        frame = self._frames[frame_type]
        fast, frame_id, seal = frame.encode_values, frame.frame_id, self._sealed

        def encode(values: tuple) -> can.Message:
            counter = self._tx_counter[frame_id]
            payload = fast(values, counter)
            if payload is None:
                return self.encode_values(frame_type, values)
            return seal(frame, counter, payload)
        return encode

    def counter_is_next(self, frame_id: int, counter: int) -> bool:
        """The common case of the receiver's counter check: ``counter`` follows the last one of
        ``frame_id`` by one, and is taken (True). False changes nothing: check_counter decides.
        (``counter_check_fast`` is the same function, bound: one call fewer per frame.)"""
        return self._rx_counters.accept_next(frame_id, counter)

    @property
    def counter_check_fast(self):
        """:meth:`counter_is_next` as the receiver state's own bound method."""
        return self._rx_counters.accept_next

    def check_counter(self, msg: can.Message) -> None:
        """The alive-counter check of a frame decoded with ``check_counter=False``, done now.

        A receiver that first checks what a frame says (its sample index, say) and only then
        whether its counter is in sequence keeps a stale frame from moving the counter state:
        raises E2ECounterError as :meth:`decode` does.
        """
        frame = self._by_id.get(msg.arbitration_id)
        if frame is None:
            raise UnknownFrameError(f"0x{msg.arbitration_id:03X}", "identifier not in the DBC")
        self._rx_counters.check(frame.message.frame_id, frame.name, msg.data[1] & 0x0F)

    def lost_frames(self) -> dict[str, int]:
        """Frames lost within tolerance so far, per frame name (counter gaps of 2..max_lost+1)."""
        return {self.frame_name(i): n for i, n in self._rx_counters.lost.items()}

    def resync(self, frame_type: type | None = None) -> None:
        """Forget the last received counter (of one frame type, or all): the next one syncs."""
        frame_id = None if frame_type is None else self.frame_id(frame_type)
        self._rx_counters.reset(frame_id)

    # -- what the bus does to values (no counters touched) ---------------------------------------
    def quantise(self, value):
        """A frame value as the receiver decodes it: encode then decode (strict, no E2E state)."""
        frame = self._frame_of(value)
        payload = _payload(frame, _signal_values(frame, value), counter=0)
        signals = frame.packer.decode(payload)
        return frame.type(**_field_values(frame, signals))

    def quantise_u_v(self, u_v: float) -> float:
        """The valve command u_v [-1, 1] as the valve driver receives it (16-bit DAC steps)."""
        return self.quantise(ValveCommand(u_v=u_v)).u_v

    def quantise_sensors(self, sample, *, saturate: bool = False):
        """Any dataclass with p_a, p_b, p_s, p_t, x_p, v_p, x_v, f_cell (SI), with those fields
        replaced by what the sensor frames deliver (``saturate``: as :meth:`encode_sensors`)."""
        readings = _transducer_sample(sample)
        if saturate:
            readings = self.saturate_sensors(readings)
        parts = [self.quantise(p) for p in _sensor_frames(readings)]
        received = {name: getattr(p, name) for p in parts for name in SENSOR_FIELDS
                    if hasattr(p, name)}
        return dataclasses.replace(sample, **received)

    def saturate_sensors(self, sample):
        """The sensor fields of ``sample`` clipped to their DBC ranges (a NaN stays NaN)."""
        clipped = {}
        for name in SENSOR_FIELDS:
            lo, hi = self.sensor_range(name)
            x = getattr(sample, name)
            clipped[name] = lo if x < lo else hi if x > hi else x
        return dataclasses.replace(sample, **clipped)

    def sensor_rails(self) -> dict[str, tuple[float, float]]:
        """Per TransducerSample field, the readings (SI) at or beyond which it is at a rail:
        the DBC's [min, max] moved inwards by half a quantisation step (a value that encodes to
        the rail's code is at the rail)."""
        rails = {}
        for name, frame_type in SENSOR_FIELDS.items():
            f = next(f for f in self._frames[frame_type].fields if f.name == name)
            half = abs(f.signal.conversion.scale) / 2
            rails[name] = (f.unit.to_si(f.signal.minimum + half), f.unit.to_si(f.signal.maximum - half))
        return rails

    def sensor_range(self, name: str) -> tuple[float, float]:
        """The DBC range of a TransducerSample field in SI, e.g. ``sensor_range('p_a')``."""
        f = next(f for f in self._frames[SENSOR_FIELDS[name]].fields if f.name == name)
        return f.unit.to_si(f.signal.minimum), f.unit.to_si(f.signal.maximum)

    # -- internals -------------------------------------------------------------------------------
    def _frame_of(self, value) -> _Frame:
        try:
            return self._frames[type(value)]
        except KeyError:
            raise TypeError(f"not a bench frame value: {type(value).__name__}") from None

    def _protected_message(self, frame: _Frame, signals: dict) -> can.Message:
        counter = self._tx_counter[frame.frame_id]
        return self._sealed(frame, counter, _payload(frame, signals, counter=counter))

    def _sealed(self, frame: _Frame, counter: int, payload: bytes) -> can.Message:
        """The message of a payload packed with alive counter ``counter``: its CRC in byte 0; the
        frame's counter advances."""
        data = e2e.protected(payload, frame.data_id)
        self._tx_counter[frame.frame_id] = (counter + 1) % e2e.COUNTER_MODULO
        # can.Message(arbitration_id=frame_id, is_extended_id=False, data=data), its parameters by position
        return _Message(0.0, frame.frame_id, False, False, False, None, None, data)

    def _checked_frame(self, msg: can.Message) -> _Frame:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            kind = ("error" if msg.is_error_frame else "remote" if msg.is_remote_frame
                    else "extended-id" if msg.is_extended_id else "CAN FD")
            raise UnknownFrameError(f"0x{msg.arbitration_id:03X}",
                                    f"a {kind} frame; the bench uses classic standard data frames")
        frame = self._by_id.get(msg.arbitration_id)
        if frame is None:
            raise UnknownFrameError(f"0x{msg.arbitration_id:03X}", "identifier not in the DBC")
        data = bytes(msg.data)
        if len(data) != frame.message.length:
            raise FrameLengthError(frame.name, expected=frame.message.length, received=len(data))
        if not e2e.crc_is_valid(data, frame.data_id):
            raise E2ECrcError(frame.name, f"CRC 0x{data[0]:02X} is not that of the payload under "
                                          f"data ID 0x{frame.data_id:04X} "
                                          f"(corrupted, or masquerade)")
        return frame

    def _decode_as(self, msg: can.Message, frame_type: type):
        expected = self._frames[frame_type]
        if msg.arbitration_id != expected.message.frame_id:
            raise UnexpectedFrameError(self.frame_name(msg.arbitration_id),
                                       f"expected {expected.name}")
        return self.decode(msg)


def _frames_of(database: cantools.database.can.Database) -> dict[type, _Frame]:
    """Every frame type's _Frame from the database (immutable: codecs share them; their counters
    are their own)."""
    check_value_tables(database)
    return {t: _build_frame(database, t, name, layout) for t, (name, layout) in LAYOUTS.items()}


@functools.cache
def _bench_frames() -> tuple[cantools.database.can.Database, dict[type, _Frame]]:
    database = load_database()
    return database, _frames_of(database)


def _build_frame(db, frame_type: type, name: str, layout) -> _Frame:
    """Check that the DBC message fits its layout and the profile-1 header; ValueError if not."""
    try:
        message = db.get_message_by_name(name)
    except KeyError:
        raise ValueError(f"DBC has no message {name}") from None
    attributes = message.dbc.attributes if message.dbc else {}
    profile = attributes.get("E2EProfile")
    data_id = attributes.get("E2EDataID")
    if profile is None or profile.value != e2e.PROFILE or data_id is None:
        raise ValueError(f"DBC message {name}: needs E2EProfile \"{e2e.PROFILE}\" and E2EDataID")
    header = {e2e.CRC_SIGNAL: (e2e.CRC_START_BIT, e2e.CRC_LENGTH),
              e2e.COUNTER_SIGNAL: (e2e.COUNTER_START_BIT, e2e.COUNTER_LENGTH)}
    for signal_name, (start, length) in header.items():
        s = message.get_signal_by_name(signal_name)
        placement = (s.start, s.length, s.byte_order, s.is_signed)
        if placement != (start, length, "little_endian", False):
            raise ValueError(f"DBC message {name}: {signal_name} must be unsigned "
                             f"{start}|{length}@1")
    fields = tuple(_Field(name, field, message.get_signal_by_name(signal), kind,
                          unit_of(message.get_signal_by_name(signal).unit))
                   for field, signal, kind in layout)
    by_name = {f.name: f for f in fields}
    try:  # the hot path's field values come in the dataclass's order
        value_fields = tuple(by_name[f.name] for f in dataclasses.fields(frame_type))
    except KeyError as exc:
        raise ValueError(f"codec layout of {name}: no signal for field {exc}") from None
    mapped = {f.signal.name for f in fields} | set(header)
    unmapped = {s.name for s in message.signals} - mapped
    if unmapped:
        raise ValueError(f"DBC message {name}: signals {sorted(unmapped)} have no codec field")
    packer = CompiledMessage(message)
    decode_values, encode_values, _ = compile_values_codec(name, packer, int(data_id.value), value_fields)
    return _Frame(frame_type, message, packer, int(data_id.value), fields, decode_values, encode_values,
                  message.frame_id, value_fields)


def _signal_values(frame: _Frame, value) -> dict:
    """A frame value -> {signal: DBC value}, every check of strict encoding done here."""
    return {f.signal.name: f.encode(getattr(value, f.name)) for f in frame.fields}


def _payload(frame: _Frame, signals: dict, *, counter: int) -> bytes:
    """cantools' strict encoding (compiled) of the signals with alive counter ``counter`` and CRC 0."""
    signals[e2e.COUNTER_SIGNAL] = counter
    signals[e2e.CRC_SIGNAL] = 0
    return frame.packer.encode(signals)


def _unit(signal) -> str:
    return f" {signal.unit}" if signal.unit else ""


def _field_values(frame: _Frame, signals: dict) -> dict:
    """Decoded {signal: DBC value} -> {field: SI value}; SignalRangeError if out of the DBC. (The
    alive counter's one value beyond profile 1's 0..14, 15, is refused before: by the E2E check.)"""
    return {f.name: f.decode(signals[f.signal.name]) for f in frame.fields}


def _transducer_sample(sample) -> TransducerSample:
    if isinstance(sample, TransducerSample):
        return sample
    return transducer_sample_of(sample, getattr(sample, "sample_index", 0))


def _sensor_frames(sample: TransducerSample) -> tuple[SensorHydraulic, SensorMotion, SensorForce]:
    """The three frames of a sample; the encoder takes the indices modulo 16 and 2**16."""
    k = sample.sample_index
    return (SensorHydraulic(sample_index_low=k, p_a=sample.p_a, p_b=sample.p_b, p_s=sample.p_s),
            SensorMotion(sample_index_low=k, x_p=sample.x_p, v_p=sample.v_p, x_v=sample.x_v),
            SensorForce(sample_index=k, f_cell=sample.f_cell, p_t=sample.p_t))
