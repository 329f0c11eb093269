"""The force controller's configuration: law, rate, gains and what it knows of the bench, in SI.

Read once from ``controller.toml`` (engineering units in the key names, converted here, the one
edge where they become SI) and validated on every construction: a :class:`ControllerConfig` that
exists is usable. Any problem raises :class:`ConfigError` naming the TOML key (CLIs exit 2).

Why T_s = 1 ms by default, allowed 0.5..1 ms (1..2 kHz):
- the loops cross over at 10-20 Hz but must stay stable across the hydraulic resonance
  (25-50 Hz over the stroke) and the valve (60 Hz) with one sample of bus delay on top of the
  zero-order hold; at 500 Hz the seed's force PI goes unstable near x_p = +-0.3 m (GAINS.md);
- over a 1 Mbit/s CAN bus one cycle carries four frames (three sensor frames and the command,
  ~520 bit-times with worst-case stuffing): 53.6 % bus load at 1 kHz (``python -m hil busload``).
  Above 1 kHz the loop runs only in process or on a faster bus (2 kHz would need ~107 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from benchio.toml_schema import Key, check, flatten, read_toml
from firmware_py.amplitude_control import AmplitudeControlGains
from firmware_py.safety_config import SafetyConfig, safety_from_flat

BAR = 1e5  # Pa
MM = 1e-3  # m
LITRE = 1e-3  # m^3
L_PER_MIN = 1e-3 / 60.0  # m^3/s
KN = 1e3  # N

DEFAULT_CONTROLLER_CONFIG = Path(__file__).resolve().parent / "controller.toml"

LAWS = ("pi", "comp1", "comp2", "ff")
SWITCHES = ("spool", "valve", "reference")
FEEDBACKS = ("pressure", "cell")
FF_MODELS = ("chambers", "reduced")
DT_MIN = 0.5e-3  # s (2 kHz: the CAN bus ceiling)
DT_MAX = 1e-3  # s (1 kHz: below it the seed's force PI loses stability at the end stops)


class ConfigError(ValueError):
    """A controller configuration that cannot be used; ``key`` names the offending TOML key."""

    def __init__(self, key: str | None, problem: str, *, path: Path | str | None = None):
        self.key = key
        self.problem = problem
        self.path = None if path is None else str(path)
        where = f"{self.path}: " if self.path else ""
        what = f"key '{key}': " if key else ""
        super().__init__(f"controller config {where}{what}{problem}")


@dataclass(frozen=True, kw_only=True, slots=True)
class PIGains:
    """A PI's gains: output = (kp + ki / s) e; back-calculation of (saturated - unsaturated) at kt."""

    kp: float  # proportional gain [out/N]
    ki: float  # integral gain [out/(N s)]
    kt: float  # back-calculation tracking gain [1/s]


# The seed's flow PI G_cq (table 6.1), designed in continuous time. In the sampled loop it keeps
# GM 1.12 / PM 4 deg at 1 kHz without bus delay and is unstable with one sample of delay
# (GAINS.md): kept for reproducing the seed (scenarios *-seed-gains), never the default.
SEED_FLOW_PI = PIGains(kp=7.3e-8, ki=7.1e-6, kt=7.1e-6 / 7.3e-8)


@dataclass(frozen=True, kw_only=True, slots=True)
class KvAdaptation:
    """Law "ff": the online estimate of the valve constant's ratio k_v / k_vC (force_loop.py).

    The estimate scales the compensator's k_vC; it is updated only while ``enabled``, ACTIVE, not
    saturated and |Q_ff| >= ``min_flow`` of the full-open flow, follows a least-squares fit of
    time constant ``time``, moves at most ``rate`` per second and stays in [ratio_min, ratio_max].
    """

    enabled: bool = False
    time: float = 0.5  # forgetting time constant of the fit [s]
    min_flow: float = 0.05  # |Q_ff| / (k_vC sqrt(dp)) below which it is frozen [-]
    rate: float = 3.0  # largest change of the ratio per second [1/s]
    ratio_min: float = 0.5  # bounds of k_v / k_vC [-]
    ratio_max: float = 2.0


