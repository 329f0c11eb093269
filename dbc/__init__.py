"""The bench's CAN database (``bench.dbc``) and the codec that owns all encoding on the bus.

    from dbc import BenchCodec, ValveCommand, TransducerSample, SampleAssembler
    codec = BenchCodec()
    msg = codec.encode(ValveCommand(u_v=0.25, enable=True, sample_index=k))  # a can.Message
    frame = codec.decode(msg)  # FrameError subclass if the frame cannot be trusted

SI at the API; the DBC's scaling (bar, mm, mm/s, %, kN, V) does the conversion, cantools packs
the bits, ``autosar-e2e`` computes and checks the AUTOSAR profile-1 CRC and alive counter.
"""

from dbc.codec import BenchCodec
from dbc.database import DBC_PATH, load_database
from dbc.e2e_protection import COUNTER_MODULO
from dbc.errors import (
    E2ECounterError,
    E2ECrcError,
    EncodeError,
    FrameError,
    FrameLengthError,
    SampleMismatchError,
    SignalRangeError,
    UnexpectedFrameError,
    UnknownFrameError,
)
from dbc.frames import (
    FRAME_TYPES,
    SAMPLE_INDEX_MODULO,
    BenchCommand,
    BenchReference,
    ControllerStatus,
    SensorForce,
    SensorHydraulic,
    SensorMotion,
    TransducerSample,
    ValveCommand,
)
from dbc.sample_assembly import SampleAssembler

__all__ = [
    "BenchCodec", "DBC_PATH", "load_database", "COUNTER_MODULO", "SampleAssembler",
    "FrameError", "UnknownFrameError", "UnexpectedFrameError", "FrameLengthError", "E2ECrcError",
    "E2ECounterError", "SignalRangeError", "SampleMismatchError", "EncodeError",
    "FRAME_TYPES", "SAMPLE_INDEX_MODULO", "ValveCommand", "TransducerSample", "SensorHydraulic",
    "SensorMotion", "SensorForce", "ControllerStatus", "BenchCommand", "BenchReference",
]
