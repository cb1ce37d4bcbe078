"""Stage ``generate@<set>``: OCP trajectories of one set (``key`` = a name in ``sampling.sets``).

Reads the nominal plant (``plant.source``), writes Parquet shards under
``data/ocp/<set>/{steps,meta}/`` and ``data/ocp/<set>/metrics.json``. The shards are
solved into ``.rwip/work/generate@<set>`` and published into the outputs once the set
is complete (:mod:`rwip.staging`): a killed run resumes where it stopped (the shard
manifest guards against mixing configurations), and DVC's run cache stays on. Run by
hand::

    python -m rwip.stages.generate key=nominal scale=quick plant.source=config
    python -m rwip.stages.generate key=perturbed parallel.scheduler=tcp://head:8786
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

from rwip.config import load_plant_params
from rwip.data.shards import ShardStore
from rwip.ocp import build_solver
from rwip.ocp.generate import GenerateSpec, generate_set
from rwip.parallel import dask_client
from rwip.stages._app import StageContext, launch
from rwip.staging import adopt, discard, publish

log = logging.getLogger("rwip.generate")

#: Trajectories of the whole thesis data set (8000 nominal + 15000 perturbed, §4.2.1).
THESIS_TOTAL = 23000


def run(ctx: StageContext) -> dict[str, Any]:
    cfg = ctx.cfg
    spec = GenerateSpec.from_config(cfg, load_plant_params(cfg, ctx.paths), ctx.key)
    name = spec.set_name
    problem, settings = spec.problem, spec.solver
    t0 = time.perf_counter()
    # Build (and compile, on a cold cache) here first, so the workers only load the
    # cached library instead of all compiling the same code at once.
    build_solver(problem, None, **settings).warm()
    log.info("solver %s ready in %.1f s", settings["solver"], time.perf_counter() - t0)
    out, work = ctx.paths.ocp(name, write=True), ctx.paths.work("generate", name)
    for part in ("steps", "meta"):
        adopt(out / part, work / part)
    store = ShardStore(work)
    with dask_client(cfg.parallel) as client:
        # RWIP_TQDM_DISABLE=1 (CI, the integration test) keeps logs free of bars.
        progress = os.environ.get("RWIP_TQDM_DISABLE", "0").lower() not in ("1", "true", "yes")
        report = generate_set(spec, store, client, progress=progress, overwrite=cfg.shards.overwrite,
                              on_shard=lambda i, meta: ctx.tracker.log_metrics(
                                  {"shard_solved": int(meta["success"].sum()),
                                   "shard_solve_time_median_s": float(meta["solve_time"].median())}, step=i))
    if report.extra.get("complete"):
        for part in ("steps", "meta"):
            publish(work / part, out / part)
        discard(work)  # nothing left to resume
    metrics = report.metrics()
    if report.solved_now:
        metrics["thesis_scale_estimate_min"] = THESIS_TOTAL * report.solve_wall / report.solved_now / 60.0
    log.info(
        "generate@%s: %d/%d solved (%.1f %%), solve time median %.3f s p90 %.3f s, iterations median %.0f, "
        "%d shard(s) resumed, %.1f s wall on %d worker(s)",
        name, metrics["solved"], metrics["n"], 100 * metrics["success_rate"], metrics["solve_time_median_s"],
        metrics["solve_time_p90_s"], metrics["iterations_median"], metrics["shards_resumed"], report.solve_wall,
        report.n_workers,
    )
    return metrics


def main() -> None:
    launch("generate", run, metrics_dir=lambda ctx: ctx.paths.ocp(ctx.key, write=True))


if __name__ == "__main__":
    main()
