"""Stage ``report``: the thesis's Tables 4.1-4.6 (and more) regenerated beside its values.

Reads every upstream stage's outputs (see :mod:`rwip.report.tables` for the files) and
``src/rwip/report/thesis_values.yaml``; writes ``reports/report/report.md``,
``report.html`` (self-contained: figures embedded) and ``metrics.json``
(:func:`rwip.report.build.report_metrics`). A missing upstream output becomes a note in
its section, and ``tables_complete`` / ``tables_with_numbers`` in the metrics say how
much is there.

DVC: ``python -m rwip.stages.report --config-dir . --config-name params``.
By hand: ``python -m rwip.stages.report`` (writes under Hydra's output folder).
"""

from __future__ import annotations

from typing import Any

from rwip.report.build import build_report
from rwip.stages._app import StageContext, launch

STAGE = "report"


def run(ctx: StageContext) -> dict[str, Any]:
    """Write the report, log it and its figures to MLflow, return the metrics."""
    out = ctx.paths.report(write=True)
    result = build_report(ctx.cfg, ctx.paths, out, raw=ctx.raw)
    ctx.tracker.log_artifact(result.markdown, "report")
    ctx.tracker.log_artifact(result.html, "report")
    for fig in dict.fromkeys(result.figures):
        ctx.tracker.log_artifact(fig, "report/figures")
    return result.metrics


def main() -> None:
    launch(STAGE, run, metrics_dir=lambda ctx: ctx.paths.report(write=True))


if __name__ == "__main__":
    main()
