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
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
import yaml

from rwip.config.schema import RwipConfig
from rwip.data.windows import SequenceSet, WindowSet, split_by_trajectory
from rwip.errors import ConfigError
from rwip.evaluation.rollout import RolloutSettings
from rwip.parallel import dask_client
from rwip.paths import Paths
from rwip.policies.exported import save_policy
from rwip.policies.networks import PolicyNet, network_from_config
from rwip.staging import adopt, publish
from rwip.tracking import Tracker, params_hash
from rwip.training.aggregate import aggregate_and_finetune, write_summary
from rwip.training.data import load_job_data
from rwip.training.loop import FitResult, FitSettings, fit, resolve_device
from rwip.training.selection import CHECK_KEYS, ClosedLoopCheck

log = logging.getLogger(__name__)

CURVE_CSV = "curve.csv"
CONFIG_YAML = "config.yaml"
CHECKPOINT = "checkpoint.pt"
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
    job = job_of(cfg, name)
    tc = cfg.train
    tracker = tracker or Tracker(None)
    if tc.num_threads > 0:
        torch.set_num_threads(tc.num_threads)
    device = resolve_device(tc.device)
    data = load_job_data({s: paths.clean(s) for s in SETS}, {"nominal": job.nominal, "perturbed": job.perturbed})
    train_rows, val_rows = split_by_trajectory(data.source, tc.val_fraction, tc.seed)
    train_set, val_set = data.subset(train_rows), data.subset(val_rows)
    # The checks roll out the whole horizon; only the loss leaves the final arcs out.
    check_set = val_set
    keep = None
    if tc.drop_final > 0:
        n_steps = data.u.shape[1]
        keep = n_steps - int(round(tc.drop_final / cfg.ocp.dt))
        if keep < 1:
            raise ConfigError("train.drop_final", f"{tc.drop_final} s leaves nothing of the "
                              f"{n_steps * cfg.ocp.dt:g} s trajectories")
        train_set, val_set = train_set.head_steps(keep), val_set.head_steps(keep)
    net = build_network(cfg, job.arch)
    stateful = net.mode == "stateful"
    # Stateful nets train on whole trajectories (chunked BPTT); the others on windows.
    chunk = getattr(cfg.model, job.arch).chunk if stateful else 0
    if stateful:
        train_w: WindowSet | SequenceSet = SequenceSet.build(train_set.x, train_set.u, net.with_currents, device)
        val_w: WindowSet | SequenceSet = SequenceSet.build(val_set.x, val_set.u, net.with_currents, device)
    else:
        train_w = WindowSet.build(train_set.x, train_set.u, net.window, net.with_currents, device)
        val_w = WindowSet.build(val_set.x, val_set.u, net.window, net.with_currents, device)
    net.set_scaling(*train_w.feature_stats())

    out = paths.model(name, write=True)
    out.mkdir(parents=True, exist_ok=True)
    work = paths.work("train", name)
    work.mkdir(parents=True, exist_ok=True)
    agg_out, agg_work = paths.aggregate(name, write=True), work / "aggregate"
    adopt(out / CHECKPOINT, work / CHECKPOINT)  # a model folder from before work folders
    adopt(agg_out, agg_work)
    sel = tc.select
    identity = {
        "job": job.model_dump(), "arch": net.spec(), "data": data.fingerprint(),
        # Patience, like the epoch count, only says when to stop: a resume may change it.
        # The aggregation rounds come after the first fit and have identities of their own:
        # changing them must not restart it (measured: rounds 2 -> 1 retrained from scratch).
        "train": tc.model_dump(exclude={"epochs": True, "device": True, "num_threads": True, "jobs": True,
                                        "select": {"patience"}, "aggregate": True}),
        "device_type": device.type,
    }
    if stateful:
        identity["chunk"] = chunk  # the chunk changes the gradients, so a resume must match it
    check = None
    if sel.by == "closed_loop":
        rollout_settings = RolloutSettings.from_config(cfg)
        check = ClosedLoopCheck.from_trajectories(check_set.x, check_set.u, check_set.params, rollout_settings,
                                                  sel.n_traj)
        # The checks' scores are in the checkpoint's history: a resume must score alike.
        identity["closed_loop"] = repr(rollout_settings)
    settings = FitSettings(optimizer=tc.optimizer, lr=tc.lr, epochs=tc.epochs, batch_size=tc.batch_size,
                           seed=tc.seed, chunk=chunk, select=sel.by, check_every=sel.every, patience=sel.patience)
    log.info("train@%s: %s on %d + %d trajectories (%d + %d samples), %s", name, job.arch, len(train_rows),
             len(val_rows), len(train_w), len(val_w), device)

    def on_epoch(entry: dict[str, float]) -> None:
        keys = ("train_loss", "val_loss", *CHECK_KEYS)
        tracker.log_metrics({k: entry[k] for k in keys if k in entry}, step=entry["epoch"])

    result: FitResult = fit(net, train_w, val_w, settings, checkpoint=work / CHECKPOINT,
                            config_hash=params_hash(identity), on_epoch=on_epoch, check=check)
    rounds: list[dict[str, Any]] = []
    first_fit_s, first_resumed = result.train_time_s, result.resumed_from
    if job.aggregate and tc.aggregate.rounds > 0:
        net.load_state_dict(result.best_state)
        with dask_client(cfg.parallel) as client:
            result, rounds = aggregate_and_finetune(cfg, name, net, result, train_w, val_w, settings, check,
                                                    identity, paths, agg_work, keep, device, client, on_epoch)
        for r in rounds:
            tracker.log_metrics({f"aggregate_{k}": v for k, v in r.items() if k != "round"}, step=r["round"])
    # Always written (an empty list without aggregation): the folder is a stage output.
    write_summary(agg_work, rounds)
    publish(agg_work, agg_out, keep=True, exclude=("*.pt", ".writer.lock"))
    write_curve(out / CURVE_CSV, result.history)

    net.load_state_dict(result.best_state)
    t0 = time.perf_counter()
    meta = save_policy(net, out, name, extra={
        "trained": {"job": name, "epochs": len(result.history), "best_epoch": result.best_epoch,
                    "selected_by": sel.by, "best_val_loss": result.best_val_loss,
                    "best_val_success": result.best_val_success, "n_traj_train": int(len(train_rows)),
                    "n_traj_val": int(len(val_rows)), "data": identity["data"]},
    })
    export_s = time.perf_counter() - t0
    if raw is not None:
        (out / CONFIG_YAML).write_text(yaml.safe_dump(dict(raw), sort_keys=False))
    if max(meta["parity_onnx"], meta["parity_torchscript"]) > 1e-4:
        raise RuntimeError(f"{out}: exported model differs from PyTorch by "
                           f"{max(meta['parity_onnx'], meta['parity_torchscript']):.3g} A (export broken)")

    if stateful:
        # The PyTorch flavour logs the whole-sequence forward: (B, T, F) from t = 0 -> (B, T, 2).
        example = val_w.features[:2, : min(50, val_w.n_steps)].cpu().numpy()
    else:
        example = val_w.gather(torch.arange(min(4, len(val_w)), device=device))[0].cpu().numpy()
    tracker.log_torch_model(net.cpu().eval(), f"rwip-{name}", example, dynamic_axes=(0, 1) if stateful else (0,))
    tracker.log_artifact(out, "model_files")

    last = result.history[-1] if result.history else {"train_loss": float("nan"), "val_loss": float("nan")}
    return {
        "arch": job.arch,
        "best_val_loss": result.best_val_loss,
        "best_epoch": result.best_epoch,
        "selected_by": sel.by,
        "best_val_success": result.best_val_success,
        "stopped_early": result.stopped_early,
        "initial_val_loss": result.initial_val_loss,
        "final_train_loss": last["train_loss"],
        "final_val_loss": last["val_loss"],
        "epochs": len(result.history),
        "resumed_from_epoch": first_resumed,  # of the first fit (each round reports its own resume)
        "n_traj_train": int(len(train_rows)),
        "n_traj_val": int(len(val_rows)),
        "n_traj_nominal": int(np.sum(data.source == "nominal")),
        "n_traj_perturbed": int(np.sum(data.source == "perturbed")),
        "n_samples_train": len(train_w),
        "mode": net.mode,
        # The first fit and every round's fine-tuning (epochs run in this call).
        "train_time_s": round(first_fit_s + sum(r["finetune_s"] for r in rounds), 3),
        "aggregation_s": round(sum(r["rollout_s"] + r["label_wall_s"] + r["finetune_s"] for r in rounds), 3),
        "samples_per_s": round(result.samples_per_s, 1),
        "export_time_s": round(export_s, 3),
        "parity_onnx": meta["parity_onnx"],
        "parity_torchscript": meta["parity_torchscript"],
        "device": result.device,
        "aggregation_rounds": len(rounds),
        "aggregation": {f"round_{r['round']}": r for r in rounds},
    }
