"""The bench file: every physical parameter of the servo actuator, read once and validated.

A bench file is TOML with engineering units in the key names (bar, mm, l, l/min); this module is
the one edge where they become SI. ``extends = "other.toml"`` overlays a file on another one (the
matched valve of chapter 7 is the default bench with one key changed).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

BAR = 1e5  # Pa
MM = 1e-3  # m
LITRE = 1e-3  # m^3
L_PER_MIN = 1e-3 / 60.0  # m^3/s

DEFAULT_BENCH = Path(__file__).resolve().parent.parent / "benches" / "aau_back_to_back.toml"
MATCHED_VALVE_BENCH = DEFAULT_BENCH.parent / "matched_valve.toml"


class BenchFileError(ValueError):
    """A bench file that cannot be used; ``key`` names the offending ``section.key``."""

    def __init__(self, path: Path | str, key: str | None, problem: str):
        self.path = str(path)
        self.key = key
        self.problem = problem
        where = f"key '{key}': " if key else ""
        super().__init__(f"bench file {self.path}: {where}{problem}")


@dataclass(frozen=True)
class _Spec:
    """One bench-file key: where it lives, its SI field, scale to SI, and the physical range (SI)."""

    section: str
    key: str
    field: str
    scale: float
    low: float
    high: float
    low_open: bool = False  # True: value must be > low; False: >= low


_SPECS = (
    _Spec("cylinder", "piston_diameter_mm", "piston_diameter", MM, 0.0, 2.0, True),
    _Spec("cylinder", "rod_diameter_mm", "rod_diameter", MM, 0.0, 2.0, True),
    _Spec("cylinder", "stroke_mm", "stroke", MM, 0.0, 20.0, True),
    _Spec("cylinder", "chamber_volume_a_at_center_l", "v_a0", LITRE, 0.0, 1.0, True),
    _Spec("cylinder", "chamber_volume_b_at_center_l", "v_b0", LITRE, 0.0, 1.0, True),
    _Spec("mechanics", "moving_mass_kg", "mass", 1.0, 0.0, 1e7, True),
    _Spec("fluid", "bulk_modulus_bar", "beta", BAR, 0.0, 1e10, True),
    _Spec("fluid", "bulk_modulus_knee_bar", "beta_knee", BAR, 0.0, 1e9),
    _Spec("fluid", "cavitation_pressure_bar", "p_cavitation", BAR, 0.0, 1e5),
    _Spec("supply", "supply_pressure_bar", "p_s", BAR, 0.0, 1e9, True),
    _Spec("supply", "tank_pressure_bar", "p_t", BAR, 0.0, 1e8),
    _Spec("supply", "low_pressure_bar", "p_low", BAR, 0.0, 1e9, True),
    _Spec("supply", "power_time_constant_s", "tau_power", 1.0, 0.0, 1e3, True),
    _Spec("supply", "loss_time_constant_s", "tau_loss", 1.0, 0.0, 1e3, True),
    _Spec("friction", "viscous_n_s_per_m", "b_v", 1.0, 0.0, 1e9),
    _Spec("friction", "coulomb_n", "f_c", 1.0, 0.0, 1e8),
    _Spec("friction", "static_n", "f_s", 1.0, 0.0, 1e8),
    _Spec("friction", "tanh_velocity_m_s", "gamma", 1.0, 0.0, 10.0, True),
    _Spec("friction", "stribeck_velocity_m_s", "c_s", 1.0, 0.0, 10.0, True),
    _Spec("valve", "nominal_flow_l_min", "q_n", L_PER_MIN, 0.0, 1.0, True),
    _Spec("valve", "nominal_pressure_drop_bar", "dp_n", BAR, 0.0, 1e9, True),
    _Spec("valve", "natural_frequency_rad_s", "omega_v", 1.0, 0.0, 1e5, True),
    _Spec("valve", "damping", "zeta_v", 1.0, 0.0, 100.0, True),
    _Spec("valve", "slew_rate_per_s", "slew_rate", 1.0, 0.0, 1e6, True),
    _Spec("valve", "flow_path_ratio", "sigma", 1.0, 0.0, 100.0, True),
    _Spec("valve", "laminar_pressure_drop_bar", "dp_laminar", BAR, 0.0, 1e7, True),
    _Spec("leakage", "internal_m3_per_s_pa", "c_le", 1.0, 0.0, 1e-6),
    _Spec("leakage", "external_a_m3_per_s_pa", "c_a_ext", 1.0, 0.0, 1e-6),
    _Spec("leakage", "external_b_m3_per_s_pa", "c_b_ext", 1.0, 0.0, 1e-6),
    _Spec("load", "spring_n_per_m", "k_s", 1.0, 0.0, 1e12),
    _Spec("load", "damping_n_s_per_m", "b_p", 1.0, 0.0, 1e12),
)


@dataclass(frozen=True, kw_only=True)
class BenchParameters:
    """Physical parameters of the bench, SI units throughout (seed Appendix A, tables 4.1-4.2)."""

    piston_diameter: float  # D [m]
    rod_diameter: float  # d [m]
    stroke: float  # L [m]; end stops at +-L/2
    v_a0: float  # piston-side chamber volume at x_p = 0 [m^3]
    v_b0: float  # rod-side chamber volume at x_p = 0 [m^3]
    mass: float  # M_tot [kg]
    beta: float  # bulk modulus [Pa]
    beta_knee: float  # 0: constant beta; else beta(p) = beta (1 - 0.99 exp(-p/knee)) [Pa]
    p_cavitation: float  # absolute pressure floor [Pa]
    p_s: float  # supply pressure [Pa]
    p_t: float  # tank pressure [Pa]
    p_low: float  # the power unit's low (set-up) supply pressure, p_T < p_low <= p_S [Pa]
    tau_power: float  # time constant of the supply pressure following a level request [s]
    tau_loss: float  # time constant of the supply pressure decaying to p_T on a pump trip [s]
    b_v: float  # viscous friction [N s/m]
    f_c: float  # Coulomb friction [N]
    f_s: float  # static friction [N]
    gamma: float  # tanh velocity scale, eq 4.14 [m/s]
    c_s: float  # Stribeck velocity [m/s]
    q_n: float  # nominal flow [m^3/s]
    dp_n: float  # nominal pressure drop [Pa]
    omega_v: float  # valve natural frequency [rad/s]
    zeta_v: float  # valve damping [-]
    slew_rate: float  # spool slew-rate limit [1/s]
    sigma: float  # flow-path ratio k_vB / k_vA, eq 4.24 [-]
    dp_laminar: float  # laminar transition of the orifice [Pa]
    c_le: float  # internal leakage coefficient, eq 4.10 [m^3/(s Pa)]
    c_a_ext: float  # external leakage A -> tank, Q = c_a_ext (p_A - p_T) [m^3/(s Pa)]
    c_b_ext: float  # external leakage B -> tank, Q = c_b_ext (p_B - p_T) [m^3/(s Pa)]
    k_s: float  # load spring [N/m]
    b_p: float  # load damper [N s/m]

    @property
    def area_a(self) -> float:
        """A_A = pi D^2 / 4 [m^2]."""
        return math.pi * self.piston_diameter**2 / 4.0

    @property
    def area_b(self) -> float:
        """A_B = pi (D^2 - d^2) / 4 [m^2]."""
        return math.pi * (self.piston_diameter**2 - self.rod_diameter**2) / 4.0

    @property
    def alpha(self) -> float:
        """Area ratio A_B / A_A, eq 4.23 [-]."""
        return self.area_b / self.area_a

    @property
    def k_v(self) -> float:
        """Valve constant k_vA = Q_N / sqrt(dp_N), eq 4.7 [m^3/(s sqrt(Pa))]."""
        return self.q_n / math.sqrt(self.dp_n)

    @property
    def k_vb(self) -> float:
        """Rod-side valve constant k_vB = sigma k_vA, eq 4.24."""
        return self.sigma * self.k_v

    @property
    def half_stroke(self) -> float:
        return self.stroke / 2.0

    def replace(self, **changes: float) -> "BenchParameters":
        """A copy with some fields changed, validated like a file."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(values)
        if unknown:
            raise ValueError(f"unknown bench parameter(s): {sorted(unknown)}")
        values.update(changes)
        bench = BenchParameters(**values)
        _check_geometry(bench, "<replace>")
        return bench


