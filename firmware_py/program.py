"""Test programs as files: segments and blocks of a force history, compiled to a pure reference.

A program file (TOML, force in kN, time in s, frequency in Hz; ``programs/*.toml``):

    id = 4                        # the number the bench PC selects it by (BenchCommand.ScenarioId)
    name = "block fatigue"
    description = "..."
    amplitude_control = "off"     # "peak_valley": cycle by cycle, the firmware brings the measured
                                  # peaks and valleys to the program's; "amplitude_phase" (sines
                                  # only): the response's amplitude, phase and mean (amplitude_control.py)
    [parameters]                  # optional: set by the bench PC (BenchReference) at start
    amplitude_kn = 30.0           # a segment key given as the string "amplitude" takes it
    frequency_hz = 1.0            # ... "frequency"
    offset_kn = 0.0               # ... "offset"

    [[segment]]                   # segments (and blocks) run in file order
    type = "step"                 # jump to a level and hold it: level_kn, time_s
    [[segment]]
    type = "ramp"                 # to a level: to_kn, time_s
    [[segment]]
    type = "dwell"                # hold the level: time_s
    [[segment]]
    type = "cyclic"               # shape = "sine" | "triangle" | "square": mean_kn, amplitude_kn,
                                  # frequency_hz, cycles (0 = endless; only the last item)
    [[segment]]
    type = "sweep"                # sine sweep: mean_kn, amplitude_kn, start_hz, end_hz, time_s,
                                  # law = "linear" | "log"
    [[segment]]
    type = "profile"              # CSV playback (columns t, f_ref in s and N), linear interpolation
    file = "history.csv"          # relative to the program file
    [[segment]]
    type = "block"                # its segments repeated ``repeat`` times, then ``end``:
    repeat = 1000                 # "continue" | "hold" (pause for the operator) | "stop"
    end = "continue"
    [[segment.segment]]
    ...

:class:`Program` is a pure function of the program position p (samples of program time, which
advances only while the program runs): ``value(p) -> (F_ref [N], dF_ref/dt [N/s])``, its length,
the cycles completed at p (cyclic segments count each period, sweeps each period of their
phase), and the block ends that pause or stop it. A block of 10^6 repetitions costs nothing: a
position is reduced modulo the block's length. Every value is SI inside (N, s, Hz).

:class:`ProgramLibrary` holds the programs the firmware can play, by id: files read and checked
once at start-up (:func:`read_program`), compiled for the control period without file I/O
(:func:`compile_program`). Playing one on the rig (position, stop and resume tapers, block ends)
is firmware_py/program_runner.py's.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

from benchio.toml_schema import Key, check, flatten, read_toml
from benchio.units import KN
from firmware_py.reference import CsvReferenceError, _read_history, interpolate_history

SEGMENT_TYPES = ("step", "ramp", "dwell", "cyclic", "sweep", "profile")
SHAPES = ("sine", "triangle", "square")
END_ACTIONS = ("continue", "hold", "stop")
AMPLITUDE_CONTROLS = ("off", "peak_valley", "amplitude_phase")  # a program's amplitude control (firmware_py/amplitude_control.py)
PARAMETERS = {"amplitude": "amplitude_kn", "frequency": "frequency_hz", "offset": "offset_kn"}


class ProgramFileError(ValueError):
    """A program file that cannot be used; names the file and the key (CLIs exit 2)."""

    def __init__(self, path: Path | str, key: str | None, problem: str):
        self.path, self.key, self.problem = str(path), key, problem
        where = f"key '{key}': " if key else ""
        super().__init__(f"program file {path}: {where}{problem}")


@dataclass(frozen=True)
class Segment:
    """One segment, SI; ``n`` samples long (None: endless, a cyclic segment with cycles = 0)."""

    type: str
    n: int | None
    level: float = 0.0  # ramp: the target [N]
    mean: float = 0.0  # N
    amplitude: float = 0.0  # N
    frequency: float = 0.0  # Hz (cyclic; sweep start)
    end_frequency: float = 0.0  # Hz (sweep)
    shape: str = "sine"
    law: str = "linear"
    history: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # profile (t [s], F [N])
    duration: float = 0.0  # s (a sweep's)

    def value(self, j: int, dt: float, start: float) -> tuple[float, float]:
        """(F, dF/dt) at sample j of the segment, ``start`` [N] the level it starts from."""
        t = j * dt
        if self.type == "dwell":
            return start, 0.0
        if self.type == "step":
            return self.level, 0.0
        if self.type == "ramp":
            duration = self.n * dt
            slope = (self.level - start) / duration
            return (self.level, 0.0) if t >= duration else (start + slope * t, slope)
        if self.type == "profile":
            return interpolate_history(*self.history, t)
        a = self.amplitude
        if self.type == "cyclic" and self.shape == "sine":  # as SineReference computes it, to the bit
            omega = 2.0 * math.pi * self.frequency
            return self.mean + a * math.sin(omega * t), a * (omega * math.cos(omega * t))
        phase, rate = self.phase(t)  # cycles, cycles/s
        if self.shape == "sine":
            return (self.mean + a * math.sin(2.0 * math.pi * phase),
                    a * 2.0 * math.pi * rate * math.cos(2.0 * math.pi * phase))
        frac = phase - math.floor(phase)
        if self.shape == "square":
            return self.mean + (a if frac < 0.5 else -a), 0.0
        # triangle: 0 -> +A at 1/4, -A at 3/4, back to 0 (the sine's zero crossings and peaks)
        if frac < 0.25:
            return self.mean + 4.0 * a * frac, 4.0 * a * rate
        if frac < 0.75:
            return self.mean + a * (2.0 - 4.0 * frac), -4.0 * a * rate
        return self.mean + a * (4.0 * frac - 4.0), 4.0 * a * rate

    def phase(self, t: float) -> tuple[float, float]:
        """(cycles completed as a real number, cycles per second) at time t [s] into the segment."""
        if self.type == "cyclic":
            return self.frequency * t, self.frequency
        f0, f1, duration = self.frequency, self.end_frequency, self.duration
        if self.law == "log" and f1 != f0:
            k = f1 / f0
            return (f0 * duration / math.log(k) * (k ** (t / duration) - 1.0), f0 * k ** (t / duration))
        return f0 * t + (f1 - f0) * t * t / (2.0 * duration), f0 + (f1 - f0) * t / duration

    def end_level(self, dt: float, start: float) -> float:
        """The level the segment ends at [N] (the next one starts from it)."""
        if self.n is None:
            return start
        return self.value(self.n, dt, start)[0]

    def cycles(self, j: int, dt: float) -> int:
        """Whole cycles completed after j samples of the segment."""
        if self.type not in ("cyclic", "sweep"):
            return 0
        return int(math.floor(self.phase(j * dt)[0] + 1e-9))


@dataclass(frozen=True)
class Block:
    segments: tuple[Segment, ...]
    repeat: int
    end: str  # "continue" | "hold" | "stop"

    @property
    def one(self) -> int | None:
        """Samples of one repetition (None: endless)."""
        if any(s.n is None for s in self.segments):
            return None
        return sum(s.n for s in self.segments)


@dataclass(frozen=True)
class Program:
    """A compiled program; see the module docstring. ``dt`` [s] is the control period."""

    id: int
    name: str
    description: str
    dt: float
    blocks: tuple[Block, ...]
    parameters: dict[str, float] = field(default_factory=dict)  # SI defaults, by parameter name
    amplitude_control: str = "off"  # AMPLITUDE_CONTROLS: the firmware's per-cycle correction
    _starts: tuple[int, ...] = field(init=False, repr=False)  # program position of each block

    def __post_init__(self) -> None:
        starts, p = [], 0
        for block in self.blocks:
            starts.append(p)
            one = block.one
            p = None if one is None or p is None else p + one * block.repeat
        object.__setattr__(self, "_starts", tuple(starts))

    @property
    def length(self) -> int | None:
        """Samples of the whole program (None: endless)."""
        last, start = self.blocks[-1], self._starts[-1]
        return None if last.one is None or start is None else start + last.one * last.repeat

    def _locate(self, p: int) -> tuple[int, int, int]:
        """(block index, repetition, sample within the repetition) of program position p."""
        i = max(0, bisect.bisect_right(self._starts, p) - 1)
        block, q = self.blocks[i], p - self._starts[i]
        one = block.one
        if one is None:
            return i, 0, q
        if q >= one * block.repeat:  # past the end of the program: its last sample
            return i, block.repeat - 1, one
        return i, q // one, q % one

    def value(self, p: int) -> tuple[float, float]:
        """(F_ref [N], dF_ref/dt [N/s]) at program position p (held after the end)."""
        i, repetition, j = self._locate(p)
        level = self.start_level(i, repetition)
        for s in self.blocks[i].segments:
            if s.n is None or j < s.n:
                return s.value(j, self.dt, level)
            level, j = s.end_level(self.dt, level), j - s.n
        return level, 0.0

    def start_level(self, i: int, repetition: int) -> float:
        """The level block i's repetition starts from [N] (the program starts at 0 N)."""
        level = 0.0
        for b in range(i):
            level = self._block_end_level(b, level)
        if repetition == 0:
            return level
        return self._repetition_end(self.blocks[i], self._repetition_end(self.blocks[i], level))

    def _repetition_end(self, block: Block, level: float) -> float:
        for s in block.segments:
            level = s.end_level(self.dt, level)
        return level

    def _block_end_level(self, b: int, level: float) -> float:
        block = self.blocks[b]
        end = self._repetition_end(block, level)
        return end if block.repeat == 1 else self._repetition_end(block, end)

    def cycles_done(self, p: int) -> int:
        """Cycles completed by position p (each period of a cyclic or sweep segment)."""
        done = 0
        for b, block in enumerate(self.blocks):
            start = self._starts[b]
            if start is None or p <= start:
                break
            per_repetition = sum(s.cycles(s.n, self.dt) for s in block.segments if s.n is not None)
            one = block.one
            q = p - start
            if one is None:
                done += _cycles_in(block.segments, q, self.dt)
                break
            full = min(q // one, block.repeat)
            done += full * per_repetition
            if full < block.repeat:
                done += _cycles_in(block.segments, q - full * one, self.dt)
                break
        return done

    def pauses(self) -> list[tuple[int, str]]:
        """(program position, 'hold' | 'stop') at the ends of blocks that pause or stop it."""
        out = []
        for b, block in enumerate(self.blocks):
            one, start = block.one, self._starts[b]
            if block.end != "continue" and one is not None and start is not None:
                out.append((start + one * block.repeat, block.end))
        return out

    def time_left_s(self, p: int) -> float | None:
        n = self.length
        return None if n is None else max(0, n - p) * self.dt


def _cycles_in(segments: tuple[Segment, ...], j: int, dt: float) -> int:
    done = 0
    for s in segments:
        if s.n is None or j < s.n:
            return done + s.cycles(j, dt)
        done += s.cycles(s.n, dt)
        j -= s.n
    return done


# -- loading -------------------------------------------------------------------------------------
def _segment(path: Path, where: str, table: dict, dt: float, params: dict[str, float],
             overrides: dict[str, float], histories: dict[str, tuple]) -> Segment:
    fail = lambda key, problem: ProgramFileError(path, f"{where}.{key}" if key else where, problem)  # noqa: E731
    kind = table.get("type")
    if kind not in SEGMENT_TYPES:
        raise fail("type", f"{kind!r} is not one of {', '.join(SEGMENT_TYPES)}")
    values = dict(table)
    for key, value in list(values.items()):
        if isinstance(value, str) and value in PARAMETERS:  # a parameter of the program
            name = value
            if name not in params:
                raise fail(key, f"refers to the parameter {name!r}, which [parameters] does not declare")
            values[key] = overrides.get(name, params[name]) / _scale_of(PARAMETERS[name])
    keys = {
        "ramp": (Key("type", choices=(kind,)), Key("to_kn", scale=KN), Key("time_s", low=0.0, low_open=True)),
        "dwell": (Key("type", choices=(kind,)), Key("time_s", low=0.0, low_open=True)),
        "step": (Key("type", choices=(kind,)), Key("level_kn", scale=KN), Key("time_s", low=0.0, low_open=True)),
        "cyclic": (Key("type", choices=(kind,)), Key("shape", choices=SHAPES, default="sine"),
                   Key("mean_kn", scale=KN, default=0.0), Key("amplitude_kn", scale=KN, low=0.0),
                   Key("frequency_hz", low=0.0, high=1e3, low_open=True), Key("cycles", low=0.0, default=0.0)),
        "sweep": (Key("type", choices=(kind,)), Key("mean_kn", scale=KN, default=0.0),
                  Key("amplitude_kn", scale=KN, low=0.0), Key("start_hz", low=0.0, high=1e3, low_open=True),
                  Key("end_hz", low=0.0, high=1e3, low_open=True), Key("time_s", low=0.0, low_open=True),
                  Key("law", choices=("linear", "log"), default="linear")),
        "profile": (),
    }[kind]
    if kind == "profile":
        name = values.get("file")
        if not isinstance(name, str) or not name:
            raise fail("file", "must name a CSV file (columns t, f_ref)")
        unknown = set(values) - {"type", "file"}
        if unknown:
            raise fail(sorted(unknown)[0], "unknown key (misspelt?)")
        if name not in histories:  # read once, when the program is read (never while it plays)
            try:
                histories[name] = _read_history((path.parent / name).resolve())
            except CsvReferenceError as exc:
                raise fail("file", str(exc)) from exc
        history = histories[name]
        return Segment(type=kind, n=_samples(history[0][-1], dt) + 1, history=history)
    v = check(values, keys, fail)
    if kind == "ramp":
        return Segment(type=kind, n=_samples(v["time_s"], dt), level=v["to_kn"])
    if kind == "dwell":
        return Segment(type=kind, n=_samples(v["time_s"], dt))
    if kind == "step":
        return Segment(type=kind, n=_samples(v["time_s"], dt), level=v["level_kn"])
    if kind == "cyclic":
        cycles = v["cycles"]
        n = None if cycles == 0 else _samples(cycles / v["frequency_hz"], dt)
        return Segment(type=kind, n=n, mean=v["mean_kn"], amplitude=v["amplitude_kn"],
                       frequency=v["frequency_hz"], shape=v["shape"])
    n = _samples(v["time_s"], dt)
    return Segment(type=kind, n=n, mean=v["mean_kn"], amplitude=v["amplitude_kn"], frequency=v["start_hz"],
                   end_frequency=v["end_hz"], law=v["law"], duration=n * dt)


def _scale_of(key: str) -> float:
    return KN if key.endswith("_kn") else 1.0


def _samples(seconds: float, dt: float) -> int:
    return max(1, round(seconds / dt))


@dataclass(frozen=True)
class ProgramSource:
    """A program file read and checked once (its CSV profiles with it): compiled for a control
    period and parameters without touching the file system again."""

    path: Path
    data: dict
    histories: dict[str, tuple]  # a profile segment's file name -> its (t, F) history
    id: int
    name: str


def read_program(path: Path | str, *, dt: float = 1e-3) -> ProgramSource:
    """Read a program file and check it (by compiling it at ``dt``); ProgramFileError names the key."""
    path = Path(path)
    data = read_toml(path, lambda key, problem: ProgramFileError(path, key, problem))
    histories: dict[str, tuple] = {}
    program = _compile(path, data, histories, dt, {})
    return ProgramSource(path=path, data=data, histories=histories, id=program.id, name=program.name)


def compile_program(source: ProgramSource, *, dt: float, overrides: dict[str, float] | None = None) -> Program:
    """The program of ``source`` at control period ``dt`` [s]; ``overrides`` as :func:`load_program`."""
    return _compile(source.path, source.data, source.histories, dt, overrides or {})


def load_program(path: Path | str, *, dt: float, overrides: dict[str, float] | None = None) -> Program:
    """Read and check a program file; ``overrides`` (SI, by parameter name: 'amplitude' [N],
    'frequency' [Hz], 'offset' [N]) replace the file's parameter defaults. ProgramFileError
    names the key of any problem."""
    path = Path(path)
    data = read_toml(path, lambda key, problem: ProgramFileError(path, key, problem))
    return _compile(path, data, {}, dt, overrides or {})


def _compile(path: Path, data: dict, histories: dict[str, tuple], dt: float, overrides: dict[str, float]) -> Program:
    fail = lambda key, problem: ProgramFileError(path, key, problem)  # noqa: E731
    top = {k: v for k, v in data.items() if k not in ("segment", "parameters")}
    head = check(top, (Key("id", low=1, high=255, integer=True), Key("name", text=True, default=""),
                       Key("description", text=True, default=""),
                       Key("amplitude_control", choices=AMPLITUDE_CONTROLS, default="off")), fail)
    param_keys = tuple(Key(f"parameters.{k}", scale=_scale_of(k), optional=True) for k in PARAMETERS.values())
    p = check(flatten({"parameters": data.get("parameters", {})}), param_keys, fail, prefix="parameters.")
    params = {name: p[f"parameters.{key}"] for name, key in PARAMETERS.items() if p[f"parameters.{key}"] is not None}
    overrides = {k: float(v) for k, v in overrides.items() if k in params}
    blocks: list[Block] = []
    placed: list[tuple[str, Segment]] = []  # (its key, the segment)
    items = data.get("segment", [])
    if not isinstance(items, list) or not all(isinstance(t, dict) for t in items):
        raise fail("segment", "must be an array of tables ([[segment]])")
    for i, table in enumerate(items):
        where = f"segment[{i}]"
        if table.get("type") != "block":
            blocks.append(Block((_segment(path, where, table, dt, params, overrides, histories),), 1, "continue"))
            placed.append((where, blocks[-1].segments[0]))
            continue
        b = check({k: v for k, v in table.items() if k != "segment"},
                  (Key("type", choices=("block",)), Key("repeat", low=1, high=1e9, integer=True, default=1),
                   Key("end", choices=END_ACTIONS, default="continue")),
                  lambda key, problem, w=where: ProgramFileError(path, f"{w}.{key}", problem))
        inner = table.get("segment", [])
        if not isinstance(inner, list) or not inner:
            raise fail(f"{where}.segment", "a block needs at least one segment ([[segment.segment]])")
        segments = tuple(_segment(path, f"{where}.segment[{j}]", s, dt, params, overrides, histories)
                         for j, s in enumerate(inner))
        if any(s.type == "block" for s in segments):
            raise fail(f"{where}.segment", "blocks do not nest")
        blocks.append(Block(segments, b["repeat"], b["end"]))
        placed.extend((f"{where}.segment[{j}]", s) for j, s in enumerate(segments))
    if not blocks:
        raise fail("segment", "a program needs at least one segment")
    for b, block in enumerate(blocks[:-1]):
        if block.one is None:
            raise fail(f"segment[{b}]", "an endless cyclic segment (cycles = 0) must be the program's last")
    if head["amplitude_control"] == "amplitude_phase":
        for where, segment in placed:
            if segment.type in ("cyclic", "sweep") and segment.shape != "sine":
                raise fail(f"{where}.shape", f"'{segment.shape}': amplitude_control = \"amplitude_phase\" "
                           "controls sines only (\"peak_valley\" takes any shape)")
    return Program(id=head["id"], name=head["name"] or path.stem, description=head["description"],
                   dt=dt, blocks=tuple(blocks), parameters={**params, **overrides},
                   amplitude_control=head["amplitude_control"])


DEFAULT_PROGRAMS_DIR = Path(__file__).resolve().parent.parent / "programs"  # a checkout's programs/


class ProgramLibrary:
    """The test programs the firmware can play, by id (BenchCommand.ScenarioId): program files
    read and checked once, at start-up; :meth:`program` compiles one without file I/O."""

    def __init__(self, sources=()):
        self._sources: dict[int, ProgramSource] = {}
        self._compiled: dict[tuple[int, float], Program] = {}
        for source in sources:
            self.add(source)

    @classmethod
    def from_paths(cls, paths, *, dt: float = 1e-3) -> "ProgramLibrary":
        """Every ``*.toml`` of each directory and each file named; ProgramFileError names the
        file and key of the first bad one (or the second file of a duplicate id)."""
        library = cls()
        for path in map(Path, paths):
            files = sorted(path.glob("*.toml")) if path.is_dir() else [path]
            for file in files:
                library.add(read_program(file, dt=dt))
        return library

    def add(self, source: ProgramSource) -> None:
        other = self._sources.get(source.id)
        if other is not None and other.path.resolve() != source.path.resolve():
            raise ProgramFileError(source.path, "id", f"{source.id} is also the id of {other.path}")
        self._sources[source.id] = source

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._sources))

    def source(self, program_id: int) -> ProgramSource | None:
        return self._sources.get(program_id)

    def program(self, program_id: int, *, dt: float, overrides: dict[str, float] | None = None) -> Program | None:
        """The program of this id at control period ``dt`` (compiled once), or None. ``overrides``
        (SI, by parameter name, as :func:`load_program`): compiled afresh each time (not kept:
        an operator may set any values); ProgramFileError names a value its keys refuse."""
        if overrides:
            source = self._sources.get(program_id)
            return None if source is None else compile_program(source, dt=dt, overrides=overrides)
        key = (program_id, dt)
        if key not in self._compiled:
            source = self._sources.get(program_id)
            if source is None:
                return None
            self._compiled[key] = compile_program(source, dt=dt)
        return self._compiled[key]


@functools.lru_cache(maxsize=1)
def default_library() -> ProgramLibrary:
    """The programs of a checkout's ``programs/`` directory (none in an installed wheel)."""
    return ProgramLibrary.from_paths([DEFAULT_PROGRAMS_DIR] if DEFAULT_PROGRAMS_DIR.is_dir() else [])
