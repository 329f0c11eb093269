"""The linear model of the seed's §4.2-4.3, §5.1.1 and §6.2: operating point, gains, transfer functions.

Pipeline: ``operating_point`` solves the NONLINEAR model (``plant_sim.model``) for its steady state
at a constant piston velocity (eq 5.10); ``linearise`` evaluates the flow gains k_qx, k_qp (eqs
4.51-4.52) and the hydraulic capacitance C_H (eq 4.31) there and builds the python-control transfer
functions G_v (4.11), G_Fx (5.7), G_Fu (5.8), G_Fq (6.5) and G_Fqref (6.6). Analysis functions return
numbers: ``critical_gain``, ``bandwidth_hz``, ``natural_frequency_hz``, ``continuous_margins`` and
``discrete_loop_margins`` (a sampled PI loop with transport delay). The equations and every gap to
the seed's figures are in ``LINEAR.md``. SI units throughout.

Sign convention (seed fig 4.1, ``model.py``): x_v > 0 feeds chamber A, which drives v_p NEGATIVE.
The seed's x_v0 = 0.17 at v_p = +0.1 m/s is therefore x_v0 = -0.165 here (see LINEAR.md).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import control as ct
import numpy as np
from scipy.optimize import root

from benchio.bench_file import BAR, BenchParameters
from plant_sim.model import friction_force, null_pressures, orifice_flows

# The seed's figures this model is checked against (seed §5.1.2, tables 5.2 and 6.1).
SEED_X_V0 = 0.17  # |x_v0| of eq 5.10 (the seed drops the sign) [-]
SEED_P_L0 = -20.6 * BAR  # p_L0 of eq 5.10 [Pa]
SEED_V_P0 = 0.1  # piston velocity of the linearisation point [m/s]
SEED_CRITICAL_GAIN = 5.5e-5  # G_Fu proportional gain at the stability limit, fig 5.5 [1/N]
SEED_BANDWIDTH_HZ = 25.0  # G_Fx "bandwidth" at x_p = 0, fig 5.3 [Hz]
SEED_PI_GAINS = (6.5e-6, 9.8e-4)  # (k_p [1/N], k_i [1/(N s)]) on G_Fu, table 5.2
SEED_FLOW_PI_GAINS = (7.3e-8, 7.1e-6)  # (k_p [m^3/(s N)], k_i [m^3/(s^2 N)]) on G_Fqref, table 6.1
FIG_5_3_POSITIONS = (-0.3, -0.15, 0.0, 0.15, 0.3)  # x_p of the seed's fig 5.3 [m]


@dataclass(frozen=True, kw_only=True)
class OperatingPoint:
    """A steady state of the nonlinear model at constant piston velocity (eq 5.10). SI units."""

    x_p: float  # piston position [m]
    v_p: float  # piston velocity [m/s]
    x_v: float  # spool position [-]; sign opposite to v_p
    p_a: float  # piston-side pressure [Pa]
    p_b: float  # rod-side pressure [Pa]
    p_l: float  # load pressure p_A - alpha p_B, eq 4.26 [Pa]
    f_l: float  # load force p_A A_A - p_B A_B, eq 4.25 [N]


@dataclass(frozen=True, kw_only=True, eq=False)
class LinearModel:
    """Linearisation constants at ``op`` and the transfer functions built from them (eqs 4.51-6.6)."""

    op: OperatingPoint
    k_qx: float  # dQ_A/dx_v, eq 4.51 [m^3/s]
    k_qp: float  # dQ_A/dp_L, eq 4.52 [m^3/(s Pa)]; negative (damping)
    c_h: float  # hydraulic capacitance, eq 4.31 [Pa/m^3]
    g_v: ct.TransferFunction  # U_v -> X_v, eq 4.11 [-]
    g_fx: ct.TransferFunction  # X_v -> F_L, eq 5.7 [N]
    g_fu: ct.TransferFunction  # U_v -> F_L, eq 5.8 = g_v g_fx [N]
    g_fq: ct.TransferFunction  # Q_A -> F_L, eq 6.5 [N s/m^3]
    g_fqref: ct.TransferFunction  # Q_A,ref -> F_L, eq 6.6 = g_v g_fq [N s/m^3]

    def transfer_functions(self) -> dict[str, ct.TransferFunction]:
        """The five transfer functions by their seed names."""
        return {"G_v": self.g_v, "G_Fx": self.g_fx, "G_Fu": self.g_fu, "G_Fq": self.g_fq,
                "G_Fqref": self.g_fqref}


@dataclass(frozen=True, kw_only=True)
class Margins:
    """Stability margins of a loop at its nominal gain (python-control ``stability_margins``)."""

    gain_margin: float  # factor the loop gain may grow before instability [-]; inf if none
    phase_margin_deg: float  # [deg]; inf if the loop gain never crosses 1
    crossover_hz: float  # gain crossover |L| = 1 [Hz]; nan if none
    phase_crossover_hz: float  # phase crossover -180 deg [Hz]; nan if none
    stable: bool  # closed-loop poles in the open left half plane / inside the unit circle

    @property
    def gain_margin_db(self) -> float:
        return 20.0 * math.log10(self.gain_margin) if self.gain_margin > 0 else -math.inf


# --- operating point --------------------------------------------------------------------------


def operating_point(bench: BenchParameters, *, x_p: float = 0.0, v_p: float = SEED_V_P0,
                    f_ext: float = 0.0) -> OperatingPoint:
    """Steady state of the nonlinear model at constant piston velocity v_p [m/s] (eq 5.10).

    With no spool motion and constant chamber pressures: M a = 0 gives p_A A_A - p_B A_B =
    -F_fr(v_p) + F_ext (eq 4.12, no specimen, like the seed: ``f_ext`` is a constant extra force
    [N], default 0), and eqs 4.19-4.20 give Q_A - Q_le = -A_A v_p, Q_B - Q_le = -A_B v_p, with the
    flows of eqs 4.8-4.10 (``model.orifice_flows``). Solved for (x_v, p_A, p_B); x_v has the sign of
    -v_p. Raises ValueError for a position outside the stroke or a velocity the valve cannot reach.
    """
    if not abs(x_p) < bench.half_stroke:
        raise ValueError(f"x_p = {x_p} m is outside the stroke (+-{bench.half_stroke:g} m)")
    a_a, a_b = bench.area_a, bench.area_b
    f_l = f_ext - float(friction_force(v_p, bench))
    p_l = f_l / a_a
    if v_p == 0.0:  # spool closed: the flows do not fix the pressures; take the null pressures
        p_a, p_b = null_pressures(bench, p_l)
        return OperatingPoint(x_p=x_p, v_p=v_p, x_v=0.0, p_a=p_a, p_b=p_b, p_l=p_l, f_l=f_l)

    x_v0, p_a0, p_b0 = _reduced_model_guess(bench, v_p, p_l)
    if abs(x_v0) > 1.0:
        raise ValueError(f"v_p = {v_p} m/s needs |x_v| = {abs(x_v0):.3f} > 1: beyond the valve")

    def residual(z):  # unknowns scaled to order one: x_v, p_a/bar, p_b/bar
        x_v, p_a, p_b = z[0], z[1] * BAR, z[2] * BAR
        q_a, q_b = orifice_flows(x_v, p_a, p_b, bench.p_s, bench.p_t, bench.k_v, bench.k_vb,
                                 bench.dp_laminar)
        q_le = bench.c_le * (p_a - p_b)
        q_ref = a_a * abs(v_p)
        return [(q_a - q_le + a_a * v_p) / q_ref, (q_le - q_b - a_b * v_p) / q_ref,
                (p_a * a_a - p_b * a_b - f_l) / (BAR * a_a)]

    sol = root(residual, [x_v0, p_a0 / BAR, p_b0 / BAR], method="hybr", options={"xtol": 1e-13})
    x_v, p_a, p_b = float(sol.x[0]), float(sol.x[1]) * BAR, float(sol.x[2]) * BAR
    if not sol.success or max(abs(r) for r in residual(sol.x)) > 1e-9:
        raise ValueError(f"no steady state at v_p = {v_p} m/s: {sol.message}")
    if abs(x_v) > 1.0:
        raise ValueError(f"v_p = {v_p} m/s needs |x_v| = {abs(x_v):.3f} > 1: beyond the valve")
    return OperatingPoint(x_p=x_p, v_p=v_p, x_v=x_v, p_a=p_a, p_b=p_b, p_l=p_a - bench.alpha * p_b,
                          f_l=p_a * a_a - p_b * a_b)


def _reduced_model_guess(bench: BenchParameters, v_p: float, p_l: float) -> tuple[float, float, float]:
    """Start point from the reduced model: eqs 4.35-4.38 and 4.47 on the branch sgn(x_v) = -sgn(v_p)."""
    a, s2, p_s, p_t = bench.alpha, bench.sigma**2, bench.p_s, bench.p_t
    q_a = -bench.area_a * v_p
    if q_a > 0.0:
        p_a, p_b = null_pressures(bench, p_l)
        drop = p_s - p_l - a * p_t
    else:
        p_a = (s2 * p_l + a * s2 * p_s + a**3 * p_t) / (s2 + a**3)
        p_b = (s2 * p_s - a**2 * p_l + a**2 * p_t) / (s2 + a**3)
        drop = a * p_s + p_l - p_t
    if drop <= bench.dp_laminar:
        raise ValueError(f"v_p = {v_p} m/s: the load pressure {p_l / BAR:.0f} bar leaves no pressure drop "
                         "across the valve (the supply cannot drive the friction at that speed)")
    x_v = q_a * math.sqrt(s2 + a**3) / (bench.k_v * bench.sigma * math.sqrt(drop))
    return x_v, p_a, p_b


# --- linearisation ----------------------------------------------------------------------------


def flow_gains(bench: BenchParameters, op: OperatingPoint) -> tuple[float, float]:
    """(k_qx [m^3/s], k_qp [m^3/(s Pa)]) of eqs 4.51-4.52 on the branch of op.x_v's sign.

    Q_A = k_vA sigma x_v / sqrt(sigma^2 + alpha^3) * sqrt(drop), drop = p_S - p_L - alpha p_T for
    x_v >= 0 and alpha p_S + p_L - p_T for x_v < 0 (eq 4.47). k_qp = dQ_A/dp_L is negative on both
    branches. (The seed's eq 4.52, x_v < 0, prints "alpha p_S - p_L0"; eq 4.47's derivative has +p_L0.)
    """
    a, sigma = bench.alpha, bench.sigma
    k = bench.k_v * sigma / math.sqrt(sigma**2 + a**3)
    if op.x_v >= 0.0:
        root_drop = math.sqrt(bench.p_s - op.p_l - a * bench.p_t)
        return k * root_drop, -k * op.x_v / (2.0 * root_drop)
    root_drop = math.sqrt(a * bench.p_s + op.p_l - bench.p_t)
    return k * root_drop, k * op.x_v / (2.0 * root_drop)


def hydraulic_capacitance(bench: BenchParameters, x_p: float) -> float:
    """C_H = beta / V_A(x_p) + alpha^2 beta / V_B(x_p) [Pa/m^3], eq 4.31 (volumes as in eqs 4.19-4.20)."""
    v_a = bench.v_a0 - x_p * bench.area_a
    v_b = bench.v_b0 + x_p * bench.area_b
    return bench.beta / v_a + bench.alpha**2 * bench.beta / v_b


def linearise(bench: BenchParameters, op: OperatingPoint) -> LinearModel:
    """The linear model (eqs 4.53-4.55) at ``op`` and its transfer functions (4.11, 5.7, 5.8, 6.5, 6.6).

    M = bench.mass (M_tot), b_v = bench.b_v (viscous friction only: Coulomb and Stribeck terms are
    disturbances, seed §4.3), A_A = bench.area_a from D (not the seed's rounded 0.005 m^2).
    """
    k_qx, k_qp = flow_gains(bench, op)
    c_h = hydraulic_capacitance(bench, op.x_p)
    m, b_v, a_a = bench.mass, bench.b_v, bench.area_a
    w, z = bench.omega_v, bench.zeta_v
    g_v = ct.tf([w * w], [1.0, 2.0 * z * w, w * w])
    g_fx = ct.tf([a_a * c_h * m * k_qx, a_a * c_h * b_v * k_qx],
                 [m, b_v - c_h * m * k_qp, a_a**2 * c_h - c_h * b_v * k_qp])
    g_fq = ct.tf([a_a * c_h * m, a_a * c_h * b_v], [m, b_v, c_h * a_a**2])
    return LinearModel(op=op, k_qx=k_qx, k_qp=k_qp, c_h=c_h, g_v=g_v, g_fx=g_fx, g_fu=g_v * g_fx,
                       g_fq=g_fq, g_fqref=g_v * g_fq)


def linear_model_at(bench: BenchParameters, *, x_p: float = 0.0, v_p: float = SEED_V_P0) -> LinearModel:
    """``linearise(bench, operating_point(bench, x_p=x_p, v_p=v_p))``."""
    return linearise(bench, operating_point(bench, x_p=x_p, v_p=v_p))


def seed_operating_point(bench: BenchParameters, *, x_p: float = 0.0) -> OperatingPoint:
    """The point the seed's figures were computed at: eq 5.10 as printed, x_v0 = +0.17, p_L0 = -20.6 bar.

    Not a steady state of the model (x_v > 0 with p_L < 0 needs v_p < 0 and F_L > 0); it is here to
    reproduce the seed's 5.5e-5 1/N and 7.4 kN (fig 5.6), see LINEAR.md. Pressures: eqs 4.35-4.36.
    """
    p_a, p_b = null_pressures(bench, SEED_P_L0)
    return OperatingPoint(x_p=x_p, v_p=SEED_V_P0, x_v=SEED_X_V0, p_a=p_a, p_b=p_b, p_l=SEED_P_L0,
                          f_l=SEED_P_L0 * bench.area_a)


# --- analysis ---------------------------------------------------------------------------------


def _closed_loop_stable(loop: ct.TransferFunction) -> bool:
    poles = ct.feedback(loop, 1).poles()
    if loop.isdtime(strict=True):
        return bool(np.all(np.abs(poles) < 1.0))
    return bool(np.all(poles.real < 0.0))


def critical_gain(g: ct.TransferFunction) -> float:
    """Smallest proportional gain k > 0 at which the unity negative-feedback loop k g is unstable.

    Candidates are python-control's gain margins (1/|g| at each -180 deg phase crossover); each is
    checked on the closed-loop poles just above it. 0.0 if unstable for every k > 0; inf if never.
    """
    if not _closed_loop_stable(1e-12 * g):
        return 0.0
    gms = np.atleast_1d(_stability_margins(g, returnall=True)[0])
    for k in sorted(float(v) for v in gms if np.isfinite(v) and v > 0):
        if not _closed_loop_stable(k * (1.0 + 1e-6) * g):
            return k
    return math.inf


def bandwidth_hz(g: ct.TransferFunction) -> float:
    """-3 dB bandwidth [Hz]: first frequency where |g| falls 3 dB below its DC gain (control.bandwidth)."""
    return float(ct.bandwidth(g)) / (2.0 * math.pi)


def natural_frequency_hz(g: ct.TransferFunction) -> float:
    """Undamped natural frequency |p| / 2 pi of g's slowest complex pole pair [Hz] (nan if none).

    The seed's "bandwidth of approximately 25 Hz" (fig 5.3) is this break frequency (LINEAR.md).
    """
    poles = np.asarray(g.poles())
    complex_poles = poles[np.abs(poles.imag) > 1e-9 * np.abs(poles)]
    return float(np.min(np.abs(complex_poles))) / (2.0 * math.pi) if complex_poles.size else math.nan


def _stability_margins(loop: ct.TransferFunction, **kwargs):
    """ct.stability_margins without its notice that it fell back from 'poly' to the 'frd' method.

    The fallback is the accurate path for these high-order, widely scaled loops (checked against
    a dense frequency sweep in tests/test_linear.py); the notice would only clutter the CLI.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="stability_margins: Falling back", category=UserWarning)
        return ct.stability_margins(loop, **kwargs)


