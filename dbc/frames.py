"""The bench's frames as typed values, in SI (the DBC's bar, mm, kN, V stay inside the codec).

Sign conventions (seed fig 4.1): x_p positive to the left; positive u_v and x_v open S->A and B->T;
f_cell is the force between rod and specimen. Sample indices are taken modulo 2**16 on the bus.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from operator import attrgetter

SAMPLE_INDEX_MODULO = 1 << 16  # SensorForce.SampleIndex / ValveCommand.SampleIndexEcho
SAMPLE_INDEX_LOW_MODULO = 1 << 8  # SampleIndexLow of SensorHydraulic and SensorMotion


class SampleIndexUnwrapper:
    """Sample indices as a receiver sees them (mod 2**16, in arrival order) back to a count: each
    index is placed within half the range of the previous one, so a step back is negative."""

    def __init__(self):
        self.last: int | None = None

    def __call__(self, wire: int) -> int:
        if self.last is None:
            self.last = wire
            return wire
        delta = (wire - self.last) % SAMPLE_INDEX_MODULO
        if delta > SAMPLE_INDEX_MODULO // 2:
            delta -= SAMPLE_INDEX_MODULO
        self.last += delta
        return self.last


@dataclass(frozen=True, kw_only=True, slots=True)
class ValveCommand:
    """Controller -> valve driver, every control period (frame ValveCommand)."""

    u_v: float  # normalised valve command [-1, 1] (= +-10 V at the driver input)
    enable: bool = True  # driver output on; off = spring-centred valve
    sample_index: int = 0  # index of the sensor sample this command answers (mod 2**16)
    f_ref: float = 0.0  # force reference of the step [N] (0 with the loop open), for the bench PC


def _si(unit: str):
    """A reading's field; ``unit``: its SI unit as the units library (pint) spells it."""
    return field(metadata={"si_unit": unit})


@dataclass(frozen=True, slots=True)
class SensorSample:
    """One sample of every reading of the bench's transducers, SI (seed table 2.1 plus the spool
    position): the control step's input.

    The one list of the readings. A new sensor is a field here (and its signal in the DBC and a
    row of the codec's LAYOUTS); the bus record (:class:`TransducerSample`), the converters
    (:func:`sensor_sample_of`, :func:`transducer_sample_of`), the codec's sensor frames, the
    detectors' invalid-reading bits and the I/O profiles' inputs follow from it."""

    p_a: float = _si("pascal")  # piston-side pressure [Pa]
    p_b: float = _si("pascal")  # rod-side pressure [Pa]
    p_s: float = _si("pascal")  # supply pressure [Pa]
    p_t: float = _si("pascal")  # tank pressure [Pa]
    x_p: float = _si("meter")  # piston position [m], + to the left
    v_p: float = _si("meter / second")  # piston velocity [m/s]
    x_v: float = _si("dimensionless")  # spool position, normalised [-]
    f_cell: float = _si("newton")  # load cell force [N]


READINGS = tuple(f.name for f in fields(SensorSample))  # the readings, in SensorSample's order
SI_UNITS = {f.name: f.metadata["si_unit"] for f in fields(SensorSample)}  # reading -> its SI unit (pint)


@dataclass(frozen=True, kw_only=True, slots=True)
class TransducerSample(SensorSample):
    """A :class:`SensorSample` as the three sensor frames carry it: with the sample's index."""

    sample_index: int  # k (mod 2**16 on the bus)


_readings = attrgetter(*READINGS)


def readings_of(source) -> tuple[float, ...]:
    """The readings (READINGS order) of anything that has them: a sample, the plant's output."""
    return _readings(source)


def sensor_sample_of(source) -> SensorSample:
    """The control step's input from anything that has the readings (a TransducerSample, the
    plant's PlantSample)."""
    return SensorSample(*_readings(source))


def transducer_sample_of(source, sample_index: int) -> TransducerSample:
    """The readings of ``source`` as sample ``sample_index`` of the transducers."""
    return TransducerSample(*_readings(source), sample_index=sample_index)


@dataclass(frozen=True, kw_only=True, slots=True)
class SensorHydraulic:
    """First sensor frame of a sample: chamber and supply pressures [Pa]."""

    sample_index_low: int  # sample index mod 256
    p_a: float
    p_b: float
    p_s: float


@dataclass(frozen=True, kw_only=True, slots=True)
class SensorMotion:
    """Second sensor frame of a sample: piston position [m], velocity [m/s], spool position [-]."""

    sample_index_low: int  # sample index mod 256
    x_p: float
    v_p: float
    x_v: float


@dataclass(frozen=True, kw_only=True, slots=True)
class SensorForce:
    """Last sensor frame of a sample: load cell [N], tank pressure [Pa], the full sample index."""

    sample_index: int  # mod 2**16
    f_cell: float
    p_t: float


@dataclass(frozen=True, kw_only=True, slots=True)
class ControllerStatus:
    """Controller -> bench PC (frame ControllerStatus), 100 Hz."""

    state: str  # a dbc.vocabulary.BenchState name: "init", "disabled", "active", "fault_disabled", ...
    law: str  # "pi" | "comp1" | "comp2" | "ff"
    switch: str  # "spool" | "valve" | "reference"
    feedback: str  # "pressure" | "cell"
    saturated: bool
    branch: int  # +1 supply-side drop, -1 tank-side, 0 none
    fault_code: int  # first-out cause, a dbc.vocabulary.FaultCode (0 = none)
    error: float  # F_ref - F [N]
    f_ref: float  # N


