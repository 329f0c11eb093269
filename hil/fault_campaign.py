"""The fault campaign: every fault at several moments under each law, and its goals.

Each case runs the whole firmware against the simulated bench in process (hil/in_process.py,
deterministic), injects one fault at one moment of one reference, and measures: whether and when
the firmware detected it against the moment it became detectable (hil/fault_oracle.py), the
action and the state it reached, the largest |u_v| the valve got after the detection, the
smallest distance to an end stop and the peak chamber pressure after the onset, and the valve
commands given while a needed reading was invalid. A representative set also runs on the bus in
lockstep, where it must end exactly as in process.

Goals (issue 8): every detectable case detected within 2 periods of becoming detectable (a lost
sample stream: within its 3-period timeout of the onset); no end-stop contact; peak chamber
pressure below 350 bar; no valve command from invalid data.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
from dataclasses import asdict, dataclass

import numpy as np

from dbc import BenchCodec
from hil import fault_oracle as oracle
from hil.in_process import run_scenario
from hil.scenarios import get_scenario
from plant_sim.faults import FaultSchedule

LAWS = ("pi", "comp1", "comp2", "ff")
# moment -> (scenario suffix, onset [s]): the seed sine's zero crossing and peak, a static hold.
MOMENTS = {"zero_crossing": ("sine", 1.5), "peak": ("sine", 1.25), "static_hold": ("hold", 1.0)}
AFTER_S = 1.5  # the run goes on this long after the onset (the stop taper is 1 s)
LATENCY_GOAL = 2  # periods from detectable to detected
COMM_LATENCY_GOAL = 3  # periods from the onset: the sensor timeout
PRESSURE_GOAL_PA = 350e5
_SENSOR_FAULTS = {  # sensor -> (offset, drift rate per s, noise sigma), in the fault's units
    "p_a": ("offset_bar=40", "rate_bar_per_s=200", "sigma_bar=20"),
    "p_b": ("offset_bar=40", "rate_bar_per_s=200", "sigma_bar=20"),
    "p_s": ("offset_bar=-60", "rate_bar_per_s=-500", "sigma_bar=40"),
    "p_t": ("offset_bar=10", "rate_bar_per_s=50", "sigma_bar=5"),
    "x_p": ("offset_mm=20", "rate_mm_per_s=500", "sigma_mm=2"),
    "v_p": ("offset_mm_s=200", "rate_mm_s_per_s=2000", "sigma_mm_s=100"),
    "x_v": ("offset_percent=20", "rate_percent_per_s=200", "sigma_percent=10"),
    "f_cell": ("offset_kn=20", "rate_kn_per_s=200", "sigma_kn=10"),
}


def fault_texts(t: float) -> list[tuple[str, list[str]]]:
    """(label, --fault texts) of every fault the campaign injects at onset t [s]."""
    u = f"{t + 0.1:g}"
    cases = [("specimen_break", [f"specimen_break@{t:g}"])]
    for sensor, (offset, drift, noise) in _SENSOR_FAULTS.items():
        cases += [(f"{sensor} stuck", [f"sensor_stuck@{t:g}:sensor={sensor}"]),
                  (f"{sensor} offset", [f"sensor_offset@{t:g}:sensor={sensor},{offset}"]),
                  (f"{sensor} drift", [f"sensor_drift@{t:g}:sensor={sensor},{drift}"]),
                  (f"{sensor} noise", [f"sensor_noise@{t:g}:sensor={sensor},{noise}"]),
                  (f"{sensor} dropout", [f"sensor_dropout@{t:g}:sensor={sensor},until_s={u}"])]
    cases += [
        ("supply loss and return", [f"supply_loss@{t:g}:until_s={t + 0.5:g}"]),
        ("spool stuck", [f"spool_stuck@{t:g}:until_s={t + 0.5:g}"]),
        ("spool drift", [f"spool_drift@{t:g}:rate_percent_per_s=50"]),
        ("leak A-B", [f"leak_internal@{t:g}:flow_l_min_at_100_bar=30"]),
        ("leak A-tank", [f"leak_external@{t:g}:path=a,flow_l_min_at_100_bar=30"]),
        ("sensor frames lost 20 ms", [f"frame_loss@{t:g}:frame=SensorMotion,until_s={t + 0.02:g}"]),
        ("one sensor frame lost", [f"frame_loss@{t:g}:frame=SensorMotion,until_s={t + 0.001:g}"]),
        ("sensor frames corrupted", [f"frame_corruption@{t:g}:frame=SensorHydraulic,until_s={t + 0.02:g}"]),
        ("sensor frames delayed", [f"frame_delay@{t:g}:frame=SensorForce,delay_periods=5,until_s={t + 0.05:g}"]),
        ("babbling node", [f"babbling_node@{t:g}:until_s={t + 0.05:g}"]),
        ("valve commands lost", [f"frame_loss@{t:g}:frame=ValveCommand,until_s={t + 0.02:g}"]),
    ]
    return cases


@dataclass(frozen=True)
class Case:
    label: str
    law: str
    moment: str
    faults: tuple[str, ...]
    profile: str = ""  # a rig's I/O profile (path); "": the bench DBC

    @property
    def scenario(self) -> str:
        return f"{self.law}-{MOMENTS[self.moment][0]}"


@dataclass
class CaseResult:
    label: str
    law: str
    moment: str
    detectable_k: int | None
    detectable_why: str
    detected_k: int | None
    cause: str
    latency: int | None  # periods (from detectable; from the onset for a lost sample stream)
    latency_goal: int
    action: str
    final_state: str
    max_u_after: float | None  # largest |u_v| held after the detection (None: not detected)
    min_stop_distance_mm: float  # smallest distance of the piston to an end stop after the onset
    peak_pressure_bar: float  # largest chamber pressure after the onset
    invalid_commands: int
    passed: bool
    problems: list[str]


def all_cases(laws=LAWS, moments=tuple(MOMENTS), profile: str = "") -> list[Case]:
    """Every fault at every moment under every law; on a rig's profile, without the faults of
    transducers the rig does not have (its v_p or x_v is derived: there is nothing to fail)."""
    loaded = load_case_profile(profile)
    absent = set() if loaded is None or loaded.closed_by == "index" else {"v_p", "x_v"} - set(loaded.inputs)
    return [Case(label, law, moment, tuple(texts), profile) for moment in moments for law in laws
            for label, texts in fault_texts(MOMENTS[moment][1])
            if label.split(" ")[0] not in absent]


@functools.cache
def load_case_profile(path: str):
    from benchio.io_profile import load_profile

    return load_profile(path) if path else None


def run_case(case: Case) -> CaseResult:
    """One case in process; see the module docstring."""
    scenario = get_scenario(case.scenario)
    schedule = FaultSchedule.from_cli(list(case.faults))
    fault = schedule.faults[0]
    onset = fault.at_s
    profile = load_case_profile(case.profile)
    if profile is not None and profile.closed_by == "index":
        profile = None
    run = run_scenario(scenario, faults=schedule, duration_s=onset + AFTER_S, profile=profile)
    from hil.closed_loop import controller_config_for

    config = controller_config_for(scenario)
    if profile is None:
        rails, derived, protected = BenchCodec().sensor_rails(), frozenset(), True
    else:
        from dbc.rig_codec import RigCodec

        rails = RigCodec(profile).rails()
        derived = frozenset({"v_p", "x_v"} - set(profile.inputs))
        protected = all(profile.frames[m].e2e == "P01" for m in profile.input_messages)
    dt = config.dt
    k_f = round(onset / dt)
    comm = fault.kind in oracle.COMM_KINDS and fault.params.get("frame") not in ("ValveCommand",)
    if not protected and fault.kind == "frame_corruption":
        comm = False  # no E2E: a corrupted frame is wrong data, for the detectors to see
    k_det, why = oracle.detectable(run, config, rails, fault, derived=derived, protected=protected)
    goal = COMM_LATENCY_GOAL if comm else LATENCY_GOAL
    start = k_f if comm and k_det is not None else k_det
    k_got, cause = oracle.detected(run, k_f)
    latency = None if k_det is None or k_got is None else k_got - start
    t = run.trace
    after = slice(k_f, None)
    after_det = slice(k_got, None) if k_got is not None else slice(0, 0)
    u_after = float(np.max(np.abs(t.u_v[after_det]))) if k_got is not None else None
    half = get_bench_half_stroke(scenario)
    stop_distance = float(half - np.max(np.abs(t.x_p[after]))) * 1e3
    peak = float(max(t.p_a[after].max(), t.p_b[after].max()))
    invalid = oracle.invalid_commands(run, config, rails)
    from dbc.vocabulary import BenchState

    problems = []
    if k_det is not None:
        if k_got is None:
            problems.append("detectable but not detected")
        elif latency > goal:
            problems.append(f"detected {latency} periods after {'the onset' if comm else 'it became detectable'} "
                            f"(goal <= {goal})")
    if stop_distance <= 0.0:
        problems.append("the piston reached an end stop")
    if peak >= PRESSURE_GOAL_PA:
        problems.append(f"chamber pressure {peak / 1e5:.0f} bar >= 350 bar")
    if invalid:
        problems.append(f"{invalid} valve commands while a needed reading was invalid")
    action = run.trips[0].action.name.lower() if run.trips else ("indicate" if k_got is not None else "none")
    return CaseResult(
        label=case.label, law=case.law, moment=case.moment, detectable_k=k_det, detectable_why=why, detected_k=k_got,
        cause=cause, latency=latency, latency_goal=goal, action=action,
        final_state=BenchState(int(run.states[-1])).name.lower(),
        max_u_after=None if u_after is None else round(u_after, 6),
        min_stop_distance_mm=round(stop_distance, 2), peak_pressure_bar=round(peak / 1e5, 1),
        invalid_commands=invalid, passed=not problems, problems=problems)


def get_bench_half_stroke(scenario) -> float:
    from benchio.bench_file import load_bench

    return load_bench(scenario.bench_file).half_stroke


def run_cases(cases: list[Case], *, workers: int | None = None) -> list[CaseResult]:
    """Every case, in parallel over ``workers`` processes (default: the CPUs), in case order."""
    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(cases) == 1:
        return [run_case(c) for c in cases]
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        return pool.map(run_case, cases, chunksize=1)


def summary(results: list[CaseResult]) -> dict:
    """Counts against the goals, and the worst figures."""
    detectable = [r for r in results if r.detectable_k is not None]
    latencies = [r.latency for r in detectable if r.latency is not None]
    return {
        "cases": len(results),
        "passed": sum(r.passed for r in results),
        "detectable": len(detectable),
        "detected_in_time": sum(1 for r in detectable if r.latency is not None and r.latency <= r.latency_goal),
        "not_detectable": len(results) - len(detectable),
        "not_detectable_cases": _count(f"{r.label} ({r.moment}): {r.detectable_why}" for r in results
                                       if r.detectable_k is None),
        "tripped_though_not_detectable": sum(1 for r in results if r.detectable_k is None and r.detected_k is not None),
        "max_latency": max(latencies) if latencies else None,
        "min_stop_distance_mm": min(r.min_stop_distance_mm for r in results) if results else None,
        "peak_pressure_bar": max(r.peak_pressure_bar for r in results) if results else None,
        "invalid_commands": sum(r.invalid_commands for r in results),
    }


def _count(items) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return counts


def as_dicts(results: list[CaseResult]) -> list[dict]:
    return [asdict(r) for r in results]
