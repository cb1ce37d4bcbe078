"""Stage ``ceiling``: the achievable ceiling of the robustness benchmark's states.

For the first ``robustness.ceiling.random_n`` states of each random set and the first
``robustness.ceiling.map_n`` of each map cell, solves the data's OCP with the success
criterion's final window imposed as bounds (:mod:`rwip.evaluation.ceiling`), on Dask,
into resumable Parquet shards under ``data/ceiling/{steps,meta}/``, and writes
``data/ceiling/metrics.json`` (verdict counts, solve times). It does not depend on any
trained model, so retraining never re-solves it. Run by hand::

    python -m rwip.stages.ceiling scale=quick plant.source=config
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

from rwip.config import load_plant_params
from rwip.data.shards import ShardStore
from rwip.evaluation.ceiling import ceiling_metrics, ceiling_spec, solve_ceiling
from rwip.evaluation.protocols import all_groups
from rwip.ocp import build_solver
from rwip.parallel import dask_client
from rwip.staging import adopt, discard, publish
from rwip.stages._app import StageContext, launch

log = logging.getLogger("rwip.ceiling")


def run(ctx: StageContext) -> dict[str, Any]:
    cfg = ctx.cfg
    groups = all_groups(cfg, load_plant_params(cfg, ctx.paths))
    spec = ceiling_spec(cfg, groups)
    t0 = time.perf_counter()
    # Compile (on a cold cache) here once, so that the workers only load the library.
    build_solver(spec.problem, None, **spec.solver).warm()
    log.info("solver ready in %.1f s; %d states to decide", time.perf_counter() - t0, len(spec.states))
    # Solved into the work folder, published once complete (rwip.staging).
    out, work = ctx.paths.ceiling(write=True), ctx.paths.work("ceiling")
    for part in ("steps", "meta"):
        adopt(out / part, work / part)
    store = ShardStore(work)
    os.environ.setdefault("RWIP_TQDM_DISABLE", "1")
    with dask_client(cfg.parallel) as client:
        meta, run_info = solve_ceiling(spec, store, client, on_shard=lambda i, m: ctx.tracker.log_metrics(
            {"shard_achievable": int(m["achievable"].sum())}, step=i), overwrite=cfg.shards.overwrite)
    if run_info.get("complete", True):
        for part in ("steps", "meta"):
            if (work / part).exists():
                publish(work / part, out / part)
        discard(work)  # nothing left to resume
    metrics = {**ceiling_metrics(meta), **run_info}
    log.info("ceiling: %s of %s states achievable (%s infeasible, %s undecided), solve time median %.3f s",
             metrics.get("achievable"), metrics["n"], metrics.get("infeasible"), metrics.get("undecided"),
             metrics.get("solve_time_median_s", float("nan")))
    return metrics


def main() -> None:
    launch("ceiling", run, metrics_dir=lambda ctx: ctx.paths.ceiling(write=True))


if __name__ == "__main__":
    main()
