"""SI <-> the DBC's engineering units: the one edge where bar, mm, kN, % and V appear.

Each unit converts by ONE multiplication or division by an exact integer (deg: by 180 / pi), so
every conversion is a single correctly rounded float operation (0.35 m -> 350.0 mm exactly,
400 bar -> 4e7 Pa).
The unit is read from the DBC signal, so a unit changed there stays consistent here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Unit:
    """A DBC unit: ``dbc = si * per_si``, ``si = dbc / per_si``; or the inverse with ``si_per``."""

    name: str
    per_si: float = 1  # DBC units per SI unit (mm per m, % per 1, deg per rad)
    si_per: int = 1  # SI units per DBC unit (Pa per bar, N per kN)

    def to_dbc(self, si: float) -> float:
        if self.per_si != 1:
            return si * self.per_si
        if self.si_per != 1:
            return si / self.si_per
        return si

    def to_si(self, dbc: float) -> float:
        dbc = float(dbc)
        if self.per_si != 1:
            return dbc / self.per_si
        if self.si_per != 1:
            return dbc * self.si_per
        return dbc


UNITS = {
    "bar": Unit("bar", si_per=100_000),  # Pa
    "mm": Unit("mm", per_si=1000),  # m
    "mm/s": Unit("mm/s", per_si=1000),  # m/s
    "kN": Unit("kN", si_per=1000),  # N
    "%": Unit("%", per_si=100),  # normalised spool position [-]
    "V": Unit("V", per_si=10),  # valve driver input: +-10 V full scale = normalised u_v +-1
    "deg": Unit("deg", per_si=180.0 / math.pi),  # rad
    "Hz": Unit("Hz"),
    "s": Unit("s"),
    "us": Unit("us", per_si=1_000_000),  # s
    "": Unit(""),
}


def unit_of(name: str | None) -> Unit:
    """The :class:`Unit` of a DBC unit string (None, '' = dimensionless); ValueError if unknown."""
    try:
        return UNITS[name or ""]
    except KeyError:
        raise ValueError(f"DBC unit {name!r} has no SI conversion "
                         f"(known: {sorted(UNITS)})") from None
