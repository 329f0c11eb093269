"""Commissioning: the rig's valve, fluid, friction and load identified from one supervised test.

The test is a program (``programs/identify.toml``: a small sine sweep and force steps about the
rig's zero) that the firmware plays in closed loop (law comp1) under its supervisor, every
detector armed: a rig runs it like any test and a trip aborts it. What the firmware measured
(every reading of each sample and the valve command that answered it) is the data; the fits use
the seed's own model equations (ch. 4), each a least-squares problem whose parameters enter
linearly but the valve's lag:

- valve lag (eq 4.11): x_v'' = omega_v^2 (u_v - x_v) - 2 zeta_v omega_v x_v', the command held
  over each period (ZOH): omega_v, zeta_v by ``scipy.optimize.least_squares`` on the measured x_v;
- chambers (eqs 4.8-4.10, 4.19-4.20): with the flows Q_A = k_vA x_v s(dp_A), Q_B = k_vB x_v s(dp_B)
  (s = signed square root), V_A/beta dp_A/dt = Q_A - Q_le + A_A v_p and V_B/beta dp_B/dt = Q_le -
  Q_B - A_B v_p: linear in (k_vA, k_vB, 1/beta, c_le), both chambers in one fit (sigma = k_vB/k_vA);
- load (the load cell): F_cell = F_0 - k_s x_p - b_p v_p: linear in (F_0, k_s, b_p);
- friction (eqs 4.14, 4.18): F_cell - F_L - M a_p = b_v v_p + F_c tanh(v_p / gamma), fitted where
  |v_p| is well above the Stribeck velocity: linear in (M, b_v, F_c).

A rig without a spool monitor or a velocity transducer (an I/O profile that derives x_v from the
valve model, v_p from x_p: ``CommissioningRecord.derived``) gives the firmware's estimates in their
place, which the fits must not take for measurements: v_p is then differentiated offline from x_p
(a zero-phase Savitzky-Golay derivative, ``VELOCITY_WINDOW_S``), and the spool is the valve lag's
response to the command, its omega_v, zeta_v fitted together with the chambers (for each trial of
the lag, the linear chamber fit's residual: variable projection).

Derivatives are central differences of the measured signals. Each estimate carries its standard
error from the fit's covariance (``stderr``, 1 sigma): the confidence measure. The geometry
(areas, chamber volumes) and gamma are the datasheet's, as a commissioning engineer has them.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass

import numpy as np

from firmware_py.controller_config import ControllerConfig


@dataclass(frozen=True)
class CommissioningRecord:
    """The supervised test as the firmware saw it, one row per sample (SI)."""

    dt: float
    u_v: np.ndarray  # the command that answered sample k (held over k -> k+1)
    x_v: np.ndarray
    x_p: np.ndarray
    v_p: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    p_s: np.ndarray
    p_t: np.ndarray
    f_cell: np.ndarray
    derived: frozenset[str] = frozenset()  # readings the firmware derived, not measured: "v_p", "x_v"

    @classmethod
    def of_run(cls, run, *, start: int = 0, derived=()) -> "CommissioningRecord":
        """From an in-process run (hil.in_process.InProcessRun): the readings the firmware used."""
        r = run.received
        return cls(dt=run.trace.dt, u_v=np.asarray(run.commanded, float)[start:], derived=frozenset(derived),
                   **{name: np.asarray(r[name], float)[start:] for name in
                      ("x_v", "x_p", "v_p", "p_a", "p_b", "p_s", "p_t", "f_cell")})

    @classmethod
    def of_recording(cls, recording, *, dt: float, derived=()) -> "CommissioningRecord":
        """From a bench PC recording (daq.hdf5_recording.read_recording): its samples table."""
        s = recording["samples"]
        answered = np.asarray(s["answered"], bool)
        return cls(dt=dt, u_v=np.where(answered, np.asarray(s["u_v"], float), 0.0), derived=frozenset(derived),
                   **{name: np.asarray(s[name], float) for name in
                      ("x_v", "x_p", "v_p", "p_a", "p_b", "p_s", "p_t", "f_cell")})

    def from_sample(self, start: int) -> "CommissioningRecord":
        """The record from sample ``start`` on."""
        return dataclasses.replace(self, **{f.name: getattr(self, f.name)[start:] for f in dataclasses.fields(self)
                                            if f.name not in ("dt", "derived")})

    def with_velocity_of_position(self) -> "CommissioningRecord":
        """v_p differentiated from x_p, zero-phase (Savitzky-Golay, cubic, ``VELOCITY_WINDOW_S``)."""
        from scipy import signal

        window = max(5, 2 * round(VELOCITY_WINDOW_S / self.dt / 2) + 1)
        return dataclasses.replace(self, v_p=signal.savgol_filter(self.x_p, window, 3, deriv=1, delta=self.dt))


def readings_derived_by(profile) -> tuple[str, ...]:
    """The readings a rig's I/O profile (benchio.io_profile) has no transducer for: the firmware
    derives them ("v_p" from x_p, "x_v" from the valve model). None: the bench's own, all measured."""
    return () if profile is None else tuple(n for n in ("v_p", "x_v") if n not in profile.inputs)


