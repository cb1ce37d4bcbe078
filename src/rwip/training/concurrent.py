"""Both cores for the independent trainings, with DVC's per-stage caching kept.

DVC runs stages one after another, and a training runs best on one thread
(``benchmarks/training.py``), so the three ``train@<job>`` stages would leave a core idle
for most of an hour. Each job stays its own stage (its own deps, params, outputs and run
cache entry); what changes is *when* its work happens:

1. The first ``train@<job>`` stage that runs asks which of the other ``train.jobs`` are
   out of date: their model folder is missing or records another
   :func:`rwip.training.job.model_identity` than this configuration gives (the
   identity of everything the finished model depends on; ``policy.json``,
   ``trained.identity``), and no finished training ahead of that identity waits in
   their work folder (``ahead.json``).
2. It trains its own job and those siblings at once, ``train.parallel_jobs`` at a time,
   longest first, each in its own process on its own work folder
   (:func:`rwip.training.job.fit_job` with ``ahead``: checkpoints and aggregation rounds
   only, no declared output touched).
3. Its own job then resumes its finished checkpoint and exports, as does each sibling's
   stage when DVC reaches it: the resume path every killed training already takes, so
   the weights are bitwise those of the job trained alone (tested).

A sibling trained ahead that DVC then does not run (``dvc repro train@fnn_nominal``
alone, or a stage DVC restores from its run cache) costs its CPU time and nothing else:
its finished checkpoint waits in its work folder for the next run that needs it.
``train.parallel_jobs: 1`` turns the behaviour off. A training ahead that fails is
logged (its log file is named) and left to its own stage, which then fails or succeeds
on its own.
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

from rwip.config.schema import RwipConfig
from rwip.paths import Paths
from rwip.training.aggregate import label_steps
from rwip.training.job import AHEAD_DONE, fit_job, job_identity, model_identity

log = logging.getLogger(__name__)

#: Seconds on one core per trajectory and epoch of a first fit, by architecture: the
#: training pass plus the closed-loop check of the validation tenth (``train.select``),
#: which for an FNN is most of it. Measured at thesis scale on a 2-core machine shared by
#: two trainings (2026-12-15/18, docs/training.md): fnn_nominal 450 s for 52 epochs of
#: 4800 trajectories, fnn_robust's first fit 1434 s for 45 epochs of 9000 (1.8 and 3.5 ms),
#: rnn_nominal 1080 s for 61 epochs of 4800 (3.7 ms), lstm_robust 20 epochs of 9000 in
#: 54.5 min of the end-to-end run (18 ms; 7-11 ms on a quieter machine). Only the order of
#: the jobs depends on these, not any result.
ARCH_SECONDS = {"fnn": 2.5e-3, "rnn": 3.7e-3, "lstm": 1.8e-2}
#: Solver seconds per aggregation label (one expert OCP from a visited state): 3102 s
#: for the 4000 labels of lstm_robust's round on the default plants (2026-12-18, night;
#: 0.28 s on the data's narrower box, where fewer labels fail).
LABEL_SECONDS = 0.78
#: The log of a job trained ahead, in its work folder.
AHEAD_LOG = "ahead.log"


def recorded_identity(paths: Paths, name: str) -> str | None:
    """The ``trained.identity`` of ``models/<name>/policy.json``, None if there is none."""
    meta = paths.model(name) / "policy.json"
    try:
        return json.loads(meta.read_text()).get("trained", {}).get("identity")
    except (OSError, ValueError):
        return None


def ahead_identity(paths: Paths, name: str) -> str | None:
    """The identity a finished training ahead left in the job's work folder, if any."""
    try:
        return json.loads((paths.work("train", name) / AHEAD_DONE).read_text()).get("identity")
    except (OSError, ValueError):
        return None


def out_of_date(cfg: RwipConfig, paths: Paths, names: Sequence[str]) -> list[str]:
    """The jobs of ``names`` with work to do: their model folder is not what ``cfg`` would
    train, and no finished training ahead of that configuration waits in their work folder.

    A job whose data cannot be read is left out: its own stage reports the problem.
    """
    stale = []
    for name in names:
        try:
            current = job_identity(cfg, name, paths)
        except Exception as exc:  # noqa: BLE001 - the job's own stage names the error
            log.info("train ahead: %s skipped (%s)", name, exc)
            continue
        if current not in (recorded_identity(paths, name), ahead_identity(paths, name)):
            stale.append(name)
    return stale


def expected_epochs(cfg: RwipConfig, name: str) -> int:
    """The epochs a job's first fit is expected to run: its cap (``epochs_of``), or twice
    ``train.select.patience`` where that is less (a fit stops ``patience`` epochs after its
    best one; the thesis-scale FNN fits stopped at 45-52 epochs with patience 25)."""
    epochs = cfg.train.jobs[name].epochs_of(cfg.train.epochs)
    patience = cfg.train.select.patience
    return min(epochs, 2 * patience) if patience > 0 else epochs


