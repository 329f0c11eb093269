"""A scipy ``solve_ivp`` reference of the plant: the same equations, integrated to tight tolerances.

The right-hand side is :func:`plant_sim.model.make_derivatives` with ``SCALAR`` ops, so the
reference and :class:`plant_sim.simulator.PlantSimulator` solve the very same equations (eqs
4.8-4.22) and differ only in the integrator. The valve signal, supply pressure and external force
are held over each control period (zero-order hold), exactly as ``PlantSimulator.step`` holds
them: the integration restarts at every period boundary where an input changes, so no
integrator ever steps across a jump of the input. Runs of periods with identical inputs are
integrated in one call with the period grid as ``t_eval`` (the same thing, but faster).

What the reference does not do: the hard projections of ``make_constraints`` (the spool stopped
at +-1 and the piston stopped dead at +-L/2) are impulses a smooth ODE cannot express. A trace
that reaches them is refused (:class:`ReferenceDomainError`) instead of compared silently.
The slew-rate limit and the cavitation floor are in the derivatives themselves and are followed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.integrate import solve_ivp

from benchio.bench_file import BenchParameters
from plant_sim.model import SCALAR, State, constants_of, make_derivatives
from plant_sim.simulator import DEFAULT_DT, PlantSimulator, rest_state

RADAU_RTOL = 1e-9
# Absolute tolerances per state (x_v, v_v, x_p, v_p, p_a, p_b) in SI units: each far below what
# rtol 1e-9 asks of the state's typical size (x_v ~ 0.1, v_v ~ 10 1/s, x_p ~ 0.01 m,
# v_p ~ 0.01 m/s, pressures ~ 1e7 Pa).
RADAU_ATOL = (1e-12, 1e-9, 1e-13, 1e-12, 1e-3, 1e-3)
_DOMAIN_SLACK = 1e-9  # relative slack on |x_v| <= 1 and |x_p| <= L/2 before a trace is refused


class ReferenceDomainError(ValueError):
    """The run reached a hard limit (spool travel or end stop) that only the stepped plant models."""


@dataclass(frozen=True)
class Trace:
    """A run on the control grid: row k is the instant t = k dt (row 0 the initial state), SI."""

    t: np.ndarray  # s, shape (n + 1,)
    state: np.ndarray  # shape (n + 1, 6): x_v, v_v, x_p, v_p, p_a, p_b
    f_l: np.ndarray  # load force p_A A_A - p_B A_B, eq 4.25 [N], shape (n + 1,)
    evaluations: int = 0  # right-hand-side evaluations (0 for the stepped plant)


def _inputs(bench: BenchParameters, u_v, p_s, f_ext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-period input arrays, with the valve signal cleaned as ``PlantSimulator.step`` does."""
    u = np.asarray(u_v, dtype=float).reshape(-1)
    n = u.size
    u = np.clip(np.nan_to_num(u, nan=0.0), -1.0, 1.0)
    ps = np.broadcast_to(np.asarray(bench.p_s if p_s is None else p_s, dtype=float), (n,))
    fe = np.broadcast_to(np.asarray(f_ext, dtype=float), (n,))
    return u, ps, fe


def _load_force(bench: BenchParameters, state: np.ndarray) -> np.ndarray:
    return state[:, 4] * bench.area_a - state[:, 5] * bench.area_b


