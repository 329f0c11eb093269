"""What a recording holds: its tables and their channels, each with its SI unit.

Every signal is kept at the rate the bus carries it, one table per rate (as MDF4 keeps channel
groups): the control samples at 1 kHz, the controller's status at 100 Hz, the program's status
at 10 Hz, the law's estimates at 10 Hz (while it adapts), the counted cycles and the bench state's changes as they happen. The readings are
those of :class:`dbc.frames.SensorSample` (their units from there); nothing is declared twice.
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.frames import READINGS, SI_UNITS


@dataclass(frozen=True)
class Channel:
    """One column of a table: ``unit`` as the units library spells it ('' for a code or count)."""

    name: str
    unit: str
    dtype: str  # numpy dtype
    description: str


def _reading(name: str) -> Channel:
    return Channel(name, SI_UNITS[name], "f8", f"transducer reading {name} (dbc.frames.SensorSample)")


SAMPLES = (
    Channel("k", "", "i8", "sample index, unwrapped (the firmware's count of samples)"),
    Channel("t", "second", "f8", "bus time of the sample's last sensor frame"),
    *(_reading(name) for name in READINGS),
    Channel("f_feedback", "newton", "f8", "the force the loop controls: A_A (p_A - alpha p_B) (eq 4.25) or f_cell, "
                                          "as ControllerStatus.ActiveFeedback says"),
    Channel("f_ref", "newton", "f8", "force reference F_ref the answering ValveCommand was computed for (0 with the "
                                     "loop open); NaN if no command was seen or the rig's valve frame has none"),
    Channel("f_error", "newton", "f8", "F_ref - f_feedback of the sample while the command enables the valve, 0 "
                                       "while it does not (as ControllerStatus reports it); NaN with F_ref"),
    Channel("u_v", "dimensionless", "f8", "valve command answering the sample; NaN if none was seen"),
    Channel("valve_enable", "", "u1", "1: the valve driver was enabled by that command"),
    Channel("answered", "", "u1", "1: a ValveCommand echoing the sample was seen"),
)

STATUS = (
    Channel("t", "second", "f8", "bus time of the ControllerStatus frame"),
    Channel("k", "", "i8", "the newest sample index seen when it arrived (-1: none yet)"),
    Channel("f_ref", "newton", "f8", "force reference F_ref"),
    Channel("f_error", "newton", "f8", "F_ref - F, as the firmware computed it"),
    Channel("state", "", "u1", "dbc.vocabulary.BenchState code"),
    Channel("fault_code", "", "u1", "dbc.vocabulary.FaultCode of the latched first-out cause (0: none)"),
    Channel("saturated", "", "u1", "1: the valve command was saturated"),
)

PROGRAM = (
    Channel("t", "second", "f8", "bus time of the ProgramStatus frame"),
    Channel("state", "", "u1", "dbc.vocabulary.ProgramState code"),
    Channel("program_id", "", "u2", "the program file's id (0: a reference the bench PC shaped)"),
    Channel("cycles", "", "u4", "the program's completed cycles, as the firmware counts them"),
    Channel("time_left", "second", "u2", "time left at full amplitude (65535: endless)"),
)

ADAPTATION = (
    Channel("t", "second", "f8", "bus time of the LawAdaptation frame (10 Hz while the ff law adapts k_v)"),
    Channel("kv_ratio", "dimensionless", "f8", "the ff law's estimate of k_v / k_vC, scaling the compensator"),
    Channel("kv_adapting", "", "u1", "1: the estimate was being updated (else frozen)"),
)

AMPLITUDE_CONTROL_MODES = ("peak_valley", "amplitude_phase")  # the table's mode: 1, 2

AMPLITUDE_CONTROL = (
    Channel("t", "second", "f8", "bus time of the AmplitudeControl frame (10 Hz while the program has one)"),
    Channel("mode", "", "u1", "1: peak / valley control, 2: amplitude and phase control (sines)"),
    Channel("amplitude_gain", "dimensionless", "f8", "the factor on the reference's swing about its mean"),
    Channel("mean_correction", "newton", "f8", "the force added to the reference's mean"),
    Channel("phase_lead", "radian", "f8", "amplitude and phase control: the lead given to the reference's sine"),
)

CYCLES = (
    Channel("cycle", "", "u8", "cycle number, from 1 (mean crossings of the recorded force)"),
    Channel("k_end", "", "i8", "sample index of the upward mean crossing that closed the cycle"),
    Channel("t_end", "second", "f8", "its bus time"),
    Channel("peak", "newton", "f8", "largest force of the cycle"),
    Channel("valley", "newton", "f8", "smallest force of the cycle"),
    Channel("mean", "newton", "f8", "(peak + valley) / 2"),
    Channel("amplitude", "newton", "f8", "(peak - valley) / 2"),
)

EVENTS = (
    Channel("t", "second", "f8", "bus time of the status frame that showed the change"),
    Channel("k", "", "i8", "the newest sample index seen then"),
    Channel("state", "", "u1", "the new dbc.vocabulary.BenchState code"),
    Channel("fault_code", "", "u1", "the first-out fault code then"),
)

TABLES: dict[str, tuple[Channel, ...]] = {
    "samples": SAMPLES, "status": STATUS, "program": PROGRAM, "adaptation": ADAPTATION,
    "amplitude_control": AMPLITUDE_CONTROL, "cycles": CYCLES,
    "events": EVENTS,
}


def column(table: str, name: str) -> int:
    """The position of channel ``name`` in a row of ``table``."""
    return [c.name for c in TABLES[table]].index(name)
