"""One training job of ``train.jobs`` end to end: data, split, scaling, fit, export.

Outputs in the model folder (``Paths.model(name, write=True)``)::

    weights.pt policy.pt policy.onnx policy.json scaling.json   (rwip.policies.exported)
    config.yaml     the resolved configuration the model was trained with
    curve.csv       epoch, train_loss, val_loss (MSE, A²), val_success, val_margin
                    (closed-loop checks, blank between them): the DVC plot

The resume state is kept in the job's work folder ``.rwip/work/train@<name>``
(:mod:`rwip.staging`): ``checkpoint.pt`` of the first fit and ``aggregate/`` with the
rounds' shards and checkpoints, so that a killed or extended run (more epochs, more
rounds) continues. The rounds' shards and ``rounds.json`` are published to
``Paths.aggregate(name)``.

``metrics.json`` is written beside them by the stage launcher from the returned dict.
"""

from __future__ import annotations

import csv
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
import yaml

from rwip.config.schema import RwipConfig
from rwip.config.training import TrainJob
from rwip.data.windows import SequenceSet, WindowSet, split_by_trajectory
from rwip.errors import ConfigError
from rwip.locking import writer_lock
from rwip.evaluation.rollout import RolloutSettings
from rwip.parallel import dask_client
from rwip.paths import Paths
from rwip.policies.exported import save_policy
from rwip.policies.networks import PolicyNet, network_from_config
from rwip.staging import adopt, publish
from rwip.tracking import Tracker, params_hash
from rwip.training.aggregate import aggregate_and_finetune, write_summary
from rwip.training.data import ImitationSet, load_job_data
from rwip.training.loop import Data, FitResult, FitSettings, fit, resolve_device
from rwip.training.selection import CHECK_KEYS, ClosedLoopCheck

log = logging.getLogger(__name__)

CURVE_CSV = "curve.csv"
CONFIG_YAML = "config.yaml"
CHECKPOINT = "checkpoint.pt"
#: Written into the work folder by a finished training ahead (rwip.training.concurrent):
#: the model identity it trained; removed whenever the work folder is trained again.
AHEAD_DONE = "ahead.json"
SETS = ("nominal", "perturbed")


def job_of(cfg: RwipConfig, name: str | None):
    """The ``train.jobs`` entry ``name`` (the stage's ``key``); ConfigError if unknown."""
    if name not in cfg.train.jobs:
        raise ConfigError("key", f"must be one of the train.jobs {sorted(cfg.train.jobs)} (got {name!r})")
    return cfg.train.jobs[name]


def build_network(cfg: RwipConfig, arch: str) -> PolicyNet:
    """The untrained network of ``arch``, initialised from ``train.seed``."""
    return network_from_config(cfg.model, arch, cfg.plant.i_max, seed=cfg.train.seed)


def write_curve(path: Path, history: list[dict[str, float]]) -> None:
    """Training curve as CSV (``epoch, train_loss, val_loss, val_success, val_margin``) for
    ``dvc plots``; the last two are blank on epochs without a closed-loop check."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "train_loss", "val_loss", "val_success", "val_margin"])
        for h in history:
            checked = [f"{h[k]:.6g}" if k in h else "" for k in ("val_success", "val_margin")]
            w.writerow([h["epoch"], f"{h['train_loss']:.8g}", f"{h['val_loss']:.8g}", *checked])
    tmp.replace(path)


@dataclass
class JobData:
    """A job's trajectories, split by trajectory, and the samples its network trains on.

    Attributes
    ----------
    data : ImitationSet
        All of the job's trajectories (their fingerprint is part of the resume identity).
    train_rows, val_rows : ndarray of int
        Rows of ``data`` in the training and the validation split (``train.val_fraction``).
    check_set : ImitationSet
        The validation trajectories over the whole horizon: what the closed-loop checks
        roll out from.
    keep : int or None
        Control steps of each trajectory that enter the loss (``train.drop_final``);
        None: all of them.
    train, val : WindowSet or SequenceSet
        The samples of the two splits (``keep`` applied), on the training device.
    """

    data: ImitationSet
    train_rows: np.ndarray
    val_rows: np.ndarray
    check_set: ImitationSet
    keep: int | None
    train: Data
    val: Data


@dataclass
class JobFolders:
    """Where a job writes: the model folder, its work folder and the aggregation rounds'."""

    out: Path
    work: Path
    agg_out: Path
    agg_work: Path

    @classmethod
    def prepare(cls, paths: Paths, name: str, outputs: bool = True) -> "JobFolders":
        """Create the work folder and, with ``outputs``, the model folder, adopting resume
        state left there by older layouts. Without ``outputs`` (a job trained ahead of its
        stage) the declared outputs are left alone."""
        out = paths.model(name, write=True)
        work = paths.work("train", name)
        work.mkdir(parents=True, exist_ok=True)
        folders = cls(out, work, paths.aggregate(name, write=True), work / "aggregate")
        if outputs:
            out.mkdir(parents=True, exist_ok=True)
            adopt(out / CHECKPOINT, work / CHECKPOINT)  # a model folder from before work folders
            adopt(folders.agg_out, folders.agg_work)
        return folders


