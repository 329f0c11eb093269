"""The figure of a closed-loop run (as the seed's figs. 5.11 and 6.5): force, error, valve, pressures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

from hil.closed_loop import Trace  # noqa: E402
from benchio.bench_file import BAR  # noqa: E402

KN = 1e3


def write_png(trace: Trace, path: Path | str, *, metrics: dict | None = None,
              scored_window_s: tuple[float, float] | None = None) -> None:
    """Four panels over time: reference and F_L [kN]; error [kN]; u_v and x_v; p_A, p_B, p_S [bar]."""
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(10.5, 9.5), layout="constrained")
    t = trace.t
    force, error, valve, pressure = axes

    force.plot(t, trace.f_ref / KN, color="black", lw=1.2, ls="--", label="reference $F_{ref}$")
    force.plot(t, trace.f_l / KN, color="tab:blue", lw=1.0, label="load force $F_L$")
    force.set_ylabel("force [kN]")

    error.plot(t, (trace.f_ref - trace.f_l) / KN, color="tab:red", lw=0.9, label="$F_{ref} - F_L$")
    error.axhline(0.0, color="grey", lw=0.5)
    error.set_ylabel("error [kN]")

    valve.plot(t, trace.u_v, color="tab:green", lw=1.0, label="valve signal $u_v$")
    valve.plot(t, trace.x_v, color="tab:purple", lw=1.0, ls="--", label="spool $x_v$")
    valve.set_ylabel("normalised [-]")

    pressure.plot(t, trace.p_a / BAR, color="tab:orange", lw=1.0, label="$p_A$")
    pressure.plot(t, trace.p_b / BAR, color="tab:cyan", lw=1.0, label="$p_B$")
    pressure.plot(t, trace.p_s / BAR, color="grey", lw=0.8, ls=":", label="$p_S$")
    pressure.set_ylabel("pressure [bar]")
    pressure.set_xlabel("time [s]")

    for ax in axes:
        if scored_window_s is not None:
            ax.axvspan(*scored_window_s, color="0.93", zorder=0, lw=0)
        ax.grid(True, lw=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    title = f"{trace.scenario}: {trace.law}{' (fixed point)' if trace.fixed_point else ''}, " \
            f"{trace.supply_pa / BAR:g} bar, {trace.rate_hz:g} Hz"
    if metrics is not None:
        title += (f"\nmean |error| {metrics['mean_abs_error_n']:.0f} N, "
                  f"max {metrics['max_abs_error_n']:.0f} N (shaded: scored), "
                  f"saturated {100 * metrics['saturated_fraction']:.1f} %")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