class PlantFactorError(BenchFileError):
    """A ``--plant-factor NAME=X`` that cannot be applied (exit 2 in the CLIs)."""

    def __init__(self, item: str, problem: str):
        super().__init__("--plant-factor", item, problem)
        ValueError.__init__(self, f"--plant-factor {item!r}: {problem}")


def parse_plant_factors(items: list[str] | tuple[str, ...]) -> dict[str, float]:
    """``["q_n=0.7", "beta=1.2"]`` -> ``{"q_n": 0.7, "beta": 1.2}``: factors on the bench's
    datasheet values (BenchParameters field names, dimensionless) that the plant gets and the
    controller does not: a real valve, fluid or load that differs from its datasheet."""
    names = {f.name for f in fields(BenchParameters)} - {"p_s", "p_t"}
    factors: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in names:
            raise PlantFactorError(item, f"expected NAME=FACTOR with NAME one of {', '.join(sorted(names))}")
        try:
            factor = float(text)
        except ValueError:
            raise PlantFactorError(item, f"the factor {text!r} is not a number") from None
        if not (math.isfinite(factor) and factor > 0.0):
            raise PlantFactorError(item, f"the factor must be finite and > 0, got {text!r}")
        factors[name] = factors.get(name, 1.0) * factor
    return factors


