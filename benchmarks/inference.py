"""Single-sample control-step latency of the neural policies: eager vs TorchScript vs ONNX.

One ``policy.act(x)`` with B = 1, as the rig calls it every 10 ms, for the thesis
architectures from ``conf/model`` (untrained weights: latency does not depend on them),
through every backend of :func:`rwip.policies.load_policy`, with the window or the
recurrent state (h, c) carried: window-mode RNN/LSTM (W recurrent steps per call) and
stateful RNN/LSTM (one step of the exported cell per call, the default). The baseline
is PyTorch eager through the same Policy wrapper; the "ONNX runner" column calls the
ONNX Runtime runner directly (window, or cell with the state fed back) to show what
the wrapper costs. One thread (more threads only add synchronisation to a single sample).

Usage: ``python benchmarks/inference.py [--ocp-solve-s S]`` (updates reports/benchmarks.md).
The OCP solve time it compares with is ``--ocp-solve-s`` or the median ``solve_time`` of
``data/clean/nominal/train_meta.parquet`` when that exists.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from rwip.benchmarking import machine_line, update_section
from rwip.config import compose
from rwip.paths import Paths
from rwip.policies.exported import load_policy, save_policy
from rwip.policies.networks import network_from_config

STATEFUL_LSTM = "LSTM 2×128 + 2×128 head, stateful (default)"
SCALE_MEAN = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
SCALE_STD = [0.3, 0.3, 2.0, 2.0, 150.0, 150.0, 2.0, 2.0]


def per_call_us(fn, x: np.ndarray, calls: int = 1000, blocks: int = 9) -> float:
    """Best over ``blocks`` of the mean time of ``calls`` calls, µs (the best block is
    the one least disturbed by the other processes on the shared cores)."""
    for _ in range(300):
        fn(x)
    times = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn(x)
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return min(times)


def ocp_solve_time(given: float | None) -> float | None:
    if given is not None:
        return given
    meta = Paths.tracked().clean("nominal") / "train_meta.parquet"
    if meta.exists():
        import pandas as pd

        df = pd.read_parquet(meta)
        if "solve_time" in df.columns:
            return float(df["solve_time"].median())
    return None


def main(ocp_s: float | None = None) -> str:
    torch.set_num_threads(1)
    cfg = compose([])
    window = ["model.rnn.mode=window", "model.lstm.mode=window"]
    cases = [("FNN 3×128", "fnn", []), ("RNN 2×128, window 10", "rnn", window),
             ("LSTM 2×128 + 2×128 head, window 10", "lstm", window),
             ("LSTM 2×128 + 2×128 head, window 5", "lstm", window + ["model.lstm.window=5"]),
             ("RNN 2×128, stateful", "rnn", ["model.rnn.mode=stateful"]),
             (STATEFUL_LSTM, "lstm", ["model.lstm.mode=stateful"])]
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((1, 6)) * np.array(SCALE_STD[:6])).astype(np.float64)
    rows, results = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, arch, over in cases:
            c = compose(over) if over else cfg
            net = network_from_config(c.model, arch, c.plant.i_max, seed=0)
            net.set_scaling(SCALE_MEAN[: net.n_features], SCALE_STD[: net.n_features])
            folder = Path(tmp) / f"{arch}{len(rows)}"
            save_policy(net, folder, arch)
            t = {}
            for backend in ("torch", "torchscript", "onnx"):
                p = load_policy(folder, backend=backend)
                p.reset(1)
                t[backend] = per_call_us(p.act, x)
            onnx = load_policy(folder, backend="onnx")
            if net.mode == "stateful":
                feat = np.zeros((1, net.n_features), np.float32)
                onnx.reset(1)

                def cell_step(_, p=onnx, feat=feat):
                    p.states = p.runner(feat, p.states)[1]  # state fed back, as act() does

                t["runner"] = per_call_us(cell_step, x)
            else:
                buf = np.zeros((1, net.window, net.n_features), np.float32)
                t["runner"] = per_call_us(lambda _, p=onnx, buf=buf: p.runner(buf), x)
            results[label] = t
            rows.append(f"| {label} | {t['torch']:.1f} | {t['torchscript']:.1f} | {t['onnx']:.1f} | "
                        f"{t['runner']:.1f} | **{t['torch'] / t['onnx']:.1f}×** |")
    fnn = results["FNN 3×128"]["onnx"]
    lstm_w = results["LSTM 2×128 + 2×128 head, window 10"]["onnx"]
    st = results[STATEFUL_LSTM]
    lstm = st["onnx"]
    ocp_s = ocp_solve_time(ocp_s)
    ocp_line = (f"The OCP it replaces: median solve {ocp_s:.3g} s (data/clean/nominal), "
                f"{ocp_s / (fnn * 1e-6):.3g}× the FNN step and {ocp_s / (lstm * 1e-6):.3g}× the stateful LSTM step."
                if ocp_s else "OCP solve time: not available here (no data/clean/nominal metadata; pass --ocp-solve-s).")
    md = "\n".join([
        "## Inference: single-sample control step (`python benchmarks/inference.py`)",
        "",
        machine_line(),
        "",
        "`policy.act(x)` with B = 1 and the window or recurrent state carried, µs per call (best of 9 blocks × "
        "1000 calls), one thread; thesis architectures, untrained. Baseline: PyTorch eager through the same Policy. "
        "\"ONNX runner\": the ONNX Runtime runner alone, state fed back (the wrapper's cost is the difference).",
        "",
        "| network | eager | TorchScript | ONNX Runtime | ONNX runner | ONNX vs eager |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"Goals: FNN ≤ 20 µs → {fnn:.1f} µs ({'met' if fnn <= 20 else 'missed'}); LSTM ≤ 50 µs → "
        f"{lstm:.1f} µs stateful on ONNX Runtime ({'met' if lstm <= 50 else 'missed'}; TorchScript "
        f"{st['torchscript']:.1f} µs, eager {st['torch']:.1f} µs), against {lstm_w:.1f} µs for the window-10 model "
        f"({lstm_w / lstm:.1f}×). Control period 10 ms = {1e4 / fnn:.0f}× the FNN step, {1e4 / lstm:.0f}× the "
        "stateful LSTM step. A window model re-runs the recurrence over the W steps each call, so its latency grows "
        "with W; the stateful cell runs one step (fused [x, h] gate matrix per layer, ONNX Runtime I/O binding to "
        "double-buffered states), whatever the history length. Eager stateful = `nn.LSTM` on one step, the "
        "training module itself (the reference, not a deployment path).",
        "",
        ocp_line,
    ])
    update_section("inference", md)
    print(md)
    return md


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ocp-solve-s", type=float, default=None, help="OCP solve time to compare with, s")
    main(ap.parse_args().ocp_solve_s)
