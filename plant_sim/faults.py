"""Deterministic fault injection for the plant: in process, and by the plant's bus node.

A :class:`FaultSchedule` is a tuple of :class:`Fault` (kind, ``at_s``, optional ``until_s``,
parameters), read from TOML (``[[fault]]`` tables) or from CLI strings ``NAME@TIME[:K=V,...]``,
e.g. ``sensor_offset@0.8:sensor=p_a,offset_bar=30`` or ``supply_loss@1.0:until_s=2.0``. Times are
seconds from the plant's sample 0; a fault is active for the samples k with
``round(at_s/dt) <= k < round(until_s/dt)`` (no until_s: to the end of the run).

A :class:`FaultInjector` applies a schedule with a seed. Everything is a function of (schedule,
seed, k, inputs): noise and bit flips come from a BLAKE2b hash of (seed, k, fault index, ...), not
from a generator whose state depends on call order, and nothing reads a clock.

Kinds and parameters (units in the names; default in brackets, "required" if none):

==================  ==========================================================================
specimen_break      spring and damper of the load to 0 (k_s = b_p = 0, eq 4.15); permanent
sensor_stuck        ``sensor`` (required); the reading holds its value at at_s
sensor_offset       ``sensor``, ``offset_<u>`` [10 bar, 5 mm, 10 mm_s, 5 percent, 5 kn]
sensor_drift        ``sensor``, ``rate_<u>_per_s`` [10 bar, 5 mm, 10 mm_s, 2 percent, 5 kn per s];
                    adds rate (t - at_s)
sensor_noise        ``sensor``, ``sigma_<u>`` >= 0 [1 bar, 0.05 mm, 5 mm_s, 0.5 percent, 0.2 kn];
                    adds seeded Gaussian noise
sensor_dropout      ``sensor``; the frame carrying it is not sent (see :meth:`~FaultInjector.outgoing`)
supply_loss         the power unit fails (p_S -> p_T, loss time constant); recovers at until_s
spool_stuck         the spool stops where it is, whatever u_v
spool_drift         ``rate_percent_per_s`` [1.0], ``offset_percent`` [0.0]: the valve's null
                    moves, the spool sees u_v + (offset + rate (t - at_s)) / 100
leak_internal       ``flow_l_min_at_100_bar`` > 0 [1.0]: adds C = Q / 100 bar to C_le (eq 4.10)
leak_external       ``path`` a | b [a], ``flow_l_min_at_100_bar`` [1.0]: chamber to tank
frame_loss          ``frame`` [all], ``every_n`` >= 1 [1]: the selected frames of every n-th
                    period of the window (counted from at_s) are lost
frame_corruption    ``frame`` [all], ``every_n`` [1], ``bits`` 1..64 [1 or 2, drawn per frame]:
                    flips that many distinct payload bits (CRC byte included) at seeded places
frame_delay         ``frame`` [all] (sensor frames only), ``delay_periods`` >= 1 [1]: the frame is
                    delivered that many periods later, in order, before that period's frames
babbling_node       ``frames_per_period`` >= 1 [8], ``identifier`` [0x010, not in the DBC]
==================  ==========================================================================

Sensors and their units ``<u>``: p_a, p_b, p_s, p_t in bar; x_p in mm; v_p in mm_s (mm/s); x_v
in percent; f_cell in kn (kN). Frames: SensorHydraulic, SensorMotion, SensorForce (sent by the
plant), ValveCommand, HydraulicCommand (received by it), or ``all`` (all of them that the DBC
has). The CRC-8 of E2E profile 1 detects every 1- and 2-bit error of these frames, so the default
corruption always fails the receiver's CRC check; 3 or more bits may pass it (what a test of the
residual error rate wants).

Babbling-node emulation: classic CAN at the DBC's 1 Mbit/s carries at most
``BUS_BITRATE * dt / WORST_CASE_FRAME_BITS`` frames a period (7 at 1 kHz: 8 data bytes, worst-case
bit stuffing and interframe space, 135 bits). Arbitration gives the babbler's low identifier the
bus first; what is left goes to the bench's frames lowest identifier first: one slot to the
controller's ValveCommand (0x100), then the plant's sensor frames by identifier, then anything
else (HydraulicCommand). Frames that get no slot are displaced: :meth:`~FaultInjector.outgoing`
drops them, :meth:`~FaultInjector.incoming` returns None. The default 8 frames a period saturate
the bus: no bench frame is delivered.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Mapping, Sequence

import can

from dbc.codec import SENSOR_FIELDS
from dbc.database import load_database
from dbc.frames import SI_UNITS
from benchio.bench_file import BAR, L_PER_MIN, MM

if TYPE_CHECKING:
    from plant_sim.simulator import PlantSimulator

_EDGE_UNITS = {  # a reading's SI unit -> (the unit in parameter names, SI per unit)
    "pascal": ("bar", BAR), "meter": ("mm", MM), "meter / second": ("mm_s", MM),
    "dimensionless": ("percent", 0.01), "newton": ("kn", 1e3),
}
SENSORS = {name: _EDGE_UNITS[unit] for name, unit in SI_UNITS.items()}  # reading -> its parameters' unit
_SENSOR_DEFAULTS = {  # unit -> default (offset, drift rate per s, noise sigma), in that unit
    "bar": (10.0, 10.0, 1.0), "mm": (5.0, 5.0, 0.05), "mm_s": (10.0, 10.0, 5.0),
    "percent": (5.0, 2.0, 0.5), "kn": (5.0, 5.0, 0.2),
}
SENSOR_FRAMES = ("SensorHydraulic", "SensorMotion", "SensorForce")  # sent by the plant
COMMAND_FRAMES = ("ValveCommand", "HydraulicCommand")  # received by the plant
SENSOR_FRAME_OF = {name: frame.__name__ for name, frame in SENSOR_FIELDS.items()}  # reading -> its frame
BUS_BITRATE = 1e6  # bit/s, the DBC's classic CAN bus
WORST_CASE_FRAME_BITS = 135  # 8-byte standard data frame: 111 bits + 24 stuff bits
LEAK_REFERENCE_DROP = 100.0 * BAR  # flow_l_min_at_100_bar: the leak's flow at this drop

_PERMANENT = frozenset({"specimen_break"})
_PLANT_KINDS = frozenset({"specimen_break", "supply_loss", "spool_stuck", "leak_internal", "leak_external"})
_SENSOR_KINDS = frozenset({"sensor_stuck", "sensor_offset", "sensor_drift", "sensor_noise"})
_BUS_KINDS = frozenset({"frame_loss", "frame_corruption", "frame_delay", "babbling_node"})


class FaultScheduleError(ValueError):
    """A fault schedule that cannot be used; names where (file or CLI text) and the key."""

    def __init__(self, source: str | None, key: str | None, problem: str):
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: " if source else ""
        what = f"key '{key}': " if key else ""
        super().__init__(f"{where}{what}{problem}")


_REQUIRED = object()


@dataclass(frozen=True)
class _Param:
    """One fault parameter: its type (float, int or str), default, and allowed values."""

    type: type
    default: object = _REQUIRED  # None: optional without a value
    choices: tuple[str, ...] = ()
    low: float = -math.inf  # inclusive bounds for numbers
    high: float = math.inf


_SENSOR = _Param(str, choices=tuple(SENSORS))
_FRAME = _Param(str, "all", choices=SENSOR_FRAMES + COMMAND_FRAMES + ("all",))
_EVERY_N = _Param(int, 1, low=1)
_LEAK_FLOW = _Param(float, 1.0, low=1e-12)

_FIXED_PARAMS: dict[str, dict[str, _Param]] = {
    "specimen_break": {},
    "sensor_stuck": {"sensor": _SENSOR},
    "sensor_dropout": {"sensor": _SENSOR},
    "supply_loss": {},
    "spool_stuck": {},
    "spool_drift": {"rate_percent_per_s": _Param(float, 1.0), "offset_percent": _Param(float, 0.0)},
    "leak_internal": {"flow_l_min_at_100_bar": _LEAK_FLOW},
    "leak_external": {"path": _Param(str, "a", choices=("a", "b")), "flow_l_min_at_100_bar": _LEAK_FLOW},
    "frame_loss": {"frame": _FRAME, "every_n": _EVERY_N},
    "frame_corruption": {"frame": _FRAME, "every_n": _EVERY_N, "bits": _Param(int, None, low=1, high=64)},
    "frame_delay": {"frame": _Param(str, "all", choices=SENSOR_FRAMES + ("all",)),
                    "delay_periods": _Param(int, 1, low=1, high=100_000)},
    "babbling_node": {"frames_per_period": _Param(int, 8, low=1, high=10_000),
                      "identifier": _Param(int, 0x010, low=0, high=0x7FF)},
}
_MAGNITUDE_NAMES = {"sensor_offset": "offset_{u}", "sensor_drift": "rate_{u}_per_s", "sensor_noise": "sigma_{u}"}
KINDS = ("specimen_break", "sensor_stuck", "sensor_offset", "sensor_drift", "sensor_noise", "sensor_dropout",
         "supply_loss", "spool_stuck", "spool_drift", "leak_internal", "leak_external",
         "frame_loss", "frame_corruption", "frame_delay", "babbling_node")
assert set(KINDS) == set(_FIXED_PARAMS) | set(_MAGNITUDE_NAMES)


def _param_specs(kind: str, params: Mapping[str, object]) -> dict[str, _Param]:
    """The parameters of a kind; for offset, drift and noise they depend on the sensor's unit."""
    if kind in _FIXED_PARAMS:
        return _FIXED_PARAMS[kind]
    if kind not in _MAGNITUDE_NAMES:
        raise FaultScheduleError(None, "kind", f"unknown fault kind {kind!r}; expected one of {', '.join(KINDS)}")
    sensor = _checked_value("sensor", _SENSOR, params.get("sensor", _REQUIRED))
    unit = SENSORS[sensor][0]
    which = tuple(_MAGNITUDE_NAMES).index(kind)
    default = _SENSOR_DEFAULTS[unit][which]
    magnitude = _Param(float, default, low=0.0 if kind == "sensor_noise" else -math.inf)
    return {"sensor": _SENSOR, _MAGNITUDE_NAMES[kind].format(u=unit): magnitude}


