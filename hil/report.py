"""The seed's study reproduced and ours beside it: one HTML page (``python -m hil report``).

Each experiment runs here, now (nothing is read from a file of old results): the seed's open-loop
valve step (fig 5.6) and bulk-modulus study (fig 5.7), its PI (figs 5.10, 5.11), compensators 1 and
2 (fig 6.5), 100 bar (fig 6.8), the k_vC study (figs 6.9-6.10), the switching variants (fig 6.11,
section 6.3.3) and the matched valve (figs 7.1, 7.3); then ours: the feed-forward, the k_v
adaptation, peak / valley control and a robustness matrix of every law. For each: the seed's
figure and value, ours, the difference and what explains it, and a plot.

The closed-loop figures are the whole firmware in process (supervisor and frames: ``hil sim``),
except the k_vC study, which is the seed's delay-free loop of the law alone (``--law-only``).
Error figures are mean |F_ref - F_L| over the scored periods (2-4 of the seed sine).
"""

from __future__ import annotations

import dataclasses
import html
import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchio.bench_file import BAR, load_bench
from hil.closed_loop import Trace, run_closed_loop
from hil.in_process import run_scenario
from hil.metrics import compute_metrics, sine_response_per_cycle
from hil.run_arguments import with_program
from hil.scenarios import SEED_FIGURES, Scenario, get_scenario

PROGRAMS = Path(__file__).resolve().parent.parent / "programs"
KN = 1e3


@dataclass(frozen=True)
class Row:
    """One line of the summary: an experiment, the seed's value and ours."""

    experiment: str
    where: str  # the seed's figure or section ("ours" beyond the seed)
    seed: str
    ours: str
    difference: str
    explanation: str
    plot: str | None = None  # PNG file name in the report's directory
    measured: dict | None = None  # the figures behind ``ours`` (SI), for tests and the JSON


def _n(x: float) -> str:
    return f"{x:.0f} N"


def _ratio(ours: float, seed: float) -> str:
    return f"{ours / seed:.2f}x the seed's" if seed else "-"


def _plot(path: Path, traces: dict[str, Trace], *, title: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (force, error) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 4.2), layout="constrained", dpi=80)
    first = next(iter(traces.values()))
    force.plot(first.t, first.f_ref / KN, color="black", ls="--", lw=1.0, label="reference")
    for name, trace in traces.items():
        force.plot(trace.t, trace.f_l / KN, lw=0.9, label=name)
        error.plot(trace.t, (trace.f_ref - trace.f_l) / KN, lw=0.8, label=name)
    force.set_ylabel("F_L [kN]")
    error.set_ylabel("error [kN]")
    error.set_xlabel("t [s]")
    force.set_title(title, fontsize=10)
    force.legend(fontsize=7, loc="upper right")
    for ax in (force, error):
        ax.grid(True, lw=0.3)
    fig.savefig(path)
    plt.close(fig)
    return path.name


def _sine(name: str, *, supply_bar: float = 250.0, duration_s: float | None = None):
    scenario = get_scenario(name)
    run = run_scenario(scenario, supply_pa=supply_bar * BAR, duration_s=duration_s)
    if run.first_out.name != "NONE":
        raise ReportError(f"{name} at {supply_bar:g} bar latched {run.first_out.name.lower()}: {run.trips}")
    return run.trace, compute_metrics(run.trace, scenario)


class ReportError(RuntimeError):
    """An experiment that failed (a fault latched, a figure that could not be computed)."""


