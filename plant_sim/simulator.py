"""The plant as a value you step: one bench (:class:`PlantSimulator`) or N at once (:class:`BatchPlant`).

Neither reads a clock: time is ``k * dt``, and the same inputs give the same bits. A
:class:`PlantSimulator` takes its supply pressure from a
:class:`~plant_sim.hydraulic_power.HydraulicPowerUnit` and lets a caller change its parameters
mid-run, keeping the state (the fault campaign: a specimen break, a leak, a stuck spool).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchio.bench_file import BenchParameters
from plant_sim.hydraulic_power import HydraulicPowerUnit
from plant_sim.model import (
    ARRAY,
    SCALAR,
    State,
    constants_of,
    friction_force,
    make_period_step,
    null_pressures,
    orifice_flows,
)

DEFAULT_DT = 1e-3  # s, one control period at 1 kHz


@dataclass(frozen=True, slots=True)
class PlantSample:
    """Everything the bench measures at one instant (table 2.1 plus x_v, flows and forces), SI."""

    t: float  # s
    x_p: float  # m, + to the left (seed fig. 4.1)
    v_p: float  # m/s
    u_v: float  # valve signal applied over the last period, normalised
    x_v: float  # spool position, normalised
    p_a: float  # Pa
    p_b: float  # Pa
    p_s: float  # Pa
    p_t: float  # Pa
    q_a: float  # m^3/s into chamber A, eq 4.8
    q_b: float  # m^3/s out of chamber B, eq 4.9
    f_l: float  # load force p_A A_A - p_B A_B, eq 4.25 [N]
    f_cell: float  # force between piston rod and specimen (F_ext of eq 4.12) [N]


def rest_state(bench: BenchParameters, x_p: float = 0.0, p_a: float | None = None,
               p_b: float | None = None) -> State:
    """At rest at x_p with the null pressures of eqs 4.35-4.36 at p_L = 0 unless given [Pa]."""
    null_a, null_b = null_pressures(bench)
    return (0.0, 0.0, x_p, 0.0, null_a if p_a is None else p_a, null_b if p_b is None else p_b)


class PlantSimulator:
    """One bench, stepped one control period at a time (pure-Python floats: fast for one bench).

    ``supply``: the power unit feeding the valve (default: one at "high", at its target, so the
    valve sees the bench's p_S); it is :attr:`supply`, to request levels or fail it.
    """

    def __init__(self, bench: BenchParameters, *, dt: float = DEFAULT_DT, state: State | None = None,
                 supply: HydraulicPowerUnit | None = None):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt = dt
        self.supply = HydraulicPowerUnit(bench) if supply is None else supply
        self._spool_stuck = False
        self.set_bench(bench)
        self.state: State = rest_state(bench) if state is None else tuple(float(v) for v in state)
        self.k = 0
        self._u_v = 0.0
        self._p_s = self.supply.p_s
        self._f_in = 0.0

    @property
    def spool_stuck(self) -> bool:
        return self._spool_stuck

    def set_bench(self, bench: BenchParameters) -> None:
        """Use ``bench``'s parameters from the next period on; state, time and supply are kept.

        E.g. a specimen break: ``bench.replace(k_s=0.0, b_p=0.0)``; a leak: a larger ``c_le``,
        ``c_a_ext`` or ``c_b_ext``. The power unit keeps its own pressures (:attr:`supply`).
        """
        self.bench = bench
        self._rebuild()

    def set_spool_stuck(self, stuck: bool) -> None:
        """Stick the spool where it is (x_v held, v_v = 0, whatever u_v), or release it."""
        self._spool_stuck = bool(stuck)
        self._rebuild()

    def _rebuild(self) -> None:
        self._consts = constants_of(self.bench, spool_stuck=self._spool_stuck)
        self._step = make_period_step(self._consts, SCALAR)

    @property
    def t(self) -> float:
        return self.k * self.dt

    def step(self, u_v: float, *, p_s: float | None = None, f_ext: float = 0.0) -> PlantSample:
        """Hold u_v (clamped to +-1; NaN counts as 0, a dead valve driver) for one period dt.

        The valve sees the power unit's p_S over the period (its mean, see
        :meth:`HydraulicPowerUnit.step`), or ``p_s`` [Pa] when given (an imposed supply profile;
        the unit still advances, so its time stays k dt). A non-finite supply pressure or external
        force is refused (ValueError), state and supply untouched.
        """
        u_v = 0.0 if u_v != u_v else min(max(float(u_v), -1.0), 1.0)
        imposed = None if p_s is None else float(p_s)
        f_ext = float(f_ext)
        if not ((imposed is None or math.isfinite(imposed)) and math.isfinite(f_ext)):
            raise ValueError(f"plant inputs must be finite: p_s={imposed!r} Pa, f_ext={f_ext!r} N")
        held = self.supply.step(self.dt)
        if imposed is not None:
            held = imposed
        self._u_v = u_v
        self._f_in = f_ext
        self.state = self._step(self.state, u_v, held, f_ext, self.dt)
        self._p_s = self.supply.p_s if imposed is None else imposed
        self.k += 1
        return self.sample()

    def sample(self) -> PlantSample:
        """The measurements at the current instant."""
        b = self.bench
        x_v, _, x_p, v_p, p_a, p_b = self.state
        q_a, q_b = orifice_flows(x_v, p_a, p_b, self._p_s, b.p_t, b.k_v, b.k_vb, b.dp_laminar)
        f_cell = self._f_in - b.k_s * x_p - b.b_p * v_p
        return PlantSample(
            t=self.t, x_p=x_p, v_p=v_p, u_v=self._u_v, x_v=x_v, p_a=p_a, p_b=p_b,
            p_s=self._p_s, p_t=b.p_t, q_a=q_a, q_b=q_b,
            f_l=p_a * b.area_a - p_b * b.area_b, f_cell=f_cell,
        )

    def friction(self) -> float:
        """Friction force at the current velocity, eq 4.14 [N]."""
        return friction_force(self.state[3], self.bench)


class BatchPlant:
    """N benches (e.g. the seed's beta and b_v studies, section 5.1.3) in one vectorised numpy run.

    The equations are the very ones of :class:`PlantSimulator` on numpy vectors; the sub-step
    count of a period is the largest any member needs.
    """

    def __init__(self, benches: list[BenchParameters], *, dt: float = DEFAULT_DT):
        if not benches:
            raise ValueError("a batch needs at least one bench")
        self.benches = list(benches)
        self.dt = dt
        self.set_spool_stuck(False)
        rest = [rest_state(b) for b in self.benches]
        self.state: State = tuple(np.array(col, dtype=float) for col in zip(*rest))
        self.k = 0
        self._p_s = np.array([b.p_s for b in self.benches])

    def __len__(self) -> int:
        return len(self.benches)

    def set_spool_stuck(self, stuck) -> None:
        """Stick (True) or release (False) the spool of every member, or per member (length N)."""
        stuck = np.broadcast_to(np.asarray(stuck, dtype=bool), (len(self.benches),))
        self._consts = constants_of(self.benches, spool_stuck=stuck)
        self._step = make_period_step(self._consts, ARRAY)

    def step(self, u_v, *, p_s=None, f_ext=0.0) -> State:
        """Advance all members by dt; u_v, p_s, f_ext are scalars or length-N vectors.

        NaN valve signals count as 0; a non-finite p_s or f_ext is refused (ValueError).
        """
        u_v = np.clip(np.nan_to_num(np.asarray(u_v, dtype=float), nan=0.0), -1.0, 1.0)
        p_s = self._p_s if p_s is None else np.asarray(p_s, dtype=float)
        f_ext = np.asarray(f_ext, dtype=float)
        if not (np.all(np.isfinite(p_s)) and np.all(np.isfinite(f_ext))):
            raise ValueError("plant inputs must be finite: a supply pressure or external force is not")
        self.state = self._step(self.state, u_v, p_s, f_ext, self.dt)
        self.k += 1
        return self.state

    def load_force(self) -> np.ndarray:
        """F_L = p_A A_A - p_B A_B of every member [N]."""
        _, _, _, _, p_a, p_b = self.state
        return p_a * self._consts.area_a - p_b * self._consts.area_b
