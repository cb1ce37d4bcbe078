"""Stage ``filter@<set>``: clean the OCP trajectories of one set and split train/test.

Reads ``data/ocp/<set>/`` (the generate stage), applies the rules of
:mod:`rwip.data.filtering` (``conf/filter``), writes ``data/clean/<set>/``
(:mod:`rwip.data.split`: train/test steps and metadata, ``rules.csv``,
``metrics.json``) and reports the kept fraction beside the thesis's. Run by hand::

    python -m rwip.stages.filter key=nominal scale=quick
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from rwip.config import load_plant_params
from rwip.data.filtering import apply_rules, settled
from rwip.data.shards import ShardStore
from rwip.data.split import split_ids, write_clean
from rwip.data.trajectories import read_parquet, to_arrays
from rwip.errors import DataError
from rwip.ocp.generate import GenerateSpec
from rwip.stages._app import StageContext, launch

log = logging.getLogger("rwip.filter")


def thesis_kept(name: str) -> tuple[int, int] | None:
    """The thesis's (kept, generated) counts of a set (§4.2.1), from its published values."""
    from rwip.thesis import thesis_values

    counts = thesis_values()["data_counts"].get(name)
    return (int(counts["kept"]), int(counts["generated"])) if counts else None


def run(ctx: StageContext) -> dict[str, Any]:
    cfg = ctx.cfg
    spec = GenerateSpec.from_config(cfg, load_plant_params(cfg, ctx.paths), ctx.key)
    name = spec.set_name
    store = ShardStore(ctx.paths.ocp(name))
    # Shards written by hand with other settings must not pass as this configuration's.
    store.check_manifest(spec.manifest(), f"the generate stage (dvc repro generate@{name})")
    n = cfg.sampling.sets[name].n
    meta = store.read_meta(expect_n=n)
    n_samples = cfg.ocp.n_steps + 1
    flags: dict[int, bool] = {}
    # Shard by shard: a thesis-scale set's steps do not need to be in memory at once.
    for i in sorted(store.finished()):
        path = store.steps_path(i)
        ids, x, _ = to_arrays(read_parquet(path, required=("traj_id", "k")))
        if x.shape[1] != n_samples:
            raise DataError(f"{path}: {x.shape[1]} samples per trajectory, ocp.horizon/ocp.dt give {n_samples}")
        flags.update(zip(ids.tolist(), settled(x, cfg.ocp.dt, cfg.filter.final).tolist()))
    flags_all = np.array([flags[int(t)] for t in meta["traj_id"]], dtype=bool)
    result = apply_rules(meta, flags_all, cfg.filter)
    clean_ids = meta["traj_id"].to_numpy()[result.keep]
    train_ids, test_ids = split_ids(clean_ids, cfg.filter.test_size, cfg.filter.seed)
    steps, clean_meta = store.read(traj_ids=clean_ids)
    out = ctx.paths.clean(name, write=True)
    files = write_clean(out, steps, clean_meta, train_ids, test_ids, result.table)
    ctx.tracker.log_artifact(files["rules"])
    kept = int(result.keep.sum())
    metrics: dict[str, Any] = {
        "n": int(len(meta)), "kept": kept, "kept_fraction": kept / len(meta),
        "n_train": int(len(train_ids)), "n_test": int(len(test_ids)),
        "rejected": {r["rule"]: int(r["rejected"]) for r in result.table.to_dict("records")},
        "failed_alone": {r["rule"]: int(r["failed_alone"]) for r in result.table.to_dict("records")},
    }
    if (published := thesis_kept(name)) is not None:
        tk, tn = published
        metrics.update(thesis_kept=tk, thesis_n=tn, thesis_kept_fraction=tk / tn)
    log.info("filter@%s: kept %d of %d (%.1f %%%s); train %d, test %d; rejected %s", name, kept, len(meta),
             100 * metrics["kept_fraction"],
             f", thesis {100 * metrics['thesis_kept_fraction']:.1f} %" if "thesis_kept_fraction" in metrics else "",
             len(train_ids), len(test_ids), metrics["rejected"])
    return metrics


def main() -> None:
    launch("filter", run, metrics_dir=lambda ctx: ctx.paths.clean(ctx.key, write=True))


if __name__ == "__main__":
    main()