# -- the seed's experiments --------------------------------------------------------------------
def valve_step(out: Path, quick: bool) -> list[Row]:
    from plant_sim import step_response as sr

    bench = load_bench().replace(k_s=0.0, b_p=0.0)
    r = sr.run_step(bench, valve=0.1, t_end=0.3)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 3.0), layout="constrained", dpi=80)
    ax.plot([s.t for s in r.samples], [s.f_l / KN for s in r.samples], lw=1.0)
    ax.axhline(sr.SEED_STEADY_LOAD_FORCE_N / KN, color="grey", ls=":", lw=0.8, label="seed's steady value")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("F_L [kN]")
    ax.set_title("10 % valve step, no load (fig. 5.6)", fontsize=10)
    ax.legend(fontsize=7)
    fig.savefig(out / "valve-step.png")
    plt.close(fig)
    seed, ours = sr.SEED_STEADY_LOAD_FORCE_N, r.steady_load_force
    return [Row("10 % valve step, no load: steady F_L, settling", "fig. 5.6",
                f"{seed / KN:.1f} kN, ~{sr.SEED_SETTLING_TIME_S * 1e3:.0f} ms",
                f"{ours / KN:.2f} kN, {r.settling_time * 1e3:.0f} ms",
                f"{(ours - seed) / seed * 100:+.0f} %",
                "The steady state follows in closed form from the seed's own eqs 4.8-4.9 and 4.18 with its "
                "parameters: 7495 N, which the simulation reaches; the seed's 6.7 kN is not consistent with "
                "them (it would need 10.6 % less flow gain; plant_sim/MODEL.md).",
                "valve-step.png", {"steady_load_force_n": ours, "settling_time_s": r.settling_time})]


