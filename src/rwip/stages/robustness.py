"""Stage ``robustness``: every policy on the ``random`` and ``map`` protocols, against the
achievable ceiling (:mod:`rwip.evaluation.robustness`).

Reads the trained models and ``data/ceiling`` (stage ``ceiling``); writes
``reports/robustness/`` (per-state Parquet, tables, map figures, ``metrics.json``). Run
by hand::

    python -m rwip.stages.robustness scale=quick evaluate.policies=[free,lqr,lqr_true]
"""

from __future__ import annotations

from typing import Any

from rwip.evaluation.robustness import run_robustness
from rwip.stages._app import StageContext, launch


def run(ctx: StageContext) -> dict[str, Any]:
    """Run the benchmark, write the outputs and return the metrics (``metrics.json``)."""
    return run_robustness(ctx.cfg, ctx.paths, ctx.paths.robustness(write=True), tracker=ctx.tracker)


def main() -> None:
    launch("robustness", run, metrics_dir=lambda ctx: ctx.paths.robustness(write=True))


if __name__ == "__main__":
    main()
