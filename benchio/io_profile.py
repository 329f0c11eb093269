"""Bench I/O profiles: which message and signal of a rig's own DBC carries each reading and the
valve command, and what closes a sample (issue 10).

A profile (TOML, ``profiles/*.toml``) names, in any DBC:

    dbc = "../dbc/foreign_rig.dbc"       # relative to the profile
    name = "..."
    [sample]
    closed_by = "sync"                   # "index" | "frame" | "sync"
    sync = "SYNC"                        # sync: the message the firmware sends each period, and
    window_ms = 0.6                      #   the time the transducers have to answer it
    # frame = "LoadCell_TPDO"            # frame: the message whose arrival closes a sample
    # frame = "SensorForce"; signal = "SampleIndex"   # index: our bench DBC's sample index
    [inputs]                             # "Message.Signal" per reading; units from the DBC
    p_a = "PressureA_TPDO.PressureA"     # p_a p_b p_s p_t x_p v_p x_v f_cell; v_p and x_v
    ...                                  # may be absent (derived from x_p / the valve model)
    [status]                             # optional: a reading is invalid while its status is not 0
    p_a = "PressureA_TPDO.PressureA_Status"
    [valve]
    command = "ServoAmp_RPDO.ValveCurrent"
    full_scale = "10 mA"                 # u_v = +-1 is +-full_scale
    enable = "ServoAmp_Control.OutputEnable"   # may be in the command's frame
    echo = "ValveCommand.SampleIndexEcho"      # optional: the sample index the command answers
    [frames.PressureA_TPDO]              # optional, per message: e2e = "none" | "P01",
    timeout_ms = 3.0                     #   cycle_ms, timeout_ms (defaults: the DBC's
                                         #   E2EProfile and GenMsgCycleTime, 3 cycles)
    [derived]
    velocity_filter_hz = 150.0           # v_p from x_p: low-passed backward difference

Units are read from the DBC's unit strings and converted to SI once, at load, by pint (bar, kPa,
MPa, psi; mm, um, m; mm/s; N, kN; %; V, mA); an unknown unit, a unit of the wrong kind, a missing
message or signal is a :class:`ProfileError` naming it (CLIs exit 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cantools

from benchio.toml_schema import Key, check, flatten, read_toml
from dbc.frames import READINGS, SI_UNITS  # the readings a profile maps, and the unit each converts to

OPTIONAL_READINGS = ("v_p", "x_v")
SAMPLE_MODES = ("index", "frame", "sync")
DEFAULT_VELOCITY_FILTER_HZ = 150.0
DEFAULT_TIMEOUT_CYCLES = 3


class ProfileError(ValueError):
    """A profile that cannot be used; ``key`` names the profile key, message or signal."""

    def __init__(self, path: Path | str, key: str | None, problem: str):
        self.path, self.key, self.problem = str(path), key, problem
        where = f"key '{key}': " if key else ""
        super().__init__(f"I/O profile {path}: {where}{problem}")


@lru_cache(maxsize=1)
def _units():
    import pint

    return pint.UnitRegistry()


def si_factor(unit: str | None, dimension: str, *, what: str, path) -> float:
    """The factor from a DBC unit string to SI for a quantity of ``dimension`` (pint)."""
    ureg = _units()
    text = (unit or "").strip()
    try:
        quantity = ureg.Quantity(1.0, text.replace("µ", "u") if text else "dimensionless")
        factor = quantity.to(dimension).magnitude
    except Exception as exc:  # noqa: BLE001 - pint raises several kinds; each is a bad unit here
        raise ProfileError(path, what, f"unit {text!r} is not a unit of {dimension} ({exc})") from exc
    if not (math.isfinite(factor) and factor != 0.0):
        raise ProfileError(path, what, f"unit {text!r} has no usable factor to {dimension}")
    return float(factor)


@dataclass(frozen=True)
class SignalRef:
    """``Message.Signal`` of the rig's DBC and the factor from its physical value to SI.

    As in ``dbc.units``, a factor that is an exact integer or the inverse of one converts by ONE
    multiplication or division by that integer (75 mm -> 0.075 m exactly, as the bench codec does)."""

    message: str
    signal: str
    factor: float = 1.0  # SI = DBC physical value * factor

    @property
    def name(self) -> str:
        return f"{self.message}.{self.signal}"

    def to_si(self, value: float) -> float:
        f = self.factor
        if f >= 1.0 and f == round(f):
            return value * round(f)
        inverse = 1.0 / f
        if abs(inverse - round(inverse)) <= 1e-9 * inverse:
            return value / round(inverse)
        return value * f

    def from_si(self, value: float) -> float:
        f = self.factor
        if f >= 1.0 and f == round(f):
            return value / round(f)
        inverse = 1.0 / f
        if abs(inverse - round(inverse)) <= 1e-9 * inverse:
            return value * round(inverse)
        return value / f


@dataclass(frozen=True)
class FrameSpec:
    message: str
    e2e: str  # "none" | "P01"
    data_id: int | None
    cycle_s: float
    timeout_s: float


@dataclass(frozen=True)
class IOProfile:
    """A loaded profile; see the module docstring."""

    path: Path
    name: str
    dbc_path: Path
    database: cantools.database.can.Database = field(repr=False)
    bitrate: int
    closed_by: str  # "index" | "frame" | "sync"
    closing: str | None  # the closing message (frame, index) or the SYNC message (sync)
    index: SignalRef | None  # index mode: the sample index signal
    window_s: float  # sync mode: the answer window
    inputs: dict[str, SignalRef]
    status: dict[str, SignalRef]
    valve: SignalRef  # factor: u_v per DBC unit (u_v = value * factor)
    enable: SignalRef
    echo: SignalRef | None
    frames: dict[str, FrameSpec]
    velocity_filter_hz: float

    @property
    def input_messages(self) -> tuple[str, ...]:
        """The messages that carry readings (and their status), in DBC order."""
        names = {ref.message for ref in (*self.inputs.values(), *self.status.values())}
        return tuple(m.name for m in self.database.messages if m.name in names)

    @property
    def output_messages(self) -> tuple[str, ...]:
        names = {self.valve.message, self.enable.message} | ({self.echo.message} if self.echo else set())
        return tuple(m.name for m in self.database.messages if m.name in names)

    def message(self, name: str):
        return self.database.get_message_by_name(name)


def _ref(path: Path, db, key: str, text, dimension: str | None) -> SignalRef:
    if not isinstance(text, str) or text.count(".") != 1:
        raise ProfileError(path, key, f"must be 'Message.Signal', got {text!r}")
    message_name, signal_name = text.split(".")
    try:
        message = db.get_message_by_name(message_name)
    except KeyError:
        raise ProfileError(path, key, f"the DBC has no message {message_name!r}") from None
    try:
        signal = message.get_signal_by_name(signal_name)
    except KeyError:
        raise ProfileError(path, key, f"message {message_name} has no signal {signal_name!r}") from None
    try:
        factor = 1.0 if dimension is None else si_factor(signal.unit, dimension, what=key, path=path)
    except ProfileError as exc:
        raise ProfileError(path, key, f"{text}: {exc.problem}") from None
    return SignalRef(message_name, signal_name, factor)


_TOP_KEYS = (Key("dbc", text=True), Key("name", text=True, default=""),
             Key("sample.closed_by", choices=SAMPLE_MODES), Key("sample.sync", text=True, optional=True),
             Key("sample.frame", text=True, optional=True), Key("sample.signal", text=True, optional=True),
             Key("sample.window_ms", scale=1e-3, low=0.0, high=1.0, default=0.6, low_open=True),
             Key("valve.command", text=True), Key("valve.full_scale", text=True), Key("valve.enable", text=True),
             Key("valve.echo", text=True, optional=True),
             Key("derived.velocity_filter_hz", low=1.0, high=1e4, default=DEFAULT_VELOCITY_FILTER_HZ))


def load_profile(path: Path | str) -> IOProfile:
    """Read a profile and check it against its DBC; ProfileError names what is wrong."""
    path = Path(path).resolve()
    fail = lambda key, problem: ProfileError(path, key, problem)  # noqa: E731
    data = read_toml(path, fail)
    flat = flatten({k: v for k, v in data.items() if k not in ("inputs", "status", "frames")})
    v = check(flat, _TOP_KEYS, fail, prefix="")
    dbc_path = (path.parent / v["dbc"]).resolve()
    try:
        db = cantools.database.load_file(str(dbc_path), database_format="dbc", strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
        raise ProfileError(path, "dbc", f"cannot read {dbc_path}: {exc}") from exc
    inputs_table = data.get("inputs", {})
    unknown = set(inputs_table) - set(READINGS)
    if unknown:
        raise ProfileError(path, f"inputs.{sorted(unknown)[0]}", f"not a reading (one of {', '.join(READINGS)})")
    inputs = {}
    for name in READINGS:
        if name in inputs_table:
            inputs[name] = _ref(path, db, f"inputs.{name}", inputs_table[name], SI_UNITS[name])
        elif name not in OPTIONAL_READINGS:
            raise ProfileError(path, f"inputs.{name}", "missing (only v_p and x_v may be derived)")
    status = {name: _ref(path, db, f"status.{name}", text, None) for name, text in data.get("status", {}).items()}
    for name in status:
        if name not in inputs:
            raise ProfileError(path, f"status.{name}", "a status for a reading the profile does not read")
    valve = _ref(path, db, "valve.command", v["valve.command"], None)
    valve = SignalRef(valve.message, valve.signal, _valve_factor(path, db, valve, v["valve.full_scale"]))
    enable = _ref(path, db, "valve.enable", v["valve.enable"], None)
    echo = _ref(path, db, "valve.echo", v["valve.echo"], None) if v["valve.echo"] else None
    mode = v["sample.closed_by"]
    closing, index = _sample(path, db, mode, v)
    frames = _frames(path, db, data.get("frames", {}), inputs, status, valve, enable, echo)
    _check_no_bench_id(path, db, inputs, status, valve, enable, echo, mode, closing)
    baud = db.dbc.attributes.get("Baudrate") if db.dbc else None
    return IOProfile(path=path, name=v["name"] or path.stem, dbc_path=dbc_path, database=db,
                     bitrate=int(baud.value) if baud else 1_000_000, closed_by=mode, closing=closing, index=index,
                     window_s=v["sample.window_ms"], inputs=inputs, status=status, valve=valve, enable=enable,
                     echo=echo, frames=frames, velocity_filter_hz=v["derived.velocity_filter_hz"])


def _check_no_bench_id(path: Path, db, inputs: dict, status: dict, valve: SignalRef, enable: SignalRef,
                       echo: SignalRef | None, mode: str, closing: str | None) -> None:
    """ProfileError, naming the key, if a frame of the rig has the id of a bench PC or status frame.
    The bench DBC's I/O frames (dbc.frames.BENCH_IO_FRAME_TYPES) are the ones a profile replaces,
    and a rig frame may have their ids; every other bench frame is on the same bus beside the rig's,
    and a rig frame with its id would be taken for it."""
    from dbc.codec import BenchCodec
    from dbc.frames import BENCH_IO_FRAME_TYPES

    codec = BenchCodec()  # the bench DBC, as loaded once per process
    bench = set(codec.frame_ids()) - {codec.frame_id(t) for t in BENCH_IO_FRAME_TYPES}
    keys = [(f"inputs.{name}", ref.message) for name, ref in inputs.items()]
    keys += [(f"status.{name}", ref.message) for name, ref in status.items()]
    keys += [("valve.command", valve.message), ("valve.enable", enable.message)]
    keys += [("valve.echo", echo.message)] if echo else []
    keys += [("sample.sync" if mode == "sync" else "sample.frame", closing)] if closing else []
    for key, message in keys:
        frame_id = db.get_message_by_name(message).frame_id
        if frame_id in bench:
            raise ProfileError(path, key, f"its frame {message} has id 0x{frame_id:03X}, the id of the bench DBC's "
                                          f"{codec.frame_name(frame_id)} (a bench PC or status frame on the same bus)")


def _valve_factor(path: Path, db, valve: SignalRef, full_scale: str) -> float:
    """u_v per DBC unit of the valve command: 1 / (the full scale in the signal's unit)."""
    ureg = _units()
    unit = db.get_message_by_name(valve.message).get_signal_by_name(valve.signal).unit or ""
    try:
        scale = ureg.Quantity(full_scale.replace("µ", "u")).to(unit or "dimensionless").magnitude
    except Exception as exc:  # noqa: BLE001
        raise ProfileError(path, "valve.full_scale", f"{full_scale!r} is not a full scale in {unit!r} ({exc})") from exc
    if not (math.isfinite(scale) and scale > 0.0):
        raise ProfileError(path, "valve.full_scale", f"{full_scale!r} must be positive")
    return 1.0 / float(scale)


def _sample(path: Path, db, mode: str, v: dict) -> tuple[str | None, SignalRef | None]:
    if mode == "sync":
        name = v["sample.sync"]
        if not name:
            raise ProfileError(path, "sample.sync", "closed_by = 'sync' needs the SYNC message's name")
        try:
            db.get_message_by_name(name)
        except KeyError:
            raise ProfileError(path, "sample.sync", f"the DBC has no message {name!r}") from None
        return name, None
    frame = v["sample.frame"]
    if not frame:
        raise ProfileError(path, "sample.frame", f"closed_by = {mode!r} needs the closing frame's name")
    try:
        db.get_message_by_name(frame)
    except KeyError:
        raise ProfileError(path, "sample.frame", f"the DBC has no message {frame!r}") from None
    if mode == "index":
        if not v["sample.signal"]:
            raise ProfileError(path, "sample.signal", "closed_by = 'index' needs the sample index signal")
        return frame, _ref(path, db, "sample.signal", f"{frame}.{v['sample.signal']}", None)
    return frame, None


def _frames(path: Path, db, table: dict, inputs, status, valve, enable, echo) -> dict[str, FrameSpec]:
    used = {r.message for r in (*inputs.values(), *status.values(), valve, enable, *([echo] if echo else []))}
    out = {}
    for name in table:
        if name not in used:
            raise ProfileError(path, f"frames.{name}", "a frame the profile does not use")
    for name in used:
        message = db.get_message_by_name(name)
        attrs = message.dbc.attributes if message.dbc else {}
        default_e2e = attrs["E2EProfile"].value if "E2EProfile" in attrs and attrs["E2EProfile"].value else "none"
        default_id = int(attrs["E2EDataID"].value) if "E2EDataID" in attrs else None
        cycle_ms = (message.cycle_time or 0) or 1
        spec = check(flatten(table.get(name, {})), (
            Key("e2e", choices=("none", "P01"), default=default_e2e),
            Key("data_id", low=0, high=65535, integer=True, optional=True),
            Key("cycle_ms", scale=1e-3, low=0.0, high=60.0, default=float(cycle_ms), low_open=True),
            Key("timeout_ms", scale=1e-3, low=0.0, high=60.0, optional=True, low_open=True)),
            lambda key, problem, n=name: ProfileError(path, f"frames.{n}.{key}", problem))
        data_id = spec["data_id"] if spec["data_id"] is not None else default_id
        if spec["e2e"] == "P01" and data_id is None:
            raise ProfileError(path, f"frames.{name}.data_id", "E2E profile 1 needs a data ID (DBC E2EDataID)")
        timeout = spec["timeout_ms"] if spec["timeout_ms"] is not None else DEFAULT_TIMEOUT_CYCLES * spec["cycle_ms"]
        out[name] = FrameSpec(name, spec["e2e"], data_id, spec["cycle_ms"], timeout)
    return out


def load_profile_or_report(path: str | None, prefix: str) -> tuple[IOProfile | None, bool]:
    """A command line's ``--profile``: (the profile or None, ok). A broken one is printed as
    ``<prefix>error: ...`` (the key named) and (None, False) returned: the caller exits with 2."""
    import sys

    if not path:
        return None, True
    try:
        return load_profile(path), True
    except ProfileError as exc:
        print(f"{prefix}error: {exc}", file=sys.stderr)
        return None, False
