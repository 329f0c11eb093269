"""The closed-loop scenarios: a reference, a bench, a supply pressure and a default control law.

The sine scenarios are the seed's figure 5.11 / 6.5 / 6.8 / 7.1 case: a 30 kN, 1 Hz load-force
sine on the spring load. They run 4 s; periods 2-4 are scored (whole periods after the first, so
the start-up transient does not count). The step scenarios are figure 5.10's +-20 and +-40 kN
steps. The references are test program files (``programs/*.toml``, :class:`ProgramFile`): the
firmware plays the same file by its id, so that a bus run plays the very same reference.
``SEED_FIGURES`` holds the seed's figures where it gives them, for the report tables.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from firmware_py.controller_config import SEED_FLOW_PI, KvAdaptation
from firmware_py.program import DEFAULT_PROGRAMS_DIR, Program, ProgramLibrary, read_program
from firmware_py.program_runner import ProgramReference
from firmware_py.reference import Reference
from firmware_py.reference_programs import SEED_SINE_FREQUENCY_HZ, SEED_STEPS_DURATION_S
from benchio.bench_file import BAR, DEFAULT_BENCH, MATCHED_VALVE_BENCH

SINE_DURATION_S = 4.0  # 4 periods of the seed's 1 Hz sine; periods 2-4 are scored

SEED_SUPPLY_PA = 250.0 * BAR  # Appendix A: p_S of the scenarios


@dataclass(frozen=True)
class ProgramFile:
    """A test program file as a scenario's reference: ``(dt) -> Reference`` (its parameters the
    file's own); the firmware plays the same file, selected by :attr:`program_id`."""

    path: str

    def __call__(self, dt: float) -> Reference:
        return ProgramReference(dt=dt, program=self.program(dt))

    def program(self, dt: float) -> Program:
        return _library(self.path).program(self.program_id, dt=dt)

    @property
    def program_id(self) -> int:
        return _library(self.path).ids[0]

    @property
    def name(self) -> str:
        return Path(self.path).stem


@functools.lru_cache(maxsize=None)
def _library(path: str) -> ProgramLibrary:
    """The file read and checked once; the library compiles it once per control period."""
    return ProgramLibrary([read_program(path)])


def programs_of(scenario: "Scenario") -> ProgramLibrary:
    """The firmware's test programs for a run of ``scenario``: its program file alone."""
    return _library(scenario.reference.path)


SEED_SINE = ProgramFile(str(DEFAULT_PROGRAMS_DIR / "seed-sine.toml"))
SEED_STEPS = ProgramFile(str(DEFAULT_PROGRAMS_DIR / "seed-steps.toml"))
HOLD_30KN = ProgramFile(str(DEFAULT_PROGRAMS_DIR / "hold-30kn.toml"))


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One closed-loop run's set-up, SI (bar only in the reports: ``supply_bar``)."""

    name: str
    description: str  # one line, for ``python -m hil list``
    law: str  # default control law: "pi" | "comp1" | "comp2" | "ff"
    supply_pa: float  # default supply pressure p_S [Pa]
    bench_file: str  # bench TOML path (benchio.bench_file)
    duration_s: float  # simulated time [s]
    reference: Callable[[float], Reference]  # dt [s] -> the force reference (a ProgramFile for bus runs)
    period_s: float | None = None  # scoring: whole periods after the first; None = the whole run
    controller_changes: tuple[tuple[str, object], ...] = field(default=())  # ControllerConfig fields
    plant_factors: tuple[tuple[str, float], ...] = field(default=())  # the plant's deviations from the
    # bench file (BenchParameters field, factor): the controller keeps the datasheet values

    @property
    def supply_bar(self) -> float:
        """The default supply for people [bar]."""
        return self.supply_pa / BAR

    def scored_window_s(self) -> tuple[float, float]:
        """[start, end) of the scored time [s]: whole periods after the first, or the whole run."""
        if self.period_s is None:
            return 0.0, self.duration_s
        periods = int(self.duration_s / self.period_s + 1e-9)
        return self.period_s, periods * self.period_s


@dataclass(frozen=True, kw_only=True)
class SeedFigure:
    """A figure the seed reports for a scenario at one supply pressure."""

    mean_abs_error_n: float
    where: str  # the seed's figure / section
    max_abs_error_n: float | None = None
    peak_pressure_bar: float | None = None  # highest chamber pressure (fig. 7.3)


_LAW_TEXT = {
    "pi": "force PI (eq 5.12, table 5.2)",
    "comp1": "flow PI + compensator 1 on p_A (eq 6.1)",
    "comp2": "flow PI + compensator 2 on p_L (eq 6.2)",
    "ff": "flow feed-forward (eq 4.31) + flow PI + compensator 1",
}


def _sine(name: str, law: str, *, bench=DEFAULT_BENCH, note: str = "", changes=()) -> Scenario:
    return Scenario(
        name=name, law=law, supply_pa=SEED_SUPPLY_PA, bench_file=str(bench), duration_s=SINE_DURATION_S,
        reference=SEED_SINE, period_s=1.0 / SEED_SINE_FREQUENCY_HZ, controller_changes=tuple(changes),
        description=f"30 kN 1 Hz sine, spring load: {_LAW_TEXT[law]}{note}",
    )