VELOCITY_WINDOW_S = 0.015  # the offline velocity's window: 15 samples at 1 kHz


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: its value and 1-sigma standard error (SI), and the datasheet's."""

    name: str
    value: float
    stderr: float
    datasheet: float
    unit: str

    @property
    def relative_stderr(self) -> float:
        return abs(self.stderr / self.value) if self.value else math.inf


class IdentificationError(RuntimeError):
    """The test does not hold enough information for a fit (too short, no motion, no spool travel)."""


def _derivative(x: np.ndarray, dt: float) -> np.ndarray:
    d = np.empty_like(x)
    d[1:-1] = (x[2:] - x[:-2]) / (2.0 * dt)
    d[0], d[-1] = d[1], d[-2]
    return d


def _linear_fit(a: np.ndarray, b: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Least squares a theta = b: theta and its standard errors (columns scaled for conditioning)."""
    if a.shape[0] <= 2 * a.shape[1]:
        raise IdentificationError(f"{what}: {a.shape[0]} usable samples for {a.shape[1]} parameters")
    scale = np.linalg.norm(a, axis=0)
    if np.any(scale == 0.0):
        raise IdentificationError(f"{what}: a regressor is zero throughout (no excitation)")
    if np.linalg.matrix_rank(a / scale, tol=1e-9) < a.shape[1]:
        raise IdentificationError(f"{what}: the test does not tell the parameters apart (the regressors are "
                                  f"dependent: too little excitation)")
    theta_s, *_ = np.linalg.lstsq(a / scale, b, rcond=None)
    residual = b - (a / scale) @ theta_s
    dof = a.shape[0] - a.shape[1]
    cov = np.linalg.inv((a / scale).T @ (a / scale)) * float(residual @ residual) / dof
    return theta_s / scale, np.sqrt(np.diag(cov)) / scale


def signed_sqrt(dp: np.ndarray) -> np.ndarray:
    return np.sign(dp) * np.sqrt(np.abs(dp))


def _drops(rec: CommissioningRecord) -> tuple[np.ndarray, np.ndarray]:
    """The drops across the metering edges that the spool's sign opens (eqs 4.8-4.9)."""
    positive = rec.x_v >= 0.0
    return (np.where(positive, rec.p_s - rec.p_a, rec.p_a - rec.p_t),
            np.where(positive, rec.p_b - rec.p_t, rec.p_s - rec.p_b))


def _chamber_samples(rec: CommissioningRecord, min_drop: float, min_spool: float) -> np.ndarray:
    """The samples the chamber fit uses: the spool open, both drops well above 0."""
    dp_a, dp_b = _drops(rec)
    use = (np.abs(rec.x_v) >= min_spool) & (np.abs(dp_a) >= min_drop) & (np.abs(dp_b) >= min_drop)
    use[:2] = use[-2:] = False
    return use


def fit_chambers(rec: CommissioningRecord, config: ControllerConfig, *, min_drop: float = 10e5,
                 min_spool: float = 0.02) -> dict[str, tuple[float, float]]:
    """k_vA, k_vB, beta, c_le (value, stderr) from both chambers' continuity (module docstring)."""
    theta, se = _linear_fit(*_chamber_system(rec, config, _chamber_samples(rec, min_drop, min_spool)), "chambers")
    return _chamber_estimates(theta, se)


def _chamber_estimates(theta: np.ndarray, se: np.ndarray) -> dict[str, tuple[float, float]]:
    k_va, k_vb, inv_beta, c_le = theta
    beta = 1.0 / inv_beta
    return {"k_va": (k_va, se[0]), "k_vb": (k_vb, se[1]), "beta": (beta, se[2] * beta * beta),
            "c_le": (c_le, se[3])}


def _chamber_system(rec: CommissioningRecord, config: ControllerConfig, use: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """A theta = b of both chambers' continuity at the samples ``use``, theta = (k_vA, k_vB, 1/beta, c_le)."""
    a_a, a_b = config.area_a, config.area_b
    x_v, x_p, v_p, p_a, p_b = rec.x_v, rec.x_p, rec.v_p, rec.p_a, rec.p_b
    dp_a, dp_b = _drops(rec)
    v_a, v_b = config.v_a0 - x_p * a_a, config.v_b0 + x_p * a_b
    dpa_dt, dpb_dt = _derivative(p_a, rec.dt), _derivative(p_b, rec.dt)
    n = int(use.sum())
    zeros = np.zeros(n)
    # chamber A: k_vA x_v s(dp_A) - (1/beta) V_A dp_A/dt - c_le (p_A - p_B) = -A_A v_p
    row_a = np.column_stack([(x_v * signed_sqrt(dp_a))[use], zeros, -(v_a * dpa_dt)[use], -(p_a - p_b)[use]])
    # chamber B: -k_vB x_v s(dp_B) - (1/beta) V_B dp_B/dt + c_le (p_A - p_B) = A_B v_p
    row_b = np.column_stack([zeros, -(x_v * signed_sqrt(dp_b))[use], -(v_b * dpb_dt)[use], (p_a - p_b)[use]])
    return np.vstack([row_a, row_b]), np.concatenate([-(a_a * v_p)[use], (a_b * v_p)[use]])


def fit_load(rec: CommissioningRecord) -> dict[str, tuple[float, float]]:
    """k_s and b_p (value, stderr) of the specimen from the load cell: F_cell = F_0 - k_s x_p - b_p v_p."""
    a = np.column_stack([np.ones_like(rec.x_p), -rec.x_p, -rec.v_p])
    theta, se = _linear_fit(a, rec.f_cell, "load")
    return {"f_0": (theta[0], se[0]), "k_s": (theta[1], se[1]), "b_p": (theta[2], se[2])}


def fit_friction(rec: CommissioningRecord, config: ControllerConfig, *, min_speed: float | None = None
                 ) -> dict[str, tuple[float, float]]:
    """M, b_v, F_c (value, stderr): F_cell - F_L - M a_p = b_v v_p + F_c tanh(v_p / gamma)."""
    min_speed = 10.0 * config.c_s if min_speed is None else min_speed  # Stribeck term below 5e-5 of F_s
    f_l = rec.p_a * config.area_a - rec.p_b * config.area_b
    a_p = _derivative(rec.v_p, rec.dt)
    use = np.abs(rec.v_p) >= min_speed
    use[:2] = use[-2:] = False
    a = np.column_stack([a_p[use], rec.v_p[use], np.tanh(rec.v_p[use] / config.gamma)])
    theta, se = _linear_fit(a, (rec.f_cell - f_l)[use], "friction")
    return {"mass": (theta[0], se[0]), "b_v": (theta[1], se[1]), "f_c": (theta[2], se[2])}


def fit_valve_lag(rec: CommissioningRecord) -> dict[str, tuple[float, float]]:
    """omega_v, zeta_v (value, stderr) of eq 4.11 from the command and the measured spool."""
    from scipy import optimize

    u, x = rec.u_v, rec.x_v
    _check_command(u)
    fit = optimize.least_squares(lambda p: spool_response(u, rec.dt, *p, x0=x[0]) - x, **_LAG_SEARCH)
    return _lag_estimates(fit)


_LAG_SEARCH = dict(x0=[300.0, 0.8], bounds=([10.0, 0.05], [5000.0, 5.0]), x_scale=[100.0, 0.1])


def _check_command(u: np.ndarray) -> None:
    if np.ptp(u) < 0.01:
        raise IdentificationError("valve lag: the valve command hardly moved")


def _lag_estimates(fit) -> dict[str, tuple[float, float]]:
    dof = max(1, fit.fun.size - 2)
    cov = np.linalg.pinv(fit.jac.T @ fit.jac) * float(fit.fun @ fit.fun) / dof
    se = np.sqrt(np.diag(cov))
    return {"omega_v": (fit.x[0], se[0]), "zeta_v": (fit.x[1], se[1])}


def spool_response(u: np.ndarray, dt: float, omega_v: float, zeta_v: float, *, x0: float = 0.0) -> np.ndarray:
    """x_v of eq 4.11 answering the command u held over each period (ZOH), from rest at x0:
    x_v[k + 1] answers the command of sample k (dlsim's y[k] answers u[0..k-1])."""
    from scipy import signal

    w, z = omega_v, zeta_v
    a, b = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]]), np.array([[0.0], [w * w]])
    system = signal.cont2discrete((a, b, np.array([[1.0, 0.0]]), np.zeros((1, 1))), dt, method="zoh")
    _, y, _ = signal.dlsim(system, u - x0)
    return y.ravel() + x0


