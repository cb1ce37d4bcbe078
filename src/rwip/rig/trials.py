"""Rig trials with added masses (thesis §4.3.2): Tables 4.5, 4.6 and Figs 4-10..4-17.

Every policy of ``rig.trials.policies`` is run from ``rig.trials.n_positions`` random
initial positions (θ1, θ2 uniform in ±``theta_max``, at rest; the same positions for
every policy and mass) with each added mass of ``rig.trials.masses_g``. Outer loop
mass, then policy, then position, so the operator changes weights as rarely as
possible on the real rig.

A trial succeeds by the evaluation's criterion (``evaluate.success``): it ran to its
end, never blew up (``|x| ≤ blowup``), and over the final ``window`` s
``|θ| ≤ theta_max`` and ``|θ̇| ≤ thetadot_max`` — on the *measured* (estimated) state,
the only one a real rig has. Its cost is :func:`rwip.criteria.trajectory_cost` with
``ocp.Q``, ``ocp.R``, ``ocp.dt`` on the measured states and the written currents.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

from rwip import thesis
from rwip.config.schema import RwipConfig, SuccessCriterion
from rwip.criteria import is_success, trajectory_cost, window_length
from rwip.data.episodes import EpisodeLog, read_episode
from rwip.errors import ConfigError
from rwip.paths import Paths
from rwip.plant.params import PlantParams
from rwip.policies.base import Policy
from rwip.policies.builtin import STANDALONE, BuiltinPolicies
from rwip.rig.base import StateEstimator
from rwip.rig.episode import FINAL_REASONS, run_episode
from rwip.rig.safety import SafeRig
from rwip.thesis import THESIS_ROLES

log = logging.getLogger(__name__)


def thesis_roles(cfg: RwipConfig) -> dict[str, str]:
    """Policy name -> thesis role (``nominal_nn``, ``robust_nn``), from ``evaluate.roles``."""
    return cfg.evaluate.roles.by_policy(THESIS_ROLES)


def initial_positions(n: int, theta_max: float, seed: int) -> np.ndarray:
    """``n`` initial link angles ``(n, 2)`` rad, uniform in ``[−theta_max, theta_max]²``."""
    return np.random.default_rng(seed).uniform(-theta_max, theta_max, size=(n, 2))


def trial_success(states: np.ndarray, dt: float, crit: SuccessCriterion, completed: bool = True) -> bool:
    """The evaluation's success criterion (:func:`rwip.criteria.is_success`)
    on one trial, and a trial stopped early (safety stop, policy error) never succeeds.

    Parameters
    ----------
    states : ndarray, (N + 1, 6)
        Measured states, rad and rad/s.
    dt : float
        Period, s.
    crit : SuccessCriterion
        ``evaluate.success``: ``window`` (s), ``theta_max`` (rad), ``thetadot_max``
        (rad/s), ``blowup``.
    completed : bool
        Whether the trial ran to its end.
    """
    if not completed:
        return False
    return bool(is_success(np.asarray(states, float), dt, crit))


def folder_hash(folder: Path) -> str:
    """Short SHA-256 over the files of a model folder (names and bytes)."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        h.update(str(f.relative_to(folder)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def build_policy(name: str, cfg: RwipConfig, paths: Paths, nominal: PlantParams) -> tuple[Policy, str]:
    """The policy called ``name`` and a fingerprint of what defines it.

    ``free`` (zero current) and ``lqr`` (discrete LQR on the nominal plant with
    ``ocp.Q``, ``ocp.R``, ``ocp.dt``, saturated at ``rig.safety.i_max``) are built in
    (:mod:`rwip.policies.builtin`); any other name is a trained model folder
    ``models/<name>`` loaded with :func:`rwip.policies.load_policy`.

    Raises
    ------
    ConfigError
        Naming ``rig.trials.policies`` when the model folder does not exist.
    """
    if name in STANDALONE:
        pol = BuiltinPolicies(cfg.rig.safety.i_max, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, nominal=nominal).build(name)
        if name == "lqr":
            return pol, "lqr:" + hashlib.sha256(pol.gain.tobytes()).hexdigest()[:16]
        return pol, name
    folder = paths.model(name)
    if not folder.is_dir():
        raise ConfigError(
            "rig.trials.policies", f"model '{name}' not found at {folder} "
            f"(train it first, e.g. `dvc repro train@{name}`, or use the built-in 'lqr'/'free')")
    try:
        from rwip.policies import load_policy
    except ImportError:
        from rwip.policies.exported import load_policy
    return load_policy(folder), f"{name}:{folder_hash(folder)}"