def _steps(name: str, law: str) -> Scenario:
    return Scenario(
        name=name, law=law, supply_pa=SEED_SUPPLY_PA, bench_file=str(DEFAULT_BENCH),
        duration_s=SEED_STEPS_DURATION_S, reference=SEED_STEPS,
        description=f"+-20/+-40 kN steps (fig. 5.10), spring load: {_LAW_TEXT[law]}",
    )


def _hold(name: str, law: str) -> Scenario:
    return Scenario(
        name=name, law=law, supply_pa=SEED_SUPPLY_PA, bench_file=str(DEFAULT_BENCH), duration_s=HOLD_DURATION_S,
        reference=HOLD_30KN, description=f"static hold at +30 kN, spring load: {_LAW_TEXT[law]}",
    )


HOLD_DURATION_S = 3.0
_MATCHED = ", matched valve sigma = 0.75 (ch. 7)"
_SEED_GAINS = ", the seed's flow gains (table 6.1; unstable with one sample of bus delay)"
SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    _sine("pi-sine", "pi"),
    _sine("comp1-sine", "comp1"),
    _sine("comp2-sine", "comp2"),
    _sine("ff-sine", "ff"),
    _sine("comp1-sine-matched", "comp1", bench=MATCHED_VALVE_BENCH, note=_MATCHED),
    _sine("ff-sine-matched", "ff", bench=MATCHED_VALVE_BENCH, note=_MATCHED),
    _sine("ff-sine-adaptive", "ff", note=", k_v / k_vC estimated online (kv_adaptation on)",
          changes=(("kv_adaptation", KvAdaptation(enabled=True)),)),
    _sine("comp1-sine-uswitch", "comp1", note=", branch from u_v (6.3.3)", changes=(("switch", "valve"),)),
    _sine("comp1-sine-refswitch", "comp1", note=", branch from F_ref (eq 6.7)",
          changes=(("switch", "reference"),)),
    _sine("comp1-sine-const-pa", "comp1", note=", constant p_A = 105 bar (6.3.3)",
          changes=(("constant_p_a", 105.0 * BAR),)),
    _sine("comp1-sine-seed-gains", "comp1", note=_SEED_GAINS, changes=(("flow_pi", SEED_FLOW_PI),)),
    _sine("comp2-sine-seed-gains", "comp2", note=_SEED_GAINS, changes=(("flow_pi", SEED_FLOW_PI),)),
    _steps("pi-steps", "pi"),
    _steps("comp1-steps", "comp1"),
    _steps("ff-steps", "ff"),
    _hold("pi-hold", "pi"),
    _hold("comp1-hold", "comp1"),
    _hold("comp2-hold", "comp2"),
    _hold("ff-hold", "ff"),
)}

# (scenario, supply_bar) -> the seed's figure (sections 5.1.5, 6.3, 6.3.1, 6.3.3, 7.2).
SEED_FIGURES: dict[tuple[str, float], SeedFigure] = {
    ("pi-sine", 250.0): SeedFigure(mean_abs_error_n=1311.0, max_abs_error_n=2200.0, where="fig. 5.11"),
    ("pi-sine", 100.0): SeedFigure(mean_abs_error_n=3098.0, max_abs_error_n=8000.0, where="fig. 6.8"),
    ("comp1-sine", 250.0): SeedFigure(mean_abs_error_n=533.0, max_abs_error_n=900.0, peak_pressure_bar=200.0,
                                      where="fig. 6.5"),
    ("comp1-sine", 100.0): SeedFigure(mean_abs_error_n=550.0, where="fig. 6.8"),
    ("comp2-sine", 250.0): SeedFigure(mean_abs_error_n=537.0, max_abs_error_n=1000.0, where="fig. 6.5"),
    ("comp1-sine-matched", 250.0): SeedFigure(mean_abs_error_n=537.0, peak_pressure_bar=178.0, where="fig. 7.1"),
    ("comp1-sine-refswitch", 250.0): SeedFigure(mean_abs_error_n=539.0, where="fig. 6.11"),
    ("comp1-sine-seed-gains", 250.0): SeedFigure(mean_abs_error_n=533.0, max_abs_error_n=900.0,
                                                 peak_pressure_bar=200.0, where="fig. 6.5"),
    ("comp1-sine-seed-gains", 100.0): SeedFigure(mean_abs_error_n=550.0, where="fig. 6.8"),
    ("comp2-sine-seed-gains", 250.0): SeedFigure(mean_abs_error_n=537.0, max_abs_error_n=1000.0, where="fig. 6.5"),
}


class UnknownScenarioError(KeyError):
    """A scenario name that is not in :data:`SCENARIOS`."""

    def __str__(self) -> str:
        return f"unknown scenario {self.args[0]!r}; known: {', '.join(SCENARIOS)}"


def plant_bench(scenario: Scenario, supply_pa: float | None = None):
    """The plant's BenchParameters of a run: the bench file at the run's supply, with the
    scenario's plant factors (benchio.bench_file.with_factors)."""
    from benchio.bench_file import load_bench, with_factors

    bench = load_bench(scenario.bench_file)
    bench = bench.replace(p_s=scenario.supply_pa if supply_pa is None else float(supply_pa))
    return with_factors(bench, dict(scenario.plant_factors))


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError as exc:
        raise UnknownScenarioError(name) from exc


def seed_figure(scenario: str, supply_bar: float) -> SeedFigure | None:
    return SEED_FIGURES.get((scenario, float(supply_bar)))