def expected_cost(cfg: RwipConfig, name: str) -> float:
    """A job's expected wall time on one core, s: what orders the jobs trained at once.

    The first fit (trajectories × :func:`expected_epochs` × :data:`ARCH_SECONDS`) plus,
    for an aggregating job, each round's expert labels (rollouts × labelled steps ×
    :data:`LABEL_SECONDS`) and its fine-tuning epochs on the data and the round's rollouts.
    """
    job = cfg.train.jobs[name]
    per_traj_epoch = ARCH_SECONDS[job.arch]
    n = job.nominal + job.perturbed
    cost = n * expected_epochs(cfg, name) * per_traj_epoch
    if job.aggregate:
        agg = cfg.train.aggregate
        labels = agg.rollouts * len(label_steps(cfg.ocp.n_steps, agg.label_every))
        for k in range(1, agg.rounds + 1):
            cost += labels * LABEL_SECONDS + agg.epochs * (n + k * agg.rollouts) * per_traj_epoch
    return cost


def longest_first(cfg: RwipConfig, names: Sequence[str]) -> list[str]:
    """``names`` by :func:`expected_cost`, the most expensive first."""
    return sorted(names, key=lambda j: expected_cost(cfg, j), reverse=True)


def longest_first_makespan(durations: Sequence[float], workers: int) -> float:
    """Wall time of running ``durations`` (s) longest first on ``workers`` processes, each
    job to the least loaded one: the schedule :func:`train_ahead` follows."""
    loads = [0.0] * max(1, workers)
    for t in sorted(durations, reverse=True):
        loads[loads.index(min(loads))] += t
    return max(loads)


def ahead_plan(cfg: RwipConfig, name: str, paths: Paths) -> list[str]:
    """The jobs the stage of ``name`` trains at once, longest first (``name`` among them
    unless its own work is already done); empty when no sibling is out of date.

    Only a stage that writes the project's own folders (a ``dvc repro``) plans: a run by
    hand writes under its Hydra folder, where the siblings' stages never look.
    """
    if cfg.train.parallel_jobs <= 1 or paths.read_root != paths.write_root:
        return []
    siblings = out_of_date(cfg, paths, [j for j in cfg.train.jobs if j != name])
    if not siblings:
        return []
    return longest_first(cfg, [*out_of_date(cfg, paths, [name]), *siblings])


def train_ahead(cfg: RwipConfig, names: Sequence[str], paths: Paths, workers: int,
                poll_s: float = 0.5) -> dict[str, int]:
    """Train ``names`` (first fit and rounds, :func:`rwip.training.job.fit_job` with
    ``ahead``) in up to ``workers`` processes at once, in the order given.

    Each process logs to ``<work folder>/ahead.log``. On an interrupt the processes are
    terminated; their checkpoints stay, and the next run resumes them.

    Returns
    -------
    dict
        Job name -> the process's exit status (0: finished).
    """
    pending = list(names)
    running: dict[str, tuple[subprocess.Popen, Any]] = {}
    status: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="rwip-ahead-") as tmp:
        spec = Path(tmp) / "spec.pkl"
        spec.write_bytes(pickle.dumps((cfg, paths)))
        try:
            while pending or running:
                while pending and len(running) < workers:
                    job = pending.pop(0)
                    work = paths.work("train", job)
                    work.mkdir(parents=True, exist_ok=True)
                    logf = (work / AHEAD_LOG).open("w")
                    proc = subprocess.Popen([sys.executable, "-m", "rwip.training.concurrent", str(spec), job],
                                            stdout=logf, stderr=subprocess.STDOUT)
                    running[job] = (proc, logf)
                    log.info("train ahead: %s started (pid %d, log %s)", job, proc.pid, work / AHEAD_LOG)
                for job, (proc, logf) in list(running.items()):
                    rc = proc.poll()
                    if rc is None:
                        continue
                    logf.close()
                    del running[job]
                    status[job] = rc
                    if rc != 0:
                        log.warning("train ahead: %s failed (exit %d, see %s); its own stage trains it",
                                    job, rc, paths.work("train", job) / AHEAD_LOG)
                if running:
                    time.sleep(poll_s)
        finally:
            for proc, _ in running.values():
                proc.terminate()
            for proc, logf in running.values():
                proc.wait()
                logf.close()
    return status


def train_siblings_ahead(cfg: RwipConfig, name: str, paths: Paths) -> dict[str, Any]:
    """What the ``train`` stage calls first: plan (:func:`ahead_plan`) and train ahead.

    Returns the stage's metrics about it: the jobs trained at once and the wall time.
    """
    plan = ahead_plan(cfg, name, paths)
    if not plan:
        return {"trained_ahead": []}
    log.info("train@%s: training %s at once, %d at a time", name, ", ".join(plan), cfg.train.parallel_jobs)
    t0 = time.perf_counter()
    status = train_ahead(cfg, plan, paths, cfg.train.parallel_jobs)
    return {"trained_ahead": [j for j in plan if j != name and status.get(j) == 0],
            "ahead_wall_s": round(time.perf_counter() - t0, 3)}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rwip.training.concurrent SPEC JOB``: one job's fit, ahead of its stage."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2:
        print("usage: python -m rwip.training.concurrent SPEC.pkl JOB", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg, paths = pickle.loads(Path(args[0]).read_bytes())
    fitted = fit_job(cfg, args[1], paths, ahead=True)
    done = fitted.folders.work / AHEAD_DONE
    tmp = done.with_name(f".{done.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"identity": model_identity(cfg, fitted.job, fitted.identity)}))
    os.replace(tmp, done)
    return 0


if __name__ == "__main__":
    sys.exit(main())
