"""Stage ``train@<job>``: imitation learning of one ``train.jobs`` entry (§4.2.2-4.2.3).

``key`` is the job name (``fnn_nominal``, ``rnn_nominal``, ``lstm_robust``). Reads
``data/clean/{nominal,perturbed}/train*.parquet``, writes ``models/<key>/`` (see
:mod:`rwip.training.job`); a killed run resumes from ``.rwip/work/train@<key>/checkpoint.pt``.
Under ``dvc repro`` the first train stage also trains the other out-of-date jobs at once,
into their work folders, so that both cores work (:mod:`rwip.training.concurrent`).

By hand: ``python -m rwip.stages.train key=fnn_nominal`` or a sweep
``python -m rwip.stages.train --multirun key=lstm_robust model.lstm.window=5,10,20``
(each run writes under its own Hydra output folder).
"""

from __future__ import annotations

from typing import Any

from rwip.stages._app import StageContext, launch
from rwip.training import job_of, train_job
from rwip.training.concurrent import train_siblings_ahead


def run(ctx: StageContext) -> dict[str, Any]:
    """Train (with the out-of-date sibling jobs at once, ``train.parallel_jobs``), export
    and register ``models/<key>``; returns its metrics."""
    job_of(ctx.cfg, ctx.key)  # fail early, naming the key
    ahead = train_siblings_ahead(ctx.cfg, ctx.key, ctx.paths)
    return {**train_job(ctx.cfg, ctx.key, ctx.paths, tracker=ctx.tracker, raw=ctx.raw), **ahead}


def main() -> None:
    launch("train", run, metrics_dir=lambda ctx: ctx.paths.model(ctx.key, write=True))


if __name__ == "__main__":
    main()
