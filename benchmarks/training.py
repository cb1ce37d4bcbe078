"""Training throughput on CPU (samples/s) and the projected thesis-scale training time.

Data: a synthetic imitation set of the thesis's nominal size (4800 trajectories ×
400 steps of closed-loop LQR, 4 s at 10 ms; 90 % used for training, as with
``train.val_fraction=0.1``) — the loop's speed does not depend on what the currents are.
Rows: the training loop of :mod:`rwip.training.loop` (index-gather from one tensor,
no DataLoader) at several batch sizes and thread counts, against the baseline
everyone writes first: ``DataLoader(TensorDataset, batch_size=512, shuffle=True)``,
measured in the same run. RMSprop, thesis FNN 3 × 128; each row times one epoch over a
subset (600 000 samples for the loop, 100 000 with all cores, 60 000 for the baseline,
20 000 for the window LSTM, 64 000 = 160 trajectories for the stateful LSTM/RNN)
and projects to the full set: samples/s does not depend on the set size once it is far
larger than a batch. Best of 3 runs per row (the least disturbed by other processes;
1 for the slow window LSTM).

Recurrent rows: the thesis robust LSTM (2 × 128, head 2 × 128, dropout 0.25) in window
mode (W = 10 recurrent steps per sample; the baseline of these rows) and in stateful
mode on whole trajectories with truncated BPTT over ``chunk`` steps (state carried
across chunks; ``batch_size // chunk`` trajectories per mini-batch), for several
chunks: the measurement behind ``model.lstm.chunk``. Projections: 100 epochs of the
``lstm_robust`` job (2000 + 7000 trajectories, 90 % for training) and of
``rnn_nominal`` (4800).

Usage: ``python benchmarks/training.py [--n-traj 4800]`` (updates reports/benchmarks.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import torch
from torch.utils.data import DataLoader, TensorDataset

from rwip.benchmarking import machine_line, update_section
from rwip.config import compose
from rwip.data.windows import SequenceSet, WindowSet
from rwip.policies.networks import network_from_config
from rwip.training.loop import FitSettings, fit
from rwip.training.synthetic import lqr_rollouts

GOAL_S = 600.0


def dataloader_baseline(cfg, train: WindowSet, n: int) -> float:
    """samples/s of the textbook loop over the first ``n`` samples (FNN, batch 512)."""
    net = network_from_config(cfg.model, "fnn", cfg.plant.i_max, seed=0)
    x, y = train.padded[:n].unsqueeze(1), train.targets[:n]
    loader = DataLoader(TensorDataset(x, y), batch_size=512, shuffle=True)
    opt = torch.optim.RMSprop(net.parameters(), lr=cfg.train.lr)
    t0 = time.perf_counter()
    for xb, yb in loader:
        loss = torch.mean((net(xb) - yb) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return n / (time.perf_counter() - t0)


def loop_rate(cfg, arch: str, train: WindowSet | SequenceSet, val: WindowSet | SequenceSet, batch: int,
              threads: int, repeats: int = 3, chunk: int = 0) -> float:
    """samples/s of :func:`rwip.training.loop.fit` (one epoch), best of ``repeats``; the
    network (and so the data kind) follows ``cfg.model`` (``model.<arch>.mode``)."""
    torch.set_num_threads(threads)
    rates = []
    for _ in range(repeats):
        net = network_from_config(cfg.model, arch, cfg.plant.i_max, seed=0)
        net.set_scaling(*train.feature_stats())
        # One epoch of the configured loop at this batch and chunk, selected by validation loss: no
        # closed-loop checks in the timing.
        job = next(j for j in cfg.train.jobs.values() if j.arch == arch)  # the configured job of this arch
        settings = dataclasses.replace(FitSettings.from_config(cfg, job), epochs=1, batch_size=batch, chunk=chunk,
                                       select="val_loss", patience=0, progress=False)
        res = fit(net, train, val, settings)
        rates.append(res.samples_per_s)
    return max(rates)


def recurrent_rows(cfg, x, u, n_train: int) -> tuple[list[str], dict[str, float]]:
    """Window vs stateful LSTM (several chunks) and the stateful RNN: table rows and rates."""
    threads = max(1, cfg.train.num_threads)
    batch = cfg.train.batch_size
    jobs = cfg.train.jobs
    robust = 0.9 * (jobs["lstm_robust"].nominal + jobs["lstm_robust"].perturbed) * u.shape[1]
    nominal = 0.9 * jobs["rnn_nominal"].nominal * u.shape[1]
    win_cfg = compose(["plant.source=config", "model.lstm.mode=window"])
    w, wc = win_cfg.model.lstm.window, win_cfg.model.lstm.with_currents
    sub = max(1, 20_000 // u.shape[1])
    win = loop_rate(win_cfg, "lstm", WindowSet.build(x[:sub], u[:sub], w, wc),
                    WindowSet.build(x[n_train : n_train + 2], u[n_train : n_train + 2], w, wc), batch, threads, repeats=1)
    seq_train = SequenceSet.build(x[:160], u[:160], cfg.model.lstm.with_currents)
    seq_val = SequenceSet.build(x[n_train : n_train + 2], u[n_train : n_train + 2], cfg.model.lstm.with_currents)
    cases = [("LSTM", "window", f"W = {w}", win, robust)]
    rates = {"window": win}
    chunks = sorted({25, 50, 100, 200, 0, cfg.model.lstm.chunk})
    for chunk in chunks:
        c = compose(["plant.source=config", "model.lstm.mode=stateful"])
        rate = loop_rate(c, "lstm", seq_train, seq_val, batch, threads, chunk=chunk)
        rates[f"stateful_{chunk}"] = rate
        label = f"whole ({u.shape[1]})" if chunk == 0 else str(chunk)
        cases.append(("LSTM", "stateful", f"chunk {label}" + (" (default)" if chunk == cfg.model.lstm.chunk else ""),
                      rate, robust))
    rnn = loop_rate(compose(["plant.source=config", "model.rnn.mode=stateful"]), "rnn", seq_train, seq_val, batch,
                    threads, chunk=cfg.model.rnn.chunk)
    cases.append(("RNN", "stateful", f"chunk {cfg.model.rnn.chunk} (default)", rnn, nominal))
    rates["rnn"] = rnn
    rows = [f"| {net} | {mode} | {what} | {rate:,.0f} | {total / rate / 60:.1f} | {100 * total / rate / 3600:.1f} | "
            f"{rate / win:.1f}× |" for net, mode, what, rate, total in cases]
    return rows, {**rates, "robust_samples": robust, "nominal_samples": nominal, "threads": threads, "batch": batch}


def main(n_traj: int = 4800) -> str:
    cfg = compose(["plant.source=config"])
    t0 = time.perf_counter()
    x, u, _ = lqr_rollouts(cfg, n_traj, cfg.ocp.horizon, seed=0)
    gen_s = time.perf_counter() - t0
    n_train = int(round(0.9 * n_traj))
    fnn_train = WindowSet.build(x[:n_train], u[:n_train], 1, False)
    n_loop = min(1500, n_train)  # trajectories of the timed subset (600 000 samples)
    # validation in proportion to the subset, as train.val_fraction = 0.1 would give
    fnn_val = WindowSet.build(x[n_train : n_train + max(1, n_loop // 9)], u[n_train : n_train + max(1, n_loop // 9)], 1, False)
    n_samples = len(fnn_train)
    cores = os.cpu_count() or 1

    torch.set_num_threads(1)
    base = max(dataloader_baseline(cfg, fnn_train, min(60_000, n_samples)) for _ in range(3))
    rows = [("DataLoader, batch 512 (baseline)", 1, 512, base)]
    fnn_sub = WindowSet.build(x[:n_loop], u[:n_loop], 1, False)
    for batch, threads in [(512, 1), (2048, 1), (4096, 1), (2048, cores)]:
        # all cores: a smaller subset, as it can be very slow when the cores are shared
        data = fnn_sub if threads == 1 else WindowSet.build(x[:250], u[:250], 1, False)
        rows.append((f"rwip loop, batch {batch}", threads, batch, loop_rate(cfg, "fnn", data, fnn_val, batch, threads)))

    rec_rows, rec = recurrent_rows(cfg, x, u, n_train)
    chosen_rate = rec[f"stateful_{cfg.model.lstm.chunk}"]

    lines = []
    for label, threads, batch, rate in rows:
        total = 100 * n_samples / rate
        lines.append(f"| {label} | {threads} | {rate:,.0f} | {total / 60:.1f} | {rate / base:.1f}× |")
    chosen = max(rows[1:], key=lambda r: r[3])
    best_total = 100 * n_samples / chosen[3]
    md = "\n".join([
        "## Training: throughput on CPU (`python benchmarks/training.py`)",
        "",
        machine_line(),
        "",
        f"FNN 3×128, RMSprop; thesis nominal set {n_samples:,} training samples "
        f"({n_train} trajectories × {u.shape[1]} steps, synthetic LQR set generated in {gen_s:.1f} s). "
        "Best of 3 one-epoch runs per row, on subsets (see the script). "
        "Last column: samples/s relative to the DataLoader baseline measured in the same run.",
        "",
        "| path | threads | samples/s | 100 epochs (min) | vs baseline |",
        "|---|---|---|---|---|",
        *lines,
        "",
        f"Goal: FNN 100 epochs on the thesis nominal set in ≤ {GOAL_S / 60:.0f} min → "
        f"{best_total / 60:.1f} min with {chosen[0]}, {chosen[1]} thread(s) "
        f"({'met' if best_total <= GOAL_S else 'missed'}). Other engineers share the two cores, so "
        "two threads can lose to one.",
        "",
        f"### Recurrent networks: window vs stateful (batch {rec['batch']} samples per optimiser step, "
        f"{rec['threads']} thread)",
        "",
        f"Thesis LSTM 2×128 + head 2×128 (dropout 0.25) and RNN 2×128 + head 2×128. Projections: `lstm_robust` "
        f"{rec['robust_samples']:,.0f} training samples per epoch, `rnn_nominal` {rec['nominal_samples']:,.0f}. "
        "Last column: samples/s relative to the window LSTM measured in the same run.",
        "",
        "| network | mode | window / chunk | samples/s | one epoch (min) | 100 epochs (h) | vs window |",
        "|---|---|---|---|---|---|---|",
        *rec_rows,
        "",
        f"Default (`model.lstm.mode: stateful`, `chunk: {cfg.model.lstm.chunk}`): {chosen_rate:,.0f} samples/s → 100 "
        f"epochs of `lstm_robust` ≈ {100 * rec['robust_samples'] / chosen_rate / 3600:.1f} h on this machine, "
        f"{chosen_rate / rec['window']:.0f}× the window model's {100 * rec['robust_samples'] / rec['window'] / 3600:.0f} h "
        "(the thesis: ~2 h on a DGX-2; `train.device=auto` uses a GPU when present).",
    ])
    update_section("training", md)
    print(md)
    return md


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-traj", type=int, default=4800, help="trajectories of the synthetic nominal set")
    main(ap.parse_args().n_traj)