def loss_steps(cfg: RwipConfig, n_steps: int) -> int | None:
    """Control steps of an ``n_steps`` trajectory that enter the loss (``train.drop_final``);
    None: all. ConfigError if nothing would be left."""
    tc = cfg.train
    if tc.drop_final <= 0:
        return None
    keep = n_steps - int(round(tc.drop_final / cfg.ocp.dt))
    if keep < 1:
        raise ConfigError("train.drop_final", f"{tc.drop_final} s leaves nothing of the "
                          f"{n_steps * cfg.ocp.dt:g} s trajectories")
    return keep


def job_data(job: TrainJob, paths: Paths) -> ImitationSet:
    """The job's trajectories: the first ``job.nominal`` and ``job.perturbed`` of the clean sets."""
    return load_job_data({s: paths.clean(s) for s in SETS}, {"nominal": job.nominal, "perturbed": job.perturbed})


def prepare_data(cfg: RwipConfig, job: TrainJob, paths: Paths, net: PolicyNet, device: torch.device) -> JobData:
    """The job's trajectories (``paths.clean(set)``), split by trajectory, and the samples
    ``net`` trains on; sets ``net``'s feature scaling from the training samples.

    Stateful nets train on whole trajectories (chunked BPTT), the others on windows.
    """
    tc = cfg.train
    data = job_data(job, paths)
    train_rows, val_rows = split_by_trajectory(data.source, tc.val_fraction, tc.seed)
    train_set, val_set = data.subset(train_rows), data.subset(val_rows)
    # The checks roll out the whole horizon; only the loss leaves the final arcs out.
    check_set = val_set
    keep = loss_steps(cfg, data.u.shape[1])
    if keep is not None:
        train_set, val_set = train_set.head_steps(keep), val_set.head_steps(keep)
    if net.mode == "stateful":
        train_w: Data = SequenceSet.build(train_set.x, train_set.u, net.with_currents, device)
        val_w: Data = SequenceSet.build(val_set.x, val_set.u, net.with_currents, device)
    else:
        train_w = WindowSet.build(train_set.x, train_set.u, net.window, net.with_currents, device)
        val_w = WindowSet.build(val_set.x, val_set.u, net.window, net.with_currents, device)
    net.set_scaling(*train_w.feature_stats())
    return JobData(data, train_rows, val_rows, check_set, keep, train_w, val_w)


def closed_loop_check(cfg: RwipConfig, check_set: ImitationSet) -> tuple[ClosedLoopCheck | None,
                                                                          RolloutSettings | None]:
    """The selection's check and its rollout settings (``train.select.by=closed_loop``),
    from the validation trajectories' initial states; (None, None) for ``val_loss``."""
    rollout_settings = check_settings(cfg)
    if rollout_settings is None:
        return None, None
    check = ClosedLoopCheck.from_trajectories(check_set.x, check_set.u, check_set.params, rollout_settings,
                                              n_traj=cfg.train.select.n_traj)
    return check, rollout_settings


def check_settings(cfg: RwipConfig) -> RolloutSettings | None:
    """The closed-loop checks' rollout settings; None unless ``train.select.by=closed_loop``."""
    return RolloutSettings.from_config(cfg) if cfg.train.select.by == "closed_loop" else None


