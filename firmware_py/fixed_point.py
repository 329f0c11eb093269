"""The force law of firmware_py.force_loop in integer arithmetic, to port to a microcontroller as it is.

:class:`FixedPointForceController` has the float :class:`~firmware_py.force_loop.ForceController`'s
``reset``/``step`` and returns the same :class:`~firmware_py.force_loop.ControlOutput`. SI floats
become integers only at its boundary (the sample and the reference in ``step``, the configuration's
constants at construction); :meth:`FixedPointForceController.step_q` is the law on integers only.
Every signal has a fixed Q format (value = integer * 2^-frac; FIXED_POINT.md has the table):
pressures Pa Q0, forces N Q8, dF/dt N/s Q2, x_p m Q28, v_p m/s Q27, x_v Q28, u_v Q30, flows m^3/s
Q36 (the lead's state Q31), sqrt(dp) Q15, chamber volumes int64 Q48.

Constants are :class:`QConst` (an int32 mantissa in [2^30, 2^31) and a power-of-two exponent).
State is int32; products are 32 x 32 -> 64 bits (:func:`mul32`) except the back-calculation's and
the lead's 64 x 32 (:func:`mul_q64`); right shifts round to nearest (:func:`shr_round`); every
narrowing saturates (:func:`sat32`, :func:`sat64`). 1/sqrt(dp) is a 48-entry table and three
integer Newton steps (:func:`inv_sqrt`). The feed-forward, whose terms span many decades, is block
floating point in integers (``pf_*``: 31-bit mantissa, exponent).

Inputs are rounded to nearest (a spool position or reference within half an lsb of zero takes
the >= 0 branch, as the float law does at zero). The full-scale checks
(non-finite or beyond full scale: latched fault, u_v = 0) are the float law's, on the floats at the
boundary, so both variants fault on the same samples. A configuration whose full scales or
constants do not fit the formats is refused with a ConfigError naming the key.

FIXED_POINT_BOUND_U, its conditions and error budget: FIXED_POINT.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_py.controller_config import ConfigError, ControllerConfig
from firmware_py.law_contract import (
    BRANCH_NONE,
    BRANCH_SUPPLY,
    BRANCH_TANK,
    FAULT_NONE,
    FAULT_NOT_FINITE,
    ControlOutput,
    SensorSample,
    faulted_output,
    full_scales,
    input_fault,
    law_gains,
)

# The stated bound max |u_v(fixed) - u_v(float)| over the input ranges (FIXED_POINT.md).
FIXED_POINT_BOUND_U = 2e-5

# ---------------------------------------------------------------------------------------------
# Integer primitives. Python ints never overflow, so every helper that models a C operation
# saturates (or wraps) to the machine width explicitly, and says how it rounds.
# ---------------------------------------------------------------------------------------------

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
INT64_MIN = -(1 << 63)
INT64_MAX = (1 << 63) - 1


def sat32(x: int) -> int:
    """Clamp to the int32 range (C: the saturating narrow `__SSAT(x, 32)`)."""
    return INT32_MAX if x > INT32_MAX else INT32_MIN if x < INT32_MIN else x


def sat64(x: int) -> int:
    """Clamp to the int64 range."""
    return INT64_MAX if x > INT64_MAX else INT64_MIN if x < INT64_MIN else x


def wrap32(x: int) -> int:
    """Two's-complement wrap to int32 (what a plain C `(int32_t)` cast does on our targets)."""
    return ((x + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def add32(a: int, b: int) -> int:
    """Saturating int32 addition (C: `__QADD`)."""
    return sat32(a + b)


def sub32(a: int, b: int) -> int:
    """Saturating int32 subtraction (C: `__QSUB`)."""
    return sat32(a - b)


def add64(a: int, b: int) -> int:
    """Saturating int64 addition."""
    return sat64(a + b)


def shr_round(x: int, n: int) -> int:
    """x / 2^n rounded to nearest, ties toward +inf: `(x + (1 << (n-1))) >> n` (arithmetic shift).

    n <= 0 is a left shift (exact). The caller saturates the result to its width.
    """
    if n <= 0:
        return x << -n
    return (x + (1 << (n - 1))) >> n


def div_round(num: int, den: int) -> int:
    """num / den rounded to nearest, ties away from zero; den != 0. (C: sign-magnitude on `/`.)"""
    q = (abs(num) + (abs(den) >> 1)) // abs(den)
    return q if (num < 0) == (den < 0) else -q


def isqrt64(n: int) -> int:
    """floor(sqrt(n)) for 0 <= n < 2^64, bitwise (one result bit per iteration, no multiply)."""
    if n < 0:
        raise ValueError("isqrt64 of a negative number")
    root = 0
    bit = 1 << 62
    while bit > n:
        bit >>= 2
    while bit:
        if n >= root + bit:
            n -= root + bit
            root = (root >> 1) + bit
        else:
            root >>= 1
        bit >>= 2
    return root


def mul32(a: int, b: int) -> int:
    """Exact 32 x 32 -> 64-bit product (C: `(int64_t)a * b`); both operands are saturated to int32 first."""
    return sat32(a) * sat32(b)


# 1/sqrt(m) in Q29 at the middle of each of 48 buckets m in [0.25, 1), bucket width 1/64:
# entry i is isqrt64(2^65 // (2 (i + 16) + 1)) = floor(2^29 / sqrt((i + 16.5) / 64)).
INV_SQRT_TABLE_Q29 = (
    1057347856, 1026693557, 998559613, 972618566, 948599585, 926276468, 905458608, 885984104,
    867714428, 850530263, 834328202, 819018127, 804521086, 790767575, 777696136, 765252195,
    753387101, 742057327, 731223792, 720851297, 710908045, 701365222, 692196655, 683378503,
    674888999, 666708224, 658817908, 651201260, 643842818, 636728314, 629844563, 623179353,
    616721362, 610460069, 604385688, 598489102, 592761801, 587195840, 581783781, 576518661,
    571393949, 566403513, 561541591, 556802758, 552181909, 547674226, 543275165, 538980432,
)
INV_SQRT_NEWTON_STEPS = 3  # table error <= 1.6 %, then 3.7e-4, 2e-7, round-off (~2^-28)
_THREE_Q29 = 3 << 29


def inv_sqrt(x: int) -> tuple[int, int]:
    """1/sqrt(x) for an integer 1 <= x < 2^32, as (y, e) with 1/sqrt(x) = y * 2^-e, y in Q29 (1, 2].

    Normalise x by an even shift s to m = x 2^s / 2^30 in [0.25, 1), take y0 from the table, refine
    with Newton's y <- y (3 - m y^2) / 2 in integers; then 1/sqrt(x) = y 2^-29 2^-(30 - s)/2.
    Every product is 32 x 32 -> 64 bits; every shift rounds to nearest (shr_round).
    """
    if not 1 <= x < (1 << 32):
        raise ValueError(f"inv_sqrt needs 1 <= x < 2^32, got {x}")
    bits = x.bit_length()
    s = 30 - bits if (30 - bits) % 2 == 0 else 29 - bits
    m = x << s if s >= 0 else x >> -s  # Q30 in [2^28, 2^30); a right shift (s = -2) truncates
    y = INV_SQRT_TABLE_Q29[(m >> 24) - 16]
    for _ in range(INV_SQRT_NEWTON_STEPS):
        y2 = shr_round(mul32(y, y), 29)  # y^2, Q29, <= 2^31 (kept in 64 bits)
        my2 = shr_round(m * y2, 30)  # m y^2, Q29 (Q30 x Q29 < 2^61)
        y = shr_round(mul32(y, _THREE_Q29 - my2), 30)  # y (3 - m y^2) / 2, Q29
    return y, 29 + (30 - s) // 2


# ---------------------------------------------------------------------------------------------
# Constants and products in Q formats.
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class QConst:
    """A constant c = mant * 2^-exp, |mant| in [2^30, 2^31) (31 significant bits), or 0."""

    mant: int
    exp: int

    @classmethod
    def of(cls, value: float) -> "QConst":
        """The nearest QConst to a finite float (construction time: the boundary)."""
        if not math.isfinite(value):
            raise ValueError(f"constant must be finite, got {value!r}")
        if value == 0.0:
            return cls(0, 0)
        _, e2 = math.frexp(value)  # |value| = f 2^e2, f in [0.5, 1)
        exp = 31 - e2
        mant = round(math.ldexp(value, exp))  # |mant| in [2^30, 2^31]
        if abs(mant) == 1 << 31:
            mant, exp = mant >> 1, exp - 1
        return cls(mant, exp)

    @property
    def value(self) -> float:
        return math.ldexp(self.mant, -self.exp)


def mul_q(x: int, c: QConst, x_frac: int, out_frac: int) -> int:
    """x c, from Q(x_frac) to Q(out_frac): one 32 x 32 -> 64 product, one rounding shift; int64."""
    return sat64(shr_round(mul32(x, c.mant), x_frac + c.exp - out_frac))


def mul_q64(x: int, c: QConst, x_frac: int, out_frac: int) -> int:
    """As :func:`mul_q` for an int64 x: a 64 x 32 -> 96-bit product (two 32 x 32 partial products
    on a 32-bit core), rounded and saturated to int64."""
    return sat64(shr_round(sat64(x) * c.mant, x_frac + c.exp - out_frac))


def to_q(value: float, frac: int) -> int:
    """Boundary: a finite float to int32 Q(frac), round to nearest (ties up), saturated."""
    return sat32(math.floor(math.ldexp(value, frac) + 0.5))


def from_q(x: int, frac: int) -> float:
    """Boundary: Q(frac) integer to float (exact below 2^53)."""
    return math.ldexp(x, -frac)


# Q formats (fractional bits) of the signals; see the module docstring.
P_FRAC = 0  # Pa
F_FRAC = 8  # N
RATE_FRAC = 2  # N/s
X_FRAC = 28  # m
V_FRAC = 27  # m/s
XV_FRAC = 28  # spool, normalised
U_FRAC = 30  # valve signal, normalised
Q_FRAC = 36  # m^3/s
Q_MODEL_FRAC = 31  # m^3/s, the feed-forward's previous model flow (state of the lead): +-1 m^3/s
VOLW_FRAC = 48  # m^3, int64 (chamber volumes of the feed-forward)
SQRT_FRAC = 15  # sqrt(Pa)
DROP_EXTRA = 4  # extra fraction bits inside the compensator-2 drop, rounded once to Pa

ONE_U = 1 << U_FRAC
FLOW_MAX = INT32_MAX  # the flow state's range, Q36: 0.03125 m^3/s (1875 l/min)


def _refuse(key: str, problem: str) -> None:
    raise ConfigError(key, f"{problem} (fixed-point range, see firmware_py/FIXED_POINT.md)")


def check_fixed_point_ranges(config: ControllerConfig) -> None:
    """Raise ConfigError (naming the key) when a full scale or constant exceeds the Q formats, or
    when the configuration asks for what the integer law does not do (the k_v adaptation)."""
    if config.law == "ff" and config.kv_adaptation.enabled:
        raise ConfigError("gains.ff.kv_adaptation.enabled", "the fixed-point law has no k_v adaptation yet: "
                          "set it \"off\" or run the float law")
    lim = config.limits
    if lim.pressure > 5e8:
        _refuse("limits.pressure_bar", f"{lim.pressure / 1e5:g} bar > 5000 bar: drops would overflow int32 Pa")
    f_fb_max = max(lim.force, (config.area_a + config.area_b) * lim.pressure)
    if lim.force + f_fb_max > 8.0e6:
        _refuse("limits.force_kn", f"a force error up to {(lim.force + f_fb_max) / 1e3:g} kN > 8000 kN "
                "would overflow int32 N Q8")
    if lim.force_rate > 5e8:
        _refuse("limits.force_rate_kn_per_s", f"{lim.force_rate / 1e3:g} kN/s > 5e5 kN/s (int32 N/s Q2)")
    if lim.position > 7.9:
        _refuse("limits.position_mm", f"{lim.position * 1e3:g} mm > 7900 mm (int32 m Q28)")
    if lim.velocity > 15.9:
        _refuse("limits.velocity_m_s", f"{lim.velocity:g} m/s > 15.9 m/s (int32 m/s Q27)")
    if config.dp_min < 1.0:
        _refuse("compensator.dp_min_bar", f"{config.dp_min:g} Pa < 1 Pa, the pressure lsb")
    q_full_max = config.k_vc * math.sqrt(max(4.0 * lim.pressure, config.dp_min))
    if q_full_max > 0.9 * from_q(FLOW_MAX, Q_FRAC):
        _refuse("compensator.k_vc_ratio", f"full-open flow k_vC sqrt(dp) up to {q_full_max:g} m^3/s "
                "> 0.028 m^3/s (int32 m^3/s Q36)")


# Block floating point for the feed-forward, whose terms span many decades and whose relative error
# the lead multiplies: a value is (m, e) = m 2^e with |m| in [2^30, 2^31) (an int32 with 31
# significant bits; 0 is (0, 0)) and an integer exponent: CLZ and shifts on the target. Every
# operation is exact integer work followed by one rounding to nearest.

def pf_norm(x: int, e: int) -> tuple[int, int]:
    """x 2^e (x up to int64) in canonical form: |m| in [2^30, 2^31), rounded to nearest."""
    if x == 0:
        return 0, 0
    shift = abs(x).bit_length() - 31
    if shift <= 0:
        return x << -shift, e + shift
    m = shr_round(x, shift)
    if abs(m) == 1 << 31:  # rounded up to the next power of two
        m >>= 1
        shift += 1
    return m, e + shift


def pf(x: int, frac: int) -> tuple[int, int]:
    """A Q(frac) integer (up to int64) as block floating point."""
    return pf_norm(x, -frac)


def pf_mul(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    """a b: one 32 x 32 -> 64 product, rounded to 31 bits."""
    return pf_norm(mul32(a[0], b[0]), a[1] + b[1])


def pf_add(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    """a + b: the larger one's mantissa moved up to the smaller one's exponent (< 2^63), rounded."""
    if a[0] == 0 or b[0] == 0:
        return b if a[0] == 0 else a
    if a[1] < b[1]:
        a, b = b, a
    d = a[1] - b[1]
    if d > 32:  # |b| < 2^-32 |a|: below half an lsb of a's mantissa
        return a
    return pf_norm((a[0] << d) + b[0], b[1])


def pf_div(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    """a / b (b != 0): a's mantissa moved up 31 bits (< 2^62), one 64/32 division, rounded."""
    return pf_norm(div_round(a[0] << 31, b[0]), a[1] - 31 - b[1])


def pf_to_q(a: tuple[int, int], frac: int) -> int:
    """Back to a Q(frac) integer, rounded to nearest, saturated to int64."""
    return sat64(shr_round(a[0], -(a[1] + frac)))


_PF_MINUS_ONE = (-(1 << 30), -30)


def pf_const(c: "QConst") -> tuple[int, int]:
    return pf_norm(c.mant, -c.exp)


def _sqrt_q15(dp: int, y: int, e: int) -> int:
    """sqrt(dp) = dp / sqrt(dp) in Q15 from dp [Pa, < 2^31] and its inv_sqrt (y, e)."""
    return sat32(shr_round(mul32(dp, y), e - SQRT_FRAC))


# ---------------------------------------------------------------------------------------------
# The controller.
# ---------------------------------------------------------------------------------------------

class FixedPointForceController:
    """The float force loop's law in integers (Q formats in the module docstring).

    Same API as :class:`firmware_py.force_loop.ForceController`: ``reset(f_measured=0.0)``,
    ``step(sample, f_ref, f_ref_rate=0.0) -> ControlOutput`` (floats in and out), plus the integer
    state as attributes (``integrator_q``: Q30 for law "pi", Q36 m^3/s otherwise; ``u_prev_q``: Q30).
    """

    def __init__(self, config: ControllerConfig):
        check_fixed_point_ranges(config)
        self.config = config
        self.adapting = True  # the ForceLaw contract; this law adapts nothing
        self._flow_law = config.law != "pi"
        self._feed_forward = config.law == "ff"
        self._load_pressure = config.law == "comp2"
        self._cell_feedback = config.feedback == "cell"
        self._switch = config.switch
        gains = law_gains(config)
        self._kp = QConst.of(gains.kp)  # 1/N ("pi") or m^3/(s N)
        self._dt_ki = QConst.of(config.dt * gains.ki)  # T_s ki
        self._dt_kt = QConst.of(config.dt * gains.kt)  # T_s kt [-]
        alpha = config.alpha
        self._area_a = QConst.of(config.area_a)  # m^2
        self._area_b = QConst.of(config.area_b)  # m^2 (= alpha A_A: the float's A_A (p_A - alpha p_B))
        self._alpha = QConst.of(alpha)
        s2, a3 = config.sigma**2, alpha**3
        self._steady = QConst.of(s2 / (s2 + a3))  # eqs 4.43-4.44
        self._k_vc = QConst.of(config.k_vc)  # m^3/(s sqrt(Pa))
        self._inv_k_vc = QConst.of(1.0 / config.k_vc)
        self._dp_min = max(1, to_q(config.dp_min, P_FRAC))  # Pa
        self._p_a_const = None if config.constant_p_a is None else to_q(config.constant_p_a, P_FRAC)
        self._v_a0 = round(math.ldexp(config.v_a0, VOLW_FRAC))  # int64 Q48 m^3
        self._v_b0 = round(math.ldexp(config.v_b0, VOLW_FRAC))
        self._two_chamber = config.ff_model == "chambers"
        self._pf_alpha2 = pf_const(QConst.of(alpha * alpha))
        self._pf_inv_beta = pf_const(QConst.of(1.0 / config.beta))  # 1/Pa
        self._pf_area_a = pf_const(self._area_a)
        self._pf_area_b = pf_const(self._area_b)
        self._pf_minus_area_a = pf_const(QConst.of(-config.area_a))
        self._pf_area_a2 = pf_const(QConst.of(config.area_a**2))
        self._pf_area_b2 = pf_const(QConst.of(config.area_b**2))
        self._pf_sigma = pf_const(QConst.of(config.sigma))
        self._x_end = to_q(config.stroke / 2.0, X_FRAC)
        self._volumes_end = tuple(  # (V_A, V_B) at x_p = +L/2 and -L/2, int64 Q48 m^3
            (round(math.ldexp(config.v_a0 - x * config.area_a, VOLW_FRAC)),
             round(math.ldexp(config.v_b0 + x * config.area_b, VOLW_FRAC)))
            for x in (config.stroke / 2.0, -config.stroke / 2.0))
        self._lead_per_dt = QConst.of(config.ff_lead / config.dt)
        self._lim = full_scales(config)
        self.reset()

    # --- state ---------------------------------------------------------------------------------

    def reset(self, f_measured: float = 0.0) -> None:
        """Clear integrator, previous valve signal and fault (as the float law)."""
        self.integrator_q = 0
        self.u_prev_q = 0
        self.q_model_prev_q = None  # the feed-forward's previous Q_model (Q31); None: seed on next step
        self.fault = FAULT_NONE if math.isfinite(f_measured) else FAULT_NOT_FINITE

    # --- the boundary --------------------------------------------------------------------------

    def step(self, sample: SensorSample, f_ref: float, f_ref_rate: float = 0.0) -> ControlOutput:
        """One period, floats in and out; the law in between is :meth:`step_q` on integers."""
        if self.fault:
            return faulted_output(self.fault)
        fault = self._check(sample, f_ref, f_ref_rate)
        if fault:
            self.fault = fault
            self.u_prev_q = 0
            return faulted_output(fault)
        out = self.step_q(
            p_a=to_q(sample.p_a, P_FRAC), p_b=to_q(sample.p_b, P_FRAC),
            p_s=to_q(sample.p_s, P_FRAC), p_t=to_q(sample.p_t, P_FRAC),
            x_p=to_q(sample.x_p, X_FRAC), v_p=to_q(sample.v_p, V_FRAC),
            x_v=to_q(sample.x_v, XV_FRAC), f_cell=to_q(sample.f_cell, F_FRAC),
            f_ref=to_q(f_ref, F_FRAC), f_ref_rate=to_q(f_ref_rate, RATE_FRAC),
        )
        u_v, u_unsat, f_fb, error, q_ref, q_ff, branch = out
        i_frac = Q_FRAC if self._flow_law else U_FRAC
        return ControlOutput(
            u_v=from_q(u_v, U_FRAC), u_unsat=from_q(u_unsat, U_FRAC), f_fb=from_q(f_fb, F_FRAC),
            error=from_q(error, F_FRAC), q_ref=from_q(q_ref, Q_FRAC), q_ff=from_q(q_ff, Q_FRAC),
            integrator=from_q(self.integrator_q, i_frac), branch=branch,
            saturated=u_v != u_unsat, fault=FAULT_NONE, kv_ratio=1.0)

    def _check(self, s: SensorSample, f_ref: float, f_ref_rate: float) -> int:
        """The float law's full-scale check, on the floats: FAULT_NONE when every input fits."""
        return input_fault(self._lim, s, f_ref, f_ref_rate)

    # --- the law, integers only ----------------------------------------------------------------

    def step_q(self, *, p_a: int, p_b: int, p_s: int, p_t: int, x_p: int, v_p: int, x_v: int,
               f_cell: int, f_ref: int, f_ref_rate: int) -> tuple[int, int, int, int, int, int, int]:
        """The control law on Q-format integers -> (u_v Q30, u_unsat Q30, F_fb Q8, error Q8,
        Q_ref Q36, Q_ff Q36, branch). Updates integrator_q and u_prev_q."""
        if self._cell_feedback:
            f_fb = f_cell
        else:  # F_L = A_A p_A - A_B p_B, eq 4.25, both terms to Q8 N
            f_fb = sat32(mul_q(p_a, self._area_a, P_FRAC, F_FRAC) - mul_q(p_b, self._area_b, P_FRAC, F_FRAC))
        error = sub32(f_ref, f_fb)
        if self._flow_law:
            return self._flow_step_q(p_a, p_b, p_s, p_t, x_p, v_p, x_v, f_ref, f_ref_rate, f_fb, error)

        # Force PI, eq 5.12, back-calculation through the +-1 clamp (Q30).
        integral = add64(self.integrator_q, mul_q(error, self._dt_ki, F_FRAC, U_FRAC))
        u_unsat = add64(mul_q(error, self._kp, F_FRAC, U_FRAC), integral)
        u_v = _clamp(u_unsat, ONE_U)
        integrator = add64(integral, mul_q64(u_v - u_unsat, self._dt_kt, U_FRAC, U_FRAC))
        self.integrator_q = _clamp(integrator, ONE_U)
        self.u_prev_q = u_v
        return u_v, u_unsat, f_fb, error, 0, 0, BRANCH_NONE

    def _flow_step_q(self, p_a, p_b, p_s, p_t, x_p, v_p, x_v, f_ref, f_ref_rate, f_fb, error):
        """Flow PI (table 6.1) [+ feed-forward, eq 4.31] -> compensator (eqs 6.1, 6.2, 6.7)."""
        if self._switch == "spool":
            branch = BRANCH_SUPPLY if x_v >= 0 else BRANCH_TANK
        elif self._switch == "valve":
            branch = BRANCH_SUPPLY if self.u_prev_q >= 0 else BRANCH_TANK
        else:  # "reference", eq 6.7
            branch = BRANCH_SUPPLY if f_ref >= 0 else BRANCH_TANK
        dp = self._drop_q(branch, p_a, p_b, p_s, p_t)
        y, e = inv_sqrt(dp)
        q_ff = 0
        if self._feed_forward:  # Q_ff = Q_model + (lead / T_s) (Q_model - Q_model,prev)
            r = self._flow_ratio_pf(branch, dp, y, e, p_b, p_s, p_t) if self._two_chamber else None
            q_model = self._feed_forward_q(x_p, v_p, f_ref_rate, r)  # int64 Q36
            stored = sat32(shr_round(q_model, Q_FRAC - Q_MODEL_FRAC))  # the state: int32 Q31
            q_prev = q_model if self.q_model_prev_q is None else self.q_model_prev_q << (Q_FRAC - Q_MODEL_FRAC)
            q_ff = add64(q_model, mul_q64(q_model - q_prev, self._lead_per_dt, Q_FRAC, Q_FRAC))
            self.q_model_prev_q = stored
        integral = add64(self.integrator_q, mul_q(error, self._dt_ki, F_FRAC, Q_FRAC))
        q_ref = add64(add64(q_ff, mul_q(error, self._kp, F_FRAC, Q_FRAC)), integral)

        q_full = mul_q(_sqrt_q15(dp, y, e), self._k_vc, SQRT_FRAC, Q_FRAC)  # k_vC sqrt(dp), Q36
        # u = Q_ref / (k_vC sqrt(dp)) = Q_ref (1/sqrt(dp)) (1/k_vC): Q_ref y 2^-30 is Q(Q_FRAC - 30 + e).
        qy = sat32(shr_round(mul32(sat32(q_ref), y), 30))
        u_unsat = mul_q(qy, self._inv_k_vc, Q_FRAC - 30 + e, U_FRAC)
        if u_unsat > ONE_U:
            u_v, q_sat = ONE_U, q_full
        elif u_unsat < -ONE_U:
            u_v, q_sat = -ONE_U, -q_full
        else:
            u_v, q_sat = u_unsat, q_ref
        integrator = add64(integral, mul_q64(q_sat - q_ref, self._dt_kt, Q_FRAC, Q_FRAC))
        self.integrator_q = _clamp(integrator, q_full)  # never beyond this drop's full-open flow
        self.u_prev_q = u_v
        return u_v, u_unsat, f_fb, error, q_ref, q_ff, branch

    def _drop_q(self, branch: int, p_a: int, p_b: int, p_s: int, p_t: int) -> int:
        """The compensator's pressure drop [Pa], floored at dp_min (see ValveCompensator.drop)."""
        if self._p_a_const is not None:
            p_a = self._p_a_const
        if self._load_pressure:  # eq 6.2 as sigma^2/(sigma^2+alpha^3) (drop of eqs 4.43-4.44)
            x = DROP_EXTRA
            p_l = (p_a << x) - mul_q(p_b, self._alpha, P_FRAC, x)  # Q4 Pa
            if branch >= 0:
                inner = (p_s << x) - p_l - mul_q(p_t, self._alpha, P_FRAC, x)
            else:
                inner = mul_q(p_s, self._alpha, P_FRAC, x) + p_l - (p_t << x)
            dp = mul_q64(inner, self._steady, x, P_FRAC)  # inner needs > 32 bits at full scale
        else:
            dp = p_s - p_a if branch >= 0 else p_a - p_t
        return dp if dp > self._dp_min else self._dp_min

    def _feed_forward_q(self, x_p: int, v_p: int, f_ref_rate: int, r: tuple[int, int] | None) -> int:
        """Q_model [Q36], the flow into chamber A that makes dF_L/dt = dF_ref/dt (see
        ForceController.feed_forward), with both sides multiplied by V_A V_B / beta:

            Q = (dF/dt V_A V_B / beta - v_p (A_A^2 V_B + A_B^2 V_A)) / (A_A V_B + r A_B V_A)

        r = Q_B/Q_A measured (``"chambers"``), or r = alpha, which is eq 4.31 solved for Q_A:
        Q = -A_A v_p + dF/dt V_A V_B / (A_A beta (V_B + alpha^2 V_A)) (``"reduced"``).
        Volumes V_A = V_A0 - x_p A_A, V_B = V_B0 + x_p A_B (x_p within the end stops) in int64 Q48;
        the rest in block floating point (pf_*), the terms' range being many decades.
        """
        if x_p >= self._x_end:  # at or beyond an end stop: the volumes there (exact constants)
            v_a, v_b = self._volumes_end[0]
        elif x_p <= -self._x_end:
            v_a, v_b = self._volumes_end[1]
        else:
            v_a = self._v_a0 - mul_q(x_p, self._area_a, X_FRAC, VOLW_FRAC)  # Q48 m^3, > 0
            v_b = self._v_b0 + mul_q(x_p, self._area_b, X_FRAC, VOLW_FRAC)
        va, vb = pf(v_a, VOLW_FRAC), pf(v_b, VOLW_FRAC)
        rate = pf_mul(pf_mul(pf_mul(pf(f_ref_rate, RATE_FRAC), self._pf_inv_beta), va), vb)
        v = pf(v_p, V_FRAC)
        if r is None:
            den = pf_mul(self._pf_area_a, pf_add(vb, pf_mul(self._pf_alpha2, va)))
            q = pf_add(pf_div(rate, den), pf_mul(v, self._pf_minus_area_a))
        else:
            stiff = pf_add(pf_mul(self._pf_area_a2, vb), pf_mul(self._pf_area_b2, va))
            num = pf_add(rate, pf_mul(pf_mul(v, stiff), _PF_MINUS_ONE))
            den = pf_add(pf_mul(self._pf_area_a, vb), pf_mul(pf_mul(r, self._pf_area_b), va))
            q = pf_div(num, den)
        return pf_to_q(q, Q_FRAC)

    def _flow_ratio_pf(self, branch: int, dp_a: int, y_a: int, e_a: int, p_b: int, p_s: int,
                       p_t: int) -> tuple[int, int]:
        """r = Q_B / Q_A = sigma sqrt(dp_B) / sqrt(dp_A) (eqs 4.8-4.9), dp_B floored at dp_min:
        p_B - p_T on the supply branch, p_S - p_B on the tank branch. 1/sqrt(dp_A) = y_a 2^-e_a."""
        dp_b = p_b - p_t if branch >= 0 else p_s - p_b
        dp_b = dp_b if dp_b > self._dp_min else self._dp_min
        y_b, e_b = inv_sqrt(dp_b)
        sqrt_b = pf_mul(pf(dp_b, P_FRAC), pf_norm(y_b, -e_b))  # dp_B / sqrt(dp_B)
        return pf_mul(pf_mul(self._pf_sigma, sqrt_b), pf_norm(y_a, -e_a))


def quantise_inputs(sample: SensorSample, f_ref: float, f_ref_rate: float) -> tuple[SensorSample, float, float]:
    """The inputs as the integer law sees them, back in SI floats (the boundary's rounding only).

    The float law fed these is the oracle of FIXED_POINT_BOUND_U: the difference that remains is
    the integer arithmetic's, not the input grid's (FIXED_POINT.md, error budget).
    """
    def near(x: float, frac: int) -> float:
        return from_q(to_q(x, frac), frac)

    s = sample
    return (SensorSample(p_a=near(s.p_a, P_FRAC), p_b=near(s.p_b, P_FRAC), p_s=near(s.p_s, P_FRAC),
                         p_t=near(s.p_t, P_FRAC), x_p=near(s.x_p, X_FRAC), v_p=near(s.v_p, V_FRAC),
                         x_v=near(s.x_v, XV_FRAC), f_cell=near(s.f_cell, F_FRAC)),
            near(f_ref, F_FRAC), near(f_ref_rate, RATE_FRAC))


def _clamp(x: int, limit: int) -> int:
    """x clamped to [-limit, limit] (limit >= 0)."""
    return limit if x > limit else -limit if x < -limit else x


