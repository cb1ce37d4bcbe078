"""The thesis's simulation figures 4-3 to 4-9, regenerated as PNG.

Drawn with matplotlib's object API (:class:`matplotlib.figure.Figure`, Agg canvas), so
no display and no global pyplot state are involved.

* Fig 4-3 / 4-4: θ1(t) / θ2(t) of the nominal NN vs the free response from the same
  initial state (the OCP optimum dashed, for reference);
* Fig 4-5: histogram of relative costs J/J_OCP of the nominal and robust NN
  (successful runs, one panel per parameter set);
* Figs 4-6..4-9: initial (θ1, θ2) of successful (blue) and failed (red) runs — nominal
  NN / robust NN on the nominal / changed parameters; the same plane for every other
  evaluated policy as ``plane_<policy>_<set>.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

SET_TITLES = {"nominal": "nominal parameters", "perturbed": "changed parameters"}


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return path


def response_figure(t: np.ndarray, traces: Mapping[str, np.ndarray], axis: int, path: Path,
                    title: str, reference: np.ndarray | None = None) -> Path:
    """Fig 4-3 (``axis=0``, θ1) or 4-4 (``axis=1``, θ2).

    Parameters
    ----------
    t : ndarray, (N + 1,)
        Time, s.
    traces : mapping of label to ndarray, (N + 1, 6)
        State trajectories to compare (NN, free response).
    axis : int
        0 for θ1, 1 for θ2.
    path : Path
        PNG file.
    title : str
    reference : ndarray, (N + 1, 6), optional
        The OCP optimum from the same initial state.
    """
    fig = Figure(figsize=(7, 3.6))
    ax = fig.add_subplot()
    for label, x in traces.items():
        ax.plot(t, x[:, axis], label=label, lw=1.4)
    if reference is not None:
        ax.plot(t, reference[:, axis], "k--", lw=0.9, label="OCP optimum")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"θ{axis + 1} [rad]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def cost_histogram(results: pd.DataFrame, policies: list[str], sets: list[str], path: Path) -> Path:
    """Fig 4-5: histogram of J/J_OCP of ``policies`` over successful runs, a panel per set."""
    fig = Figure(figsize=(5 * len(sets), 3.6))
    axes = fig.subplots(1, len(sets), squeeze=False)[0]
    for ax, s in zip(axes, sets):
        sub = results[(results["set"] == s) & results["success"]]
        data = [sub.loc[sub["policy"] == p, "cost_ratio"].to_numpy() for p in policies]
        data = [d[np.isfinite(d)] for d in data]
        allv = np.concatenate(data) if any(len(d) for d in data) else np.array([1.0])
        bins = np.linspace(min(1.0, allv.min()), max(np.quantile(allv, 0.99), 1.05), 30)
        for p, d in zip(policies, data):
            if len(d):
                ax.hist(np.clip(d, bins[0], bins[-1]), bins=bins, alpha=0.55,
                        label=f"{p} (mean {d.mean():.2f}, n={len(d)})")
        ax.set_xlabel("relative cost J / J_OCP")
        ax.set_ylabel("trajectories")
        ax.set_title(SET_TITLES.get(s, s))
        if any(len(d) for d in data):
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no successful runs", ha="center", va="center", transform=ax.transAxes)
    return _save(fig, path)


def success_plane(df: pd.DataFrame, path: Path, title: str) -> Path:
    """Figs 4-6..4-9: initial (θ1, θ2), successful blue, failed red.

    Parameters
    ----------
    df : pandas.DataFrame
        One policy on one set: ``x0_theta1``, ``x0_theta2``, ``success``.
    """
    fig = Figure(figsize=(4.8, 4.5))
    ax = fig.add_subplot()
    ok = df["success"].to_numpy(dtype=bool)
    th1, th2 = df["x0_theta1"].to_numpy(), df["x0_theta2"].to_numpy()
    ax.scatter(th1[ok], th2[ok], s=10, c="tab:blue", label=f"successful ({ok.sum()})")
    ax.scatter(th1[~ok], th2[~ok], s=10, c="tab:red", label=f"failed ({(~ok).sum()})")
    ax.set_xlabel("θ1(0) [rad]")
    ax.set_ylabel("θ2(0) [rad]")
    ax.set_title(title, fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path)


__all__ = ["response_figure", "cost_histogram", "success_plane", "SET_TITLES"]