def resume_identity(cfg: RwipConfig, job: TrainJob, net: PolicyNet, data: ImitationSet, device: torch.device,
                    settings: FitSettings, rollout_settings: RolloutSettings | None) -> dict[str, Any]:
    """What the first fit's checkpoint must have been trained with to be resumed from.

    Its :func:`rwip.tracking.params_hash` is the checkpoint's config hash, so its contents
    must not change: a different hash trains from scratch (tests/unit/test_training_job.py
    pins it). The aggregation rounds extend it with their own keys.
    """
    tc = cfg.train
    identity = {
        # The job's epoch cap, like train.epochs, only says when to stop (and leaving it
        # out keeps the hash of the jobs trained before the key existed).
        # Whether the job aggregates says what comes after the first fit, like the rounds: it is
        # held at false, the value of the jobs trained before, so that switching a job's
        # rounds on resumes its first fit instead of training it again.
        "job": {**job.model_dump(exclude={"max_epochs"}), "aggregate": False}, "arch": net.spec(),
        "data": data.fingerprint(),
        # Patience, like the epoch count, only says when to stop: a resume may change it.
        # The aggregation rounds come after the first fit and have identities of their own:
        # changing them must not restart it (measured: rounds 2 -> 1 retrained from scratch).
        "train": tc.model_dump(exclude={"epochs": True, "device": True, "num_threads": True, "jobs": True,
                                        "select": {"patience"}, "aggregate": True, "parallel_jobs": True}),
        "device_type": device.type,
    }
    if net.mode == "stateful":
        identity["chunk"] = settings.chunk  # the chunk changes the gradients, so a resume must match it
    if rollout_settings is not None:
        # The checks' scores are in the checkpoint's history: a resume must score alike.
        identity["closed_loop"] = repr(rollout_settings)
    return identity


def model_identity(cfg: RwipConfig, job: TrainJob, identity: dict[str, Any]) -> str:
    """The hash of everything the finished model depends on: the resume identity plus what
    says when to stop (epochs, patience), the thread count and, for an aggregating job,
    the rounds' settings and the expert that labels them (``ocp``).

    Recorded in ``policy.json`` (``trained.identity``), it tells whether a model folder is
    what this configuration would train (:mod:`rwip.training.concurrent`).
    """
    tc = cfg.train
    full = {"resume": identity, "epochs": job.epochs_of(tc.epochs), "patience": tc.select.patience, "num_threads": tc.num_threads}
    if job.aggregate and tc.aggregate.rounds > 0:
        full["aggregate"] = tc.aggregate.model_dump()
        full["expert"] = cfg.ocp.model_dump()
    return params_hash(full)


def job_identity(cfg: RwipConfig, name: str, paths: Paths) -> str:
    """:func:`model_identity` of job ``name`` without training: its data are read (their
    fingerprint), its network built, nothing written."""
    job = job_of(cfg, name)
    device = resolve_device(cfg.train.device)
    net = build_network(cfg, job.arch)
    data = job_data(job, paths)
    settings = FitSettings.from_config(cfg, job)
    return model_identity(cfg, job, resume_identity(cfg, job, net, data, device, settings, check_settings(cfg)))


def epoch_logger(tracker: Tracker) -> Callable[[dict[str, float]], None]:
    """``fit``'s ``on_epoch``: the losses and the checks' scores of an epoch to MLflow."""
    def on_epoch(entry: dict[str, float]) -> None:
        keys = ("train_loss", "val_loss", *CHECK_KEYS)
        tracker.log_metrics({k: entry[k] for k in keys if k in entry}, step=entry["epoch"])

    return on_epoch


def run_rounds(cfg: RwipConfig, name: str, job: TrainJob, net: PolicyNet, first: FitResult, samples: JobData,
               settings: FitSettings, check: ClosedLoopCheck | None, identity: dict[str, Any], paths: Paths,
               folders: JobFolders, device: torch.device, tracker: Tracker,
               on_epoch: Callable[[dict[str, float]], None]) -> tuple[FitResult, list[dict[str, Any]]]:
    """The aggregation rounds after the first fit (:func:`aggregate_and_finetune`) of a job
    with ``aggregate: true``, their metrics to MLflow; then ``rounds.json`` (an empty list
    without aggregation) in the work folder, published with the rounds' shards by
    :func:`train_job`.

    Returns the last fit's result (the first fit's without rounds) and the rounds' metrics.
    """
    result, rounds = first, []
    if job.aggregate and cfg.train.aggregate.rounds > 0:
        net.load_state_dict(first.best_state)
        with dask_client(cfg.parallel) as client:
            result, rounds = aggregate_and_finetune(cfg, name, net, first, samples.train, samples.val, settings,
                                                    check, identity, paths, folders.agg_work, samples.keep, device,
                                                    client, on_epoch)
        for r in rounds:
            tracker.log_metrics({f"aggregate_{k}": v for k, v in r.items() if k != "round"}, step=r["round"])
    write_summary(folders.agg_work, rounds)
    return result, rounds


