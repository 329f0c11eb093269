"""``python -m hil identify``: the commissioning test, its fits and a controller fragment.

The firmware plays ``programs/identify.toml`` in closed loop (law comp1) under its supervisor; a
latched fault aborts the identification (exit 1). In process by default (a simulated bench, e.g.
with ``--plant-factor q_n=0.7`` for a valve off its datasheet); with ``--bus`` on the bus in
lockstep with the bench PC's recorder, and the fit reads the recording. Writes to ``--out``:
``controller-fragment.toml`` (the [bench] keys the estimates replace), ``identification.json``
and ``report.html`` with the fit plots.
"""

from __future__ import annotations

import argparse
import dataclasses
import html
import json
import math
import sys
from pathlib import Path

import numpy as np

PROGRAM = Path(__file__).resolve().parent.parent / "programs" / "identify.toml"
SCENARIO = "comp1-sine"  # its law, bench and supply; the program replaces its reference


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bus", help="run on this bus (lockstep, recorded by the bench PC's recorder): "
                                      "auto, socketcan:CH, local:CH; default: in process")
    parser.add_argument("--profile", help="the rig's I/O profile (TOML, profiles/)")
    parser.add_argument("--bench", help="bench file (TOML) of the plant and of the datasheet values")
    parser.add_argument("--plant-factor", action="append", default=[], metavar="NAME=FACTOR",
                        help="the simulated plant off its datasheet (as hil sim); the table then shows the "
                             "true values and the errors")
    parser.add_argument("--supply-bar", type=float, help="supply pressure [bar]; default 250")
    parser.add_argument("--out", default="out/identify", help="directory of the fragment, JSON and report")


def _fail(message: str, status: int = 2) -> int:
    print(f"error: {message}", file=sys.stderr)
    return status


def run(args: argparse.Namespace) -> int:
    from benchio.bench_file import BAR, BenchFileError, load_bench, parse_plant_factors, with_factors
    from firmware_py.controller_config import ConfigError
    from hil.closed_loop import controller_config_for
    from hil.identification import IdentificationError, CommissioningRecord, identify
    from hil.run_arguments import with_program
    from hil.scenarios import get_scenario

    scenario, problem = with_program(get_scenario(SCENARIO), str(PROGRAM))
    if problem:
        return _fail(problem)
    try:
        if args.bench:
            scenario = dataclasses.replace(scenario, bench_file=str(args.bench))
        factors = parse_plant_factors(args.plant_factor)
        scenario = dataclasses.replace(scenario, plant_factors=tuple(factors.items()))
        truth = with_factors(load_bench(scenario.bench_file), factors)
        supply = None if args.supply_bar is None else args.supply_bar * BAR
        config = controller_config_for(scenario, supply_pa=supply)
    except (BenchFileError, ConfigError) as exc:
        return _fail(str(exc))
    profile = None
    if args.profile:  # a broken profile: one line naming the key, status 2 (as every CLI)
        from benchio.io_profile import ProfileError, load_profile

        try:
            profile = load_profile(args.profile)
        except ProfileError as exc:
            return _fail(str(exc))
    out = Path(args.out)
    print(f"hil identify: {PROGRAM.name} ({scenario.duration_s:g} s, law comp1, every detector armed)"
          + (f"; plant {', '.join(f'{n} x{f:g}' for n, f in factors.items())}" if factors else ""))
    try:
        out.mkdir(parents=True, exist_ok=True)
        record = (_on_bus(args, scenario, supply, config, out, profile) if args.bus
                  else _in_process(scenario, supply, profile))
        ident = identify(record, config)
    except (IdentificationError, _Aborted) as exc:
        return _fail(f"identification aborted: {exc}", 1)
    except OSError as exc:
        return _fail(f"cannot write {args.out}: {exc}")
    from hil.identification import true_parameters

    true = true_parameters(truth) if factors or not args.bus else {}
    print(_table(ident, true))
    if not args.bus:
        before, after = feed_forward_before_and_after(ident, factors, supply)
        print(f"  ff on the seed sine on this plant: {before:.0f} N with the datasheet, {after:.0f} N with these "
              f"estimates (mean |error|, periods 2-4, the law alone)")
    (out / "controller-fragment.toml").write_text(ident.controller_fragment(config))
    (out / "identification.json").write_text(json.dumps(
        {e.name: {"value": e.value, "stderr": e.stderr, "datasheet": e.datasheet, "unit": e.unit,
                  **({"true": true[e.name]} if e.name in true else {})} for e in ident.estimates}, indent=1))
    _write_report(out, record, ident, config, true)
    print(f"  wrote {out}/controller-fragment.toml, identification.json, report.html")
    return 0


