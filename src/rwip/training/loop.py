"""The training loop: mini-batch imitation (MSE on the currents), best checkpoint, resume.

Two kinds of data, one loop. Window samples (:class:`~rwip.data.windows.WindowSet`):
a mini-batch is ``batch_size`` shuffled (window, current) samples. Whole trajectories
(:class:`~rwip.data.windows.SequenceSet`, stateful recurrent nets): a mini-batch is
``max(1, batch_size // chunk)`` shuffled trajectories, run from t = 0 in chunks of
``chunk`` steps (truncated backpropagation through time) with one optimiser step per
chunk and the recurrent state carried, detached, into the next chunk of the same
trajectories. So one optimiser step still sees about ``batch_size`` samples, and every
time step costs one recurrent step (a window model pays W). The loss is the same
per-step MSE on the currents in both.

Determinism: the weight initialisation is seeded by the caller, and every epoch seeds
its own shuffling and dropout from ``(seed, epoch)``, so a run resumed after epoch e
continues exactly as an uninterrupted one would (on CPU; cuDNN kernels on a GPU are
not bitwise reproducible).

Selection: the returned weights are those of the best epoch by ``select``
(:mod:`rwip.training.selection`): lowest validation MSE, or highest closed-loop success
from the validation trajectories (a *check*, run every ``check_every`` epochs).
``patience`` ends a run early. A check only reads a copy of the network, so the weights
of every epoch are the same whichever selection is used.

Resume: after every epoch a checkpoint (model, optimiser, best weights, history) is
written atomically. A later run with the same *config hash* (architecture, data,
optimiser, batch size, seed; not the epoch count, so a finished run can be extended)
continues after the last finished epoch; a different hash starts afresh.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
from tqdm.auto import tqdm

from rwip.data.windows import SequenceSet, WindowSet
from rwip.policies.networks import PolicyNet, torch_file_bytes
from rwip.training.selection import is_check_epoch, patience_exhausted, selection_key

Data = WindowSet | SequenceSet

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
EVAL_BATCH = 16384


@dataclass
class FitSettings:
    """What the loop needs of ``train`` (see :class:`rwip.config.training.TrainSection`).

    The fields that have a configuration key have no default here: ``conf/`` is the one
    place their defaults live. Build from a validated configuration with
    :meth:`from_config`; tests and benchmarks name every value (or replace some of a
    :meth:`from_config`).
    """

    #: ``train.optimizer``: ``rmsprop``, ``adam`` or ``sgd``.
    optimizer: str
    #: ``train.lr``.
    lr: float
    #: ``train.epochs``, capped at ``train.jobs.<job>.max_epochs``.
    epochs: int
    #: ``train.batch_size``: samples per optimiser step.
    batch_size: int
    #: ``train.seed``: each epoch's shuffling and dropout.
    seed: int
    #: Sequences only: truncated-BPTT chunk in steps (``model.<arch>.chunk``); 0 or
    #: at least the trajectory length: whole trajectories.
    chunk: int
    #: ``train.select.by``: ``val_loss`` or ``closed_loop`` (needs ``fit(check=...)``).
    select: str
    #: ``train.select.every``: epochs between closed-loop checks (and always the last epoch).
    check_every: int
    #: ``train.select.patience``: stop after this many epochs without a better
    #: checkpoint; 0: never.
    patience: int
    #: Show a progress bar.
    progress: bool = True
    #: Score the starting network with the check too, so that it competes as epoch 0
    #: (fine-tuning: a round of aggregation keeps its start unless an epoch beats it).
    check_initial: bool = False

    @classmethod
    def from_config(cls, cfg: Any, job: Any) -> "FitSettings":
        """The first fit's settings of the ``train.jobs`` entry ``job`` from the validated
        configuration.

        ``train`` (optimiser, rate, epochs, batch, seed, ``select``; the epochs capped
        at the job's ``max_epochs``) and, for a stateful recurrent ``model.<arch>``
        (``mode: stateful``), its ``chunk``; window networks train on windows, chunk 0.
        """
        tc, sel, arch = cfg.train, cfg.train.select, job.arch
        net = getattr(cfg.model, arch)
        # Stateful as rwip.policies.networks.network_from_config decides it.
        stateful = arch in ("rnn", "lstm") and getattr(net, "mode", "window") == "stateful"
        return cls(optimizer=tc.optimizer, lr=tc.lr, epochs=job.epochs_of(tc.epochs), batch_size=tc.batch_size,
                   seed=tc.seed,
                   chunk=net.chunk if stateful else 0, select=sel.by, check_every=sel.every, patience=sel.patience)


@dataclass
class FitResult:
    """Outcome of :func:`fit`.

    Attributes
    ----------
    history : list of dict
        Per epoch: ``epoch`` (1-based), ``train_loss``, ``val_loss`` (MSE, A²), ``time_s``;
        checked epochs also ``val_success``, ``val_margin`` and ``val_cost_ratio``
        (``check_s``: the check's time).
    best_epoch : int
        The selected epoch (0: the untrained network).
    best_val_loss, initial_val_loss : float
        MSE, A².
    best_val_success : float or None
        Closed-loop success rate of the selected epoch (None without checks).
    stopped_early : bool
        ``patience`` ended the run before ``epochs``.
    best_state : dict
        State dict (CPU tensors) of the best epoch.
    resumed_from : int
        Epochs found finished in the checkpoint (0 if none).
    train_time_s : float
        Time spent training in this call, s.
    samples_per_s : float
        Training samples per second in this call (0 if no epoch ran).
    """

    history: list[dict[str, float]]
    best_epoch: int
    best_val_loss: float
    initial_val_loss: float
    best_state: dict[str, torch.Tensor]
    best_val_success: float | None = None
    stopped_early: bool = False
    resumed_from: int = 0
    train_time_s: float = 0.0
    samples_per_s: float = 0.0
    device: str = "cpu"
    extra: dict[str, Any] = field(default_factory=dict)


def resolve_device(device: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` without a GPU is an error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("train.device=cuda but no CUDA device is available (use auto or cpu)")
    return torch.device(device)


def make_optimizer(name: str, params, lr: float) -> torch.optim.Optimizer:
    """RMSprop (thesis), Adam or SGD with momentum 0.9."""
    if name == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr)
    if name == "adam":
        return torch.optim.Adam(params, lr=lr)
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr, momentum=0.9)
    raise ValueError(f"unknown optimizer {name!r}")


def _epoch_seed(seed: int, epoch: int) -> int:
    return (seed * 1_000_003 + epoch * 7919) % (2**63 - 1)


def sequence_plan(data: SequenceSet, settings: FitSettings) -> tuple[int, int, int]:
    """How an epoch over trajectories is cut.

    Returns
    -------
    per_batch : int
        Trajectories per mini-batch, ``max(1, batch_size // chunk)``.
    chunk : int
        Steps per chunk (the whole trajectory when ``settings.chunk`` is 0 or longer).
    n_chunks : int
        Chunks per trajectory (optimiser steps per mini-batch).
    """
    n = data.n_steps
    chunk = settings.chunk if 0 < settings.chunk < n else n
    return max(1, settings.batch_size // chunk), chunk, math.ceil(n / chunk)


def evaluate_loss(net: PolicyNet, data: Data, batch: int = EVAL_BATCH) -> float:
    """Mean squared error (A²) of ``net`` on every sample of ``data`` (eval mode).

    Trajectories (:class:`SequenceSet`) run whole from t = 0, ``batch // N`` at a time.
    """
    was_training = net.training
    net.eval()
    total = torch.zeros((), dtype=torch.float64, device=data.targets.device)
    with torch.no_grad():
        if isinstance(data, SequenceSet):
            rows = max(1, batch // max(1, data.n_steps))
            for start in range(0, data.n_traj, rows):
                err = (net(data.features[start : start + rows]) - data.targets[start : start + rows]) ** 2
                if data.weights is not None:
                    err = err * data.weights[start : start + rows].unsqueeze(-1)
                total += err.sum(dtype=torch.float64)
            net.train(was_training)
            return float(total) / (2 * data.total_weight)
        for start in range(0, len(data), batch):
            idx = torch.arange(start, min(start + batch, len(data)), device=data.targets.device)
            xb, yb = data.gather(idx)
            err = (net(xb) - yb) ** 2
            if data.weights is not None:
                err = err * data.weights[idx].unsqueeze(-1)
            total += err.sum(dtype=torch.float64)
    net.train(was_training)
    return float(total) / (2 * data.total_weight)


def _loss(u: torch.Tensor, y: torch.Tensor, w: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | int]:
    """Mean squared error of a batch and its weight (sample count, or the summed weights)."""
    if w is None:
        return torch.mean((u - y) ** 2), u.numel() // 2
    total = w.sum()
    return (w.unsqueeze(-1) * (u - y) ** 2).sum() / (2 * total.clamp_min(1e-12)), total


def _save(path: Path, state: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(torch_file_bytes(lambda buf: torch.save(state, buf)))
    os.replace(tmp, path)


def _load_checkpoint(path: Path | None, config_hash: str) -> dict[str, Any] | None:
    if path is None or not Path(path).exists():
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a checkpoint from a killed write is never renamed, but be safe
        log.warning("ignoring unreadable checkpoint %s (%s): training from scratch", path, exc)
        return None
    if ckpt.get("version") != CHECKPOINT_VERSION or ckpt.get("config_hash") != config_hash:
        log.warning("checkpoint %s is for another configuration: training from scratch", path)
        return None
    return ckpt


def _window_epoch(net: PolicyNet, train: WindowSet, opt: torch.optim.Optimizer, settings: FitSettings,
                  gen: torch.Generator, bar) -> torch.Tensor:
    """One epoch over shuffled window samples; returns the summed squared-error loss · samples."""
    device = train.targets.device
    n = len(train)
    perm = torch.randperm(n, generator=gen).to(device)
    running = torch.zeros((), dtype=torch.float64, device=device)
    for i in range(math.ceil(n / settings.batch_size)):
        idx = perm[i * settings.batch_size : (i + 1) * settings.batch_size]
        xb, yb = train.gather(idx)
        loss, count = _loss(net(xb), yb, None if train.weights is None else train.weights[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        running += loss.detach().double() * count
        bar.update(1)
        if i % 50 == 0:
            bar.set_postfix(loss=f"{loss.item():.4g}", refresh=False)
    return running


def _sequence_epoch(net: PolicyNet, train: SequenceSet, opt: torch.optim.Optimizer, settings: FitSettings,
                    gen: torch.Generator, bar) -> torch.Tensor:
    """One epoch of truncated BPTT over shuffled trajectories (see the module docstring)."""
    device = train.targets.device
    per_batch, chunk, _ = sequence_plan(train, settings)
    perm = torch.randperm(train.n_traj, generator=gen).to(device)
    running = torch.zeros((), dtype=torch.float64, device=device)
    i = 0
    for g0 in range(0, train.n_traj, per_batch):
        rows = perm[g0 : g0 + per_batch]
        feats, targets = train.features[rows], train.targets[rows]
        state = None  # every trajectory starts from the zero state, as after Policy.reset
        for c0 in range(0, train.n_steps, chunk):
            u, state = net.run(feats[:, c0 : c0 + chunk], state)
            yb = targets[:, c0 : c0 + chunk]
            loss, count = _loss(u, yb, None if train.weights is None else train.weights[rows, c0 : c0 + chunk])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            # Carry the state's values into the next chunk but cut the graph there: the
            # forward pass is the whole trajectory's, the gradient spans one chunk.
            state = tuple(t.detach() for t in state)
            running += loss.detach().double() * count
            bar.update(1)
            if i % 50 == 0:
                bar.set_postfix(loss=f"{loss.item():.4g}", refresh=False)
            i += 1
    return running


def fit(
    net: PolicyNet,
    train: Data,
    val: Data,
    settings: FitSettings,
    checkpoint: Path | None = None,
    config_hash: str = "",
    on_epoch: Callable[[dict[str, float]], None] | None = None,
    check: Callable[[PolicyNet], dict[str, float]] | None = None,
) -> FitResult:
    """Train ``net`` to imitate the targets of ``train``; keep the best epoch.

    Parameters
    ----------
    net : PolicyNet
        Initialised network with its scaling set; trained in place on the data's
        device and left holding the *last* epoch's weights.
    train, val : WindowSet or SequenceSet
        Samples, on the device to train on: windows for window-mode networks, whole
        trajectories for :class:`~rwip.policies.networks.StatefulRecurrentNet`.
    settings : FitSettings
    checkpoint : Path, optional
        Checkpoint file, written after every epoch and resumed from when its
        ``config_hash`` matches.
    config_hash : str
        Identity of everything that determines the result except the epoch count.
    on_epoch : callable, optional
        Called with each history entry (also for epochs restored from a checkpoint).
    check : callable, optional
        Closed-loop score of the network (:class:`~rwip.training.selection.ClosedLoopCheck`),
        returning ``val_success``, ``val_margin`` and ``val_cost_ratio``; required by
        ``select="closed_loop"``.

    Returns
    -------
    FitResult
    """
    if settings.select not in ("val_loss", "closed_loop"):
        raise ValueError(f"unknown selection {settings.select!r} (val_loss or closed_loop)")
    if settings.select == "closed_loop" and check is None:
        raise ValueError("select='closed_loop' needs a closed-loop check (fit(check=...))")
    mode = getattr(net, "mode", "window")
    if isinstance(train, SequenceSet) != (mode == "stateful") or type(val) is not type(train):
        raise TypeError(f"a {mode}-mode network trains on "
                        f"{'SequenceSet' if mode == 'stateful' else 'WindowSet'} data, got "
                        f"{type(train).__name__}/{type(val).__name__}")
    device = train.targets.device
    net.to(device)
    opt = make_optimizer(settings.optimizer, net.parameters(), settings.lr)
    ckpt = _load_checkpoint(checkpoint, config_hash)
    if ckpt is not None:
        net.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        history, best = ckpt["history"], ckpt["best"]
        initial = ckpt["initial_val_loss"]
        log.info("resuming from %s after epoch %d", checkpoint, len(history))
    else:
        initial = evaluate_loss(net, val)
        history = []
        best = {"epoch": 0, "val_loss": initial, "state": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}}
        if settings.check_initial and check is not None:
            best.update({k: v for k, v in check(net).items() if k in ("val_success", "val_margin")})
    resumed_from = len(history)
    for entry in history:
        if on_epoch:
            on_epoch(entry)

    n = len(train)
    sequences = isinstance(train, SequenceSet)
    if sequences:
        per_batch, _, n_chunks = sequence_plan(train, settings)
        per_epoch = math.ceil(train.n_traj / per_batch) * n_chunks
    else:
        per_epoch = math.ceil(n / settings.batch_size)
    run_epoch = _sequence_epoch if sequences else _window_epoch
    todo = max(0, settings.epochs - resumed_from)
    bar = tqdm(total=todo * per_epoch, disable=not settings.progress or todo == 0, unit="batch",
               dynamic_ncols=True, mininterval=1.0, smoothing=0.05)
    t_start = time.perf_counter()
    # A resumed run that had already run out of patience stays stopped.
    stopped = patience_exhausted(len(history), best["epoch"], settings.patience) and len(history) < settings.epochs
    for epoch in range(resumed_from + 1, settings.epochs + 1):
        if stopped:
            break
        t0 = time.perf_counter()
        seed = _epoch_seed(settings.seed, epoch)
        torch.manual_seed(seed)  # dropout masks
        gen = torch.Generator().manual_seed(seed)
        net.train()
        bar.set_description(f"epoch {epoch}/{settings.epochs}")
        running = run_epoch(net, train, opt, settings, gen, bar)
        entry = {"epoch": epoch, "train_loss": float(running) / train.total_weight, "val_loss": evaluate_loss(net, val),
                 "time_s": time.perf_counter() - t0}
        if check is not None and is_check_epoch(epoch, settings.check_every, settings.epochs):
            t1 = time.perf_counter()
            entry.update(check(net))
            entry["check_s"] = time.perf_counter() - t1
        history.append(entry)
        if selection_key(entry, settings.select) > selection_key(best, settings.select):
            best = {"epoch": epoch, "val_loss": entry["val_loss"], "val_success": entry.get("val_success"),
                    "val_margin": entry.get("val_margin"),
                    "state": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}}
        stopped = patience_exhausted(epoch, best["epoch"], settings.patience) and epoch < settings.epochs
        post = {"train": f"{entry['train_loss']:.4g}", "val": f"{entry['val_loss']:.4g}"}
        if "val_success" in entry:
            post["success"] = f"{entry['val_success']:.3f}"
        bar.set_postfix(**post, refresh=True)
        if checkpoint is not None:
            _save(checkpoint, {"version": CHECKPOINT_VERSION, "config_hash": config_hash,
                               "model": copy.deepcopy(net.state_dict()), "optimizer": opt.state_dict(),
                               "history": history, "best": best, "initial_val_loss": initial})
        if on_epoch:
            on_epoch(entry)
    bar.close()
    elapsed = time.perf_counter() - t_start
    ran = len(history) - resumed_from
    return FitResult(
        history=history, best_epoch=best["epoch"], best_val_loss=best["val_loss"], initial_val_loss=initial,
        best_state=best["state"], best_val_success=best.get("val_success"), stopped_early=stopped,
        resumed_from=resumed_from, train_time_s=elapsed,
        samples_per_s=(ran * n / elapsed) if ran and elapsed > 0 else 0.0, device=str(device),
    )