@dataclass(frozen=True, kw_only=True, slots=True)
class SupervisorStatus:
    """Controller -> bench PC (frame SupervisorStatus), 100 Hz: power, refusals, detectors."""

    hydraulic_state: str  # the commanded power level: "off" | "low" | "high"
    refusal_reason: str = "none"  # a dbc.vocabulary.RefusalReason name
    refused_request: str = "none"  # a dbc.vocabulary.Request name
    soft_limit_active: bool = False
    trip_action: str = "none"  # "none" | "hold" | "stop" | "interlock"
    active_detectors: int = 0  # bit i: detector FaultCode 32 + i present now
    invalid_sensors: int = 0  # bit per reading: p_a p_b p_s p_t x_p v_p x_v f_cell


@dataclass(frozen=True, kw_only=True, slots=True)
class LoopTiming:
    """Controller -> bench PC (frame LoopTiming), 10 Hz: per-sample processing time [us]."""

    median_us: int
    p99_us: int
    max_us: int
    deadline_misses: int


@dataclass(frozen=True, kw_only=True, slots=True)
class LawAdaptation:
    """Controller -> bench PC (frame LawAdaptation), 10 Hz while the ff law adapts its k_v."""

    kv_ratio: float = 1.0  # the k_v / k_vC estimate in use [-]
    kv_adapting: bool = False  # updated in the last control step (else frozen)


@dataclass(frozen=True, kw_only=True, slots=True)
class AmplitudeControl:
    """Controller -> bench PC (frame AmplitudeControl), 10 Hz while the program playing has an
    amplitude control (firmware_py/amplitude_control.py)."""

    mode: str  # "peak_valley" | "amplitude_phase"
    amplitude_gain: float = 1.0  # the factor on the reference's swing [-]
    mean_correction: float = 0.0  # the force added to its mean [N]
    phase_lead: float = 0.0  # amplitude_phase: the lead given to its sine [rad]


@dataclass(frozen=True, kw_only=True, slots=True)
class HydraulicCommand:
    """Controller -> power unit (frame HydraulicCommand), 10 Hz and on change (sent twice)."""

    level: str  # "off" | "low" | "high"
    sample_index: int = 0  # the newest sample's index modulo 65536: its freshness (a replay is older)


@dataclass(frozen=True, kw_only=True, slots=True)
class ProgramStatus:
    """Controller -> bench PC, every 100 ms: the reference it plays (firmware_py/program_runner.py)."""

    state: str  # dbc.vocabulary.ProgramState, by name: "idle" | "running" | "paused" | ... | "done"
    program_id: int = 0  # the program file's id, 0 for a reference the bench PC shaped
    cycles: int = 0  # completed cycles (not the tapers'), saturated at 2**24 - 1
    time_left_s: int = 0  # s at full amplitude; TIME_LEFT_ENDLESS when endless or longer


TIME_LEFT_ENDLESS = 65535  # ProgramStatus.time_left_s of an endless program (or one this long)


@dataclass(frozen=True, kw_only=True, slots=True)
class BenchCommand:
    """Bench PC -> controller, every 100 ms (its heartbeat). Reference shape in BenchReference."""

    enable: bool  # the loop closed: HOLD, or ACTIVE unless ``hold``
    law: str  # "pi" | "comp1" | "comp2" | "ff"
    switch: str = "spool"  # "spool" | "valve" | "reference"
    feedback: str = "pressure"  # "pressure" | "cell"
    reference_mode: str = "hold"  # "hold" | "sine" | "step" | "ramp" | "scenario"
    reset_fault: bool = False
    hold: bool = False  # with enable: hold the force of the moment
    hydraulic_request: str = "off"  # "off" | "low" | "high"
    scenario_id: int = 0  # preloaded scenario for reference_mode "scenario"
    cycles: float = 0.0  # periods of a sine; 0 = endless
    ramp_time: float = 0.0  # ramp-in of a sine, duration of a ramp [s]
    stop_program: bool = False  # while ACTIVE: taper the reference to 0 N (and back in when cleared)
    program_parameters: bool = False  # mode scenario: BenchReference sets the program's [parameters] at its start


@dataclass(frozen=True, kw_only=True, slots=True)
class BenchReference:
    """Bench PC -> controller, every 100 ms: the reference's parameters."""

    amplitude: float  # N (>= 0)
    frequency: float  # Hz
    offset: float = 0.0  # N


FRAME_TYPES = (ValveCommand, SensorHydraulic, SensorMotion, SensorForce, HydraulicCommand,
               ControllerStatus, SupervisorStatus, LoopTiming, LawAdaptation, AmplitudeControl, ProgramStatus,
               BenchCommand, BenchReference)
SENSOR_FRAME_TYPES = (SensorHydraulic, SensorMotion, SensorForce)
BENCH_IO_FRAME_TYPES = (*SENSOR_FRAME_TYPES, ValveCommand)  # the bench's I/O, which a rig's I/O profile replaces
