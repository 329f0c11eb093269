"""When a fault becomes detectable: the detectors' conditions, recomputed from a run's records.

The fault campaign measures detection latency "from the moment the fault is detectable". That
moment is computed here, independently of the firmware's detector classes: vectorised numpy over
the readings the firmware received (after the fault injector and the DBC's quantisation), the
commands it sent and the plant's truth, with the thresholds of the controller's [safety]
section. A condition is met when it has held for its persistence; a fault is detectable at the
first sample, from its onset on, at which any condition is met (firmware_py/SAFETY.md gives each
definition). Conditions that compare with a model (the spool model, the load cell's friction and
inertia model, the flow balance) must exceed their tolerance by MODEL_MARGIN, so that two
implementations of the model, a few parts in a thousand apart, cannot disagree on the sample. Communication faults (dropouts, lost, corrupted, delayed or displaced frames) are
detectable at the third period without a complete sample, the sensor timeout's.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from firmware_py.controller_config import ControllerConfig
from firmware_py.supervisor import required_readings
from firmware_py.detectors import SENSOR_NAMES, mask

COMM_KINDS = {"sensor_dropout", "frame_loss", "frame_corruption", "frame_delay", "babbling_node"}
TIMEOUT_PERIODS = 3
MODEL_MARGIN = 1.05


def run_lengths(condition: np.ndarray) -> np.ndarray:
    """For each sample, how many consecutive samples up to it the condition has held."""
    out = np.zeros(condition.size, dtype=np.int64)
    count = 0
    for i, c in enumerate(condition):
        count = count + 1 if c else 0
        out[i] = count
    return out


def first_met(condition: np.ndarray, persistence: int, start: int) -> int | None:
    """The first sample >= start at which ``condition`` has held for ``persistence`` samples."""
    hits = np.nonzero(run_lengths(condition)[start:] >= persistence)[0]
    return None if hits.size == 0 else int(start + hits[0])


def friction(v: np.ndarray, c: ControllerConfig) -> np.ndarray:
    """Eq 4.14 on arrays [N]."""
    return np.tanh(v / c.gamma) * (c.f_c + (c.f_s - c.f_c) * np.exp(-np.abs(v) / c.c_s)) + c.b_v * v


def spool_model(u: np.ndarray, c: ControllerConfig, x0: float) -> np.ndarray:
    """The valve's linear second-order response (eq 4.11 without the slew limit) to the commands
    held over each period, exact zero-order-hold discretisation: x_v expected at each sample."""
    w, z = c.omega_v, c.zeta_v
    a = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
    b = np.array([[0.0], [w * w]])
    ad, bd, *_ = signal.cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), c.dt, method="zoh")
    x = np.array([x0, 0.0])
    out = np.empty(u.size)
    for k in range(u.size):
        out[k] = x[0]
        x = ad @ x + bd[:, 0] * u[k]
    return out


def conditions(run, config: ControllerConfig, rails: dict[str, tuple[float, float]],
               derived: frozenset[str] = frozenset()) -> dict[str, tuple]:
    """name -> (condition per sample, persistence) of every detector the oracle recomputes.

    ``derived``: readings the rig has no transducer for (an I/O profile's v_p from x_p, x_v from
    the valve model); the comparisons of a derived reading with its source are left out, as the
    supervisor leaves them out, and a derived reading has no rails."""
    r, t, sc, dt = run.received, run.trace, config.safety, config.dt
    p_a, p_b, p_s, p_t, x, v, x_v, f_cell = (r[n] for n in SENSOR_NAMES)
    n = x.size
    commanded = run.commanded  # what the firmware sent after each sample (its spool model's input)
    u_prev = np.concatenate([[0.0], commanded[:-1]])
    out: dict[str, tuple] = {}
    # load cell against the pressures, friction and inertia (eq 4.18)
    alpha = dt / (5e-3 + dt)
    accel = signal.lfilter([alpha], [1.0, alpha - 1.0], np.concatenate([[0.0], np.diff(v) / dt]))
    residual = f_cell - (config.mass * accel + config.area_a * p_a - config.area_b * p_b + friction(v, config))
    out["cell_plausibility"] = ((np.abs(residual) > MODEL_MARGIN * sc.cell_plausibility.tolerance)
                                & (np.abs(x) < sc.soft_limits.envelope), sc.cell_plausibility.persistence)
    # frozen readings while the valve is open and the piston moves
    moving = (np.abs(u_prev) > sc.frozen_sensor.min_valve) & (np.abs(v) > sc.frozen_sensor.min_velocity)
    frozen = np.zeros(n, dtype=bool)
    for values in (p_a, p_b, x, f_cell):
        same = np.concatenate([[False], values[1:] == values[:-1]])
        frozen |= run_lengths(same & moving) >= sc.frozen_sensor.samples
    out["frozen_sensor"] = (frozen, 1)
    # x_p's change over the window against the integral of v_p
    w = sc.motion_consistency.window
    inc = np.concatenate([[0.0], 0.5 * (v[1:] + v[:-1]) * dt])
    cum = np.cumsum(inc)
    motion = np.zeros(n, dtype=bool)
    if n > w:
        motion[w:] = np.abs((x[w:] - x[:-w]) - (cum[w:] - cum[:-w])) > sc.motion_consistency.tolerance
    if "v_p" not in derived:
        out["motion_consistency"] = (motion, sc.motion_consistency.persistence)
    # supply window (power high) and tank pressure
    sw = sc.supply_window
    out["supply_window"] = (((p_s < sw.high[0] * config.p_s) | (p_s > sw.high[1] * config.p_s))
                            | (np.abs(p_t - config.p_t) > sw.tank_tolerance), sw.persistence)
    tol = sc.pressure_order.tolerance
    out["pressure_order"] = ((p_a > p_s + tol) | (p_a < p_t - tol) | (p_b > p_s + tol) | (p_b < p_t - tol),
                             sc.pressure_order.persistence)
    # the spool against the valve model driven by what was commanded
    model = spool_model(commanded, config, float(x_v[0]))
    if "x_v" not in derived:
        out["spool_following"] = (np.abs(x_v - model) > MODEL_MARGIN * sc.spool_following.tolerance,
                                  sc.spool_following.persistence)
    # the specimen's force falling faster than a specimen lets it, from a loaded state
    sb = sc.specimen_break
    f_abs = np.abs(f_cell)
    peak = np.zeros(n)
    for lag in range(1, sb.drop_window + 1):
        peak[lag:] = np.maximum(peak[lag:], f_abs[:-lag])
    out["specimen_break_drop"] = ((peak >= sb.drop_arm) & (f_abs <= sb.drop_fraction * peak), 1)
    # limits
    f_fb = f_cell if config.feedback == "cell" else config.area_a * (p_a - config.alpha * p_b)
    for name, values in (("force", f_fb), ("position", x), ("velocity", v), ("p_a", p_a), ("p_b", p_b),
                         ("p_s", p_s)):
        lim = getattr(sc, name)
        for side, bound, action in (("lower", lim.lower, lim.lower_action), ("upper", lim.upper, lim.upper_action)):
            if bound is not None and action:
                cond = values < bound if side == "lower" else values > bound
                out[f"{name}_{side}"] = (cond, lim.persistence)
    # readings at or beyond their transducer's rails, among those the loop needs
    required = required_readings(config.law, config.switch, config.feedback)
    invalid = np.zeros(n, dtype=bool)
    for name in SENSOR_NAMES:
        if required & mask(name) and name in rails:
            lo, hi = rails[name]
            invalid |= ~((r[name] > lo) & (r[name] < hi))
    out["sensor_range"] = (invalid, 1)
    # unexplained flow at rest (flow balance)
    fb = sc.flow_balance
    k_va, k_vb = config.k_v, config.sigma * config.k_v
    pos = x_v >= 0.0
    dp_a = np.where(pos, p_s - p_a, p_a - p_t)
    dp_b = np.where(pos, p_b - p_t, p_s - p_b)
    q_a = k_va * x_v * np.sign(dp_a) * np.sqrt(np.abs(dp_a)) + v * config.area_a
    q_b = k_vb * x_v * np.sign(dp_b) * np.sqrt(np.abs(dp_b)) + v * config.area_b
    quiet = (np.abs(v) <= fb.max_velocity) & (np.abs(x_v) <= fb.max_spool)
    m = fb.persistence
    flow = np.zeros(n, dtype=bool)
    if n > m:
        ca, cb = np.cumsum(np.concatenate([[0.0], q_a])), np.cumsum(np.concatenate([[0.0], q_b]))
        mean_a = (ca[m + 1:] - ca[1:-m]) / m  # rows k-m+1..k
        mean_b = (cb[m + 1:] - cb[1:-m]) / m
        v_a = config.v_a0 - x[m:] * config.area_a
        v_b = config.v_b0 + x[m:] * config.area_b
        r_a = mean_a - v_a / config.beta * (p_a[m:] - p_a[:-m]) / (m * dt)
        r_b = v_b / config.beta * (p_b[m:] - p_b[:-m]) / (m * dt) + mean_b
        all_quiet = run_lengths(quiet)[m:] >= m + 1
        flow[m:] = all_quiet & (np.maximum(np.abs(r_a), np.abs(r_b)) > MODEL_MARGIN * fb.tolerance)
    out["flow_balance"] = (flow, 1)
    return out


def specimen_break_detectable(run, config: ControllerConfig, k_f: int) -> tuple[int | None, str]:
    """Loaded at the break (|F_cell| >= drop_arm just before it): the first sample without the
    specimen, k_f + 1. Else: once the piston has travelled ``travel`` from where the cell last
    read more than idle_force."""
    sb = config.safety.specimen_break
    f = run.received["f_cell"]
    x = run.received["x_p"]
    if k_f + 1 >= f.size:
        return None, "the run ends at the break"
    if abs(f[k_f]) >= sb.drop_arm:
        return k_f + 1, f"|F_cell| = {abs(f[k_f]) / 1e3:.1f} kN >= drop arm: the drop shows at once"
    loaded = np.nonzero(np.abs(f[:k_f + 1]) > sb.idle_force)[0]
    x_from = x[loaded[-1] + 1] if loaded.size and loaded[-1] + 1 < x.size else x[k_f]
    travelled = np.nonzero(np.abs(x[k_f + 1:] - x_from) >= sb.travel)[0]
    if travelled.size == 0:
        return None, "the piston never travelled far enough unloaded"
    return int(k_f + 1 + travelled[0]), f"unloaded for {sb.travel * 1e3:g} mm of travel"


def detectable(run, config: ControllerConfig, rails: dict, fault, *, derived: frozenset[str] = frozenset(),
               protected: bool = True) -> tuple[int | None, str]:
    """(the sample at which ``fault`` (a plant_sim.faults.Fault) became detectable, or None; why).

    ``protected``: the sensor frames carry E2E protection (a corrupted frame is then a lost one;
    without it a corrupted frame is wrong data, detectable only by what the detectors see)."""
    dt = config.dt
    k_f = round(fault.at_s / dt)
    k_end = run.trace.t.size if fault.until_s is None else round(fault.until_s / dt)
    if fault.kind == "specimen_break":
        return specimen_break_detectable(run, config, k_f)
    target = fault.params.get("frame", "all")
    commands_only = fault.kind in ("frame_loss", "frame_corruption") and target in ("ValveCommand",
                                                                                     "HydraulicCommand")
    undetected_corruption = fault.kind == "frame_corruption" and not protected
    if fault.kind in COMM_KINDS and not commands_only and not undetected_corruption:
        every = int(fault.params.get("every_n", 1))
        if every == 1 and k_end - k_f >= TIMEOUT_PERIODS:
            return k_f + TIMEOUT_PERIODS - 1, "the third period without a complete sample (sensor timeout)"
        return None, "fewer than 3 consecutive samples lost: tolerated by design"
    best, why = None, "no detector's condition is met by the data"
    for name, (condition, persistence) in conditions(run, config, rails, derived).items():
        k = first_met(condition, persistence, k_f)
        if k is not None and (best is None or k < best):
            best, why = k, f"{name} condition met"
    return best, why


def detected(run, k_f: int) -> tuple[int | None, str]:
    """The first period from k_f on at which the firmware latched a fault (or an indicating
    detector reported its condition), and what it was."""
    from dbc.vocabulary import FIRST_DETECTOR, BenchState, FaultCode

    faulted = np.nonzero(run.states[k_f:] >= BenchState.FAULT_REACTION)[0]
    k_fault = None if faulted.size == 0 else int(k_f + faulted[0])
    flagged = np.nonzero(run.present[k_f:] & (1 << (FaultCode.FLOW_BALANCE - FIRST_DETECTOR)))[0]
    k_flag = None if flagged.size == 0 else int(k_f + flagged[0])
    if k_fault is not None and (k_flag is None or k_fault <= k_flag):
        return k_fault, run.first_out.name.lower()
    if k_flag is not None:
        return k_flag, "flow_balance (indicate)"
    return None, "none"


def invalid_commands(run, config: ControllerConfig, rails: dict) -> int:
    """Samples at which a reading the loop needs was invalid and the valve still got a non-zero
    or enabled command: must be 0."""
    required = required_readings(config.law, config.switch, config.feedback)
    bad = np.zeros(run.trace.t.size, dtype=bool)
    for name in SENSOR_NAMES:
        if required & mask(name) and name in rails:
            lo, hi = rails[name]
            values = run.received[name]
            bad |= ~((values > lo) & (values < hi))
    return int(np.count_nonzero(bad & ((run.trace.u_v != 0.0) | run.enabled)))


def fmt_latency(detect_k: int | None, detected_k: int | None) -> str:
    if detect_k is None:
        return "-"
    if detected_k is None:
        return "missed"
    return str(detected_k - detect_k)