def solve_reference(
    bench: BenchParameters,
    u_v: Sequence[float],
    *,
    p_s: float | Sequence[float] | None = None,
    f_ext: float | Sequence[float] = 0.0,
    state: State | None = None,
    dt: float = DEFAULT_DT,
    method: str = "Radau",
    rtol: float = RADAU_RTOL,
    atol: float | Sequence[float] = RADAU_ATOL,
) -> Trace:
    """Integrate the model with ``solve_ivp`` over len(u_v) periods of zero-order-held inputs.

    u_v: valve signal per period (normalised); p_s: supply pressure [Pa] (None: the bench's);
    f_ext: external force [N]; scalars or one value per period. Raises ReferenceDomainError if
    the run reaches the spool travel or an end stop, RuntimeError if the solver fails.
    """
    u, ps, fe = _inputs(bench, u_v, p_s, f_ext)
    n = u.size
    f = make_derivatives(constants_of(bench), SCALAR)
    y = np.array(rest_state(bench) if state is None else state, dtype=float)
    out = np.empty((n + 1, 6))
    out[0] = y
    evaluations = 0
    k = 0
    while k < n:
        # Periods k .. j-1 share their inputs: one zero-order-hold segment.
        j = k + 1
        while j < n and u[j] == u[k] and ps[j] == ps[k] and fe[j] == fe[k]:
            j += 1
        inputs = (float(u[k]), float(ps[k]), float(fe[k]))
        t_grid = np.arange(k + 1, j + 1) * dt
        sol = solve_ivp(
            lambda _t, s, a=inputs: f(tuple(s), *a),
            (k * dt, j * dt), y, method=method, t_eval=t_grid, rtol=rtol, atol=atol,
        )
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp ({method}) failed at t = {k * dt:g} s: {sol.message}")
        out[k + 1:j + 1] = sol.y.T
        y = sol.y[:, -1]
        evaluations += sol.nfev
        k = j
    _check_domain(bench, out)
    return Trace(t=np.arange(n + 1) * dt, state=out, f_l=_load_force(bench, out), evaluations=evaluations)


def _check_domain(bench: BenchParameters, out: np.ndarray) -> None:
    if not np.all(np.isfinite(out)):
        raise ReferenceDomainError("the reference run produced a non-finite state")
    if np.max(np.abs(out[:, 0])) > 1.0 + _DOMAIN_SLACK:
        raise ReferenceDomainError("the spool reached its travel limit |x_v| = 1; no smooth reference exists")
    if np.max(np.abs(out[:, 2])) > bench.half_stroke * (1.0 + _DOMAIN_SLACK):
        raise ReferenceDomainError("the piston reached an end stop |x_p| = L/2; no smooth reference exists")


def radau_reference(bench: BenchParameters, u_v: Sequence[float], **kwargs) -> Trace:
    """The accuracy reference: Radau IIA (order 5, L-stable) at rtol 1e-9 (issue 2, section 4)."""
    return solve_reference(bench, u_v, method="Radau", rtol=RADAU_RTOL, atol=RADAU_ATOL, **kwargs)


def lsoda_run(bench: BenchParameters, u_v: Sequence[float], *, rtol: float, atol: float | Sequence[float],
              **kwargs) -> Trace:
    """The same run with LSODA (Adams/BDF switching) at the given tolerances, for speed comparisons."""
    return solve_reference(bench, u_v, method="LSODA", rtol=rtol, atol=atol, **kwargs)


def plant_run(
    bench: BenchParameters,
    u_v: Sequence[float],
    *,
    p_s: float | Sequence[float] | None = None,
    f_ext: float | Sequence[float] = 0.0,
    state: State | None = None,
    dt: float = DEFAULT_DT,
) -> Trace:
    """The same inputs through :class:`PlantSimulator`, on the same grid, for comparison."""
    u = np.asarray(u_v, dtype=float).reshape(-1)
    n = u.size
    ps = np.broadcast_to(np.asarray(bench.p_s if p_s is None else p_s, dtype=float), (n,))
    fe = np.broadcast_to(np.asarray(f_ext, dtype=float), (n,))
    plant = PlantSimulator(bench, dt=dt, state=state)
    out = np.empty((n + 1, 6))
    out[0] = plant.state
    for k in range(n):
        plant.step(float(u[k]), p_s=float(ps[k]), f_ext=float(fe[k]))
        out[k + 1] = plant.state
    return Trace(t=np.arange(n + 1) * dt, state=out, f_l=_load_force(bench, out))


def relative_error(trace: Trace, reference: Trace) -> float:
    """max |F_L - F_L,ref| over the range of F_L,ref (the 0.5 % criterion of issue 2, section 4)."""
    span = float(np.max(reference.f_l) - np.min(reference.f_l))
    if not span > 0.0 or not math.isfinite(span):
        raise ValueError("the reference load force has no range to compare against")
    return float(np.max(np.abs(trace.f_l - reference.f_l))) / span
