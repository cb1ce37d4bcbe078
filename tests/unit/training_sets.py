"""Synthetic clean sets for the training tests (no tests here)."""

from __future__ import annotations

from pathlib import Path

from rwip.training.synthetic import lqr_rollouts, write_clean_set


def write_lqr_sets(cfg, root: Path) -> Path:
    """Closed-loop LQR trajectories (0.6 s) as ``root/data/clean/{nominal,perturbed}``:
    14 nominal (ids 0..13) and 12 on perturbed plants (ids 1000..1011); returns ``root``."""
    x, u, p = lqr_rollouts(cfg, 14, 0.6, seed=0)
    write_clean_set(root / "data/clean/nominal", x, u, p, cfg.ocp.dt)
    x, u, p = lqr_rollouts(cfg, 12, 0.6, seed=1, perturbed=True)
    write_clean_set(root / "data/clean/perturbed", x, u, p, cfg.ocp.dt, first_id=1000)
    return root