def _margins(loop: ct.TransferFunction) -> Margins:
    gm, pm, _, w_pc, w_gc, _ = _stability_margins(loop)
    hz = lambda w: float(w) / (2.0 * math.pi) if np.isfinite(w) else math.nan  # noqa: E731
    return Margins(gain_margin=float(gm), phase_margin_deg=float(pm), crossover_hz=hz(w_gc),
                   phase_crossover_hz=hz(w_pc), stable=_closed_loop_stable(loop))


def continuous_margins(g: ct.TransferFunction, gain: float = 1.0) -> Margins:
    """Margins of the continuous unity-feedback loop gain * g."""
    return _margins(gain * g)


def discrete_pi(kp: float, ki: float, dt: float, *, integrator: str = "backward") -> ct.TransferFunction:
    """Sampled PI C(z), u = kp e + I.

    integrator="backward" (default): I_k = I_(k-1) + ki dt e_k, C = kp + ki dt z/(z-1) (the integral
    includes the current error: what a firmware step ``i += ki*dt*e; u = kp*e + i`` computes);
    "forward": I_k = I_(k-1) + ki dt e_(k-1), C = kp + ki dt/(z-1).
    """
    if integrator == "backward":
        return ct.tf([kp + ki * dt, -kp], [1.0, -1.0], dt)
    if integrator == "forward":
        return ct.tf([kp, ki * dt - kp], [1.0, -1.0], dt)
    raise ValueError(f"integrator must be 'backward' or 'forward', not {integrator!r}")


