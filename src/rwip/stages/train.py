"""Stage ``train@<job>``: imitation learning of one ``train.jobs`` entry (§4.2.2-4.2.3).

``key`` is the job name (``fnn_nominal``, ``rnn_nominal``, ``lstm_robust``). Reads
``data/clean/{nominal,perturbed}/train*.parquet``, writes ``models/<key>/`` (see
:mod:`rwip.training.job`); a killed run resumes from ``.rwip/work/train@<key>/checkpoint.pt``.

By hand: ``python -m rwip.stages.train key=fnn_nominal`` or a sweep
``python -m rwip.stages.train --multirun key=lstm_robust model.lstm.window=5,10,20``
(each run writes under its own Hydra output folder).
"""

from __future__ import annotations

from typing import Any

from rwip.stages._app import StageContext, launch
from rwip.training import job_of, train_job


def run(ctx: StageContext) -> dict[str, Any]:
    """Train, export and register ``models/<key>``; returns its metrics."""
    job_of(ctx.cfg, ctx.key)  # fail early, naming the key
    return train_job(ctx.cfg, ctx.key, ctx.paths, tracker=ctx.tracker, raw=ctx.raw)


def main() -> None:
    launch("train", run, metrics_dir=lambda ctx: ctx.paths.model(ctx.key, write=True))


if __name__ == "__main__":
    main()