def export_model(net: PolicyNet, result: FitResult, out: Path, name: str, selected_by: str, samples: JobData,
                 data_id: str, raw: Mapping[str, Any] | None, identity: str) -> tuple[dict[str, Any], float]:
    """Load the selected weights into ``net`` and write the policy files (``save_policy``,
    with the training record in ``policy.json``; ``data_id``: the data's fingerprint,
    ``identity``: :func:`model_identity`) and ``config.yaml``; RuntimeError if an exported
    flavour differs from PyTorch.

    Returns the policy's metadata and the export time, s.
    """
    net.load_state_dict(result.best_state)
    t0 = time.perf_counter()
    meta = save_policy(net, out, name, extra={
        "trained": {"job": name, "epochs": len(result.history), "best_epoch": result.best_epoch,
                    "selected_by": selected_by, "best_val_loss": result.best_val_loss,
                    "best_val_success": result.best_val_success, "n_traj_train": int(len(samples.train_rows)),
                    "n_traj_val": int(len(samples.val_rows)), "data": data_id, "identity": identity},
    })
    export_s = time.perf_counter() - t0
    if raw is not None:
        (out / CONFIG_YAML).write_text(yaml.safe_dump(dict(raw), sort_keys=False))
    if max(meta["parity_onnx"], meta["parity_torchscript"]) > 1e-4:
        raise RuntimeError(f"{out}: exported model differs from PyTorch by "
                           f"{max(meta['parity_onnx'], meta['parity_torchscript']):.3g} A (export broken)")
    return meta, export_s


def register_model(tracker: Tracker, net: PolicyNet, val: Data, name: str, out: Path, device: torch.device) -> None:
    """Log the network as the MLflow model ``rwip-<name>`` and the model folder as artifacts."""
    stateful = net.mode == "stateful"
    if stateful:
        # The PyTorch flavour logs the whole-sequence forward: (B, T, F) from t = 0 -> (B, T, 2).
        example = val.features[:2, : min(50, val.n_steps)].cpu().numpy()
    else:
        example = val.gather(torch.arange(min(4, len(val)), device=device))[0].cpu().numpy()
    tracker.log_torch_model(net.cpu().eval(), f"rwip-{name}", example, dynamic_axes=(0, 1) if stateful else (0,))
    tracker.log_artifact(out, "model_files")


def job_metrics(arch: str, net: PolicyNet, selected_by: str, first: FitResult, result: FitResult,
                rounds: list[dict[str, Any]], samples: JobData, meta: dict[str, Any],
                export_s: float) -> dict[str, Any]:
    """The stage's ``metrics.json``: losses (A²), counts, throughput and export parity."""
    last = result.history[-1] if result.history else {"train_loss": float("nan"), "val_loss": float("nan")}
    source = samples.data.source
    return {
        "arch": arch,
        "best_val_loss": result.best_val_loss,
        "best_epoch": result.best_epoch,
        "selected_by": selected_by,
        "best_val_success": result.best_val_success,
        "stopped_early": result.stopped_early,
        "initial_val_loss": result.initial_val_loss,
        "final_train_loss": last["train_loss"],
        "final_val_loss": last["val_loss"],
        "epochs": len(result.history),
        "resumed_from_epoch": first.resumed_from,  # of the first fit (each round reports its own resume)
        "n_traj_train": int(len(samples.train_rows)),
        "n_traj_val": int(len(samples.val_rows)),
        "n_traj_nominal": int(np.sum(source == "nominal")),
        "n_traj_perturbed": int(np.sum(source == "perturbed")),
        "n_samples_train": len(samples.train),
        "mode": net.mode,
        # The first fit and every round's fine-tuning (epochs run in this call).
        "train_time_s": round(first.train_time_s + sum(r["finetune_s"] for r in rounds), 3),
        "aggregation_s": round(sum(r["rollout_s"] + r["label_wall_s"] + r["finetune_s"] for r in rounds), 3),
        "samples_per_s": round(result.samples_per_s, 1),
        "export_time_s": round(export_s, 3),
        "parity_onnx": meta["parity_onnx"],
        "parity_torchscript": meta["parity_torchscript"],
        "device": result.device,
        "aggregation_rounds": len(rounds),
        "aggregation": {f"round_{r['round']}": r for r in rounds},
    }