def _checked_value(name: str, spec: _Param, value: object):
    """``value`` if it fits ``spec``, else FaultScheduleError naming ``name``."""
    if value is _REQUIRED:
        raise FaultScheduleError(None, name, "missing")
    if spec.type is str:
        if not isinstance(value, str) or value not in spec.choices:
            raise FaultScheduleError(None, name, f"{value!r} is not one of {', '.join(spec.choices)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FaultScheduleError(None, name, f"must be a number, got {type(value).__name__} {value!r}")
    if not (math.isfinite(value) and spec.low <= value <= spec.high):
        raise FaultScheduleError(None, name, f"{value!r} is out of range [{spec.low:g}, {spec.high:g}]")
    if spec.type is int and value != int(value):
        raise FaultScheduleError(None, name, f"must be a whole number, got {value!r}")
    return spec.type(value)


def _checked_time(name: str, value: object) -> float:
    return _checked_value(name, _Param(float, low=0.0), value)


@dataclass(frozen=True)
class Fault:
    """One scheduled fault; validated on construction (FaultScheduleError naming the key).

    ``params`` holds every parameter of the kind, defaults filled in (see the module docstring).
    """

    kind: str
    at_s: float
    until_s: float | None = None
    params: Mapping[str, float | int | str] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if self.kind is _REQUIRED or not isinstance(self.kind, str):
            raise FaultScheduleError(None, "kind", "missing" if self.kind is _REQUIRED
                                     else f"must be a kind name, got {self.kind!r}")
        specs = _param_specs(self.kind, self.params)
        unknown = sorted(set(self.params) - set(specs))
        if unknown:
            raise FaultScheduleError(None, unknown[0], f"not a parameter of {self.kind} "
                                                       f"(expected: {', '.join(specs) or 'none'})")
        values = {}
        for name, spec in specs.items():
            value = self.params.get(name, spec.default)
            if value is not None:
                values[name] = _checked_value(name, spec, value)
        object.__setattr__(self, "at_s", _checked_time("at_s", self.at_s))
        if self.until_s is not None:
            if self.kind in _PERMANENT:
                raise FaultScheduleError(None, "until_s", f"{self.kind} is permanent: no until_s")
            until = _checked_time("until_s", self.until_s)
            if until <= self.at_s:
                raise FaultScheduleError(None, "until_s", f"{until!r} is not after at_s = {self.at_s!r}")
            object.__setattr__(self, "until_s", until)
        object.__setattr__(self, "params", MappingProxyType(values))


_CLI_FORM = re.compile(r"^\s*(?P<kind>\w+)@(?P<at>[^:]*)(?::(?P<params>.*))?$")


def _fault_from_text(text: str) -> Fault:
    """``NAME@TIME[:K=V,...]`` -> Fault (values typed by the kind's parameters)."""
    match = _CLI_FORM.match(text)
    if match is None:
        raise FaultScheduleError(None, None, "expected NAME@TIME[:KEY=VALUE,...]")
    kind, raw = match["kind"], {}
    for item in filter(None, (part.strip() for part in (match["params"] or "").split(","))):
        name, equals, value = item.partition("=")
        if not equals or not name.strip():
            raise FaultScheduleError(None, item, "expected KEY=VALUE")
        if name.strip() in raw:
            raise FaultScheduleError(None, name.strip(), "given twice")
        raw[name.strip()] = value.strip()
    specs = {**_param_specs(kind, raw), "at_s": _Param(float), "until_s": _Param(float)}
    typed = {name: _parsed_text(name, specs[name], value) if name in specs else value
             for name, value in raw.items()}
    at = _parsed_text("at_s", specs["at_s"], match["at"].strip())
    until = typed.pop("until_s", None)
    return Fault(kind, at, until, typed)


def _parsed_text(name: str, spec: _Param, text: str):
    if spec.type is str:
        return text
    try:
        return int(text, 0) if spec.type is int else float(text)
    except ValueError:
        raise FaultScheduleError(None, name, f"{text!r} is not a number") from None


@dataclass(frozen=True)
class FaultSchedule:
    """The faults of a run, in the order given (the order numbers them for the seeded draws)."""

    faults: tuple[Fault, ...] = ()

    @classmethod
    def from_toml(cls, path: Path | str) -> "FaultSchedule":
        """Read ``[[fault]]`` tables (kind, at_s, until_s, parameters); errors name ``fault[i].key``."""
        try:
            with Path(path).open("rb") as handle:
                data = tomllib.load(handle)
        except FileNotFoundError as exc:
            raise FaultScheduleError(str(path), None, "file not found") from exc
        except tomllib.TOMLDecodeError as exc:
            raise FaultScheduleError(str(path), None, f"not valid TOML ({exc})") from exc
        for key in data:
            if key != "fault":
                raise FaultScheduleError(str(path), key, "unknown key: a schedule has only [[fault]] tables")
        tables = data.get("fault", [])
        if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
            raise FaultScheduleError(str(path), "fault", "must be an array of tables ([[fault]])")
        faults = []
        for i, table in enumerate(tables):
            try:
                params = dict(table)
                faults.append(Fault(params.pop("kind", _REQUIRED), params.pop("at_s", _REQUIRED),
                                    params.pop("until_s", None), params))
            except FaultScheduleError as exc:
                raise FaultScheduleError(str(path), f"fault[{i}].{exc.key or 'kind'}", exc.problem) from exc
        return cls(tuple(faults))

    @classmethod
    def from_cli(cls, texts: Sequence[str]) -> "FaultSchedule":
        """One fault per ``NAME@TIME[:K=V,...]`` text; errors name the text and the key."""
        faults = []
        for text in texts:
            try:
                faults.append(_fault_from_text(text))
            except FaultScheduleError as exc:
                raise FaultScheduleError(f"fault {text!r}", exc.key, exc.problem) from exc
        return cls(tuple(faults))

    def merged(self, other: "FaultSchedule") -> "FaultSchedule":
        """This schedule's faults, then ``other``'s."""
        return FaultSchedule(self.faults + other.faults)


# -- the injector ------------------------------------------------------------------------------

@functools.cache
def _dbc_ids() -> dict[str, int]:
    """Every DBC message name -> its identifier (read-only use of the bench DBC)."""
    return {m.name: m.frame_id for m in load_database().messages}


def bench_frame_map() -> dict[str, frozenset[int]]:
    """The bench DBC's frames as the fault injector names them: each frame name -> its id."""
    return {name: frozenset((frame_id,)) for name, frame_id in _dbc_ids().items()}


def _uniforms(seed: int, *key, n: int) -> list[float]:
    """n uniform draws in [0, 1) that are a pure function of (seed, key): BLAKE2b, 53 bits each."""
    material = repr((int(seed),) + key).encode()
    out: list[float] = []
    block = 0
    while len(out) < n:
        digest = hashlib.blake2b(material + block.to_bytes(4, "little"), digest_size=64).digest()
        out.extend((int.from_bytes(digest[i:i + 8], "little") >> 11) * 2.0**-53 for i in range(0, 64, 8))
        block += 1
    return out[:n]


def _gaussian(seed: int, *key) -> float:
    """A standard normal draw from (seed, key), Box-Muller."""
    u1, u2 = _uniforms(seed, *key, n=2)
    return math.sqrt(-2.0 * math.log1p(-u1)) * math.cos(2.0 * math.pi * u2)


@dataclass(frozen=True)
class _Scheduled:
    """A fault with its index, its sample window and its parameters in SI."""

    index: int
    fault: Fault
    k_at: int
    k_until: int | None  # exclusive; None: to the end
    si: Mapping[str, object]

    def active(self, k: int) -> bool:
        return self.k_at <= k and (self.k_until is None or k < self.k_until)

    def every(self, k: int) -> bool:
        """True in the periods the fault hits: every ``every_n``-th from at_s."""
        return (k - self.k_at) % self.si.get("every_n", 1) == 0


def _si_parameters(fault: Fault, ids: Mapping[str, frozenset[int]]) -> dict[str, object]:
    """A fault's parameters converted once: sensor magnitudes, leak coefficients, frame ids
    (``ids``: the role names SensorHydraulic .. ValveCommand -> the frames that play them)."""
    p = dict(fault.params)
    if "sensor" in p and fault.kind in _MAGNITUDE_NAMES:
        unit, scale = SENSORS[p["sensor"]]
        p["magnitude"] = p[_MAGNITUDE_NAMES[fault.kind].format(u=unit)] * scale
    if "flow_l_min_at_100_bar" in p:
        p["coefficient"] = p["flow_l_min_at_100_bar"] * L_PER_MIN / LEAK_REFERENCE_DROP
    if fault.kind == "spool_drift":
        p["offset"], p["rate"] = p["offset_percent"] / 100.0, p["rate_percent_per_s"] / 100.0
    if "frame" in p:
        choices = _FIXED_PARAMS[fault.kind]["frame"].choices
        names = tuple(c for c in choices if c != "all") if p["frame"] == "all" else (p["frame"],)
        if p["frame"] != "all" and p["frame"] not in ids:
            raise FaultScheduleError(None, "frame", f"{p['frame']} is not in the DBC")
        p["ids"] = frozenset().union(*(ids[name] for name in names if name in ids))
    if fault.kind == "babbling_node" and any(p["identifier"] in v for v in ids.values()):
        raise FaultScheduleError(None, "identifier", f"0x{p['identifier']:03X} is a DBC frame; a babbler's is not")
    return p


class FaultInjector:
    """Applies a :class:`FaultSchedule` to one plant run, sample by sample.

    Call per period k, in the plant node's order: ``sensors(k, plant.sample())`` -> encode ->
    ``outgoing(k, frames)`` -> send; for each received frame ``incoming(k, msg)``; then
    ``u = before_step(k, plant, u_v)`` and ``plant.step(u)``. Plant faults are applied as
    levels (what is active at k), so skipping a call does not lose an onset or an end.
    """

    def __init__(self, schedule: FaultSchedule, *, dt: float, seed: int = 0,
                 frames: Mapping[str, frozenset[int]] | None = None,
                 sensor_frames: Mapping[str, frozenset[int]] | None = None):
        """``frames``: the frame names of the faults' ``frame`` parameter -> the ids they mean
        (default: the bench DBC's; a rig's I/O profile maps SensorHydraulic, SensorMotion,
        SensorForce and ValveCommand to its own frames). ``sensor_frames``: each reading -> the
        frames a dropout of it removes (default: its bench DBC frame)."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.schedule, self.dt, self.seed = schedule, dt, int(seed)
        self.bus_capacity = int(BUS_BITRATE * dt // WORST_CASE_FRAME_BITS)
        ids = bench_frame_map() if frames is None else frames
        scheduled = []
        for i, f in enumerate(schedule.faults):
            try:
                si = _si_parameters(f, ids)
            except FaultScheduleError as exc:
                raise FaultScheduleError(f"fault {i} ({f.kind})", exc.key, exc.problem) from exc
            k_until = None if f.until_s is None else round(f.until_s / dt)
            scheduled.append(_Scheduled(i, f, round(f.at_s / dt), k_until, MappingProxyType(si)))
        self._all = tuple(scheduled)

        def by_kind(kinds):
            return tuple(s for s in scheduled if s.fault.kind in kinds)

        self._plant = by_kind(_PLANT_KINDS)
        self._drift = by_kind({"spool_drift"})
        self._sensor = by_kind(_SENSOR_KINDS)
        self._dropout = by_kind({"sensor_dropout"})
        self._bus = by_kind(_BUS_KINDS - {"babbling_node"})
        self._babble = by_kind({"babbling_node"})
        self._base = None  # the intact bench: the plant's at the first before_step
        self._applied: tuple[int, ...] = ()
        self._held: dict[int, float] = {}  # sensor_stuck: the value at onset
        self._delayed: dict[int, list] = {}  # release period -> frames, in order
        self._sensor_frame_ids = ({s: ids[name] for s, name in SENSOR_FRAME_OF.items()} if sensor_frames is None
                                  else dict(sensor_frames))
        self._valve_command_ids = ids["ValveCommand"]

    def active(self, k: int) -> tuple[Fault, ...]:
        """The faults active at sample k, in schedule order."""
        return tuple(s.fault for s in self._all if s.active(k))

    # -- the plant ---------------------------------------------------------------------------
    def before_step(self, k: int, plant: PlantSimulator, u_v: float) -> float:
        """Apply the plant faults active over period k; returns the valve signal the spool sees.

        Break and leaks change ``plant``'s bench (from the intact one, its bench at the first
        call), spool_stuck sticks its spool, supply_loss fails its power unit. spool_drift adds
        the null's drift to u_v (NaN, a dead driver, counts as 0 first).
        """
        if self._base is None:
            self._base = plant.bench
        active = tuple(s.index for s in self._plant if s.active(k))
        if active != self._applied:
            self._apply(plant, [self._all[i] for i in active])
            self._applied = active
        drifts = [s.si["offset"] + s.si["rate"] * (k - s.k_at) * self.dt for s in self._drift if s.active(k)]
        if not drifts:
            return u_v
        return (0.0 if u_v != u_v else u_v) + math.fsum(drifts)

    def _apply(self, plant: PlantSimulator, faults: list[_Scheduled]) -> None:
        base = self._base
        changes = {"c_le": base.c_le, "c_a_ext": base.c_a_ext, "c_b_ext": base.c_b_ext}
        for s in faults:
            if s.fault.kind == "specimen_break":
                changes.update(k_s=0.0, b_p=0.0)
            elif s.fault.kind == "leak_internal":
                changes["c_le"] += s.si["coefficient"]
            elif s.fault.kind == "leak_external":
                changes[f"c_{s.si['path']}_ext"] += s.si["coefficient"]
        bench = base.replace(**changes)
        if bench != plant.bench:
            plant.set_bench(bench)
        stuck = any(s.fault.kind == "spool_stuck" for s in faults)
        if stuck != plant.spool_stuck:
            plant.set_spool_stuck(stuck)
        failed = any(s.fault.kind == "supply_loss" for s in faults)
        if failed and not plant.supply.failed:
            plant.supply.fail()
        elif plant.supply.failed and not failed:
            plant.supply.recover()

    # -- the transducers ---------------------------------------------------------------------
    def sensors(self, k: int, sample):
        """Sample k's readings with the active sensor faults applied, in schedule order.

        ``sample``: any dataclass with the fields p_a, p_b, p_s, p_t, x_p, v_p, x_v, f_cell (SI),
        e.g. a PlantSample or a TransducerSample; returned as is when no sensor fault is active.
        """
        values: dict[str, float] = {}
        for s in self._sensor:
            if not s.active(k):
                continue
            name, kind = s.si["sensor"], s.fault.kind
            x = values.get(name, getattr(sample, name))
            if kind == "sensor_stuck":
                x = self._held.setdefault(s.index, x)
            elif kind == "sensor_offset":
                x = x + s.si["magnitude"]
            elif kind == "sensor_drift":
                x = x + s.si["magnitude"] * (k - s.k_at) * self.dt
            else:  # sensor_noise
                x = x + s.si["magnitude"] * _gaussian(self.seed, k, s.index)
            values[name] = x
        return dataclasses.replace(sample, **values) if values else sample

    def dropped_sensors(self, k: int) -> frozenset[str]:
        """The readings that are not reported at sample k (sensor_dropout)."""
        return frozenset(s.si["sensor"] for s in self._dropout if s.active(k))

    # -- the bus -----------------------------------------------------------------------------
    def outgoing(self, k: int, messages: list[can.Message]) -> list[can.Message]:
        """What of the plant's frames of period k reach the bus, in bus order.

        In turn: frames carrying a dropped reading are not sent; loss, corruption and delay
        (schedule order) act on the selected frames; frames delayed into period k come first;
        a babbler's frames precede the bench frames it leaves room for (module docstring).
        """
        dropped = set().union(*(self._sensor_frame_ids.get(name, ()) for name in self.dropped_sensors(k)))
        out = [m for m in messages if m.arbitration_id not in dropped]
        for s in self._bus:
            if not s.active(k) or not s.every(k):
                continue
            chosen = [m.arbitration_id in s.si["ids"] for m in out]
            if s.fault.kind == "frame_delay":
                release = self._delayed.setdefault(k + s.si["delay_periods"], [])
                release.extend(m for m, c in zip(out, chosen) if c)
                out = [m for m, c in zip(out, chosen) if not c]
            elif s.fault.kind == "frame_loss":
                out = [m for m, c in zip(out, chosen) if not c]
            else:
                out = [self._corrupted(k, s, m) if c else m for m, c in zip(out, chosen)]
        released = [m for due in sorted(d for d in self._delayed if d <= k) for m in self._delayed.pop(due)]
        out = released + out
        babble = self._babble_frames(k)
        if not babble:
            return out
        slots = max(0, self.bus_capacity - len(babble) - 1)  # one slot to the ValveCommand
        by_priority = sorted(range(len(out)), key=lambda i: out[i].arbitration_id)
        delivered = sorted(by_priority[:slots])
        return babble + [out[i] for i in delivered]

    def incoming(self, k: int, message: can.Message) -> can.Message | None:
        """A frame the plant receives in period k after the bus faults; None if it is lost.

        Loss and corruption act on selected command frames; a babbler displaces the
        ValveCommand when it leaves no slot, anything else when it leaves fewer than five.
        """
        for s in self._bus:
            if not (s.active(k) and s.every(k) and message.arbitration_id in s.si["ids"]):
                continue
            if s.fault.kind == "frame_loss":
                return None
            if s.fault.kind == "frame_corruption":
                message = self._corrupted(k, s, message)
        babble = sum(s.si["frames_per_period"] for s in self._babble if s.active(k))
        if babble:
            rank = 0 if message.arbitration_id in self._valve_command_ids else 1 + len(SENSOR_FRAMES)
            if rank >= self.bus_capacity - babble:
                return None
        return message

    def _corrupted(self, k: int, s: _Scheduled, message: can.Message) -> can.Message:
        """The message with distinct payload bits flipped; places drawn from (seed, k, fault, frame)."""
        data = bytearray(message.data)
        n_bits = 8 * len(data)
        bits = s.si.get("bits")
        draws = _uniforms(self.seed, k, s.index, message.arbitration_id, bytes(data).hex(), n=1 + (bits or 2))
        count = min(bits or 1 + int(2 * draws[0]), n_bits)
        positions = list(range(n_bits))
        for i in range(count):  # partial Fisher-Yates: `count` distinct places
            j = i + int(draws[1 + i] * (n_bits - i))
            positions[i], positions[j] = positions[j], positions[i]
            data[positions[i] // 8] ^= 1 << (positions[i] % 8)
        corrupted = copy.copy(message)
        corrupted.data = data
        return corrupted

    def _babble_frames(self, k: int) -> list[can.Message]:
        frames = []
        for s in self._babble:
            if s.active(k):
                for j in range(s.si["frames_per_period"]):
                    data = bytes(int(256 * u) for u in _uniforms(self.seed, k, s.index, j, n=8))
                    frames.append(can.Message(arbitration_id=s.si["identifier"], is_extended_id=False, data=data))
        return frames