def fit_valve_lag_and_chambers(rec: CommissioningRecord, config: ControllerConfig, *, min_drop: float = 10e5,
                               min_spool: float = 0.02) -> tuple[dict, dict]:
    """Without a spool monitor: (omega_v, zeta_v) and the chambers' (k_vA, k_vB, beta, c_le), the
    spool being the lag's response to the command; for each trial lag, the chamber fit's residual
    (variable projection). The samples used are those the datasheet's lag opens the valve at."""
    from scipy import optimize

    _check_command(rec.u_v)

    def with_lag(params) -> CommissioningRecord:
        return dataclasses.replace(rec, x_v=spool_response(rec.u_v, rec.dt, *params))

    use = _chamber_samples(with_lag((config.omega_v, config.zeta_v)), min_drop, min_spool)

    def residual(params):
        a, b = _chamber_system(with_lag(params), config, use)
        scaled = a / np.linalg.norm(a, axis=0)
        theta, *_ = np.linalg.lstsq(scaled, b, rcond=None)
        return scaled @ theta - b

    fit = optimize.least_squares(residual, **{**_LAG_SEARCH, "x0": [config.omega_v, config.zeta_v]})
    theta, se = _linear_fit(*_chamber_system(with_lag(fit.x), config, use), "chambers")
    return _lag_estimates(fit), _chamber_estimates(theta, se)