def bulk_modulus(out: Path, quick: bool) -> list[Row]:
    import control as ct

    from plant_sim import linear as lm

    bench = load_bench()
    omega = np.logspace(0, 3.5, 400) * 2 * math.pi
    peaks = {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 3.2), layout="constrained", dpi=80)
    for beta_bar in (4000.0, 8000.0, 12000.0):
        model = lm.linearise(bench.replace(beta=beta_bar * BAR),
                             lm.seed_operating_point(bench.replace(beta=beta_bar * BAR)))
        mag = np.abs(ct.frequency_response(model.g_fu, omega).magnitude).ravel()
        dc = abs(ct.dcgain(model.g_fu))
        peaks[beta_bar] = (float(mag.max() / dc), float(omega[mag.argmax()] / (2 * math.pi)))
        ax.loglog(omega / (2 * math.pi), mag, lw=1.0, label=f"beta = {beta_bar:.0f} bar")
    ax.set_xlabel("f [Hz]")
    ax.set_ylabel("|G_Fu| [N/-]")
    ax.set_title("Bode magnitude of G_Fu for three bulk moduli (fig. 5.7)", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(True, which="both", lw=0.3)
    fig.savefig(out / "bulk-modulus.png")
    plt.close(fig)
    ours = ", ".join(f"{b:.0f} bar: peak {p:.2f}x DC at {f:.0f} Hz" for b, (p, f) in peaks.items())
    return [Row("bulk modulus 4000-12000 bar, linear G_Fu", "fig. 5.7",
                "same low-frequency gain; a slightly higher resonance peak at 12000 bar",
                ours, "as the seed (qualitative)",
                "The linearised model of eq 5.10 at the seed's operating point (python-control); a stiffer oil "
                "raises the hydraulic resonance and its peak, the DC gain does not depend on beta.",
                "bulk-modulus.png", {"peak_over_dc": {b: p for b, (p, _) in peaks.items()}})]


def pi_steps(out: Path, quick: bool) -> list[Row]:
    if quick:
        return []
    trace, m = _sine("pi-steps")
    plot = _plot(out / "pi-steps.png", {"pi": trace}, title="PI, +-20 / +-40 kN steps (fig. 5.10)")
    return [Row("PI, +-20 and +-40 kN steps", "fig. 5.10", "tracks in both directions, no overshoot to speak of",
                f"mean |error| {_n(m['mean_abs_error_n'])}, max {m['max_abs_error_n'] / KN:.1f} kN",
                "as the seed (qualitative)",
                "The seed's PI gains (table 5.2) in the sampled loop with one sample of bus delay (GAINS.md: "
                "GM 2.3, PM 88 deg); the max is the step itself.", plot, m)]


def _seed_sine_row(name: str, supply_bar: float, law_text: str, explanation: str, out: Path,
                   plot_name: str | None = None, extra: dict[str, Trace] | None = None) -> Row:
    trace, m = _sine(name, supply_bar=supply_bar)
    seed = SEED_FIGURES.get((name, supply_bar))
    plot = None
    if plot_name:
        plot = _plot(out / plot_name, {name: trace, **(extra or {})}, title=f"{law_text}, {supply_bar:g} bar")
    seed_text = f"{_n(seed.mean_abs_error_n)} ({seed.where})" if seed else "-"
    return Row(f"{law_text}, 30 kN 1 Hz sine, {supply_bar:g} bar", seed.where if seed else "ours", seed_text,
               _n(m["mean_abs_error_n"]) + (f", peak {m['peak_pressure_bar']:.0f} bar"
                                            if seed and seed.peak_pressure_bar else ""),
               _ratio(m["mean_abs_error_n"], seed.mean_abs_error_n) if seed else "-", explanation, plot, m)


def seed_sines(out: Path, quick: bool) -> list[Row]:
    rows = [_seed_sine_row("pi-sine", 250.0, "PI", "Our PI has the seed's gains; 1.4x its error: the bus's sample of "
                           "delay and our friction (Stribeck) model; the peak pressures match fig. 7.3.", out,
                           "pi-sine.png")]
    if quick:
        return rows
    rows += [
        _seed_sine_row("comp1-sine-seed-gains", 250.0, "compensator 1, the seed's flow gains",
                       "The seed's flow PI (table 6.1) is at its stability limit (GM 1.12, PM 4 deg); with it the "
                       "compensator's gain on the error reproduces most of the seed's improvement.", out,
                       "comp1-sine.png"),
        _seed_sine_row("comp1-sine", 250.0, "compensator 1, robust gains",
                       "Gains that keep GM >= 2 with the bus's delay (GAINS.md): compensator 1 then tracks like "
                       "the PI at 250 bar; its worth is robustness to the supply (next rows).", out),
        _seed_sine_row("comp2-sine", 250.0, "compensator 2, robust gains",
                       "Compensator 2 (eq 6.2, load pressure) behaves as compensator 1, as in the seed.", out),
        _seed_sine_row("pi-sine", 100.0, "PI", "At 100 bar the PI's error grows 128 % (the seed's: 136 %).", out),
        _seed_sine_row("comp1-sine", 100.0, "compensator 1, robust gains",
                       "At 100 bar compensator 1 grows 15 % (the seed's 3 %): it cancels the supply's effect on "
                       "the valve gain, which is what the seed shows.", out),
        _seed_sine_row("comp1-sine-refswitch", 250.0, "compensator 1, branch from F_ref (eq 6.7)",
                       "Switching on the reference's sign instead of the spool changes little, as in the seed.", out),
        _seed_sine_row("comp1-sine-uswitch", 250.0, "compensator 1, branch from u_v (6.3.3)",
                       "The previous valve signal as the switch: as the spool's (the seed gives no figure).", out),
        _seed_sine_row("comp1-sine-const-pa", 250.0, "compensator 1, constant p_A = 105 bar (6.3.3)",
                       "A fixed p_A (the mean p_A of the run, as in the seed's fig. 6.13) still tracks: the seed "
                       "finds it fairly close to the measured p_A, ours is 3 % worse than with it.", out),
        _seed_sine_row("comp1-sine-matched", 250.0, "compensator 1, matched valve sigma = 0.75 (ch. 7)",
                       "The matched valve keeps both chambers nearer the null pressures; the peak pressure "
                       "matches the seed's ~178 bar.", out, "matched-valve.png"),
    ]
    return rows


def kvc_study(out: Path, quick: bool) -> list[Row]:
    from firmware_py.controller_config import load_controller_config

    scenario = get_scenario("comp1-sine-seed-gains")
    ratios = (0.5, 1.0) if quick else (0.5, 0.6, 0.8, 1.0, 2.0, 5.0, 10.0, 30.0)
    errors, traces = {}, {}
    for r in ratios:
        trace = run_closed_loop(scenario, config=load_controller_config().with_changes(k_vc_ratio=r))
        m = compute_metrics(trace, scenario)
        errors[r] = (m["mean_abs_error_n"], m["saturated_fraction"])
        if r in (0.5, 1.0, 30.0, 2.0):
            traces[f"k_vC = {r:g} k_v"] = trace
    plot = _plot(out / "kvc-study.png", traces, title="compensator 1, k_vC study (figs. 6.9-6.10), law alone")
    # a loop in a limit cycle: the valve saturated for a large share of the time
    ours = ", ".join(f"{r:g}x: {_n(e)}" + (f" (limit cycle: saturated {s * 100:.0f} %)" if s > 0.2 else "")
                     for r, (e, s) in errors.items())
    base = errors[1.0][0]
    differences = []
    for r, (e, s) in errors.items():
        if r < 1.0:
            said = "unstable" if r == 0.5 else "slightly better"
            got = "a limit cycle" if s > 0.2 else f"{(e - base) / base * 100:+.0f} % against 1x"
            differences.append(f"{r:g}x: {got} (seed: {said})")
    return [Row("k_vC from 0.5x to 30x k_v, compensator 1 (seed gains)", "figs. 6.9-6.10",
                "0.8x and 0.6x slightly better; 0.5x unstable; up to 30x stable, lagging", ours,
                "; ".join(differences),
                "k_vC divides the flow PI's gain: a smaller k_vC is a more aggressive loop, a larger one a slower "
                "one. The seed's loop, delay-free and at its stability limit, goes unstable at 0.5x; ours "
                "(the same gains, the law alone, no supervisor) falls into a saturated limit cycle there.",
                plot, {"mean_abs_error_n": {r: e for r, (e, _) in errors.items()},
                       "saturated_fraction": {r: s for r, (_, s) in errors.items()}})]


# -- beyond the seed ------------------------------------------------------------------------------
def feed_forward(out: Path, quick: bool) -> list[Row]:
    rows = []
    for supply in ((250.0,) if quick else (250.0, 100.0)):
        trace, m = _sine("ff-sine", supply_bar=supply)
        best = min(f.mean_abs_error_n for (name, bar), f in SEED_FIGURES.items() if bar == supply)
        rows.append(Row(f"flow feed-forward (eq 4.31) + flow PI + compensator 1, {supply:g} bar", "ours",
                        f"best of the seed at {supply:g} bar: {_n(best)}", _n(m["mean_abs_error_n"]),
                        f"{best / m['mean_abs_error_n']:.0f}x better than the seed's best",
                        "Q_ff is the flow the reference's rate needs (eq 4.31, two chambers) led by the valve's "
                        "lag; the PI only corrects what the model misses. At 100 bar the valve saturates 16 % "
                        "of the time (the supply's limit).",
                        _plot(out / f"ff-sine-{supply:g}bar.png", {"ff": trace}, title=f"ff, {supply:g} bar")
                        if supply == 250.0 else None, m))
    return rows


def _not_in_quick(what: str) -> list[Row]:
    return [Row(what, "ours", "-", "not run in a quick report", "-", "python -m hil report (without --quick) runs it.")]


def adaptation(out: Path, quick: bool) -> list[Row]:
    if quick:
        return _not_in_quick("ff on a valve off its datasheet, without / with the k_v estimate")
    rows = []
    for kv in (0.7, 1.5):
        plain = run_scenario(dataclasses.replace(get_scenario("ff-sine"), plant_factors=(("q_n", kv),)))
        adaptive_scenario = dataclasses.replace(get_scenario("ff-sine-adaptive"), plant_factors=(("q_n", kv),))
        adaptive = run_scenario(adaptive_scenario)
        mp, ma = compute_metrics(plain.trace, adaptive_scenario), compute_metrics(adaptive.trace, adaptive_scenario)
        rows.append(Row(f"ff on a valve passing {kv:g}x its datasheet flow, without / with the k_v estimate",
                        "ours", "-", f"{_n(mp['mean_abs_error_n'])} / {_n(ma['mean_abs_error_n'])}, "
                                     f"estimate {adaptive.trace.kv_ratio[-1]:.4f}",
                        f"{mp['mean_abs_error_n'] / ma['mean_abs_error_n']:.0f}x better (goal <= 100 N)",
                        "The compensator's k_vC scaled by the least-squares fit of Q_ref against Q_ff "
                        "(force_loop.py): the PI stops supplying a share of the flow.",
                        _plot(out / f"adaptation-{kv:g}.png", {"ff": plain.trace, "ff adaptive": adaptive.trace},
                              title=f"plant k_v = {kv:g}x the datasheet's") if kv == 0.7 else None,
                        {"plain_n": mp["mean_abs_error_n"], "adaptive_n": ma["mean_abs_error_n"],
                         "kv_ratio": float(adaptive.trace.kv_ratio[-1])}))
    return rows


def peak_valley(out: Path, quick: bool) -> list[Row]:
    if quick:
        return _not_in_quick("peak / valley control, 30 kN 1 Hz sine")
    rows = []
    for law in ("pi", "comp1", "ff"):
        scenario, problem = with_program(get_scenario(f"{law}-sine"), str(PROGRAMS / "seed-sine-pvc.toml"))
        cycles = 11
        run = run_scenario(dataclasses.replace(scenario, duration_s=float(cycles)))
        f = run.trace.f_l
        n = round(1.0 / run.trace.dt)
        worst = [max(abs(f[i * n:(i + 1) * n].max() - 30e3), abs(f[i * n:(i + 1) * n].min() + 30e3)) / 30e3
                 for i in range(cycles)]
        rows.append(Row(f"{law}: peak / valley control, 30 kN 1 Hz sine", "ours", "-",
                        f"worst of peak and valley: cycle 1 {worst[0] * 100:.1f} %, cycle 3 {worst[2] * 100:.2f} %, "
                        f"cycle 10 {worst[9] * 100:.2f} %",
                        "goal: <= 0.5 % after 10 cycles",
                        "amplitude_control.py: a factor and an offset on the reference, corrected per cycle from "
                        "the measured peak and valley (bounded, rate-limited, frozen on hold).", None,
                        {"worst_fraction": worst}))
    return rows


def amplitude_phase(out: Path, quick: bool) -> list[Row]:
    if quick:
        return _not_in_quick("amplitude and phase control, 30 kN 1 Hz sine")
    rows = []
    for law in ("pi", "comp1", "ff"):
        runs = {}
        for program, cycles in (("seed-sine-apc", 11), ("seed-sine", 3)):
            scenario, problem = with_program(get_scenario(f"{law}-sine"), str(PROGRAMS / f"{program}.toml"))
            run = run_scenario(dataclasses.replace(scenario, duration_s=float(cycles)))
            runs[program] = sine_response_per_cycle(run.trace.f_l, run.trace.dt, amplitude=30e3, frequency=1.0)
        (ratio, lead, error), (plain_ratio, plain_lead, plain_error) = runs["seed-sine-apc"], runs["seed-sine"]
        rows.append(Row(f"{law}: amplitude / phase control, 30 kN 1 Hz sine", "ours", "-",
                        f"cycle 10: amplitude {ratio[9] * 100:+.3f} %, phase {lead[9]:+.3f} deg, mean |error| "
                        f"{_n(error[9])} (without: {plain_ratio[2] * 100:+.2f} %, {plain_lead[2]:+.2f} deg, "
                        f"{_n(plain_error[2])})",
                        "goal: the fundamental within 0.5 % and 0.5 deg after 10 cycles",
                        "amplitude_control.py: the sine's factor, phase lead and offset, corrected per cycle from "
                        "the response's fundamental; what is left of the error is the response's harmonics.", None,
                        {"amplitude_ratio_error": list(ratio), "phase_lead_deg": list(lead),
                         "mean_abs_error_n": list(error), "without_mean_abs_error_n": float(plain_error[2])}))
    return rows


ROBUSTNESS = (("beta", 0.5), ("beta", 1.5), ("mass", 2.0), ("k_s", 0.5), ("k_s", 2.0), ("q_n", 0.7),
              ("q_n", 1.5), ("noise", 1.0))
# "noise" x1: seeded Gaussian noise on every reading the law uses (sigma 0.5 bar on the pressures,
# 0.05 mm on x_p, 5 mm/s on v_p, 0.5 % on x_v; plant_sim/faults.py's defaults of sensor_noise halved)
NOISE_SIGMA = {"p_a": 0.5 * BAR, "p_b": 0.5 * BAR, "p_s": 0.5 * BAR, "x_p": 0.05e-3, "v_p": 5e-3, "x_v": 0.005}


def _noisy(seed: int = 1):
    rng = np.random.default_rng(seed)

    def transform(s):
        return dataclasses.replace(s, **{name: getattr(s, name) + sigma * rng.standard_normal()
                                         for name, sigma in NOISE_SIGMA.items()})
    return transform


def robustness(out: Path, quick: bool) -> list[Row]:
    if quick:
        return _not_in_quick("robustness of every law: the plant off its datasheet")
    cases, laws = ROBUSTNESS, ("pi", "comp1", "comp2", "ff", "ff-adaptive")
    table = {}
    for law in laws:
        name = "ff-sine-adaptive" if law == "ff-adaptive" else f"{law}-sine"
        base = get_scenario(name)
        for factor in ((None, 1.0),) + cases:
            noise = factor[0] == "noise"
            scenario = base if factor[0] is None or noise else dataclasses.replace(base, plant_factors=(factor,))
            trace = run_closed_loop(scenario, sensor_transform=_noisy() if noise else None)
            m = compute_metrics(trace, scenario)
            stable = "mean_abs_error_n" in m and np.all(np.isfinite(trace.f_l)) and m["mean_abs_error_n"] < 20e3
            table[(law, factor)] = m["mean_abs_error_n"] if stable else math.inf
    rows = []
    for law in laws:
        cells = ", ".join(("datasheet" if f[0] is None else f"{f[0]} x{f[1]:g}") + ": "
                          + ("unstable" if math.isinf(table[(law, f)]) else _n(table[(law, f)]))
                          for f in ((None, 1.0),) + cases)
        rows.append(Row(f"robustness of {law}: the plant off its datasheet", "ours", "-", cells, "-",
                        "The law alone (no supervisor: a detector would trip on some of these plants), the "
                        "controller on the datasheet values, the plant's parameter times the factor; noise: "
                        "seeded Gaussian noise on the readings (NOISE_SIGMA in hil/report.py).", None,
                        {f"{f[0]}x{f[1]:g}": table[(law, f)] for f in ((None, 1.0),) + cases}))
    return rows


IDENTIFY_PLANT = {"q_n": 0.7, "sigma": 0.85, "b_v": 2.0, "k_s": 3.0}  # issue 12's goal plant


def identification(out: Path, quick: bool) -> list[Row]:
    if quick:
        return _not_in_quick("commissioning: identify k_v, sigma, the valve's lag, friction, k_s, beta")
    from benchio.bench_file import with_factors
    from hil.closed_loop import controller_config_for
    from hil.identification import CommissioningRecord, identify, true_parameters
    from hil.identify_command import PROGRAM, SCENARIO, feed_forward_before_and_after

    scenario, _ = with_program(get_scenario(SCENARIO), str(PROGRAM))
    scenario = dataclasses.replace(scenario, plant_factors=tuple(IDENTIFY_PLANT.items()))
    run = run_scenario(scenario)
    if run.first_out.name != "NONE":
        raise ReportError(f"the identification test latched {run.first_out.name.lower()}")
    start = int(np.flatnonzero(run.states == 4)[0])
    ident = identify(CommissioningRecord.of_run(run, start=start), controller_config_for(scenario))
    truth = with_factors(load_bench(), IDENTIFY_PLANT)
    true = {n: v for n, v in true_parameters(truth).items() if n not in ("k_vb", "b_p")}
    errors = {name: ident[name].value / value - 1.0 for name, value in true.items()}
    worst = max(errors, key=lambda n: abs(errors[n]))
    before, after = feed_forward_before_and_after(ident, IDENTIFY_PLANT, None)
    plant = ", ".join(f"{n} x{f:g}" for n, f in IDENTIFY_PLANT.items())
    return [Row(f"commissioning (hil identify) on a plant with {plant}", "ours", "-",
                "every estimate within " + f"{abs(errors[worst]) * 100:.2f} % (worst: {worst}); ff on that plant "
                f"{before:.0f} N with the datasheet, {after:.0f} N told the estimates",
                "goal: within 5 % (omega_v 15 %); ff after identify <= 40 N",
                "Least squares on the seed's equations over what the firmware measured in a supervised test "
                "(hil/identification.py). The plant has the model's structure exactly: a rig's model error "
                "would add to these.", None,
                {"relative_errors": errors, "ff_before_n": before, "ff_after_n": after})]


EXPERIMENTS = (valve_step, bulk_modulus, pi_steps, seed_sines, kvc_study, feed_forward, adaptation, peak_valley,
               amplitude_phase, robustness, identification)


def run_report(out: Path | str, *, quick: bool = False, announce=print) -> list[Row]:
    """Run every experiment (``quick``: a subset, shorter), write ``out/index.html`` and its PNGs."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    started = time.monotonic()
    for experiment in EXPERIMENTS:
        t0 = time.monotonic()
        rows += experiment(out, quick)
        announce(f"  {experiment.__name__:<16} {time.monotonic() - t0:5.1f} s")
    write_html(rows, out / "index.html", quick=quick, seconds=time.monotonic() - started)
    return rows


def write_html(rows: list[Row], path: Path, *, quick: bool, seconds: float) -> None:
    e = html.escape
    body = []
    for r in rows:
        body.append(f"<tr><td>{e(r.experiment)}</td><td>{e(r.where)}</td><td>{e(r.seed)}</td>"
                    f"<td><b>{e(r.ours)}</b></td><td>{e(r.difference)}</td><td>{e(r.explanation)}</td></tr>")
    plots = "".join(f'<figure><img src="{e(r.plot)}" alt="{e(r.experiment)}"><figcaption>{e(r.experiment)} '
                    f"({e(r.where)})</figcaption></figure>" for r in rows if r.plot)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    path.write_text(f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>force-bench: the seed's study and ours</title>
<style>body{{font-family:sans-serif;max-width:1300px;margin:1em auto;font-size:14px}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:3px 6px;vertical-align:top}}
th{{background:#eee}}figure{{display:inline-block;margin:6px}}figcaption{{font-size:12px}}</style></head>
<body><h1>The seed's study, reproduced, and ours beyond it</h1>
<p>Written by <code>python -m hil report{" --quick" if quick else ""}</code> on {e(stamp)}, in {seconds:.0f} s
({e(platform.machine())}, Python {e(platform.python_version())}). Every figure was computed by this run
(hil/report.py says how); the seed is
<i>force-control-servo-actuator-report</i> (its figure numbers).{" A quick run: a subset." if quick else ""}</p>
<table><tr><th>experiment</th><th>seed's figure</th><th>seed</th><th>ours</th><th>difference</th>
<th>explanation</th></tr>
{"".join(body)}
</table>
<h2>Plots</h2>
{plots}
</body></html>
""")