def with_factors(bench: BenchParameters, factors: dict[str, float]) -> BenchParameters:
    """``bench`` with each named parameter multiplied by its factor (validated like a file)."""
    if not factors:
        return bench
    try:
        return bench.replace(**{name: getattr(bench, name) * factor for name, factor in factors.items()})
    except (ValueError, BenchFileError) as exc:
        raise PlantFactorError(", ".join(f"{n}={f:g}" for n, f in factors.items()), str(exc)) from None


def _read_toml(path: Path, seen: tuple[Path, ...]) -> dict:
    if path in seen:
        raise BenchFileError(path, "extends", "files extend each other in a cycle")
    try:
        with path.open("rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError as exc:
        raise BenchFileError(path, None, "file not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise BenchFileError(path, None, f"not valid TOML ({exc})") from exc
    base_name = data.pop("extends", None)
    if base_name is None:
        return data
    if not isinstance(base_name, str):
        raise BenchFileError(path, "extends", "must be a file name (string)")
    base = _read_toml((path.parent / base_name).resolve(), seen + (path,))
    for section, table in data.items():
        if isinstance(table, dict) and isinstance(base.get(section), dict):
            base[section] = {**base[section], **table}
        else:
            base[section] = table
    return base


def load_bench(path: Path | str = DEFAULT_BENCH) -> BenchParameters:
    """Read and validate a bench file; raises :class:`BenchFileError` naming the bad key."""
    path = Path(path).resolve()
    data = _read_toml(path, ())
    known_sections = {spec.section for spec in _SPECS}
    for section, table in data.items():
        if section not in known_sections:
            raise BenchFileError(path, section, "unknown section")
        if not isinstance(table, dict):
            raise BenchFileError(path, section, "must be a table ([section])")
    known_keys = {(spec.section, spec.key) for spec in _SPECS}
    for section, table in data.items():
        for key in table:
            if (section, key) not in known_keys:
                raise BenchFileError(path, f"{section}.{key}", "unknown key (misspelt?)")

    values: dict[str, float] = {}
    for spec in _SPECS:
        name = f"{spec.section}.{spec.key}"
        table = data.get(spec.section, {})
        if spec.key not in table:
            raise BenchFileError(path, name, "missing")
        raw = table[spec.key]
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise BenchFileError(path, name, f"must be a number, got {type(raw).__name__} {raw!r}")
        value = float(raw) * spec.scale
        too_low = value <= spec.low if spec.low_open else value < spec.low
        if not math.isfinite(value) or too_low or value > spec.high:
            bound = ">" if spec.low_open else ">="
            raise BenchFileError(
                path, name,
                f"{raw!r} is not physical (must be {bound} {spec.low / spec.scale:g}"
                f" and <= {spec.high / spec.scale:g})",
            )
        values[spec.field] = value
    bench = BenchParameters(**values)
    _check_geometry(bench, path)
    return bench


def _check_geometry(bench: BenchParameters, path: Path | str) -> None:
    """Cross-key checks: a rod thinner than the piston, positive volumes at both end stops,
    p_T < p_low <= p_S."""
    if bench.rod_diameter >= bench.piston_diameter:
        raise BenchFileError(path, "cylinder.rod_diameter_mm", "must be smaller than the piston diameter")
    if bench.v_a0 - bench.area_a * bench.half_stroke <= 0.0:
        raise BenchFileError(
            path, "cylinder.chamber_volume_a_at_center_l",
            "chamber A would have no volume left at the end stop x_p = +L/2",
        )
    if bench.v_b0 - bench.area_b * bench.half_stroke <= 0.0:
        raise BenchFileError(
            path, "cylinder.chamber_volume_b_at_center_l",
            "chamber B would have no volume left at the end stop x_p = -L/2",
        )
    if bench.f_s < bench.f_c:
        raise BenchFileError(path, "friction.static_n", "static friction must be >= Coulomb friction")
    if bench.p_t >= bench.p_s:
        raise BenchFileError(path, "supply.tank_pressure_bar", "tank pressure must be below supply")
    if not bench.p_t < bench.p_low <= bench.p_s:
        raise BenchFileError(path, "supply.low_pressure_bar",
                             "the low pressure must be above tank and not above supply pressure")
