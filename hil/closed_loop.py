"""Firmware and plant in one process, no bus: the reference run that the CAN runs must equal.

Each control period k (T_s = the controller's dt, which is also the plant's step):
  1. the plant's measurements at t_k become a :class:`SensorSample` (through ``sensor_transform``);
  2. the controller computes u_v from it and the reference (f_ref, f_ref_rate) at k;
  3. u_v (through ``command_transform``) is held by the plant over [t_k, t_k+1): a zero-order hold,
     which is what the bus does in lockstep. ``delay_samples`` = d > 0 holds it over
     [t_k+d, t_k+d+1) instead (u_v = 0 before), the transport delay of a free-running bus.
The hooks are identities by default; the CAN layer passes the DBC's quantisation so that this run
and the bus run agree sample for sample. Nothing here reads a clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from dbc.frames import sensor_sample_of
from firmware_py.controller_config import ControllerConfig, load_controller_config
from firmware_py.force_loop import SensorSample, feedback_force
from firmware_py.laws import make_controller
from hil.scenarios import Scenario, get_scenario, plant_bench
from benchio.bench_file import load_bench
from plant_sim.simulator import PlantSimulator

SensorTransform = Callable[[SensorSample], SensorSample]
CommandTransform = Callable[[float], float]


@dataclass(frozen=True, kw_only=True)
class Trace:
    """One closed-loop run, sample k at t_k = k dt (SI). ``u_v`` is the command held over k -> k+1."""

    scenario: str
    law: str
    dt: float  # s
    supply_pa: float  # Pa
    fixed_point: bool
    delay_samples: int = 0  # transport delay controller -> valve [periods]
    t: np.ndarray  # s
    f_ref: np.ndarray  # N
    f_ref_rate: np.ndarray  # N/s
    f_l: np.ndarray  # load force of the plant, p_A A_A - p_B A_B (eq 4.25) [N]
    f_cell: np.ndarray  # N
    f_fb: np.ndarray  # the controller's feedback force [N]
    error: np.ndarray  # the controller's force error [N]
    u_v: np.ndarray  # command the plant holds over k -> k+1 (after command_transform and delay) [-]
    u_ctrl: np.ndarray  # the controller's output of sample k [-]
    u_unsat: np.ndarray  # the controller's unsaturated output [-]
    x_v: np.ndarray  # spool position [-]
    x_p: np.ndarray  # m
    v_p: np.ndarray  # m/s
    p_a: np.ndarray  # Pa
    p_b: np.ndarray  # Pa
    p_s: np.ndarray  # Pa
    q_a: np.ndarray  # m^3/s
    q_ref: np.ndarray  # m^3/s
    q_ff: np.ndarray  # m^3/s
    integrator: np.ndarray
    branch: np.ndarray  # +1 supply-side drop, -1 tank-side, 0 none
    saturated: np.ndarray  # bool
    fault: np.ndarray  # int
    kv_ratio: np.ndarray | None = None  # the law's k_v / k_vC estimate in use (None: not recorded)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt

    def columns(self) -> dict[str, np.ndarray]:
        """The per-sample signals by name, in field order."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {name: value for name, value in values.items() if isinstance(value, np.ndarray)}

    def write_csv(self, path: Path | str) -> None:
        """All per-sample signals, SI, one row per control period, header = signal names."""
        cols = self.columns()
        data = np.column_stack([c.astype(float) for c in cols.values()])
        np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")


def controller_config_for(scenario: Scenario, *, law: str | None = None, config: ControllerConfig | None = None,
                          supply_pa: float | None = None) -> ControllerConfig:
    """The controller of a scenario: controller.toml, told the bench file's datasheet values
    (geometry, valve, sigma, friction), the working supply pressure of the run (the supervisor's
    supply window; the law uses the measured p_S), the law and the scenario's changes."""
    base = load_controller_config() if config is None else config
    base = base.with_bench(load_bench(scenario.bench_file))
    supply = scenario.supply_pa if supply_pa is None else float(supply_pa)
    return base.with_changes(law=scenario.law if law is None else law, p_s=supply,
                             **dict(scenario.controller_changes))


