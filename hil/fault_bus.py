"""The fault campaign's representative set on a bus, in lockstep: each case must end exactly as
it does in process (same first-out cause, tripped at the same sample)."""

from __future__ import annotations

from hil.fault_campaign import MOMENTS, Case, fault_texts
from hil.in_process import run_scenario
from hil.scenarios import get_scenario
from plant_sim.faults import FaultSchedule

# (label, law, moment): one case of each family of faults
BUS_SET = (
    ("specimen_break", "ff", "peak"),
    ("p_a offset", "comp1", "zero_crossing"),
    ("supply loss and return", "pi", "static_hold"),
    ("x_p dropout", "ff", "zero_crossing"),
    ("sensor frames corrupted", "comp2", "peak"),
    ("spool stuck", "ff", "static_hold"),
)


def bus_cases() -> list[Case]:
    out = []
    for label, law, moment in BUS_SET:
        texts = dict(fault_texts(MOMENTS[moment][1]))[label]
        out.append(Case(label, law, moment, tuple(texts)))
    return out


def run_bus_set(bus: str, profile: str = "") -> list[dict]:
    """Each case of BUS_SET on ``bus`` (lockstep) and in process; the comparison. ``profile``: a
    rig's I/O profile (path) both runs use."""
    from hil.bus_run import run_on_bus
    from hil.processes import ChildDied, RunError
    from hil.fault_campaign import load_case_profile

    loaded = load_case_profile(profile)
    loaded = None if loaded is None or loaded.closed_by == "index" else loaded

    rows = []
    for case in bus_cases():
        scenario = get_scenario(case.scenario)
        duration = MOMENTS[case.moment][1] + 1.5
        local_profile = profile if loaded is not None else None
        try:
            result = run_on_bus(scenario, bus=bus, mode="lockstep", duration_s=duration, faults=list(case.faults),
                                announce=lambda _: None, profile=local_profile)
        except (RunError, ChildDied) as exc:  # a run that did not finish is a failed case, said in one line
            rows.append({"label": case.label, "law": case.law, "moment": case.moment, "bus_first_out": "-",
                         "in_process_first_out": "-", "bus_trip_sample": None, "in_process_trip_sample": None,
                         "bus": bus, "same": False, "error": str(exc).splitlines()[0]})
            continue
        local = run_scenario(scenario, faults=FaultSchedule.from_cli(list(case.faults)), duration_s=duration,
                             profile=loaded)
        bus_trips = result.firmware_stats.get("trips", [])
        row = {"label": case.label, "law": case.law, "moment": case.moment,
               "bus_first_out": result.firmware_stats["first_out"],
               "in_process_first_out": local.first_out.name.lower(),
               "bus_trip_sample": bus_trips[0]["sample"] if bus_trips else None,
               "in_process_trip_sample": local.trips[0].sample if local.trips else None,
               "bus": result.metrics["bus"]}
        row["same"] = (row["bus_first_out"] == row["in_process_first_out"]
                       and row["bus_trip_sample"] == row["in_process_trip_sample"])
        rows.append(row)
    return rows
