"""System identification (thesis §4.1): records on a rig, fits, Table 4.1, Fig 4-2.

Records (on any :class:`~rwip.rig.base.Rig`, through the safety layer):

* **free responses** — the pendulum released at rest from ``sysid.displacement`` on
  one axis, zero current, ``sysid.duration`` s; one record per axis;
* **spin-downs** — a current pulse ``sysid.pulse_current`` A for ``sysid.pulse_time`` s
  on one wheel, then zero current for the rest of ``sysid.spindown_time`` s.

Fits:

* k1, k2, b1, b2 by nonlinear least squares of the *simulated* free responses against
  the recorded link-encoder angles (Fig 4-2), both records at once. The simulation is
  :meth:`rwip.plant.Plant.step` with the CAD mass properties; the spring rest offsets
  θ1₀, θ2₀ and each record's initial state are fitted as nuisance parameters (a real
  rig's springs never rest exactly at zero, and leaving them out biases k). The
  Jacobian is a forward difference computed in *one* batched simulation whose rows
  carry the perturbed parameter sets (per-row parameters of ``Plant.step``).
* b_w1, b_w2 from the exponential spin-down, eq 4.1–4.2: ``ω(t) = ω0 exp(−b t / I_n)``
  fitted to the wheel-encoder speeds after the pulse, with the spin inertia
  ``I_n = I_w + I_rotor`` (the rotor turns with the wheel; docs/errata.md E1).

Gyro signals are not used: the encoders are exact up to quantisation, the gyros
carry noise and bias.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.optimize

from rwip.plant.params import PARAM_NAMES, PlantParams
from rwip.plant.plant import Plant
from rwip.policies.base import Policy, ZeroPolicy
from rwip import thesis
from rwip.rig.base import StateEstimator
from rwip.config.rig import SysidSection
from rwip.rig.episode import EpisodeLog, read_episode, run_episode
from rwip.rig.safety import SafeRig

log = logging.getLogger(__name__)

#: Record names written by ``sysid_record`` (file ``<name>.parquet``).
FREE_RECORDS = ("free_theta1", "free_theta2")
SPIN_RECORDS = ("spindown_w1", "spindown_w2")

#: Ticks after the end of a pulse that the spin-down fit skips: covers an actuation
#: delay of up to 5 control periods (the twin's is 1) and the drive's current decay.
SPIN_SKIP_TICKS = 5

_TABLE_ROWS: tuple[tuple[str, str, str, str], ...] = (
    # key, symbol, unit, description
    ("m_p", "m_p", "kg", "Mass of the whole pendulum"),
    ("l_p", "l_p", "m", "Centre of mass along z"),
    ("k1", "k_1", "N m/rad", "Rotational spring constant on theta1"),
    ("k2", "k_2", "N m/rad", "Rotational spring constant on theta2"),
    ("b1", "b_1", "N m s/rad", "Friction coefficient on theta1"),
    ("b2", "b_2", "N m s/rad", "Friction coefficient on theta2"),
    ("b_w1", "b_w1", "N m s/rad", "Friction coefficient of reaction wheel 1"),
    ("b_w2", "b_w2", "N m s/rad", "Friction coefficient of reaction wheel 2"),
    ("K", "K", "N m/A", "Motor torque constant"),
    ("I_p", "I_p", "kg m^2", "Moment of inertia of the pendulum (x, y)"),
    ("I_w", "I_1 = I_2", "kg m^2", "Spin inertia of the reaction wheels"),
    ("theta1_0", "theta1_0", "rad", "Spring rest offset on theta1 (nuisance)"),
    ("theta2_0", "theta2_0", "rad", "Spring rest offset on theta2 (nuisance)"),
)

_FREE_KEYS = ("k1", "k2", "b1", "b2", "theta1_0", "theta2_0")


# ------------------------------------------------------------------ recording
class CurrentPulse(Policy):
    """Open-loop schedule: ``current`` A on one wheel for ``ticks`` ticks, then zero.

    Parameters
    ----------
    wheel : int
        0 or 1.
    current : float
        A.
    ticks : int
        Length of the pulse in control periods.
    """

    name = "pulse"

    def __init__(self, wheel: int, current: float, ticks: int) -> None:
        self.wheel, self.current, self.ticks = wheel, current, ticks

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.k = 0

    def act(self, x: np.ndarray) -> np.ndarray:
        u = np.zeros((np.atleast_2d(x).shape[0], 2))
        if self.k < self.ticks:
            u[:, self.wheel] = self.current
        self.k += 1
        return u


def record_all(
    rig: SafeRig, estimator: StateEstimator, sysid: SysidSection, folder: Path, meta: dict[str, Any] | None = None,
    prompt: bool = False,
) -> dict[str, EpisodeLog]:
    """Record the free responses and spin-downs into ``folder/<name>.parquet``.

    Records whose file already holds a finished run with the same ``meta`` fingerprint
    are kept (a killed stage resumes). Returns every record by name.
    """
    meta = dict(meta or {})
    period = rig.period
    plans: list[tuple[str, np.ndarray | None, Policy, int, str]] = []
    for axis, name in enumerate(FREE_RECORDS):
        theta = np.zeros(2)
        theta[axis] = sysid.displacement
        plans.append((name, theta, ZeroPolicy(), int(round(sysid.duration / period)),
                      f"Hold the pendulum at theta{axis + 1} = {sysid.displacement:.2f} rad "
                      f"(other axis 0), press Enter and release it."))
    for wheel, name in enumerate(SPIN_RECORDS):
        pulse = CurrentPulse(wheel, sysid.pulse_current, int(round(sysid.pulse_time / period)))
        # Spin-downs start with the pendulum resting wherever its springs hold it (None).
        plans.append((name, None, pulse, int(round(sysid.spindown_time / period)),
                      f"Let the pendulum rest upright; wheel {wheel + 1} gets a {sysid.pulse_current} A pulse. Press Enter."))
    out: dict[str, EpisodeLog] = {}
    for name, theta, policy, n, message in plans:
        path = Path(folder) / f"{name}.parquet"
        run_meta = {**meta, "record": name, "theta_start": None if theta is None else theta.tolist()}
        if path.exists():
            old = read_episode(path)
            # Only a complete record is worth keeping: a stopped one cannot be fitted.
            if old.completed and old.meta.get("fingerprint") == run_meta.get("fingerprint"):
                log.info("keeping finished record %s", path)
                out[name] = old
                continue
        rig.place(theta, 0, message if prompt else "")
        ep = run_episode(rig, estimator, policy, n, run_meta, path)
        if not ep.completed:
            raise RuntimeError(f"record {name} stopped: {ep.reason} {ep.meta.get('detail', '')} (log in {path})")
        out[name] = ep
    return out


# --------------------------------------------------------------------- fitting
@dataclass
class FreeFit:
    """Result of the free-response fit.

    Attributes
    ----------
    values : dict
        k1, k2 (N m/rad), b1, b2 (N m s/rad), theta1_0, theta2_0 (rad).
    stderr : dict
        Their standard errors from the Jacobian at the optimum.
    x0 : ndarray, (R, 6)
        Fitted initial state of each record.
    t : ndarray, (N + 1,)
        Time of the samples, s.
    measured, simulated : ndarray, (R, N + 1, 2)
        Encoder angles and the simulated θ1, θ2 at the optimum, rad.
    rms : float
        RMS residual, rad.
    nfev : int
        Simulations of the batch.
    """

    values: dict[str, float]
    stderr: dict[str, float]
    x0: np.ndarray
    t: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    rms: float
    nfev: int


def _simulate_batch(plant: Plant, p_rows: np.ndarray, x0_rows: np.ndarray, n: int, dt: float) -> np.ndarray:
    """Free responses (zero current) of many rows: returns θ (B, n + 1, 2)."""
    x = x0_rows.copy()
    out = np.empty((x.shape[0], n + 1, 2))
    out[:, 0] = x[:, :2]
    u = np.zeros((x.shape[0], 2))
    for k in range(n):
        x = plant.step(x, u, dt, params=p_rows)
        out[:, k + 1] = x[:, :2]
    return out


def fit_free_response(records: list[EpisodeLog], base: PlantParams) -> FreeFit:
    """Fit k1, k2, b1, b2 (and the nuisance rest offsets and initial states).

    Parameters
    ----------
    records : list of EpisodeLog
        Free responses of equal length (zero current), any axes.
    base : PlantParams
        CAD plant: mass properties and the starting guess for k, b.

    Returns
    -------
    FreeFit
    """
    if not records:
        raise ValueError("no free-response records to fit")
    n = len(records[0].frame) - 1
    dt = float(records[0].meta["period"])
    for r in records:
        if len(r.frame) - 1 != n:
            raise ValueError("free-response records must have the same length")
        if np.nanmax(np.abs(r.frame[["i1", "i2"]].to_numpy())) > 0:
            raise ValueError(f"record {r.meta.get('record')} is not a free response (nonzero current)")
    meas = np.stack([r.frame[["enc_theta1", "enc_theta2"]].to_numpy(float) for r in records])
    wheel0 = np.stack([r.frame[["phi1_dot", "phi2_dot"]].to_numpy(float)[0] for r in records])
    n_rec = len(records)
    plant = Plant(base)
    base_vec = base.to_vector()
    idx = [PARAM_NAMES.index(k) for k in _FREE_KEYS]

    z0 = [getattr(base, k) for k in _FREE_KEYS]
    for r_i, r in enumerate(records):
        # Start from the first encoder sample and the first gyro-based rate estimate.
        rates = r.frame[["theta1_dot", "theta2_dot"]].to_numpy(float)[0]
        z0.extend([meas[r_i, 0, 0], meas[r_i, 0, 1], rates[0], rates[1]])
    z0 = np.asarray(z0, float)
    # Typical magnitudes: relative steps for k, b; absolute for angles and rates.
    typical = np.array([1.0, 1.0, 0.01, 0.01, 1e-2, 1e-2] + [1e-2, 1e-2, 1e-2, 1e-2] * n_rec)
    n_fev = [0]

    def rows(zs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = zs.shape[0]
        p = np.tile(base_vec, (m * n_rec, 1))
        x0 = np.zeros((m * n_rec, 6))
        for j in range(m):
            for r in range(n_rec):
                row = j * n_rec + r
                p[row, idx] = zs[j, :6]
                x0[row, :4] = zs[j, 6 + 4 * r: 10 + 4 * r]
                x0[row, 4:] = wheel0[r]
        return p, x0

    def residuals_of(zs: np.ndarray) -> np.ndarray:
        p, x0 = rows(zs)
        n_fev[0] += 1
        sim = _simulate_batch(plant, p, x0, n, dt).reshape(zs.shape[0], n_rec, n + 1, 2)
        return (sim - meas[None]).reshape(zs.shape[0], -1)

    def fun(z: np.ndarray) -> np.ndarray:
        return residuals_of(z[None])[0]

    def jac(z: np.ndarray) -> np.ndarray:
        h = 1e-7 * np.maximum(np.abs(z), typical)
        zs = np.vstack([z, z + np.diag(h)])
        res = residuals_of(zs)
        return ((res[1:] - res[0]) / h[:, None]).T

    sol = scipy.optimize.least_squares(fun, z0, jac=jac, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12)
    z = sol.x
    r = sol.fun
    dof = max(r.size - z.size, 1)
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        se = np.full(z.size, np.nan)
    p, x0 = rows(z[None])
    sim = _simulate_batch(plant, p, x0, n, dt)
    return FreeFit(
        values=dict(zip(_FREE_KEYS, z[:6].tolist())),
        stderr=dict(zip(_FREE_KEYS, se[:6].tolist())),
        x0=x0,
        t=np.arange(n + 1) * dt,
        measured=meas,
        simulated=sim,
        rms=float(np.sqrt(np.mean(r**2))),
        nfev=n_fev[0],
    )


@dataclass
class SpindownFit:
    """Result of one exponential spin-down fit (eq 4.2).

    Attributes
    ----------
    wheel : int
        0 or 1.
    b_w : float
        Wheel friction, N m s/rad.
    b_w_stderr : float
    omega0 : float
        Speed at the start of the fitted window, rad/s.
    rate : float
        Decay rate b_w / I_n, 1/s.
    t, omega, omega_fit : ndarray, (M,)
        Fitted samples (s, from the start of the window), measured and fitted speed.
    rms : float
        RMS residual, rad/s.
    """

    wheel: int
    b_w: float
    b_w_stderr: float
    omega0: float
    rate: float
    t: np.ndarray
    omega: np.ndarray
    omega_fit: np.ndarray
    rms: float


def fit_spindown(record: EpisodeLog, wheel: int, spin_inertia: float, min_speed: float = 0.0) -> SpindownFit:
    """Fit ``ω(t) = ω0 exp(−b_w t / I_n)`` to a spin-down record.

    Parameters
    ----------
    record : EpisodeLog
        A spin-down: a current pulse on ``wheel``, then zero current.
    wheel : int
        0 or 1.
    spin_inertia : float
        ``I_n = I_w + I_rotor``, kg m².
    min_speed : float
        Samples slower than this (rad/s) are left out (quantisation dominates there).

    Returns
    -------
    SpindownFit
    """
    f = record.frame
    dt = float(record.meta["period"])
    i = f[f"i{wheel + 1}"].to_numpy(float)[:-1]
    on = np.flatnonzero(np.abs(i) > 0)
    if on.size == 0:
        raise ValueError(f"record {record.meta.get('record')}: no current pulse on wheel {wheel + 1} (column i{wheel + 1})")
    start = on[-1] + 1 + SPIN_SKIP_TICKS
    phi = f[f"enc_phi{wheel + 1}"].to_numpy(float)
    # Speed from encoder differences, unfiltered: sample j is the mean over [t_j, t_j+1],
    # which for an exponential only rescales ω0, not the rate.
    w = np.diff(phi) / dt
    tw = (np.arange(len(w)) + 0.5) * dt
    sel = np.arange(len(w)) >= start
    sign = np.sign(np.median(w[sel][: max(1, min(20, sel.sum()))]))
    sel &= np.abs(w) >= max(min_speed, 1e-12)
    if sel.sum() < 10:
        raise ValueError(f"record {record.meta.get('record')}: fewer than 10 spin-down samples above {min_speed} rad/s")
    t = tw[sel] - tw[sel][0]
    y = w[sel] * sign
    slope, icpt = np.polyfit(t, np.log(np.clip(y, 1e-9, None)), 1)

    def model(tt: np.ndarray, w0: float, lam: float) -> np.ndarray:
        return w0 * np.exp(-lam * tt)

    (w0, lam), pcov = scipy.optimize.curve_fit(model, t, y, p0=(np.exp(icpt), max(-slope, 1e-6)))
    fit = model(t, w0, lam)
    return SpindownFit(
        wheel=wheel, b_w=float(lam * spin_inertia), b_w_stderr=float(np.sqrt(pcov[1, 1]) * spin_inertia),
        omega0=float(w0 * sign), rate=float(lam), t=t, omega=y * sign, omega_fit=fit * sign,
        rms=float(np.sqrt(np.mean((y - fit) ** 2))),
    )


@dataclass
class Identification:
    """Everything ``identify`` produced.

    Attributes
    ----------
    params : PlantParams
        The identified nominal plant: CAD values with k1, k2, b1, b2, b_w1, b_w2
        replaced (rest offsets stay at their config values, see :func:`identify`).
    free : FreeFit
    spindown : list of SpindownFit
    """

    params: PlantParams
    free: FreeFit
    spindown: list[SpindownFit]

    def identified(self) -> dict[str, float]:
        """The fitted values by name (k, b, b_w and the nuisance rest offsets)."""
        out = dict(self.free.values)
        for s in self.spindown:
            out[f"b_w{s.wheel + 1}"] = s.b_w
        return out


def identify(records: dict[str, EpisodeLog], base: PlantParams, min_speed: float = 0.0) -> Identification:
    """Fit the free responses and spin-downs of ``records`` (names of :data:`FREE_RECORDS`,
    :data:`SPIN_RECORDS`) on top of the CAD plant ``base``.

    The fitted spring rest offsets are reported but not written into the nominal
    plant: the nominal model (and the OCP data built on it) keeps the config's offsets
    (zero), as the thesis's model does; the twin's offsets are what the trials with
    added mass then show (docs/errata.md E7).
    """
    missing = [n for n in (*FREE_RECORDS, *SPIN_RECORDS) if n not in records]
    if missing:
        raise ValueError(f"missing identification record(s): {', '.join(missing)}")
    free = fit_free_response([records[n] for n in FREE_RECORDS], base)
    inertia = base.I_w + base.I_rotor
    spins = [fit_spindown(records[n], w, inertia, min_speed) for w, n in enumerate(SPIN_RECORDS)]
    values = {k: free.values[k] for k in ("k1", "k2", "b1", "b2")}
    values.update({f"b_w{s.wheel + 1}": s.b_w for s in spins})
    for k, v in values.items():
        if not v > 0:
            raise ValueError(f"identified {k} = {v:.4g} is not positive: the records do not fit the model")
    return Identification(dataclasses.replace(base, **values), free, spins)


# ---------------------------------------------------------------- Table 4.1, Fig 4-2
def table_4_1(ident: Identification, truth: dict[str, float] | None = None) -> pd.DataFrame:
    """Table 4.1: parameter, symbol, unit, identified value, twin truth, thesis value.

    ``identified`` holds the fitted value where one was fitted and otherwise the
    value used (``source`` says which: ``fit`` or ``CAD``); ``truth`` the twin's true
    value where the records came from the twin (NaN on the real rig); ``thesis`` the
    thesis's Table 4.1 (``src/rwip/report/thesis_values.yaml``, :mod:`rwip.thesis`).
    """
    fitted = ident.identified()
    stderr = {**ident.free.stderr, **{f"b_w{s.wheel + 1}": s.b_w_stderr for s in ident.spindown}}
    p = ident.params
    published = thesis.table_4_1()
    rows = []
    for key, symbol, unit, desc in _TABLE_ROWS:
        if key in fitted:
            value, source = fitted[key], "fit"
        elif key == "I_p":
            value, source = p.inertia[0, 0], "CAD"
        else:
            value, source = float(getattr(p, key)), "CAD"
        t = np.nan
        if truth:
            t = truth.get("I_xx" if key == "I_p" else key, np.nan)
        rows.append({
            "parameter": desc, "key": key, "symbol": symbol, "unit": unit, "identified": value,
            "stderr": stderr.get(key, np.nan), "truth": t, "thesis": published.get(key, np.nan),
            "rel_error_vs_truth": (value - t) / t if truth and np.isfinite(t) and t != 0 else np.nan,
            "source": source,
        })
    return pd.DataFrame(rows)


def plot_fig_4_2(ident: Identification, path: Path) -> Path:
    """Fig 4-2: recorded (blue dashed) vs simulated (red) free responses, and the
    spin-downs with their exponential fits. Written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fr = ident.free
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    for r in range(fr.measured.shape[0]):
        ax = axes[0, r]
        for j, name in enumerate(("θ1", "θ2")):
            ax.plot(fr.t, fr.measured[r, :, j], "--", color="tab:blue" if j == 0 else "tab:cyan", label=f"{name} recorded")
            ax.plot(fr.t, fr.simulated[r, :, j], "-", color="tab:red" if j == 0 else "tab:orange", lw=1, label=f"{name} simulated")
        ax.set(title=f"free response, released on θ{r + 1}", xlabel="t [s]", ylabel="angle [rad]")
        ax.legend(fontsize=8)
    for s in ident.spindown:
        ax = axes[1, s.wheel]
        ax.plot(s.t, s.omega, "--", color="tab:blue", label="recorded")
        ax.plot(s.t, s.omega_fit, "-", color="tab:red", lw=1, label=f"fit: b_w = {s.b_w:.3g} N m s/rad")
        ax.set(title=f"wheel {s.wheel + 1} spin-down (eq 4.2)", xlabel="t after pulse [s]", ylabel="φ̇ [rad/s]")
        ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = [
    "CurrentPulse", "record_all", "FreeFit", "fit_free_response", "SpindownFit", "fit_spindown",
    "Identification", "identify", "table_4_1", "plot_fig_4_2", "FREE_RECORDS", "SPIN_RECORDS",
]