KV_ADAPTATION_KEYS = (
    Key("gains.ff.kv_adaptation.enabled", choices=("off", "on"), default="off"),
    Key("gains.ff.kv_adaptation.time_s", low=1e-3, high=100.0, default=0.5),
    Key("gains.ff.kv_adaptation.min_flow_fraction", low=0.0, high=1.0, low_open=True, default=0.05),
    Key("gains.ff.kv_adaptation.rate_per_s", low=0.0, high=100.0, low_open=True, default=3.0),
    Key("gains.ff.kv_adaptation.ratio_min", low=0.05, high=1.0, default=0.5),
    Key("gains.ff.kv_adaptation.ratio_max", low=1.0, high=20.0, default=2.0),
)


AMPLITUDE_CONTROL_KEYS = (
    Key("amplitude_control.gain", low=0.0, high=1.5, low_open=True, default=0.6),
    Key("amplitude_control.max_step_fraction", low=0.0, high=0.5, low_open=True, default=0.03),
    Key("amplitude_control.max_correction_fraction", low=0.0, high=1.0, low_open=True, default=0.3),
    Key("amplitude_control.new_segment_fraction", low=0.0, high=1.0, low_open=True, default=0.02),
    Key("amplitude_control.max_phase_step_deg", scale=math.pi / 180.0, low=0.0, high=math.pi / 2.0, low_open=True,
        default=5.0),
    Key("amplitude_control.max_phase_deg", scale=math.pi / 180.0, low=0.0, high=math.pi, low_open=True, default=60.0),
)


def amplitude_control_from_flat(flat: dict, fail) -> AmplitudeControlGains:
    """The amplitude controls' gains of a flattened controller file (``amplitude_control.*``)."""
    v = check(flat, AMPLITUDE_CONTROL_KEYS, fail, prefix="amplitude_control.")
    return AmplitudeControlGains(gain=v["amplitude_control.gain"], max_step=v["amplitude_control.max_step_fraction"],
                                 max_correction=v["amplitude_control.max_correction_fraction"],
                                 new_segment=v["amplitude_control.new_segment_fraction"],
                                 max_phase_step=v["amplitude_control.max_phase_step_deg"],
                                 max_phase=v["amplitude_control.max_phase_deg"])


def kv_adaptation_from_flat(flat: dict, fail) -> KvAdaptation:
    """The KvAdaptation of a flattened controller file (keys ``gains.ff.kv_adaptation.*``)."""
    v = {key.rsplit(".", 1)[1]: value for key, value in
         check(flat, KV_ADAPTATION_KEYS, fail, prefix="gains.ff.kv_adaptation.").items()}
    return KvAdaptation(enabled=v["enabled"] == "on", time=v["time_s"], min_flow=v["min_flow_fraction"],
                        rate=v["rate_per_s"], ratio_min=v["ratio_min"], ratio_max=v["ratio_max"])


