"""What knowing the plant is worth: MPC planned on its own plant, and on the nominal one.

    python scripts/mpc_model_mismatch.py m0.30_k0.80 m0.20_k0.80 [-n 20] [--params params.yaml] \
        [--set evaluate.mpc.horizon=2.0 ...]

Run in a project whose `params.yaml` (and identified plant, with `plant.source=identified`)
are in place. Each argument is a robustness map cell, by its name or a prefix of it
(`m0.30_k0.80`). On the cell's first `n` benchmark states (the robustness stage's own,
drawn from `robustness.seed`) it runs `evaluate.mpc` twice on the cell's plant:

- **oracle**: the MPC plans on the cell's plant (the robustness stage's `mpc`);
- **nominal model**: the MPC plans on the project's nominal plant, the one the data's
  nominal set and the nominal NN were made for: a certainty-equivalent controller that
  does not know the plant it runs on.

It prints each one's success (the benchmark's criterion, `evaluate.success`), median cost
and median time cut by the wheel-speed limit. The gap between the two is what plant
knowledge is worth in that cell, for a planner of that horizon. A robust network that
infers the plant from its history can land between them, or above both where the
horizon is too short (docs/evaluation.md, "Robustness benchmark"). MPC episodes run one
per task on `parallel`'s Dask workers (rwip.evaluation.mpc). `--set KEY=VALUE` is a Hydra
override of `params.yaml` for this run, as a stage takes it (e.g. a longer MPC horizon).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rwip.config import compose, load_plant_params
from rwip.evaluation.mpc import mpc_client, mpc_rollout, mpc_spec
from rwip.evaluation.protocols import cells_named, map_groups
from rwip.evaluation.rollout import RolloutSettings, score
from rwip.paths import Paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="+", help="map cells, by name or prefix (m0.30_k0.80)")
    ap.add_argument("-n", type=int, default=20, help="states per cell (the cell's first n)")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a Hydra override of params.yaml for this run (evaluate.mpc.horizon=2.0)")
    args = ap.parse_args()
    root = args.params.resolve().parent
    cfg = compose(args.set, config_dir=root, config_name=args.params.stem)
    nominal = load_plant_params(cfg, Paths(root, root))
    groups = map_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
    spec, settings = mpc_spec(cfg), RolloutSettings.from_config(cfg)
    try:
        cells = [cell for prefix in args.cells for cell in cells_named(groups, prefix)]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    for cell in cells:
        group = cell.head(min(args.n, len(cell)))
        models = {"oracle": group.params, "nominal model": np.repeat(nominal.to_vector()[None], len(group), 0)}
        print(f"{cell.name} ({len(group)} states):")
        with mpc_client(cfg.parallel, len(group)) as client:
            for label, model in models.items():
                result, timing = mpc_rollout(spec, group.x0, group.params, settings, client, model=model)
                sc = score(result, settings)
                print(f"  {label}: {int(sc['success'].sum())} / {len(group)} settled, median cost "
                      f"{np.median(sc['cost']):.4g}, median speed-limit cut {np.median(sc['speed_limit_time']):.2f} s, "
                      f"{timing['n_failed']} of {timing['n_solves']} solves failed")


if __name__ == "__main__":
    main()
