"""The thesis's simulation figures 4-3 to 4-9, regenerated as PNG.

Drawn with matplotlib's object API (:class:`matplotlib.figure.Figure`, Agg canvas), so
no display and no global pyplot state are involved.

* Fig 4-3 / 4-4: θ1(t) / θ2(t) of the nominal NN vs the free response from the same
  initial state (the OCP optimum dashed, for reference);
* Fig 4-5: histogram of relative costs J/J_OCP of the nominal and robust NN
  (successful runs, one panel per parameter set);
* Figs 4-6..4-9: initial (θ1, θ2) of successful (blue) and failed (red) runs — nominal
  NN / robust NN on the nominal / changed parameters; the same plane for every other
  evaluated policy as ``plane_<policy>_<set>.png``;
* the robustness benchmark's parameter map (:func:`map_figure`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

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


def map_figure(cells: pd.DataFrame, path: Path, title: str, value: str = "success_rate") -> Path:
    """Heat map of one policy over the parameter map (robustness benchmark).

    Parameters
    ----------
    cells : DataFrame
        One row per cell (:func:`rwip.evaluation.robustness.map_table` of one policy):
        ``mass_frac``, ``spring_scale``, ``friction_scale``, ``rest_offset``, ``in_box``,
        ``success_rate``, ``ceiling_rate`` (and ``of_ceiling``).
    path : Path
        PNG to write.
    title : str
        Policy name (or ``ceiling``).
    value : str
        Column coloured: ``success_rate`` (cells also print the ceiling) or ``ceiling_rate``.

    Notes
    -----
    One panel per (friction scale, rest offset); mass on x, spring scale on y. Cells
    inside the training distribution (``sampling.perturbation``) are outlined.
    """
    slices = list(cells.groupby(["friction_scale", "rest_offset"], sort=True))
    fig = Figure(figsize=(4.6 * len(slices) + 0.8, 4.2))
    axes = fig.subplots(1, len(slices), squeeze=False)[0]
    image = None
    for ax, ((friction, offset), part) in zip(axes, slices):
        masses = sorted(part["mass_frac"].unique())
        springs = sorted(part["spring_scale"].unique(), reverse=True)
        grid = np.full((len(springs), len(masses)), np.nan)
        for _, r in part.iterrows():
            i, j = springs.index(r["spring_scale"]), masses.index(r["mass_frac"])
            grid[i, j] = r[value]
            text = f"{100 * r[value]:.0f}" if r[value] == r[value] else "–"
            if value == "success_rate" and r["ceiling_rate"] == r["ceiling_rate"]:
                text += f"\n({100 * r['ceiling_rate']:.0f})"
            ax.text(j, i, text, ha="center", va="center", fontsize=7,
                    color="white" if (r[value] == r[value] and r[value] < 0.45) else "black")
            if r["in_box"]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=2.0, ec="red"))
        image = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(masses)), [f"{m:g}" for m in masses])
        ax.set_yticks(range(len(springs)), [f"{k:g}" for k in springs])
        ax.set_xlabel("added mass (fraction of m_p)")
        ax.set_ylabel("spring scale")
        ax.set_title(f"friction ×{friction:g}, offset {offset:g} rad", fontsize=9)
    what = "success % (ceiling %)" if value == "success_rate" else "achievable %"
    fig.suptitle(f"{title}: {what}; outlined red: training box", fontsize=10)
    if image is not None:
        fig.colorbar(image, ax=list(axes), fraction=0.04)
    return _save(fig, path)