def discrete_loop_margins(g_plant: ct.TransferFunction,
                          controller: ct.TransferFunction | Sequence[float], dt: float,
                          delay_samples: int = 1, *, integrator: str = "backward") -> Margins:
    """Margins of the sampled loop C(z) z^-n G(z): G = zoh(g_plant, dt), n = delay_samples.

    ``controller`` is (kp, ki) for ``discrete_pi`` or a continuous controller TF, discretised with
    the same integrator rule (backward -> c2d 'backward_diff', forward -> 'euler'). The z^-n models
    the computation/bus delay; the zero-order hold adds its own half sample. Frequencies in Hz.
    """
    if dt <= 0.0 or delay_samples < 0:
        raise ValueError("dt must be > 0 and delay_samples >= 0")
    if isinstance(controller, ct.TransferFunction):
        method = {"backward": "backward_diff", "forward": "euler"}.get(integrator)
        if method is None:
            raise ValueError(f"integrator must be 'backward' or 'forward', not {integrator!r}")
        c_z = ct.c2d(controller, dt, method=method)
    else:
        kp, ki = controller
        c_z = discrete_pi(float(kp), float(ki), dt, integrator=integrator)
    g_z = ct.c2d(g_plant, dt, method="zoh")
    delay = ct.tf([1.0], [1.0] + [0.0] * delay_samples, dt)
    return _margins(c_z * delay * g_z)


