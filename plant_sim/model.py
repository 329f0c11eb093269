"""The nonlinear servo-actuator model of the seed's chapter 4, written once for floats and arrays.

State vector, in this order (SI):
    x_v  normalised spool position [-]        v_v  spool velocity [1/s]
    x_p  piston position [m] (+ to the left)   v_p  piston velocity [m/s]
    p_a  piston-side pressure [Pa]             p_b  rod-side pressure [Pa]

The equations are the seed's: orifice flows eqs 4.8-4.9 (4.21-4.22), leakage eq 4.10, spool eq 4.11
with the slew-rate limit of table 4.1, friction eq 4.14, load eq 4.15, motion eq 4.18, chambers
eqs 4.19-4.20. What the seed leaves open is decided here and said in ``MODEL.md``: the laminar
region of the orifice, inelastic end stops at +-L/2, the cavitation floor, the spool travel of +-1.
Two extensions serve the fault campaign: external leakage from each chamber to tank, and a stuck
spool (``spool_free`` = 0 multiplies the spool dynamics away).

The right-hand side is written against a small math namespace (``SCALAR`` for one bench in pure
Python floats, ``ARRAY`` for N benches as numpy vectors), so the single-run path and the
vectorised batch path are the same equations, not two copies.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Callable

import numpy as np

from benchio.bench_file import BenchParameters

State = tuple  # (x_v, v_v, x_p, v_p, p_a, p_b): floats, or numpy arrays of one shape

SCALAR = SimpleNamespace(
    sqrt=math.sqrt,
    tanh=math.tanh,
    exp=math.exp,
    abs=abs,
    copysign=math.copysign,
    minimum=min,
    maximum=max,
    select=lambda cond, a, b: a if cond else b,
    largest=lambda x: x,
)
ARRAY = SimpleNamespace(
    sqrt=np.sqrt,
    tanh=np.tanh,
    exp=np.exp,
    abs=np.abs,
    copysign=np.copysign,
    minimum=np.minimum,
    maximum=np.maximum,
    select=np.where,
    largest=lambda x: float(np.max(x)),
)

# Pressure-dependent bulk modulus: beta(p) = beta (1 - AIR_STIFFNESS_LOSS exp(-p / knee)); at
# 0 Pa 1 % of beta is left, so a chamber at the cavitation floor can still build pressure.
AIR_STIFFNESS_LOSS = 0.99

# RK4's real-axis stability limit is |h lambda| < 2.78; we keep a margin.
_RK4_STABLE_H_LAMBDA = 2.5
MIN_SUBSTEPS = 2
MAX_SUBSTEPS = 400


def null_pressures(bench: BenchParameters, p_l: float = 0.0, p_s: float | None = None) -> tuple[float, float]:
    """Chamber pressures (p_A, p_B) [Pa] of steady flow at load pressure p_L, eqs 4.35-4.36 (x_v >= 0)."""
    p_s = bench.p_s if p_s is None else p_s
    a, s2, p_t = bench.alpha, bench.sigma**2, bench.p_t
    den = s2 + a**3
    p_a = (a**3 * p_s + s2 * p_l + s2 * a * p_t) / den
    p_b = (a**2 * p_s - a**2 * p_l + s2 * p_t) / den
    return p_a, p_b


def signed_sqrt(dp, dp_laminar: float, ops=SCALAR):
    """sgn(dp) sqrt(|dp|) of eq 4.8, laminar (linear, same value at the edge) for |dp| < dp_laminar.

    The turbulent orifice law has an infinite slope at dp = 0, which no fixed-step integrator can
    follow; real orifices turn laminar there. Continuous, and Lipschitz with slope 1/sqrt(dp_laminar).
    """
    magnitude = ops.abs(dp)
    turbulent = ops.copysign(ops.sqrt(magnitude), dp)
    laminar = dp / math.sqrt(dp_laminar)
    return ops.select(magnitude >= dp_laminar, turbulent, laminar)


def orifice_flows(x_v, p_a, p_b, p_s, p_t, k_va, k_vb, dp_laminar: float, ops=SCALAR):
    """Valve flows (Q_A into chamber A, Q_B out of chamber B) [m^3/s], eqs 4.8-4.9.

    x_v >= 0 connects S->A and B->T; x_v < 0 connects A->T and S->B. The sign of each pressure
    drop is kept, so a chamber above supply pressure pushes flow back (eq 4.8's sgn terms).
    """
    positive = x_v >= 0.0
    dp_a = ops.select(positive, p_s - p_a, p_a - p_t)
    dp_b = ops.select(positive, p_b - p_t, p_s - p_b)
    q_a = k_va * x_v * signed_sqrt(dp_a, dp_laminar, ops)
    q_b = k_vb * x_v * signed_sqrt(dp_b, dp_laminar, ops)
    return q_a, q_b


def friction_force(v_p, bench, ops=SCALAR):
    """Stribeck friction with the tanh regularisation of eq 4.14 [N]; opposes v_p."""
    stribeck = bench.f_c + (bench.f_s - bench.f_c) * ops.exp(-ops.abs(v_p) / bench.c_s)
    return ops.tanh(v_p / bench.gamma) * stribeck + bench.b_v * v_p


class Constants(SimpleNamespace):
    """The model's constants as plain attributes: floats for one bench, arrays for a batch."""


def constants_of(benches: BenchParameters | list[BenchParameters], *, spool_stuck=False) -> Constants:
    """Collect the constants the right-hand side needs (derived areas included).

    ``spool_stuck``: a bool, or one per member of a batch; a stuck spool stays where it is.
    """
    if isinstance(benches, BenchParameters):
        get = lambda name: getattr(benches, name)  # noqa: E731
    else:
        get = lambda name: np.array([getattr(b, name) for b in benches], dtype=float)  # noqa: E731
    names = (
        "area_a", "area_b", "v_a0", "v_b0", "mass", "beta", "beta_knee", "p_cavitation", "p_t",
        "b_v", "f_c", "f_s", "gamma", "c_s", "k_v", "k_vb", "omega_v", "zeta_v", "slew_rate",
        "c_le", "c_a_ext", "c_b_ext", "k_s", "b_p", "half_stroke",
    )
    consts = Constants(**{name: get(name) for name in names})
    # 1.0: the spool follows eq 4.11; 0.0: stuck (dx_v/dt = 0, v_v projected to 0).
    stuck = np.asarray(spool_stuck, dtype=bool)
    consts.spool_free = float(not stuck) if stuck.ndim == 0 else np.where(stuck, 0.0, 1.0)
    if not isinstance(benches, BenchParameters):
        for scalar_name in ("dp_laminar",):
            values = {getattr(b, scalar_name) for b in benches}
            if len(values) != 1:
                raise ValueError(f"a batch must share {scalar_name}")
    first = benches if isinstance(benches, BenchParameters) else benches[0]
    consts.dp_laminar = first.dp_laminar
    consts.pressure_dependent_beta = bool(np.any(np.asarray(get("beta_knee")) > 0.0))
    return consts


def _leaks_to_tank(c: Constants) -> bool:
    return bool(np.any(np.asarray(c.c_a_ext) != 0.0) or np.any(np.asarray(c.c_b_ext) != 0.0))


def _spool_may_stick(c: Constants) -> bool:
    return bool(np.any(np.asarray(c.spool_free) != 1.0))


def make_derivatives(c: Constants, ops=SCALAR) -> Callable:
    """Build f(state, u_v, p_s, f_in) -> d(state)/dt for the constants ``c`` (eqs 4.8-4.22).

    Inputs: u_v valve signal (normalised, clamped to +-1 by the caller), p_s supply pressure [Pa],
    f_in external force on the piston besides the specimen [N]. External leakage to tank
    (c_A,ext, c_B,ext) extends eq 4.10; ``c.spool_free`` = 0 freezes the spool (eq 4.11 times 0).
    """
    area_a, area_b, v_a0, v_b0, mass = c.area_a, c.area_b, c.v_a0, c.v_b0, c.mass
    beta, knee, p_cav, p_t = c.beta, c.beta_knee, c.p_cavitation, c.p_t
    k_va, k_vb, dp_lam, c_le = c.k_v, c.k_vb, c.dp_laminar, c.c_le
    c_a_ext, c_b_ext, free = c.c_a_ext, c.c_b_ext, c.spool_free
    leaky, sticks = _leaks_to_tank(c), _spool_may_stick(c)  # else skip the terms (speed, same bits)
    w2, two_zw, slew = c.omega_v**2, 2.0 * c.zeta_v * c.omega_v, c.slew_rate
    k_s, b_p, x_max = c.k_s, c.b_p, c.half_stroke
    varying_beta = c.pressure_dependent_beta
    if varying_beta:
        # beta(p) = beta (1 - 0.99 exp(-p / knee)); a member of a batch with knee = 0 keeps a
        # constant beta (its air fraction is 0), without dividing by its zero knee.
        air = AIR_STIFFNESS_LOSS * (np.asarray(knee) > 0.0)
        inv_knee = np.divide(1.0, knee, out=np.zeros_like(air), where=air > 0.0)
        if np.ndim(knee) == 0:
            air, inv_knee = float(air), float(inv_knee)
    select = ops.select

    def derivatives(s: State, u_v, p_s, f_in) -> State:
        x_v, v_v, x_p, v_p, p_a, p_b = s
        # Spool, eq 4.11, with the slew-rate limit acting on the spool velocity; stuck: free = 0.
        a_v = w2 * (u_v - x_v) - two_zw * v_v
        a_v = select(((v_v >= slew) & (a_v > 0.0)) | ((v_v <= -slew) & (a_v < 0.0)), 0.0, a_v)
        dx_v = v_v
        if sticks:
            dx_v, a_v = free * v_v, free * a_v
        # Flows, eqs 4.8-4.10.
        q_a, q_b = orifice_flows(x_v, p_a, p_b, p_s, p_t, k_va, k_vb, dp_lam, ops)
        q_le = c_le * (p_a - p_b)
        # Motion, eqs 4.14, 4.15, 4.18, with inelastic end stops.
        f_ext = f_in - k_s * x_p - b_p * v_p
        a_p = (p_b * area_b - p_a * area_a - friction_force(v_p, c, ops) + f_ext) / mass
        a_p = select(((x_p >= x_max) & (a_p > 0.0)) | ((x_p <= -x_max) & (a_p < 0.0)), 0.0, a_p)
        # Chambers, eqs 4.19-4.20, with the leakage of each chamber to tank (extending eq 4.10).
        if varying_beta:
            beta_a = beta * (1.0 - air * ops.exp(-p_a * inv_knee))
            beta_b = beta * (1.0 - air * ops.exp(-p_b * inv_knee))
        else:
            beta_a = beta_b = beta
        q_net_a = q_a - q_le + v_p * area_a
        q_net_b = q_le - q_b - v_p * area_b
        if leaky:
            q_net_a = q_net_a - c_a_ext * (p_a - p_t)
            q_net_b = q_net_b - c_b_ext * (p_b - p_t)
        dp_a = beta_a / (v_a0 - x_p * area_a) * q_net_a
        dp_b = beta_b / (v_b0 + x_p * area_b) * q_net_b
        dp_a = select((p_a <= p_cav) & (dp_a < 0.0), 0.0, dp_a)
        dp_b = select((p_b <= p_cav) & (dp_b < 0.0), 0.0, dp_b)
        return dx_v, a_v, v_p, a_p, dp_a, dp_b

    return derivatives


def make_constraints(c: Constants, ops=SCALAR) -> Callable:
    """Build g(state) -> state that applies the hard limits after each sub-step.

    Spool travel +-1 and slew rate (a stuck spool has no velocity); end stops at +-L/2
    (inelastic: the piston stops dead); chamber pressures not below the cavitation floor.
    """
    slew, x_max, p_cav, free = c.slew_rate, c.half_stroke, c.p_cavitation, c.spool_free
    sticks = _spool_may_stick(c)
    select, minimum, maximum = ops.select, ops.minimum, ops.maximum

    def constrain(s: State) -> State:
        x_v, v_v, x_p, v_p, p_a, p_b = s
        if sticks:
            v_v = free * v_v
        v_v = minimum(maximum(v_v, -slew), slew)
        v_v = select(((x_v >= 1.0) & (v_v > 0.0)) | ((x_v <= -1.0) & (v_v < 0.0)), 0.0, v_v)
        x_v = minimum(maximum(x_v, -1.0), 1.0)
        v_p = select(((x_p >= x_max) & (v_p > 0.0)) | ((x_p <= -x_max) & (v_p < 0.0)), 0.0, v_p)
        x_p = minimum(maximum(x_p, -x_max), x_max)
        return x_v, v_v, x_p, v_p, maximum(p_a, p_cav), maximum(p_b, p_cav)

    return constrain


def make_stiffness(c: Constants, ops=SCALAR) -> Callable:
    """Build lam(state, u_v, p_s, dt=0, rate=None) -> an upper estimate of the largest |eigenvalue| [1/s].

    Mechanical: viscous + tanh-friction slope at v = 0 over the mass; valve: 2 zeta omega;
    chambers: beta / V times the orifice slope at the smaller of the two possible pressure drops
    plus the leakage coefficients (internal and external); a stuck spool opens no further.
    Given the period dt and ``rate`` (the state derivative at ``state``), the estimate looks one
    period ahead: each drop is first reduced by what the chamber's pressure rate can take off it
    within dt, and when the piston reaches an end stop within dt, by the rate the piston's
    displacement flow would leave unbalanced once it stops. Without the look-ahead a chamber
    whose pressure runs onto p_S or p_T inside the period (right after an end-stop impact) is
    stepped with the gentle slope of the period's starting drop and locks into a spurious RK4
    cycle (it held p_B at 4.4 bar instead of p_T at the stop).
    """
    mech = (c.b_v + c.f_s / c.gamma + c.b_p) / c.mass
    valve = 2.0 * c.zeta_v * c.omega_v
    fixed = ops.maximum(mech, valve)
    lam_slope = 1.0 / math.sqrt(c.dp_laminar)
    x_max, area_a, area_b, p_t, beta = c.half_stroke, c.area_a, c.area_b, c.p_t, c.beta
    leak_a, leak_b, free = c.c_le + c.c_a_ext, c.c_le + c.c_b_ext, c.spool_free
    abs_, minimum, maximum, sqrt, select = ops.abs, ops.minimum, ops.maximum, ops.sqrt, ops.select

    def slope(drop):
        dp = maximum(drop, c.dp_laminar)
        return select(dp > c.dp_laminar, 0.5 / sqrt(dp), lam_slope)

    def stiffness(s: State, u_v, p_s, dt: float = 0.0, rate: State | None = None):
        x_v, _, x_p, v_p, p_a, p_b = s
        opening = maximum(abs_(x_v), free * minimum(abs_(u_v), 1.0))
        v_a = c.v_a0 - x_p * area_a
        v_b = c.v_b0 + x_p * area_b
        drop_a = minimum(abs_(p_s - p_a), abs_(p_a - p_t))
        drop_b = minimum(abs_(p_b - p_t), abs_(p_s - p_b))
        if rate is not None:
            x_next = x_p + v_p * dt
            stops = (x_next >= x_max) | (x_next <= -x_max)
            piston = select(stops, abs_(v_p) * beta, 0.0)
            drop_a = drop_a - dt * (abs_(rate[4]) + piston * area_a / v_a)
            drop_b = drop_b - dt * (abs_(rate[5]) + piston * area_b / v_b)
        lam_a = beta / v_a * (c.k_v * opening * slope(drop_a) + leak_a)
        lam_b = beta / v_b * (c.k_vb * opening * slope(drop_b) + leak_b)
        return ops.largest(maximum(fixed, maximum(lam_a, lam_b)))

    return stiffness


def substeps_for(lam: float, dt: float) -> int:
    """RK4 sub-steps per period dt that keep h * lam inside the stability region."""
    n = math.ceil(dt * lam / _RK4_STABLE_H_LAMBDA)
    return min(max(n, MIN_SUBSTEPS), MAX_SUBSTEPS)


def make_period_step(c: Constants, ops=SCALAR) -> Callable:
    """Build step(state, u_v, p_s, f_in, dt) -> state: one control period of classic RK4.

    Why RK4 with state-chosen sub-steps: the model is stiff only locally (the orifice slope near
    dp = 0, small volumes near the end stops, the tanh friction at v = 0). With the laminar orifice
    region the Jacobian is bounded, so an explicit method is stable once h |lambda| < 2.5. The
    sub-step count per period is computed from the state at the period's start and its
    derivative, looking one period ahead (a pure function of the state: deterministic), usually
    2 (h = 0.5 ms at 1 kHz) and more only where the model is stiff (``MODEL.md``). Fourth-order
    accuracy at that step is far better than a first- or second-order implicit method at the
    same cost, and a pure-Python Newton iteration on six states costs more per step than the 2-4
    explicit sub-steps it would save. The hard limits (spool travel, end stops,
    cavitation) are projections after each sub-step.
    """
    f = make_derivatives(c, ops)
    constrain = make_constraints(c, ops)
    stiffness = make_stiffness(c, ops)

    def step(s: State, u_v, p_s, f_in, dt: float) -> State:
        k1 = f(s, u_v, p_s, f_in)  # the first stage, and the pressure rates for the look-ahead
        n = substeps_for(stiffness(s, u_v, p_s, dt, k1), dt)
        h = dt / n
        h2, h6 = 0.5 * h, h / 6.0
        for i in range(n):
            x0, x1, x2, x3, x4, x5 = s
            if i:
                k1 = f(s, u_v, p_s, f_in)
            k2 = f((x0 + h2 * k1[0], x1 + h2 * k1[1], x2 + h2 * k1[2], x3 + h2 * k1[3],
                    x4 + h2 * k1[4], x5 + h2 * k1[5]), u_v, p_s, f_in)
            k3 = f((x0 + h2 * k2[0], x1 + h2 * k2[1], x2 + h2 * k2[2], x3 + h2 * k2[3],
                    x4 + h2 * k2[4], x5 + h2 * k2[5]), u_v, p_s, f_in)
            k4 = f((x0 + h * k3[0], x1 + h * k3[1], x2 + h * k3[2], x3 + h * k3[3],
                    x4 + h * k3[4], x5 + h * k3[5]), u_v, p_s, f_in)
            s = constrain((
                x0 + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                x1 + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                x2 + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
                x3 + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
                x4 + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
                x5 + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            ))
        return s

    return step