@dataclass
class FittedJob:
    """A job's first fit and aggregation rounds, finished in its work folder (nothing
    published yet): what :func:`train_job` exports."""

    job: TrainJob
    net: PolicyNet
    device: torch.device
    samples: JobData
    folders: JobFolders
    settings: FitSettings
    identity: dict[str, Any]
    first: FitResult
    result: FitResult
    rounds: list[dict[str, Any]]


def fit_job(cfg: RwipConfig, name: str, paths: Paths, tracker: Tracker | None = None,
            ahead: bool = False) -> FittedJob:
    """The first fit and the aggregation rounds of job ``name``, resumed from and kept in
    its work folder.

    With ``ahead`` it touches no declared output: that is how
    :mod:`rwip.training.concurrent` trains a job ahead of its own stage, which then
    resumes the finished work and only exports it.
    """
    job = job_of(cfg, name)
    tracker = tracker or Tracker(None)
    if cfg.train.num_threads > 0:
        torch.set_num_threads(cfg.train.num_threads)
    device = resolve_device(cfg.train.device)
    net = build_network(cfg, job.arch)
    samples = prepare_data(cfg, job, paths, net, device)
    settings = FitSettings.from_config(cfg, job)
    check, rollout_settings = closed_loop_check(cfg, samples.check_set)
    identity = resume_identity(cfg, job, net, samples.data, device, settings, rollout_settings)
    log.info("train@%s: %s on %d + %d trajectories (%d + %d samples), %s", name, job.arch, len(samples.train_rows),
             len(samples.val_rows), len(samples.train), len(samples.val), device)

    # One writer per work folder: a second process training the same job into it (a run
    # with --config-name params beside `dvc repro`, a command typed twice) would
    # overwrite this one's checkpoint epoch by epoch. It stops instead, naming this one.
    with writer_lock(paths.work("train", name), params_hash(identity)):
        folders = JobFolders.prepare(paths, name, outputs=not ahead)
        # The work folder is about to change: a finished training ahead no longer describes it.
        (folders.work / AHEAD_DONE).unlink(missing_ok=True)
        on_epoch = epoch_logger(tracker)
        first = fit(net, samples.train, samples.val, settings, checkpoint=folders.work / CHECKPOINT,
                    config_hash=params_hash(identity), on_epoch=on_epoch, check=check)
        result, rounds = run_rounds(cfg, name, job, net, first, samples, settings, check, identity, paths, folders,
                                    device, tracker, on_epoch)
    return FittedJob(job, net, device, samples, folders, settings, identity, first, result, rounds)


def train_job(
    cfg: RwipConfig,
    name: str,
    paths: Paths,
    tracker: Tracker | None = None,
    raw: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Train, export and register the model of job ``name``.

    Parameters
    ----------
    cfg : RwipConfig
        Validated configuration (``train``, ``model``, ``plant.i_max``; ``ocp.dt`` for
        ``train.drop_final``; for ``train.select.by=closed_loop`` also the rollout
        settings of ``ocp``, ``plant`` and ``evaluate.success``).
    name : str
        A key of ``train.jobs``; also the model folder and the registered model
        ``rwip-<name>``.
    paths : Paths
        Reads ``paths.clean(set)``, writes ``paths.model(name, write=True)``.
    tracker : Tracker, optional
        MLflow run (per-epoch metrics, the model, the folder as artifacts).
    raw : mapping, optional
        The configuration as plain data, saved as ``config.yaml``.

    Returns
    -------
    dict
        Metrics (losses in A², counts, throughput, export parity).
    """
    tracker = tracker or Tracker(None)
    j = fit_job(cfg, name, paths, tracker)
    publish(j.folders.agg_work, j.folders.agg_out, keep=True, exclude=("*.pt", ".writer.lock"))
    write_curve(j.folders.out / CURVE_CSV, j.result.history)

    meta, export_s = export_model(j.net, j.result, j.folders.out, name, j.settings.select, j.samples,
                                  j.identity["data"], raw, model_identity(cfg, j.job, j.identity))
    register_model(tracker, j.net, j.samples.val, name, j.folders.out, j.device)
    return job_metrics(j.job.arch, j.net, j.settings.select, j.first, j.result, j.rounds, j.samples, meta, export_s)