def _identity(value):
    return value


def run_closed_loop(scenario: Scenario | str, *, supply_pa: float | None = None, law: str | None = None,
                    fixed_point: bool = False, sensor_transform: SensorTransform | None = None,
                    command_transform: CommandTransform | None = None,
                    config: ControllerConfig | None = None, duration_s: float | None = None,
                    delay_samples: int = 0) -> Trace:
    """Run ``scenario`` (or its name) to its duration and return the trace.

    ``supply_pa`` [Pa] overrides the scenario's supply, ``law`` its control law, ``config`` the
    controller.toml it starts from, ``duration_s`` its length; ``delay_samples`` adds a transport
    delay of that many periods between the controller and the valve. The plant starts at rest (null
    pressures of eqs 4.35-4.36 at this supply); the reference starts bumplessly from the force the
    controller measures in sample 0 (after ``sensor_transform``), and the controller is reset to it.
    """
    if isinstance(scenario, str):
        scenario = get_scenario(scenario)
    cfg = controller_config_for(scenario, law=law, config=config)
    supply = scenario.supply_pa if supply_pa is None else float(supply_pa)
    sense = _identity if sensor_transform is None else sensor_transform
    command = _identity if command_transform is None else command_transform
    dt = cfg.dt
    if isinstance(delay_samples, bool) or not isinstance(delay_samples, int) or delay_samples < 0:
        raise ValueError(f"delay_samples must be an integer >= 0, got {delay_samples!r}")
    in_flight = deque([0.0] * delay_samples)  # commands sent, not yet at the valve

    plant = PlantSimulator(plant_bench(scenario, supply), dt=dt)
    controller = make_controller(cfg, fixed_point=fixed_point)
    measured = plant.sample()
    sensors = sense(sensor_sample_of(measured))  # each plant sample passes the hook exactly once
    f_start = feedback_force(sensors, cfg)
    controller.reset(f_measured=f_start)
    reference = scenario.reference(dt).start_from(f_start)

    n = round((scenario.duration_s if duration_s is None else duration_s) / dt)
    rows = []
    for k in range(n):
        if k:
            sensors = sense(sensor_sample_of(measured))
        f_ref, f_ref_rate = reference.value(k)
        out = controller.step(sensors, f_ref, f_ref_rate)
        in_flight.append(command(out.u_v))
        u_v = in_flight.popleft()
        rows.append((k * dt, f_ref, f_ref_rate, measured.f_l, measured.f_cell, out.f_fb, out.error, u_v,
                     out.u_v, out.u_unsat, measured.x_v, measured.x_p, measured.v_p, measured.p_a,
                     measured.p_b, measured.p_s, measured.q_a, out.q_ref, out.q_ff, out.integrator,
                     out.branch, out.saturated, out.fault, out.kv_ratio))
        measured = plant.step(u_v)

    names = ("t", "f_ref", "f_ref_rate", "f_l", "f_cell", "f_fb", "error", "u_v", "u_ctrl", "u_unsat",
             "x_v", "x_p", "v_p", "p_a", "p_b", "p_s", "q_a", "q_ref", "q_ff", "integrator", "branch",
             "saturated", "fault", "kv_ratio")
    cols = dict(zip(names, (np.array(c, dtype=float) for c in zip(*rows)))) if rows else \
        {name: np.zeros(0) for name in names}
    cols["branch"] = cols["branch"].astype(np.int8)
    cols["saturated"] = cols["saturated"].astype(bool)
    cols["fault"] = cols["fault"].astype(np.int32)
    return Trace(scenario=scenario.name, law=cfg.law, dt=dt, supply_pa=supply, fixed_point=fixed_point,
                 delay_samples=delay_samples, **cols)
