"""The force loop: one pure control step at a fixed T_s, every law of the seed in one place.

Laws (``ControllerConfig.law``):
- ``pi``: u_v = (kp + ki/s) e on the force error (eq 5.12, table 5.2).
- ``comp1`` / ``comp2``: flow PI G_cq (table 6.1 structure, gains of GAINS.md) gives Q_A,ref;
  the valve compensator of eq 6.1 (piston-side pressure) or eq 6.2 (load pressure, sigma-matched)
  turns it into u_v.
- ``ff`` (beyond the seed): compensator 1 behind Q_ref = Q_ff + PI, Q_ff the flow the reference
  asks for: eq 4.31 solved for Q_A, Q_ff = -A_A v_p + dF_ref/dt / (A_A C_H(x_p)) (``ff_model =
  "reduced"``), or its two-chamber form with the measured flow ratio Q_B/Q_A in place of eq
  4.30's alpha (``"chambers"``, the default); led by ``ff_lead`` to make up for the valve's lag.
  With ``kv_adaptation`` on, the compensator's k_vC is scaled by an online estimate of the real
  valve's k_v / k_vC (below).

Force feedback F = A_A (p_A - alpha p_B) (eqs 4.25, 5.1) or the load cell F_cell.

Anti-windup is back-calculation fed by the real saturation downstream. The integral includes the
current error (backward rule, C(z) = kp + ki T_s z/(z-1)); after the clamp it gets
T_s kt (u_sat - u_unsat). In the flow laws the saturation is the compensator's |u_v| <= 1, so
the flow PI is fed back the flow the saturated u_v corresponds to, Q_sat = sgn(u) k_vC sqrt(dp),
against the Q_ref it asked for. Under sustained saturation the integrator settles at
Q_sat - Q_ff - (kp - ki/kt) e (u_sat - (kp - ki/kt) e for the PI): bounded, and it leaves
saturation within a few samples of the error changing sign. A hard clamp backs this up: the
integrator never holds more than the valve's full-open output (|u| = 1, resp. the full-open flow
k_vC sqrt(dp) at this step's drop, so a branch switch cannot leave it beyond the new branch's).

The singularity: the compensator divides by sqrt(max(dp, dp_min)), so a drop at or below
dp_min (noise, dp < 0) gives a bounded u_v with the sign of Q_ref.

The k_v adaptation (law ``ff``, beyond the seed): if the valve passes theta times the flow
k_vC sqrt(dp) u_v the compensator assumes, a loop whose model is right needs Q_ref = Q_ff theta_hat
/ theta, theta_hat the estimate in use (the PI supplies the rest). The estimate is the least
squares fit of that line over the recent samples, theta_hat <- sum(theta_hat Q_ff^2) / sum(Q_ff
Q_ref), with forgetting (time constant ``time``) and a prior of one time constant at the gate flow
on the current estimate; it is updated only while the supervisor says ACTIVE (``adapting``), the
valve is not saturated and |Q_ff| >= ``min_flow`` k_vC sqrt(dp); it moves at most ``rate`` T_s
per step and stays in [ratio_min, ratio_max]. It survives a reset (it is the valve's, not the
run's); the fit restarts from it. Other errors that scale Q_ff (a wrong beta) are taken in too.

The step reads no clock, does no I/O, uses ``math`` only; the same input sequence gives the same
bits. A non-finite or out-of-range input is a latched fault: u_v = 0 and ``fault`` set until
:meth:`ForceController.reset`. Signs follow seed fig 4.1: u_v > 0 opens S->A and raises F_L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_py.controller_config import ControllerConfig
from firmware_py.law_contract import (  # the contract both laws implement (re-exported here)
    BRANCH_NONE,
    BRANCH_SUPPLY,
    BRANCH_TANK,
    FAULT_NONE,
    FAULT_NOT_FINITE,
    FAULT_OUT_OF_RANGE,
    ControlOutput,
    ForceLaw,
    SensorSample,
    faulted_output,
    full_scales,
    input_fault,
    law_gains,
)
from firmware_py.records import record_maker

__all__ = [
    "BRANCH_NONE", "BRANCH_SUPPLY", "BRANCH_TANK", "FAULT_NONE", "FAULT_NOT_FINITE", "FAULT_OUT_OF_RANGE",
    "ControlOutput", "FlowFeedForward", "ForceController", "ForceLaw", "SensorSample", "ValveCompensator",
    "faulted_output", "feedback_force", "full_scales", "input_fault", "law_gains",
]

# ControlOutput(u_v, u_unsat, f_fb, error, q_ref, q_ff, integrator, branch, saturated, fault), the
# same record built 3x faster: the step builds one per period.
_output = record_maker(ControlOutput)  # (..., fault, kv_ratio)


class ValveCompensator:
    """The inverse orifice: u_v = Q_ref / (k_vC sqrt(dp)), eqs 6.1 (comp 1) and 6.2 (comp 2).

    Compensator 1 uses the drop the piston-side flow sees: p_S - p_A on the supply branch,
    p_A - p_T on the tank branch. Compensator 2 uses the load pressure p_L = p_A - alpha p_B:
    its drop sigma^2 (p_S - p_L - alpha p_T) / (sigma^2 + alpha^3), resp.
    sigma^2 (alpha p_S + p_L - p_T) / (sigma^2 + alpha^3), is p_S - p_A (resp. p_A - p_T) of
    steady flow (eqs 4.35-4.44), so eq 6.2 is written in the same form as eq 6.1.
    ``constant_p_a`` (section 6.3.3) replaces the measured p_A. The drop is floored at dp_min.
    """

    __slots__ = ("k_vc", "alpha", "dp_min", "constant_p_a", "load_pressure", "_steady")

    def __init__(self, config: ControllerConfig, *, load_pressure: bool = False):
        self.k_vc = config.k_vc
        self.alpha = config.alpha
        self.dp_min = config.dp_min
        self.constant_p_a = config.constant_p_a
        self.load_pressure = load_pressure
        s2, a3 = config.sigma**2, config.alpha**3
        self._steady = s2 / (s2 + a3)  # sigma^2 / (sigma^2 + alpha^3), eqs 4.43-4.44

    def drop(self, branch: int, p_a: float, p_b: float, p_s: float, p_t: float) -> float:
        """The pressure drop [Pa] the compensator divides by, floored at dp_min."""
        if self.constant_p_a is not None:
            p_a = self.constant_p_a
        if self.load_pressure:
            p_l = p_a - self.alpha * p_b
            if branch >= 0:
                dp = self._steady * (p_s - p_l - self.alpha * p_t)
            else:
                dp = self._steady * (self.alpha * p_s + p_l - p_t)
        else:
            dp = p_s - p_a if branch >= 0 else p_a - p_t
        return dp if dp > self.dp_min else self.dp_min

    def full_open_flow(self, dp: float) -> float:
        """|Q| the compensator expects at |u_v| = 1 and drop dp (>= dp_min) [m^3/s]."""
        return self.k_vc * math.sqrt(dp)

    def command(self, q_ref: float, dp: float) -> float:
        """Unsaturated valve signal for Q_ref [m^3/s] at the (floored) drop dp [Pa]."""
        return q_ref / self.full_open_flow(dp)


class ForceController:
    """The force loop as an object with explicit, resettable state; see the module docstring."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.dt = config.dt
        self._flow_law = config.law != "pi"
        self._feed_forward = config.law == "ff"
        self._cell_feedback = config.feedback == "cell"
        self._switch = config.switch
        self._area_a = config.area_a
        self._alpha = config.alpha
        gains = law_gains(config)
        self._kp, self._ki, self._kt = gains.kp, gains.ki, gains.kt
        self.compensator = ValveCompensator(config, load_pressure=config.law == "comp2")
        # Feed-forward: chamber volumes V_A(x_p) = V_A0 - x_p A_A, V_B(x_p) = V_B0 + x_p A_B.
        self._v_a0, self._v_b0, self._area_b = config.v_a0, config.v_b0, config.area_b
        self._beta = config.beta
        self._x_end = config.stroke / 2.0
        self._lead_per_dt = config.ff_lead / config.dt
        self._two_chamber = config.ff_model == "chambers"
        self._sigma = config.sigma
        self._lim = full_scales(config)
        adapt = config.kv_adaptation
        self._adapt = self._feed_forward and adapt.enabled
        self._forget = 1.0 - config.dt / adapt.time
        self._adapt_step = adapt.rate * config.dt
        self._ratio_min, self._ratio_max, self._min_flow = adapt.ratio_min, adapt.ratio_max, adapt.min_flow
        gate = adapt.min_flow * self.compensator.k_vc * math.sqrt(config.p_s / 2.0)
        self._prior = gate * gate * adapt.time / config.dt  # one time constant of samples at the gate flow
        self.kv_ratio = 1.0  # k_v / k_vC estimate the compensator uses (1 without adaptation)
        self.adapting = True  # the supervisor clears it outside ACTIVE: the estimate is then frozen
        self.kv_updated = False  # the last step updated the estimate
        self.reset()

    def reset(self, f_measured: float = 0.0) -> None:
        """Clear integrator, previous valve signal and fault; f_measured [N] is the force at takeover.

        The integrator restarts at zero, so a reference that starts at f_measured (bumpless
        start) gives u_v = 0 on the first step with the piston at rest and no reference rate:
        the hold command of a zero-lapped valve. The feed-forward's lead restarts without a kick.
        """
        self.integrator = 0.0
        self.u_prev = 0.0
        self._q_model_prev = None  # the first step after a reset seeds it (no derivative kick)
        self._fit_den = self._prior  # the k_v fit restarts from the estimate held
        self._fit_num = self.kv_ratio * self._prior
        self.fault = FAULT_NONE if math.isfinite(f_measured) else FAULT_NOT_FINITE

    def step(self, sample: SensorSample, f_ref: float, f_ref_rate: float = 0.0) -> ControlOutput:
        """One period: the sample and the reference F_ref [N] (its rate [N/s]) -> u_v and info."""
        if self.fault:
            return faulted_output(self.fault)
        fault = input_fault(self._lim, sample, f_ref, f_ref_rate)
        if fault:
            self.fault = fault
            self.u_prev = 0.0
            return faulted_output(fault)

        f_fb = sample.f_cell if self._cell_feedback else self._area_a * (sample.p_a - self._alpha * sample.p_b)
        error = f_ref - f_fb
        if self._flow_law:
            return self._flow_step(sample, f_ref, f_ref_rate, f_fb, error)

        # Force PI, eq 5.12, back-calculation through the +-1 clamp.
        integral = self.integrator + self.dt * self._ki * error
        u_unsat = self._kp * error + integral
        u_v = 1.0 if u_unsat > 1.0 else (-1.0 if u_unsat < -1.0 else u_unsat)
        integrator = integral + self.dt * self._kt * (u_v - u_unsat)
        self.integrator = 1.0 if integrator > 1.0 else (-1.0 if integrator < -1.0 else integrator)
        self.u_prev = u_v
        return _output(u_v, u_unsat, f_fb, error, 0.0, 0.0, self.integrator, BRANCH_NONE, u_v != u_unsat, FAULT_NONE,
                       1.0)

    def _flow_step(self, s: SensorSample, f_ref: float, f_ref_rate: float, f_fb: float,
                   error: float) -> ControlOutput:
        """Flow PI (table 6.1) [+ feed-forward, eq 4.31] -> compensator (eq 6.1/6.2/6.7)."""
        if self._switch == "spool":
            branch = BRANCH_SUPPLY if s.x_v >= 0.0 else BRANCH_TANK
        elif self._switch == "valve":
            branch = BRANCH_SUPPLY if self.u_prev >= 0.0 else BRANCH_TANK
        else:  # "reference", eq 6.7
            branch = BRANCH_SUPPLY if f_ref >= 0.0 else BRANCH_TANK
        comp = self.compensator
        dp = comp.drop(branch, s.p_a, s.p_b, s.p_s, s.p_t)
        q_ff = 0.0
        if self._feed_forward:
            if self._two_chamber:
                q_model = self.feed_forward(s.x_p, s.v_p, f_ref_rate, self.flow_ratio(branch, dp, s))
            else:
                q_model = self.feed_forward(s.x_p, s.v_p, f_ref_rate)
            q_prev = q_model if self._q_model_prev is None else self._q_model_prev
            q_ff = q_model + self._lead_per_dt * (q_model - q_prev)  # lead over the valve's lag
            self._q_model_prev = q_model
        integral = self.integrator + self.dt * self._ki * error
        q_ref = q_ff + self._kp * error + integral

        q_nominal = comp.k_vc * math.sqrt(dp)  # comp.full_open_flow(dp)
        kv_ratio = self.kv_ratio
        q_full = kv_ratio * q_nominal  # the flow the valve is estimated to pass fully open
        u_unsat = q_ref / q_full
        if u_unsat > 1.0:
            u_v, q_sat = 1.0, q_full
        elif u_unsat < -1.0:
            u_v, q_sat = -1.0, -q_full
        else:
            u_v, q_sat = u_unsat, q_ref
        integrator = integral + self.dt * self._kt * (q_sat - q_ref)
        self.integrator = q_full if integrator > q_full else (-q_full if integrator < -q_full else integrator)
        self.u_prev = u_v
        self.kv_updated = (self._adapt and self.adapting and u_v == u_unsat
                           and abs(q_ff) >= self._min_flow * q_nominal)
        if self.kv_updated:
            self._fit_kv_ratio(q_ff, q_ref)
        return _output(u_v, u_unsat, f_fb, error, q_ref, q_ff, self.integrator, branch, u_v != u_unsat, FAULT_NONE,
                       kv_ratio)

    def _fit_kv_ratio(self, q_ff: float, q_ref: float) -> None:
        """One sample into the k_v / k_vC fit (module docstring); the estimate moves towards it."""
        w = self._forget
        self._fit_num = w * self._fit_num + self.kv_ratio * q_ff * q_ff
        self._fit_den = w * self._fit_den + q_ff * q_ref
        if self._fit_den <= 0.0:  # Q_ref against Q_ff: no fit to follow (a transient)
            return
        target = self._fit_num / self._fit_den
        target = self._ratio_max if target > self._ratio_max else (self._ratio_min if target < self._ratio_min
                                                                   else target)
        move = target - self.kv_ratio
        step = self._adapt_step
        self.kv_ratio += step if move > step else (-step if move < -step else move)

    def feed_forward(self, x_p: float, v_p: float, f_ref_rate: float,
                     flow_ratio: float | None = None) -> float:
        """The flow into chamber A [m^3/s] that makes dF_L/dt = dF_ref/dt at piston speed v_p.

        From eqs 4.19-4.20 (no leakage), dF_L/dt = A_A beta/V_A (Q_A + A_A v_p)
        + A_B beta/V_B (Q_B + A_B v_p) with Q_B = r Q_A, so
        Q_ff = (dF_ref/dt - v_p (A_A^2 beta/V_A + A_B^2 beta/V_B)) / (A_A beta/V_A + r A_B beta/V_B).
        With r = alpha (steady flow, eq 4.30; ``flow_ratio=None``) this is eq 4.31 solved for Q_A:
        Q_ff = -A_A v_p + dF_ref/dt / (A_A C_H(x_p)). V_A(x_p) = V_A0 - x_p A_A,
        V_B(x_p) = V_B0 + x_p A_B, x_p taken within the end stops.
        """
        x_p = self._x_end if x_p > self._x_end else (-self._x_end if x_p < -self._x_end else x_p)
        a_a, a_b = self._area_a, self._area_b
        stiff_a = self._beta / (self._v_a0 - x_p * a_a)  # beta / V_A [Pa/m^3]
        stiff_b = self._beta / (self._v_b0 + x_p * a_b)
        if flow_ratio is None:
            c_h = stiff_a + self._alpha**2 * stiff_b  # eq 4.31
            return -a_a * v_p + f_ref_rate / (a_a * c_h)
        return (f_ref_rate - v_p * (a_a * a_a * stiff_a + a_b * a_b * stiff_b)) / (
            a_a * stiff_a + flow_ratio * a_b * stiff_b)

    def flow_ratio(self, branch: int, dp_a: float, s: SensorSample) -> float:
        """r = Q_B / Q_A = sigma sqrt(dp_B / dp_A) at the measured pressures (eqs 4.8-4.9, one spool).

        dp_A is the compensator's (floored) drop; dp_B is p_B - p_T on the supply branch,
        p_S - p_B on the tank branch, floored at dp_min too.
        """
        dp_b = s.p_b - s.p_t if branch >= 0 else s.p_s - s.p_b
        dp_b = dp_b if dp_b > self.compensator.dp_min else self.compensator.dp_min
        return self._sigma * math.sqrt(dp_b / dp_a)


def feedback_force(sample: SensorSample, config: ControllerConfig) -> float:
    """The force the loop controls [N]: F_L = A_A (p_A - alpha p_B) (eq 4.25) or the load cell.

    The very expression of :meth:`ForceController.step` (which keeps it inline, with the
    constants in slots, for speed): a bumpless start from it gives the step's own feedback.
    """
    if config.feedback == "cell":
        return sample.f_cell
    return config.area_a * (sample.p_a - config.alpha * sample.p_b)
