"""Table 4.1 and Fig 4-2 of an identification (:class:`rwip.sysid.fit.Identification`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rwip import thesis
from rwip.sysid.fit import Identification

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


__all__ = ["table_4_1", "plot_fig_4_2"]
