"""The bus contract's words: bench states, fault and detector codes, power levels, refusals.

One vocabulary for the firmware, the bench PC and the logs. Each enum mirrors a value table of
the DBC (``VAL_``); :func:`check_value_tables` compares them when a codec is built, so a DBC and
this module cannot drift apart silently. Numbers are part of the bus contract: never renumber.
"""

from __future__ import annotations

from enum import IntEnum


class BenchState(IntEnum):
    """The device state machine after CiA 408 (firmware_py/bench_states.py)."""

    NOT_READY = 0  # power-up: configuration not yet loaded
    INIT = 1  # configured, waiting for a valid sensor sample
    DISABLED = 2  # valve 0, driver disabled
    HOLD = 3  # loop closed, holding the force (or position) of the moment
    ACTIVE = 4  # loop closed, following the reference
    FAULT_REACTION = 5  # a trip's reaction is running (the stop taper)
    FAULT_DISABLED = 6  # latched fault: valve 0, driver disabled
    FAULT_HOLD = 7  # latched fault: loop closed, holding
    STOPPED = 8  # the firmware has ended (its last status frame)


class FaultCode(IntEnum):
    """First-out cause of a latched fault: communication and timing (1..31), detectors (32..)."""

    NONE = 0
    SENSOR_TIMEOUT = 1  # no valid sensor sample for 3 periods (nothing arrived)
    SENSOR_E2E = 2  # sensor frames arrived but failed their CRC or alive counter
    SENSOR_RANGE = 3  # a reading at or beyond its transducer's rail (or outside the DBC range)
    NON_FINITE = 4  # a NaN or infinity reached the control law
    BENCH_PC_TIMEOUT = 5  # no BenchCommand for 0.5 s while the loop is closed
    BENCH_PC_E2E = 6  # BenchCommand frames arrived but failed their checks
    SAMPLE_SEQUENCE = 8  # stale, replayed or conflicting sensor frames instead of samples
    LOOP_OVERRUN = 9  # answers later than their deadline, several in a row
    FORCE_UPPER = 32
    FORCE_LOWER = 33
    POSITION_UPPER = 34
    POSITION_LOWER = 35
    VELOCITY_UPPER = 36
    VELOCITY_LOWER = 37
    P_A_UPPER = 38
    P_A_LOWER = 39
    P_B_UPPER = 40
    P_B_LOWER = 41
    P_S_UPPER = 42
    P_S_LOWER = 43
    TRACKING_ERROR = 44
    VALVE_SATURATION = 45
    CELL_PLAUSIBILITY = 46
    FROZEN_SENSOR = 47
    SUPPLY_WINDOW = 48
    PRESSURE_ORDER = 49
    SPECIMEN_BREAK = 50
    SOFT_LIMIT = 51
    SPOOL_FOLLOWING = 52
    FLOW_BALANCE = 53
    MOTION_CONSISTENCY = 54
    INTERNAL = 255  # an exception or an impossible output in the firmware


FIRST_DETECTOR = 32  # SupervisorStatus.ActiveDetectors bit i is FaultCode FIRST_DETECTOR + i


class PowerLevel(IntEnum):
    """Hydraulic power: supply off, the low set-up pressure, the working pressure."""

    OFF = 0
    LOW = 1
    HIGH = 2


class Request(IntEnum):
    """What the bench PC asked for, in SupervisorStatus.RefusedRequest."""

    NONE = 0
    POWER_ON = 1
    ENABLE = 2
    ACTIVATE = 3
    RESET = 4


class RefusalReason(IntEnum):
    """Why a request was refused (SupervisorStatus.RefusalReason)."""

    NONE = 0
    NOT_READY = 1  # no valid sensor sample yet
    FEEDBACK_INVALID = 2  # a reading the active law or a safety function uses is invalid
    HYDRAULICS_OFF = 3  # the loop cannot close without supply
    SUPPLY_NOT_AT_PRESSURE = 4  # p_S is still outside the window of the commanded level
    FAULT_LATCHED = 5  # reset first
    NEEDS_ENABLE_EDGE = 6  # Enable must go low once (after a reset or a disable)
    CAUSE_PRESENT = 7  # reset refused: the first-out cause (or another latched one) persists
    CONFIG = 8  # the law or the reference the bench PC selected cannot be built


class TripAction(IntEnum):
    """A detector's action, in increasing severity; 'indicate' only reports (never latches)."""

    NONE = 0  # also: indicate
    HOLD = 1
    STOP = 2
    INTERLOCK = 3


class ProgramState(IntEnum):
    """The reference player's state (firmware_py/program_runner.py), in ProgramStatus."""

    IDLE = 0  # nothing plays
    RUNNING = 1
    PAUSED = 2  # at a block end that holds, until resumed
    TAPER_OUT = 3
    STOPPED = 4  # tapered out, at 0 N, resumable
    TAPER_IN = 5
    DONE = 6  # the program's end (or a block end that stops): not resumable


# DBC (message, signal) -> the enum its value table must equal.
VALUE_TABLES = {
    ("ControllerStatus", "ControllerState"): BenchState,
    ("ControllerStatus", "FaultCode"): FaultCode,
    ("SupervisorStatus", "HydraulicState"): PowerLevel,
    ("SupervisorStatus", "RefusalReason"): RefusalReason,
    ("SupervisorStatus", "RefusedRequest"): Request,
    ("SupervisorStatus", "TripAction"): TripAction,
    ("HydraulicCommand", "PowerLevel"): PowerLevel,
    ("BenchCommand", "HydraulicRequest"): PowerLevel,
    ("ProgramStatus", "ProgramState"): ProgramState,
}


def name_of(enum_member: IntEnum) -> str:
    """The value-table name of an enum member: ``FaultCode.SENSOR_RANGE`` -> 'sensor_range'."""
    return enum_member.name.lower()


def check_value_tables(database) -> None:
    """ValueError unless every value table of :data:`VALUE_TABLES` in ``database`` (cantools)
    holds exactly the enum's members (same numbers, lower-case names)."""
    for (message_name, signal_name), enum in VALUE_TABLES.items():
        try:
            signal = database.get_message_by_name(message_name).get_signal_by_name(signal_name)
        except KeyError:
            raise ValueError(f"DBC has no signal {message_name}.{signal_name}") from None
        table = {int(value): str(name) for value, name in (signal.choices or {}).items()}
        expected = {int(member): name_of(member) for member in enum}
        if table != expected:
            missing = sorted(set(expected.items()) - set(table.items()))
            extra = sorted(set(table.items()) - set(expected.items()))
            raise ValueError(f"DBC value table {message_name}.{signal_name} differs from "
                             f"dbc.vocabulary.{enum.__name__}: missing {missing}, unexpected {extra}")
