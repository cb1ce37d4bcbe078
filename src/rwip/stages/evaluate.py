"""Stage ``evaluate``: every policy on the held-out test sets (thesis §4.3.1).

DVC: ``python -m rwip.stages.evaluate --config-dir . --config-name params``.
By hand: ``python -m rwip.stages.evaluate evaluate.policies=[free,lqr] scale=quick``.
Outputs in ``Paths.evaluate(write=True)`` (see :mod:`rwip.evaluation.run`).
"""

from __future__ import annotations

from typing import Any

from rwip.evaluation.run import run_evaluation
from rwip.stages._app import StageContext, launch


def run(ctx: StageContext) -> dict[str, Any]:
    """Evaluate, write the outputs and return the metrics (``metrics.json``)."""
    return run_evaluation(ctx.cfg, ctx.paths, ctx.paths.evaluate(write=True), tracker=ctx.tracker)


def main() -> None:
    launch("evaluate", run, metrics_dir=lambda ctx: ctx.paths.evaluate(write=True))


if __name__ == "__main__":
    main()