def _fingerprint(*parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def trial_log_path(folder: Path, policy: str, mass_g: int, position: int) -> Path:
    """``<folder>/logs/<policy>/m<mass>g_p<position>.parquet``."""
    return Path(folder) / "logs" / policy / f"m{mass_g:03d}g_p{position:02d}.parquet"


def run_trials(
    rig: SafeRig,
    estimator: StateEstimator,
    policies: Mapping[str, tuple[Policy, str]],
    masses_g: list[int],
    positions: np.ndarray,
    duration: float,
    folder: Path,
    crit: SuccessCriterion,
    q_diag: list[float],
    r_diag: list[float],
    rig_fingerprint: str,
    prompt: bool = False,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
) -> pd.DataFrame:
    """Run (or resume) every trial; one result row per trial.

    Parameters
    ----------
    rig, estimator
        The protected rig and its state estimator.
    policies : mapping
        Name -> (policy, fingerprint of its definition).
    masses_g : list of int
        Added masses, g.
    positions : ndarray, (P, 2)
        Initial link angles, rad.
    duration : float
        Trial length, s.
    folder : Path
        Where ``logs/<policy>/m<mass>g_p<i>.parquet`` go.
    crit : SuccessCriterion
    q_diag, r_diag : list of float
        Cost weights (``ocp.Q``, ``ocp.R``).
    rig_fingerprint : str
        Hash of the rig's configuration; a log with another fingerprint is redone.
    prompt : bool
        Pass the operator instructions to :meth:`Rig.place` (real rig).
    on_trial : callable, optional
        Called with each result row (progress, MLflow).

    Returns
    -------
    DataFrame
        Columns ``policy, mass_g, position, theta1_start, theta2_start, reason,
        completed, success, cost, final_theta1, final_theta2, max_wheel_speed, log``.
    """
    n_ticks = int(round(duration / rig.period))
    rows: list[dict[str, Any]] = []
    for mass in masses_g:
        for name, (policy, pol_fp) in policies.items():
            for i, theta in enumerate(positions):
                path = trial_log_path(folder, name, mass, i)
                fp = _fingerprint(rig_fingerprint, pol_fp, mass, theta.tolist(), n_ticks)
                ep: EpisodeLog | None = None
                if path.exists():
                    old = read_episode(path)
                    if old.reason in FINAL_REASONS and old.meta.get("fingerprint") == fp:
                        ep = old
                if ep is None:
                    msg = (f"Trial {name}, {mass} g, position {i + 1}/{len(positions)}: put {mass} g on the mass "
                           f"holder, hold the pendulum at theta = ({theta[0]:+.3f}, {theta[1]:+.3f}) rad, press Enter "
                           "and release.")
                    rig.place(theta, mass, msg if prompt else "")
                    meta = {"fingerprint": fp, "policy": name, "mass_g": mass, "position": i,
                            "theta_start": theta.tolist()}
                    ep = run_episode(rig, estimator, policy, n_ticks, meta, path)
                row = summarize_trial(ep, rig.period, crit, q_diag, r_diag)
                row.update(policy=name, mass_g=mass, position=i, theta1_start=float(theta[0]),
                           theta2_start=float(theta[1]), log=str(path.relative_to(folder)))
                rows.append(row)
                if on_trial:
                    on_trial(row)
    cols = ["policy", "mass_g", "position", "theta1_start", "theta2_start", "reason", "completed", "success",
            "cost", "final_theta1", "final_theta2", "max_wheel_speed", "log"]
    return pd.DataFrame(rows)[cols]


def summarize_trial(ep: EpisodeLog, dt: float, crit: SuccessCriterion, q_diag, r_diag) -> dict[str, Any]:
    """Success, cost and final angles of one trial log."""
    x = ep.states()
    u = ep.currents()
    completed = ep.completed
    cost = float(trajectory_cost(x, u, q_diag, r_diag, dt)) if completed else float("nan")
    tail = x[-window_length(len(x), dt, crit.window):, :2] if completed else np.full((1, 2), np.nan)
    return {
        "reason": ep.reason, "completed": completed, "success": trial_success(x, dt, crit, completed),
        "cost": cost, "final_theta1": float(np.mean(tail[:, 0])), "final_theta2": float(np.mean(tail[:, 1])),
        "max_wheel_speed": float(np.nanmax(np.abs(x[:, 4:6]))) if len(x) else float("nan"),
    }


def table_4_5(results: pd.DataFrame, policies: list[str], roles: Mapping[str, str]) -> pd.DataFrame:
    """Table 4.5: successes out of n per policy and mass, with the thesis's counts."""
    published, n_thesis = thesis.table_4_5(), thesis.table_4_5_n()
    rows = []
    for name in policies:
        sub = results[results.policy == name]
        role = roles.get(name)
        for mass, g in sub.groupby("mass_g"):
            rows.append({
                "policy": name, "thesis_role": role, "mass_g": int(mass), "successes": int(g.success.sum()),
                "n": int(len(g)), "aborted": int((~g.completed).sum()),
                "thesis_successes": published.get(role, {}).get(int(mass), np.nan) if role else np.nan,
                "thesis_n": n_thesis,
            })
    return pd.DataFrame(rows)


def table_4_6(results: pd.DataFrame, policies: list[str], roles: Mapping[str, str]) -> pd.DataFrame:
    """Table 4.6: average cost of the completed trials per policy and mass, with the
    thesis's values: ``thesis_cost_printed`` as printed and ``thesis_cost`` times the
    printed scale ("x1e-4"). Ours is :func:`rwip.criteria.trajectory_cost`; the thesis
    does not define its normalisation, so compare trends across masses, not levels."""
    published, scale = thesis.table_4_6()
    rows = []
    for name in policies:
        sub = results[results.policy == name]
        role = roles.get(name)
        for mass, g in sub.groupby("mass_g"):
            done = g[g.completed]
            rows.append({
                "policy": name, "thesis_role": role, "mass_g": int(mass),
                "mean_cost": float(done.cost.mean()) if len(done) else np.nan,
                "std_cost": float(done.cost.std(ddof=1)) if len(done) > 1 else np.nan,
                "n_completed": int(len(done)),
                "thesis_cost_printed": published.get(role, {}).get(int(mass), np.nan) if role else np.nan,
                "thesis_cost": published.get(role, {}).get(int(mass), np.nan) * scale if role else np.nan,
            })
    return pd.DataFrame(rows)


def figure_name(name: str, mass_g: int, roles: Mapping[str, str]) -> str:
    """File name of a trial figure: the thesis's number where it has one — the nominal
    NN Figs 4-10..4-13, the robust NN 4-14..4-17, for 0, 100, 200, 300 g."""
    from rwip.thesis import thesis_values

    thesis_masses = tuple(thesis_values()["table_4_5"]["masses_g"])
    role = roles.get(name)
    if role in THESIS_ROLES and mass_g in thesis_masses:
        return f"fig_4_{10 + 4 * THESIS_ROLES.index(role) + thesis_masses.index(mass_g)}_{name}_{mass_g}g.png"
    return f"fig_trials_{name}_{mass_g}g.png"


def plot_trials(results: pd.DataFrame, folder: Path, out: Path, policies: list[str], masses_g: list[int],
                crit: SuccessCriterion, roles: Mapping[str, str]) -> list[Path]:
    """One PNG per policy and mass: θ1 and θ2 of every trial (blue success, red failure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name in policies:
        for mass in masses_g:
            sub = results[(results.policy == name) & (results.mass_g == mass)]
            fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True, constrained_layout=True)
            for _, r in sub.iterrows():
                f = read_episode(Path(folder) / r.log).frame
                color = "tab:blue" if r.success else "tab:red"
                for j, ax in enumerate(axes):
                    ax.plot(f.t, f[f"theta{j + 1}"], color=color, lw=1, alpha=0.8)
            for j, ax in enumerate(axes):
                ax.axhspan(-crit.theta_max, crit.theta_max, color="0.9", zorder=0)
                ax.set(xlabel="t [s]", ylabel=f"θ{j + 1} [rad]", title=f"θ{j + 1}")
            n_ok = int(sub.success.sum())
            fig.suptitle(f"{name}, {mass} g added: {n_ok}/{len(sub)} successful (blue), failed red")
            p = Path(out) / figure_name(name, mass, roles)
            p.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(p, dpi=100)
            plt.close(fig)
            paths.append(p)
    return paths


__all__ = [
    "initial_positions", "trial_success", "build_policy", "run_trials", "summarize_trial", "table_4_5",
    "table_4_6", "plot_trials", "figure_name", "trial_log_path", "folder_hash", "thesis_roles",
]