class _Aborted(RuntimeError):
    pass


IDENTIFIED_FIELDS = ("q_n", "sigma", "beta", "mass", "b_v", "f_c", "omega_v", "zeta_v")


def identified_changes(ident, config) -> tuple[tuple[str, float], ...]:
    """The ControllerConfig fields the estimates replace (as controller_fragment writes them)."""
    return (("q_n", ident["k_va"].value * math.sqrt(config.dp_n)), ("sigma", ident["sigma"].value),
            ("beta", ident["beta"].value), ("mass", ident["mass"].value), ("b_v", ident["b_v"].value),
            ("f_c", ident["f_c"].value), ("omega_v", ident["omega_v"].value), ("zeta_v", ident["zeta_v"].value))


def feed_forward_before_and_after(ident, factors: dict[str, float], supply_pa: float | None) -> tuple[float, float]:
    """Mean |error| [N] of ff-sine on the plant of ``factors``: with the datasheet, and with the
    controller told the identified values (the law alone, no adaptation)."""
    from hil.closed_loop import controller_config_for, run_closed_loop
    from hil.metrics import compute_metrics
    from hil.scenarios import get_scenario

    scenario = dataclasses.replace(get_scenario("ff-sine"), plant_factors=tuple(factors.items()))
    config = controller_config_for(scenario, supply_pa=supply_pa)
    told = dataclasses.replace(scenario, controller_changes=scenario.controller_changes
                               + identified_changes(ident, config))
    return tuple(compute_metrics(run_closed_loop(s, supply_pa=supply_pa), s)["mean_abs_error_n"]
                 for s in (scenario, told))


def _in_process(scenario, supply, profile):
    from hil.identification import CommissioningRecord, readings_derived_by
    from hil.in_process import run_scenario
    from dbc.vocabulary import BenchState

    run = run_scenario(scenario, supply_pa=supply, profile=profile)
    if run.first_out.name != "NONE":
        trip = run.trips[0]
        raise _Aborted(f"the supervisor latched {run.first_out.name.lower()} at sample {trip.sample}: {trip.detail}")
    active = np.flatnonzero(run.states == int(BenchState.ACTIVE))
    if not active.size:
        raise _Aborted("the loop never became active")
    return CommissioningRecord.of_run(run, start=int(active[0]), derived=readings_derived_by(profile))


def _on_bus(args, scenario, supply, config, out: Path, profile):
    from daq.hdf5_recording import read_recording
    from hil.bus_run import RunError, run_on_bus
    from hil.identification import CommissioningRecord, readings_derived_by

    path = out / "identify.h5"
    try:
        result = run_on_bus(scenario, bus=args.bus, mode="lockstep", supply_pa=supply, profile=args.profile,
                            record_path=path, announce=print)
    except RunError as exc:
        raise _Aborted(str(exc)) from None
    m = result.metrics
    if m["first_out"] != "none":
        raise _Aborted(f"the supervisor latched {m['first_out']}: {m['trips'][0]['detail']}")
    recording = read_recording(path)
    k = np.asarray(recording["samples"]["k"])
    if k.size < 2 or np.any(np.diff(k) != 1):
        raise _Aborted(f"the recording {path} has gaps ({int(np.sum(np.diff(k) != 1))}): rerun on a quieter machine")
    states = recording["events"]
    active_at = [int(kk) for kk, s in zip(states["k"], states["state"]) if int(s) == 4]
    start = int(np.searchsorted(k, active_at[0])) if active_at else 0
    return CommissioningRecord.of_recording(recording, dt=config.dt, derived=readings_derived_by(profile)).from_sample(start)



def _table(ident, true: dict[str, float]) -> str:
    head = f"  {'parameter':<9} {'estimate':>12} {'± 1 sigma':>10} {'datasheet':>12} {'change':>8}"
    if true:
        head += f" {'true':>12} {'error':>8}"
    lines = [head]
    for e in ident.estimates:
        change = f"{(e.value / e.datasheet - 1) * 100:+.1f} %" if e.datasheet and math.isfinite(e.datasheet) else "-"
        line = (f"  {e.name:<9} {e.value:12.5g} {e.relative_stderr * 100:9.3f}% "
                f"{e.datasheet:12.5g} {change:>8}")
        if e.name in true and true[e.name]:
            line += f" {true[e.name]:12.5g} {(e.value / true[e.name] - 1) * 100:+7.2f}%"
        lines.append(line)
    lines.append("  (k_va, k_vb [m^3/(s sqrt(Pa))]; beta [Pa]; c_le [m^3/(s Pa)]; omega_v [rad/s]; mass [kg]; "
                 "b_v, b_p [N s/m]; f_c [N]; k_s [N/m])")
    return "\n".join(lines)