@dataclass(frozen=True, kw_only=True, slots=True)
class SensorLimits:
    """Full scales [SI]; a sample or reference outside them is a latched fault (never clipped)."""

    pressure: float  # Pa
    force: float  # N
    force_rate: float  # N/s
    position: float  # m
    velocity: float  # m/s
    spool: float  # normalised


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """Everything the force loop needs, SI. Build with :func:`load_controller_config`."""

    law: str  # "pi" | "comp1" | "comp2" | "ff"
    switch: str  # compensator branch from "spool" x_v | "valve" previous u_v | "reference" F_ref
    feedback: str  # "pressure" (F_L, eq 4.25) | "cell" (F_cell)
    dt: float  # T_s [s]
    force_pi: PIGains  # law "pi": e [N] -> u_v [-]
    flow_pi: PIGains  # laws "comp1", "comp2": e [N] -> Q_ref [m^3/s]
    ff_pi: PIGains  # law "ff": e [N] -> Q_ref [m^3/s], in addition to Q_ff
    ff_lead: float  # law "ff": lead time of Q_ff, the valve's lag it makes up for [s]
    ff_model: str  # law "ff": "chambers" (measured Q_B/Q_A) | "reduced" (eq 4.31, Q_B = alpha Q_A)
    kv_adaptation: KvAdaptation = KvAdaptation()  # law "ff": the online k_v / k_vC estimate (off)
    amplitude_control: AmplitudeControlGains = AmplitudeControlGains()  # a program's peak / valley control
    k_vc_ratio: float  # k_vC / k_v, section 6.3.2 [-]
    dp_min: float  # smallest pressure drop the compensator divides by [Pa]
    constant_p_a: float | None  # section 6.3.3: fixed p_A for the compensator [Pa], None = measured
    area_a: float  # A_A [m^2]
    area_b: float  # A_B [m^2]
    stroke: float  # L [m]; end stops at +-L/2
    v_a0: float  # V_A0 [m^3]
    v_b0: float  # V_B0 [m^3]
    beta: float  # bulk modulus [Pa]
    q_n: float  # valve nominal flow [m^3/s]
    dp_n: float  # valve nominal pressure drop [Pa]
    sigma: float  # k_vB / k_vA, eq 4.24 [-]
    p_s: float  # nominal supply pressure [Pa] (gain design; the law uses the measured p_S)
    p_t: float  # nominal tank pressure [Pa] (gain design; the law uses the measured p_T)
    mass: float  # moving mass M [kg] (the supervisor's load-cell plausibility, eq 4.18)
    b_v: float  # viscous friction [N s/m] (eq 4.14, plausibility)
    f_c: float  # Coulomb friction [N]
    f_s: float  # static friction [N]
    gamma: float  # tanh velocity scale of eq 4.14 [m/s]
    c_s: float  # Stribeck velocity [m/s]
    omega_v: float  # valve natural frequency [rad/s] (the supervisor's spool model, eq 4.11)
    zeta_v: float  # valve damping [-]
    slew_rate: float  # spool slew-rate limit [1/s]
    limits: SensorLimits
    safety: SafetyConfig

    def __post_init__(self):
        _validate(self)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt

    @property
    def alpha(self) -> float:
        """A_B / A_A, eq 4.23."""
        return self.area_b / self.area_a

    @property
    def k_v(self) -> float:
        """Q_N / sqrt(dp_N), eq 4.7 [m^3/(s sqrt(Pa))]."""
        return self.q_n / math.sqrt(self.dp_n)

    @property
    def k_vc(self) -> float:
        """The compensator's valve constant k_vC = k_vc_ratio k_v, eq 6.1."""
        return self.k_vc_ratio * self.k_v

    def with_law(self, law: str) -> "ControllerConfig":
        """The same configuration with another control law (one of :data:`LAWS`)."""
        return self.with_changes(law=law)

    def with_changes(self, **changes) -> "ControllerConfig":
        """A validated copy with fields changed (SI, field names); unknown names raise ConfigError."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ConfigError(None, f"unknown controller setting(s): {sorted(unknown)}")
        return replace(self, **changes)

    def with_bench(self, bench) -> "ControllerConfig":
        """A copy that knows the given plant_sim BenchParameters exactly (geometry, valve, fluid)."""
        return self.with_changes(
            area_a=bench.area_a, area_b=bench.area_b, stroke=bench.stroke, v_a0=bench.v_a0, v_b0=bench.v_b0,
            beta=bench.beta, q_n=bench.q_n, dp_n=bench.dp_n, sigma=bench.sigma,
            p_s=bench.p_s, p_t=bench.p_t, mass=bench.mass, b_v=bench.b_v, f_c=bench.f_c, f_s=bench.f_s,
            gamma=bench.gamma, c_s=bench.c_s, omega_v=bench.omega_v, zeta_v=bench.zeta_v,
            slew_rate=bench.slew_rate,
        )


@dataclass(frozen=True)
class _Number:
    """One numeric TOML key: its SI attribute path, scale to SI and allowed range (SI)."""

    key: str  # "section.key" in the TOML
    attr: str  # "field" or "field.subfield"
    scale: float
    low: float
    high: float
    low_open: bool = True  # True: must be > low


_NUMBERS = (
    _Number("gains.pi.kp_per_n", "force_pi.kp", 1.0, 0.0, 1e-2, False),
    _Number("gains.pi.ki_per_n_s", "force_pi.ki", 1.0, 0.0, 1.0, False),
    _Number("gains.pi.tracking_per_s", "force_pi.kt", 1.0, 0.0, 1e4, False),
    _Number("gains.flow.kp_m3_s_per_n", "flow_pi.kp", 1.0, 0.0, 1e-4, False),
    _Number("gains.flow.ki_m3_s_per_n_s", "flow_pi.ki", 1.0, 0.0, 1e-2, False),
    _Number("gains.flow.tracking_per_s", "flow_pi.kt", 1.0, 0.0, 1e4, False),
    _Number("gains.ff.kp_m3_s_per_n", "ff_pi.kp", 1.0, 0.0, 1e-4, False),
    _Number("gains.ff.ki_m3_s_per_n_s", "ff_pi.ki", 1.0, 0.0, 1e-2, False),
    _Number("gains.ff.tracking_per_s", "ff_pi.kt", 1.0, 0.0, 1e4, False),
    _Number("gains.ff.lead_ms", "ff_lead", 1e-3, 0.0, 100e-3, False),
    _Number("compensator.k_vc_ratio", "k_vc_ratio", 1.0, 0.0, 100.0),
    _Number("compensator.dp_min_bar", "dp_min", BAR, 0.0, 100.0 * BAR),
    _Number("compensator.constant_p_a_bar", "constant_p_a", BAR, 0.0, 1000.0 * BAR, False),
    _Number("bench.piston_diameter_mm", "piston_diameter", MM, 0.0, 2.0),
    _Number("bench.rod_diameter_mm", "rod_diameter", MM, 0.0, 2.0, False),
    _Number("bench.stroke_mm", "stroke", MM, 0.0, 20.0),
    _Number("bench.chamber_volume_a_at_center_l", "v_a0", LITRE, 0.0, 1.0),
    _Number("bench.chamber_volume_b_at_center_l", "v_b0", LITRE, 0.0, 1.0),
    _Number("bench.bulk_modulus_bar", "beta", BAR, 0.0, 1e5 * BAR),
    _Number("bench.nominal_flow_l_min", "q_n", L_PER_MIN, 0.0, 1.0),
    _Number("bench.nominal_pressure_drop_bar", "dp_n", BAR, 0.0, 1e4 * BAR),
    _Number("bench.flow_path_ratio", "sigma", 1.0, 0.0, 100.0),
    _Number("bench.supply_pressure_bar", "p_s", BAR, 0.0, 1e4 * BAR),
    _Number("bench.tank_pressure_bar", "p_t", BAR, 0.0, 1e3 * BAR, False),
    _Number("bench.moving_mass_kg", "mass", 1.0, 0.0, 1e7),
    _Number("bench.viscous_friction_n_s_per_m", "b_v", 1.0, 0.0, 1e9, False),
    _Number("bench.coulomb_friction_n", "f_c", 1.0, 0.0, 1e8, False),
    _Number("bench.static_friction_n", "f_s", 1.0, 0.0, 1e8, False),
    _Number("bench.friction_tanh_velocity_m_s", "gamma", 1.0, 0.0, 10.0),
    _Number("bench.stribeck_velocity_m_s", "c_s", 1.0, 0.0, 10.0),
    _Number("bench.valve_natural_frequency_rad_s", "omega_v", 1.0, 0.0, 1e5),
    _Number("bench.valve_damping", "zeta_v", 1.0, 0.0, 100.0),
    _Number("bench.valve_slew_rate_per_s", "slew_rate", 1.0, 0.0, 1e6),
    _Number("limits.pressure_bar", "limits.pressure", BAR, 0.0, 1e5 * BAR),
    _Number("limits.force_kn", "limits.force", KN, 0.0, 1e9 * KN),
    _Number("limits.force_rate_kn_per_s", "limits.force_rate", KN, 0.0, 1e12 * KN),
    _Number("limits.position_mm", "limits.position", MM, 0.0, 1e5 * MM),
    _Number("limits.velocity_m_s", "limits.velocity", 1.0, 0.0, 1e3),
    _Number("limits.spool", "limits.spool", 1.0, 0.0, 100.0),
)
_CHOICES = (
    ("loop.law", "law", LAWS),
    ("loop.switch", "switch", SWITCHES),
    ("loop.feedback", "feedback", FEEDBACKS),
    ("gains.ff.model", "ff_model", FF_MODELS),
)
_OPTIONAL = {"compensator.constant_p_a_bar"}
# Keys whose SI value is not a config attribute: the loader derives the attribute from them.
_DERIVED = {"bench.piston_diameter_mm", "bench.rod_diameter_mm"}
_RATE_KEY = "loop.rate_hz"
_GAIN_SECTIONS = {"force_pi": "gains.pi", "flow_pi": "gains.flow", "ff_pi": "gains.ff"}


def _get(config: ControllerConfig, attr: str):
    value = config
    for part in attr.split("."):
        value = getattr(value, part)
    return value


def _check_number(key: str, value, spec: _Number | None, path=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"must be a number, got {type(value).__name__} {value!r}", path=path)
    value = float(value)
    if spec is not None:
        si = value * spec.scale
        too_low = si <= spec.low if spec.low_open else si < spec.low
        if not math.isfinite(si) or too_low or si > spec.high:
            bound = ">" if spec.low_open else ">="
            raise ConfigError(
                key, f"{value!r} is out of range (must be {bound} {spec.low / spec.scale:g} "
                f"and <= {spec.high / spec.scale:g})", path=path)
    return value


def _validate(config: ControllerConfig) -> None:
    """Check every field (types, choices, ranges, cross-field); errors name the TOML key."""
    for key, attr, allowed in _CHOICES:
        value = getattr(config, attr)
        if value not in allowed:
            raise ConfigError(key, f"{value!r} is not one of {', '.join(allowed)}")
    if isinstance(config.dt, bool) or not isinstance(config.dt, (int, float)) or not (
            DT_MIN - 1e-12 <= config.dt <= DT_MAX + 1e-12):
        raise ConfigError(_RATE_KEY, f"T_s = {config.dt!r} s is outside {DT_MIN:g}..{DT_MAX:g} s "
                          f"({1 / DT_MAX:g}..{1 / DT_MIN:g} Hz)")
    for name, section in _GAIN_SECTIONS.items():
        if not isinstance(getattr(config, name), PIGains):
            raise ConfigError(section, "must be a PIGains")
    if not isinstance(config.kv_adaptation, KvAdaptation):
        raise ConfigError("gains.ff.kv_adaptation", "must be a KvAdaptation")
    adapt = config.kv_adaptation
    for key, value in zip(("time_s", "min_flow_fraction", "rate_per_s", "ratio_min", "ratio_max"),
                          (adapt.time, adapt.min_flow, adapt.rate, adapt.ratio_min, adapt.ratio_max)):
        spec = next(k for k in KV_ADAPTATION_KEYS if k.name.endswith("." + key))
        spec.si(value, lambda name, problem: ConfigError(name, problem))
    if adapt.time <= config.dt:
        raise ConfigError("gains.ff.kv_adaptation.time_s", f"{adapt.time!r} s must exceed T_s = {config.dt:g} s")
    if not isinstance(adapt.enabled, bool):
        raise ConfigError("gains.ff.kv_adaptation.enabled", f"must be a bool, got {adapt.enabled!r}")
    if not isinstance(config.amplitude_control, AmplitudeControlGains):
        raise ConfigError("amplitude_control", "must be an AmplitudeControlGains")
    pvc = config.amplitude_control
    for spec, value in zip(AMPLITUDE_CONTROL_KEYS, (pvc.gain, pvc.max_step, pvc.max_correction, pvc.new_segment,
                                                    pvc.max_phase_step, pvc.max_phase)):
        spec.si(value / spec.scale, lambda name, problem: ConfigError(name, problem))
    if not isinstance(config.limits, SensorLimits):
        raise ConfigError("limits", "must be a SensorLimits")
    if not isinstance(config.safety, SafetyConfig):
        raise ConfigError("safety", "must be a SafetyConfig")
    for spec in _NUMBERS:
        if spec.key in _DERIVED:
            continue
        value = _get(config, spec.attr)
        if value is None and spec.key in _OPTIONAL:
            continue
        si = _check_number(spec.key, value, None)
        _check_number(spec.key, si / spec.scale, spec)
    for key, area in (("bench.piston_diameter_mm", config.area_a), ("bench.rod_diameter_mm", config.area_b)):
        if isinstance(area, bool) or not isinstance(area, (int, float)) or not 0.0 < area < 4.0:
            raise ConfigError(key, f"gives an area of {area!r} m^2 (must be > 0 and < 4)")
    if config.area_b >= config.area_a:
        raise ConfigError("bench.rod_diameter_mm", "must leave A_B < A_A (rod thinner than piston)")
    if config.p_t >= config.p_s:
        raise ConfigError("bench.tank_pressure_bar", "nominal tank pressure must be below supply")
    for name, section in _GAIN_SECTIONS.items():
        kt_dt = getattr(config, name).kt * config.dt
        if kt_dt >= 1.0:
            raise ConfigError(f"{section}.tracking_per_s",
                              f"k_t T_s = {kt_dt:g} must be < 1 (the tracking loop would overshoot)")
    if config.v_a0 <= config.area_a * config.stroke / 2.0:
        raise ConfigError("bench.chamber_volume_a_at_center_l", "chamber A would be empty at x_p = +L/2")
    if config.v_b0 <= config.area_b * config.stroke / 2.0:
        raise ConfigError("bench.chamber_volume_b_at_center_l", "chamber B would be empty at x_p = -L/2")


# Feedbacks whose gains are not derived yet: refused where a person selects them (the controller
# file, the bench PC's enable), with the reason. Measured with `hil sim` (in process, 250 bar,
# the seed sine): the load cell sees the friction and the moving mass, and the pressure-feedback
# gains give 36-38 kN mean error with the valve saturated half the time, against 0.03-2 kN.
UNTUNED_FEEDBACK = {
    "cell": "load-cell feedback is not tuned yet (with the pressure-feedback gains the seed sine tracks "
            "to 36 kN instead of 2 kN, the valve saturated half the time); use feedback = \"pressure\"",
}


def load_controller_config(path: Path | str = DEFAULT_CONTROLLER_CONFIG, **overrides) -> ControllerConfig:
    """Read and validate a controller TOML, then apply ``overrides`` (SI, field names).

    Raises :class:`ConfigError` naming the key for a missing key, a wrong type, a bad value or an
    unknown (misspelt) key.
    """
    path = Path(path)
    flat = flatten(read_toml(path, lambda key, problem: ConfigError(key, problem, path=path)))
    specs = {spec.key: spec for spec in _NUMBERS}
    known = set(specs) | {key for key, _, _ in _CHOICES} | {_RATE_KEY}
    safety = safety_from_flat(flat, lambda key, problem: ConfigError(key, problem, path=path))
    kv_adaptation = kv_adaptation_from_flat(flat, lambda key, problem: ConfigError(key, problem, path=path))
    amplitude_control = amplitude_control_from_flat(flat, lambda key, problem: ConfigError(key, problem, path=path))
    for key in flat:
        if key not in known and not key.startswith(("safety.", "gains.ff.kv_adaptation.", "amplitude_control.")):
            raise ConfigError(key, "unknown key (misspelt?)", path=path)
    for key in known - _OPTIONAL:
        if key not in flat:
            raise ConfigError(key, "missing", path=path)

    si: dict[str, float] = {}
    for key, spec in specs.items():
        if key in flat:
            si[spec.attr] = _check_number(key, flat[key], spec, path) * spec.scale
    rate = _check_number(_RATE_KEY, flat[_RATE_KEY], None, path)
    if not (1.0 / DT_MAX <= rate <= 1.0 / DT_MIN):
        raise ConfigError(_RATE_KEY, f"{rate!r} Hz is outside {1 / DT_MAX:g}..{1 / DT_MIN:g} Hz", path=path)
    choices = {}
    for key, attr, allowed in _CHOICES:
        value = flat[key]
        if not isinstance(value, str) or value not in allowed:
            raise ConfigError(key, f"{value!r} is not one of {', '.join(allowed)}", path=path)
        choices[attr] = value
    if choices.get("feedback") in UNTUNED_FEEDBACK:
        raise ConfigError("loop.feedback", UNTUNED_FEEDBACK[choices["feedback"]], path=path)

    def gains(name: str) -> PIGains:
        return PIGains(kp=si[f"{name}.kp"], ki=si[f"{name}.ki"], kt=si[f"{name}.kt"])

    diameter, rod = si["piston_diameter"], si["rod_diameter"]
    if rod >= diameter:
        raise ConfigError("bench.rod_diameter_mm", "must be smaller than the piston diameter", path=path)
    try:
        config = ControllerConfig(
            **choices,
            dt=1.0 / rate,
            force_pi=gains("force_pi"), flow_pi=gains("flow_pi"), ff_pi=gains("ff_pi"),
            ff_lead=si["ff_lead"], kv_adaptation=kv_adaptation, amplitude_control=amplitude_control,
            k_vc_ratio=si["k_vc_ratio"], dp_min=si["dp_min"], constant_p_a=si.get("constant_p_a"),
            area_a=math.pi * diameter**2 / 4.0, area_b=math.pi * (diameter**2 - rod**2) / 4.0,
            stroke=si["stroke"],
            v_a0=si["v_a0"], v_b0=si["v_b0"], beta=si["beta"], q_n=si["q_n"], dp_n=si["dp_n"],
            sigma=si["sigma"], p_s=si["p_s"], p_t=si["p_t"],
            mass=si["mass"], b_v=si["b_v"], f_c=si["f_c"], f_s=si["f_s"], gamma=si["gamma"], c_s=si["c_s"],
            omega_v=si["omega_v"], zeta_v=si["zeta_v"], slew_rate=si["slew_rate"], safety=safety,
            limits=SensorLimits(**{attr.removeprefix("limits."): value for attr, value in si.items()
                                   if attr.startswith("limits.")}),
        )
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.problem, path=path) from exc
    return config.with_changes(**overrides) if overrides else config
