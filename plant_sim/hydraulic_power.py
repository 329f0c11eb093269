"""The hydraulic power unit: supply pressure p_S as a state the controller requests.

Levels (the DBC's PowerLevel): ``"off"`` (no pump: p_S -> p_T), ``"low"`` (the set-up pressure
``supply.low_pressure_bar``), ``"high"`` (the working pressure ``supply.supply_pressure_bar``, the
seed's p_S of Appendix A). p_S follows the requested level's target as a first-order lag,

    dp_S/dt = (p_target - p_S) / tau         tau = supply.power_time_constant_s

and, after :meth:`HydraulicPowerUnit.fail` (pump trip, supply line lost), decays to p_T with
tau = supply.loss_time_constant_s whatever is requested, until :meth:`~HydraulicPowerUnit.recover`.
The lag is stepped in closed form (exact for any dt), and a unit at its target stays there to
the bit: a bench that starts at "high" feeds the plant exactly the bench's p_S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from benchio.bench_file import BenchParameters

LEVELS = ("off", "low", "high")


@dataclass(frozen=True)
class SupplyParameters:
    """The power unit's pressures [Pa] and time constants [s], from the bench file's [supply]."""

    p_high: float
    p_low: float
    p_t: float
    tau_power: float
    tau_loss: float

    @classmethod
    def from_bench(cls, bench: BenchParameters) -> "SupplyParameters":
        return cls(p_high=bench.p_s, p_low=bench.p_low, p_t=bench.p_t,
                   tau_power=bench.tau_power, tau_loss=bench.tau_loss)

    def target(self, level: str) -> float:
        """The pressure a level settles at [Pa]."""
        return self.p_high if level == "high" else self.p_low if level == "low" else self.p_t


def _checked_level(level: str) -> str:
    if level not in LEVELS:
        raise ValueError(f"unknown power level {level!r}; expected one of {', '.join(LEVELS)}")
    return level


class HydraulicPowerUnit:
    """p_S as a first-order lag toward the requested level (or toward p_T while failed).

    ``level``: the initial level; the unit starts at its target (a pre-pressurised bench).
    """

    def __init__(self, bench: BenchParameters | SupplyParameters, *, level: str = "high"):
        self.parameters = (bench if isinstance(bench, SupplyParameters)
                           else SupplyParameters.from_bench(bench))
        self._level = _checked_level(level)
        self._failed = False
        self._p_s = self.parameters.target(level)

    @property
    def level(self) -> str:
        """The requested level (kept while failed; applies again on recovery)."""
        return self._level

    @property
    def failed(self) -> bool:
        return self._failed

    @property
    def p_s(self) -> float:
        """The supply pressure now [Pa]."""
        return self._p_s

    @property
    def target(self) -> float:
        """Where p_S is heading [Pa]: p_T while failed, else the requested level's pressure."""
        return self.parameters.p_t if self._failed else self.parameters.target(self._level)

    @property
    def time_constant(self) -> float:
        """The lag's time constant now [s]."""
        return self.parameters.tau_loss if self._failed else self.parameters.tau_power

    def request(self, level: str) -> None:
        """Ask for "off", "low" or "high" (ValueError for anything else)."""
        self._level = _checked_level(level)

    def fail(self) -> None:
        """Pump trip / supply loss: p_S decays to p_T with the loss time constant."""
        self._failed = True

    def recover(self) -> None:
        """End of the supply loss: p_S returns to the requested level with the normal lag."""
        self._failed = False

    def step(self, dt: float) -> float:
        """Advance one period of dt [s]; returns p_S to hold over that period [Pa].

        The returned value is the lag's exact mean over the period (so a ramp delivers the right
        pressure on average); :attr:`p_s` is then the value at the period's end:

            p(t0 + dt) = target + (p(t0) - target) e^(-dt/tau)
            mean       = target + (p(t0) - target) (tau/dt) (1 - e^(-dt/tau))
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        target = self.target
        gap = self._p_s - target
        if gap == 0.0:  # at the target: stays there (the common case, and the same bits)
            return target
        tau = self.time_constant
        decay = math.exp(-dt / tau)
        mean = target + gap * (-math.expm1(-dt / tau) * tau / dt)
        self._p_s = target + gap * decay
        return mean
