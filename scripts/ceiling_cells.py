"""The achievable ceiling of whole map cells, and a policy's share of it.

    python scripts/ceiling_cells.py m0.30_k0.80 m0.45_k0.70 [-n 200] [--out ceiling_cells] \
        [--results docs/results/thesis_scale_dec19/wide_round/per_state.parquet:lstm_robust] [--set KEY=VALUE]

Run in a project whose `params.yaml` (and identified plant) are in place. The `ceiling`
stage solves the first `robustness.ceiling.map_n` states of every cell (20 by default), so
one cell's ceiling has a wide interval. This solves the first `n` states of the named
cells only (by name or prefix), with the stage's own problem and verdicts
(rwip.evaluation.ceiling), on `parallel`'s Dask workers, into resumable shards under
`--out/<cell>/`, and writes `--out/<cell>.parquet`: one row per state, its verdict and the
ceiling's cost. With `--results FILE:POLICY` (a robustness `results.parquet` or a
`per_state.parquet`) it also prints how many of the achievable states that policy
settles. `--set` is a Hydra override of `params.yaml`, as a stage takes it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from rwip.config import compose, load_plant_params
from rwip.data.shards import ShardStore
from rwip.evaluation.ceiling import ceiling_spec, solve_ceiling
from rwip.evaluation.protocols import cells_named, map_groups
from rwip.parallel import dask_client
from rwip.paths import Paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="+", help="map cells, by name or prefix (m0.30_k0.80)")
    ap.add_argument("-n", type=int, default=200, help="states per cell (the cell's first n)")
    ap.add_argument("--out", type=Path, default=Path("ceiling_cells"), help="folder for the shards and tables")
    ap.add_argument("--results", help="FILE:POLICY whose successes to count against the ceiling")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a Hydra override of params.yaml for this run")
    args = ap.parse_args()
    root = args.params.resolve().parent
    cfg = compose([*args.set, "robustness.ceiling.random_n=0", f"robustness.ceiling.map_n={args.n}"],
                  config_dir=root, config_name=args.params.stem)
    nominal = load_plant_params(cfg, Paths(root, root))
    groups = map_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
    results = None
    if args.results:
        path, _, policy = args.results.rpartition(":")
        results = pd.read_parquet(path)
        results = results[(results["policy"] == policy) & (results["protocol"] == "map")]
        if results.empty:
            raise SystemExit(f"{path}: no map rows of policy {policy!r}")
    try:
        cells = [cell for prefix in args.cells for cell in cells_named(groups, prefix)]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    with dask_client(cfg.parallel) as client:
        for cell in cells:
            meta, _ = solve_ceiling(ceiling_spec(cfg, [cell]), ShardStore(args.out / cell.name), client)
            args.out.mkdir(parents=True, exist_ok=True)
            meta.to_parquet(args.out / f"{cell.name}.parquet", index=False)
            counts = meta["verdict"].value_counts().to_dict()
            line = f"{cell.name}: {len(meta)} states, " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
            if results is not None:
                mine = results[results["group"] == cell.name][["state_id", "success"]]
                joined = meta[["state_id", "achievable"]].merge(mine, on="state_id")
                ok = joined[joined["achievable"].astype(bool)]
                line += (f"; the policy settles {int(ok['success'].sum())} of the {len(ok)} achievable "
                         f"({100 * ok['success'].mean():.1f} %) and {int(joined['success'].sum())} of all "
                         f"{len(joined)}")
            print(line)


if __name__ == "__main__":
    main()