# --- Bode plots -------------------------------------------------------------------------------


def write_bode_plots(bench: BenchParameters, directory: Path | str, *, x_p: float = 0.0,
                     v_p: float = SEED_V_P0) -> list[Path]:
    """Write the seed's figs 5.3, 5.4 and 6.4 as PNGs into ``directory``; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    lin = linear_model_at(bench, x_p=x_p, v_p=v_p)
    at = f"x_p = {x_p:+.2f} m, v_p = {v_p:+.2f} m/s"
    sweep = [(f"x_p = {p:+.2f} m", linear_model_at(bench, x_p=p, v_p=v_p).g_fx) for p in FIG_5_3_POSITIONS]
    figures = (
        ("bode_fig5_3_g_fx_positions.png", "G_Fx = F_L/X_v for five piston positions (fig 5.3)", sweep),
        ("bode_fig5_4_g_fx_g_fu.png", f"G_Fx and G_Fu (fig 5.4), {at}",
         [("G_Fx = F_L/X_v  [N]", lin.g_fx), ("G_Fu = F_L/U_v  [N]", lin.g_fu)]),
        ("bode_fig6_4_g_fq_g_fqref.png", f"G_Fq and G_Fqref (fig 6.4), {at}",
         [("G_Fq = F_L/Q_A  [N s/m^3]", lin.g_fq), ("G_Fqref = F_L/Q_A,ref  [N s/m^3]", lin.g_fqref)]),
    )
    f_hz = np.logspace(-1, 3, 600)
    paths = []
    for name, title, curves in figures:
        fig, (ax_mag, ax_ph) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
        for label, g in curves:
            h = np.asarray(g(2j * np.pi * f_hz)).ravel()
            ax_mag.semilogx(f_hz, 20.0 * np.log10(np.abs(h)), label=label)
            ax_ph.semilogx(f_hz, np.degrees(np.unwrap(np.angle(h))))
        ax_mag.set_ylabel("magnitude [dB]")
        ax_ph.set_ylabel("phase [deg]")
        ax_ph.set_xlabel("frequency [Hz]")
        ax_ph.set_yticks(np.arange(-360, 91, 90))
        for ax in (ax_mag, ax_ph):
            ax.grid(True, which="both", alpha=0.3)
        ax_mag.legend(fontsize=8)
        ax_mag.set_title(title, fontsize=10)
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