def _write_report(out: Path, rec, ident, config, true) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import signal

    from hil.identification import _derivative, signed_sqrt

    t = np.arange(rec.u_v.size) * rec.dt
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), layout="constrained", dpi=80)
    w, z = ident["omega_v"].value, ident["zeta_v"].value
    system = signal.cont2discrete((np.array([[0.0, 1.0], [-w * w, -2 * z * w]]), np.array([[0.0], [w * w]]),
                                   np.array([[1.0, 0.0]]), np.zeros((1, 1))), rec.dt, method="zoh")
    _, y, _ = signal.dlsim(system, rec.u_v - rec.x_v[0])
    ax = axes[0, 0]
    ax.plot(t, rec.x_v, lw=0.8, label="x_v measured")
    ax.plot(t, y.ravel() + rec.x_v[0], lw=0.8, ls="--", label=f"model: omega_v {w:.0f} rad/s, zeta {z:.2f}")
    ax.set_title("valve lag (eq 4.11)", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=7)
    positive = rec.x_v >= 0
    dp_a = np.where(positive, rec.p_s - rec.p_a, rec.p_a - rec.p_t)
    q_a = ident["k_va"].value * rec.x_v * signed_sqrt(dp_a)
    v_a = config.v_a0 - rec.x_p * config.area_a
    q_meas = v_a / ident["beta"].value * _derivative(rec.p_a, rec.dt) - config.area_a * rec.v_p
    ax = axes[0, 1]
    ax.plot(t, q_meas * 6e4, lw=0.8, label="V_A/beta dp_A/dt - A_A v_p")
    ax.plot(t, q_a * 6e4, lw=0.8, ls="--", label="k_vA x_v sqrt(dp_A)")
    ax.set_title("chamber A flow [l/min] (eqs 4.8, 4.19)", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=7)
    f_l = rec.p_a * config.area_a - rec.p_b * config.area_b
    lhs = rec.f_cell - f_l - ident["mass"].value * _derivative(rec.v_p, rec.dt)
    v = np.linspace(rec.v_p.min(), rec.v_p.max(), 200)
    ax = axes[1, 0]
    ax.plot(rec.v_p, lhs / 1e3, ".", ms=1.5, label="F_cell - F_L - M a_p")
    ax.plot(v, (ident["b_v"].value * v + ident["f_c"].value * np.tanh(v / config.gamma)) / 1e3, lw=1.0,
            label="b_v v + F_c tanh(v / gamma)")
    ax.set_title("friction (eqs 4.14, 4.18)", fontsize=10)
    ax.set_xlabel("v_p [m/s]")
    ax.set_ylabel("kN")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    ax.plot(rec.x_p * 1e3, rec.f_cell / 1e3, ".", ms=1.5, label="F_cell")
    x = np.linspace(rec.x_p.min(), rec.x_p.max(), 50)
    ax.plot(x * 1e3, -ident["k_s"].value * x / 1e3, lw=1.0, label=f"-k_s x_p, k_s {ident['k_s'].value:.4g} N/m")
    ax.set_title("specimen (load cell)", fontsize=10)
    ax.set_xlabel("x_p [mm]")
    ax.set_ylabel("kN")
    ax.legend(fontsize=7)
    fig.savefig(out / "identify.png")
    plt.close(fig)
    rows = "".join(
        f"<tr><td>{html.escape(e.name)}</td><td>{e.value:.5g}</td><td>{e.relative_stderr * 100:.3f} %</td>"
        f"<td>{e.datasheet:.5g}</td><td>{html.escape(e.unit)}</td>"
        + (f"<td>{true[e.name]:.5g}</td><td>{(e.value / true[e.name] - 1) * 100:+.2f} %</td>"
           if e.name in true and true[e.name] else "<td></td><td></td>") + "</tr>"
        for e in ident.estimates)
    (out / "report.html").write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>identification</title></head><body>"
        "<h1>Commissioning: the identified bench</h1><p>python -m hil identify (hil/identification.py): "
        "the fits of the seed's model equations on what the firmware measured during programs/identify.toml."
        "</p><table border='1' cellpadding='3'><tr><th>parameter</th><th>estimate</th><th>1 sigma</th>"
        f"<th>datasheet</th><th>unit</th><th>true</th><th>error</th></tr>{rows}</table>"
        "<p><img src='identify.png' alt='fit plots'></p><pre>"
        + html.escape(ident.controller_fragment(config)) + "</pre></body></html>")
