"""Does the filter's "settles" rule reject only states that are not achievable?

    python scripts/filter_vs_ceiling.py --n 500 data/ocp/perturbed [other/data/ocp/perturbed …]

For the first ``--n`` trajectories of each generated OCP set folder it takes the
filter's verdict on the optimum (converged, and the final state settled by
``filter.final``: ``rwip.data.filtering``'s rules 1 and 3) and solves the achievable
ceiling (``rwip.evaluation.ceiling``: the same OCP with the success window imposed as
bounds) from the same initial states on the same plants. Printed per folder: how often
the two agree, the filter's rejections of achievable states (the expert's own failures,
which bias the training data) and keeps of states the ceiling did not certify. Folders
generated from the same ``sampling`` (e.g. ``ocp=thesis_4s`` and the default expert)
share their states, so the ceiling is solved once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rwip.config import compose
from rwip.criteria import window_ok
from rwip.data.shards import ShardStore
from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS, to_arrays
from rwip.evaluation.ceiling import ceiling_spec, solve_ceiling_shard
from rwip.evaluation.protocols import KEY_COLUMNS
from rwip.evaluation.stats import wilson_interval


def main(folders: list[Path], n: int, overrides: list[str]) -> None:
    cfg = compose(["plant.source=config", *overrides])
    spec = ceiling_spec(cfg, [])
    cache: dict[bytes, np.ndarray] = {}
    for folder in folders:
        steps, meta = ShardStore(folder).read(traj_ids=np.arange(n))
        meta = meta.sort_values("traj_id").reset_index(drop=True)
        _, x, _ = to_arrays(steps)
        f = cfg.filter.final
        settled = window_ok(x, cfg.ocp.dt, f.window, f.theta_max, f.thetadot_max, key="filter.final.window")
        kept = meta["success"].to_numpy(bool) & settled
        key = meta[list(X0_COLUMNS) + list(PARAM_COLUMNS)].to_numpy(float).tobytes()
        if key not in cache:
            rows = meta[list(X0_COLUMNS) + list(PARAM_COLUMNS)].copy()
            rows.insert(0, "ceiling_id", np.arange(len(rows)))
            for col in KEY_COLUMNS:
                if col not in rows:
                    rows[col] = "data" if col in ("protocol", "group") else np.arange(len(rows))
            _, _, ceiling = solve_ceiling_shard(0, spec.problem, spec.solver, spec.box, spec.criterion, rows)
            cache[key] = ceiling["achievable"].to_numpy(bool)
        ach = cache[key]
        lo, hi = wilson_interval(int((kept == ach).sum()), len(ach))
        manifest = ShardStore(folder).manifest()
        # The problem key ends in ("terminal", "lqr") for the stabilising expert only.
        last = manifest["problem"][-1]
        terminal = last[1] if isinstance(last, list) and last[:1] == ["terminal"] else "none"
        print(f"{folder} (terminal {terminal}), first {len(ach)} trajectories: filter keeps {kept.mean():.1%}, "
              f"ceiling achievable {ach.mean():.1%}; agree on {(kept == ach).mean():.1%} [{lo:.1%}, {hi:.1%}]; "
              f"rejects achievable {int((~kept & ach).sum())}, keeps not certified {int((kept & ~ach).sum())}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path, help="data/ocp/<set> folders (generate's output)")
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="a Hydra override (repeatable)")
    a = ap.parse_args()
    main(a.folders, a.n, a.overrides)