def true_parameters(bench) -> dict[str, float]:
    """A (simulated) plant's own values of the estimated parameters, by estimate name: the oracle."""
    return {"k_va": bench.k_v, "k_vb": bench.k_vb, "sigma": bench.sigma, "beta": bench.beta,
            "omega_v": bench.omega_v, "zeta_v": bench.zeta_v, "mass": bench.mass, "b_v": bench.b_v,
            "f_c": bench.f_c, "k_s": bench.k_s, "b_p": bench.b_p}


@dataclass(frozen=True)
class Identification:
    estimates: tuple[Estimate, ...]

    def __getitem__(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)

    def controller_fragment(self, config: ControllerConfig) -> str:
        """The controller.toml [bench] keys these estimates replace (file units)."""
        k_va = self["k_va"].value
        q_n = k_va * math.sqrt(config.dp_n)  # at the datasheet's nominal drop
        lines = [
            "# identified by python -m hil identify (hil/identification.py); replaces these [bench] keys",
            "[bench]",
            f"nominal_flow_l_min = {q_n * 60e3:.2f}          # k_vA sqrt(dp_N) at the datasheet's dp_N",
            f"flow_path_ratio = {self['sigma'].value:.4f}",
            f"bulk_modulus_bar = {self['beta'].value / 1e5:.0f}",
            f"moving_mass_kg = {self['mass'].value:.0f}",
            f"viscous_friction_n_s_per_m = {self['b_v'].value:.0f}",
            f"coulomb_friction_n = {self['f_c'].value:.0f}",
            f"valve_natural_frequency_rad_s = {self['omega_v'].value:.1f}",
            f"valve_damping = {self['zeta_v'].value:.3f}",
            f"# the specimen: k_s = {self['k_s'].value:.4g} N/m, b_p = {self['b_p'].value:.4g} N s/m",
        ]
        return "\n".join(lines) + "\n"


def identify(rec: CommissioningRecord, config: ControllerConfig) -> Identification:
    """Every fit of the module docstring on one test record; ``config``: the datasheet values."""
    if "v_p" in rec.derived:
        rec = rec.with_velocity_of_position()
    if "x_v" in rec.derived:
        lag, chambers = fit_valve_lag_and_chambers(rec, config)
    else:
        chambers, lag = fit_chambers(rec, config), fit_valve_lag(rec)
    load, friction = fit_load(rec), fit_friction(rec, config)
    k_va, k_vb = chambers["k_va"], chambers["k_vb"]
    sigma = k_vb[0] / k_va[0]
    sigma_se = sigma * math.hypot(k_va[1] / k_va[0], k_vb[1] / k_vb[0])
    k_v = config.k_v
    rows = [
        ("k_va", k_va, k_v, "m^3/(s sqrt(Pa))"), ("k_vb", k_vb, config.sigma * k_v, "m^3/(s sqrt(Pa))"),
        ("sigma", (sigma, sigma_se), config.sigma, "-"), ("beta", chambers["beta"], config.beta, "Pa"),
        ("c_le", chambers["c_le"], 0.0, "m^3/(s Pa)"),
        ("omega_v", lag["omega_v"], config.omega_v, "rad/s"), ("zeta_v", lag["zeta_v"], config.zeta_v, "-"),
        ("mass", friction["mass"], config.mass, "kg"), ("b_v", friction["b_v"], config.b_v, "N s/m"),
        ("f_c", friction["f_c"], config.f_c, "N"),
        ("k_s", load["k_s"], math.nan, "N/m"), ("b_p", load["b_p"], math.nan, "N s/m"),
    ]
    return Identification(tuple(Estimate(name, float(v), float(se), float(d), unit)
                                for name, (v, se), d, unit in rows))
