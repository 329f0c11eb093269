"""The contract both force laws implement: the float law (firmware_py.force_loop) and the
integer one (firmware_py.fixed_point), held apart from both so that neither imports the other.

A law is built from a :class:`~firmware_py.controller_config.ControllerConfig` and offers
``reset(f_measured)`` and ``step(sample, f_ref, f_ref_rate) -> ControlOutput`` (:class:`ForceLaw`);
a sample is a :class:`SensorSample` (SI), the output a :class:`ControlOutput` with one of the
FAULT_* and BRANCH_* codes; both laws check their inputs by the one :func:`input_fault` on the
floats, so they fault on the same samples, and fault to the one :func:`faulted_output`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from dbc.frames import SensorSample, readings_of  # the control step's input: the bench's one sensor record
from dbc.vocabulary import FaultCode
from firmware_py.controller_config import ControllerConfig

# The law's fault codes are the bench's own (dbc.vocabulary.FaultCode, the DBC's value table):
# the supervisor reports what the law latched as it is.
FAULT_NONE = int(FaultCode.NONE)
FAULT_NOT_FINITE = int(FaultCode.NON_FINITE)  # a NaN or infinity in the sample or the reference
FAULT_OUT_OF_RANGE = int(FaultCode.SENSOR_RANGE)  # a finite value beyond its full scale (ControllerConfig.limits)

BRANCH_NONE = 0  # law "pi": no compensator
BRANCH_SUPPLY = 1  # x_v >= 0: the drop p_S - p_A (S->A, B->T)
BRANCH_TANK = -1  # x_v < 0: the drop p_A - p_T (A->T, S->B)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """The valve command and the info record of one step (AP_PIDInfo-like)."""

    u_v: float  # valve signal, [-1, 1]
    u_unsat: float  # before the clamp
    f_fb: float  # force fed back [N]
    error: float  # f_ref - f_fb [N]
    q_ref: float  # reference flow into chamber A [m^3/s] (0 for "pi")
    q_ff: float  # its feed-forward part [m^3/s] (0 unless "ff")
    integrator: float  # PI integrator after this step [-] ("pi") or [m^3/s]
    branch: int  # BRANCH_SUPPLY, BRANCH_TANK, or BRANCH_NONE
    saturated: bool  # |u_unsat| > 1
    fault: int  # FAULT_* (latched)
    kv_ratio: float = 1.0  # the k_v / k_vC estimate the compensator used ("ff" with kv_adaptation; else 1)


def faulted_output(code: int) -> ControlOutput:
    """The safe output of a latched fault: u_v = 0, everything else 0."""
    return ControlOutput(u_v=0.0, u_unsat=0.0, f_fb=0.0, error=0.0, q_ref=0.0, q_ff=0.0,
                         integrator=0.0, branch=BRANCH_NONE, saturated=False, fault=code)


class ForceLaw(Protocol):
    """What the supervisor and the runners call: a force law of either arithmetic."""

    fault: int  # FAULT_* latched, FAULT_NONE while running
    adapting: bool  # the caller's word that the loop follows its reference (ACTIVE): a law that
    # adapts (the float "ff" with kv_adaptation) updates its estimate only while it is True

    def reset(self, f_measured: float = 0.0) -> None:
        """Clear the state and a latched fault; start bumplessly from the measured force [N]."""

    def step(self, sample: SensorSample, f_ref: float, f_ref_rate: float = 0.0) -> ControlOutput:
        """One sample: the sensors (SI), the force reference [N] and its rate [N/s]."""


def law_gains(config: ControllerConfig):
    """The PI gains of the configured law: force PI for "pi", flow PI for comp1/comp2, ff's own."""
    return {"pi": config.force_pi, "comp1": config.flow_pi, "comp2": config.flow_pi,
            "ff": config.ff_pi}[config.law]


def full_scales(config: ControllerConfig) -> tuple[float, ...]:
    """(pressure, force, force rate, position, velocity, spool) full scales, SI, for input_fault."""
    lim = config.limits
    return (lim.pressure, lim.force, lim.force_rate, lim.position, lim.velocity, lim.spool)


def input_fault(scales: tuple[float, ...], s: SensorSample, f_ref: float, f_ref_rate: float) -> int:
    """FAULT_NONE when every input is finite and within its full scale (``full_scales``), else
    FAULT_OUT_OF_RANGE or FAULT_NOT_FINITE. Checked on the floats, so both laws fault alike."""
    p, f, rate, x, v, spool = scales
    if (abs(s.p_a) <= p and abs(s.p_b) <= p and abs(s.p_s) <= p and abs(s.p_t) <= p
            and abs(s.x_p) <= x and abs(s.v_p) <= v and abs(s.x_v) <= spool
            and abs(s.f_cell) <= f and abs(f_ref) <= f and abs(f_ref_rate) <= rate):
        return FAULT_NONE  # NaN fails every comparison, so it cannot pass here
    values = (*readings_of(s), f_ref, f_ref_rate)
    finite = all(math.isfinite(float(value)) for value in values)
    return FAULT_OUT_OF_RANGE if finite else FAULT_NOT_FINITE
