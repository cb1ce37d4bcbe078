"""System identification (thesis §4.1): plant parameters from the recorded episodes.

Numerics only: the records are :class:`~rwip.data.episodes.EpisodeLog` s (taken on a
rig by the ``sysid_record`` stage, read from their files by the ``identify`` stage);
this package never imports the rig layer.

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
carry noise and bias. Table 4.1 and Fig 4-2 are :mod:`rwip.sysid.tables`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from rwip.data.episodes import EpisodeLog
from rwip.plant.params import PARAM_NAMES, PlantParams
from rwip.plant.plant import Plant

#: Record names written by ``sysid_record`` (file ``<name>.parquet``).
FREE_RECORDS = ("free_theta1", "free_theta2")
SPIN_RECORDS = ("spindown_w1", "spindown_w2")

#: Ticks after the end of a pulse that the spin-down fit skips: covers an actuation
#: delay of up to 5 control periods (the twin's is 1) and the drive's current decay.
SPIN_SKIP_TICKS = 5

_FREE_KEYS = ("k1", "k2", "b1", "b2", "theta1_0", "theta2_0")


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


def fit_spindown(record: EpisodeLog, wheel: int, spin_inertia: float, min_speed: float) -> SpindownFit:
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


def identify(records: dict[str, EpisodeLog], base: PlantParams, min_speed: float) -> Identification:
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


__all__ = [
    "FreeFit", "fit_free_response", "SpindownFit", "fit_spindown", "Identification", "identify",
    "FREE_RECORDS", "SPIN_RECORDS", "SPIN_SKIP_TICKS",
]
