"""Closed-loop evaluation throughput: 500 trajectories × 400 steps per policy.

Every policy runs through :func:`rwip.evaluation.rollout` (the one rollout loop,
batched over trajectories, each on its own perturbed plant). The baseline is the same
rollout done one trajectory at a time in a Python loop, measured in the same run on a
subset and scaled to 500 (its cost per trajectory is constant). The MPC reference is
timed separately on a few trajectories (it is allowed to be slow).

The FNN is the trained ``models/fnn_nominal`` when it exists, else an untrained network
of the thesis's size (3 × 128 ReLU); the same for the LSTM (2 × 128 + head). Speed
does not depend on the weights.

Usage: ``python benchmarks/evaluation.py [--loop-traj 50] [--mpc-traj 2]``
(updates the ``evaluation`` section of reports/benchmarks.md).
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
from rwip.evaluation import RolloutSettings, rollout
from rwip.paths import Paths
from rwip.plant import Plant, PlantParams
from rwip.policies import ZeroPolicy, lqr_policy
from rwip.policies.exported import load_policy, save_policy
from rwip.policies.networks import network_from_config


def _problem(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Thesis-range initial states (§4.2.1) and changed-parameter plants (docs/errata.md E6)."""
    rng = np.random.default_rng(seed)
    x0 = np.column_stack([rng.uniform(-np.pi / 4, np.pi / 4, (n, 2)), rng.uniform(-5, 5, (n, 2)),
                          rng.uniform(-300, 300, (n, 2))])
    base = PlantParams()
    params = np.stack([base.perturbed(rng.uniform(0, 0.3), rng.uniform(0.8, 1.0), rng.uniform(0.8, 1.2), 0.31)
                       .to_vector() for _ in range(n)])
    return x0, params


def _network_policy(cfg, arch: str, name: str, backend: str, folder: Path):
    """The trained model ``name`` if present, else an untrained thesis-size network,
    exported through the training API and loaded with ``backend``."""
    trained = Paths.tracked().model(name)
    if (trained / "policy.json").exists():
        return load_policy(trained, backend=backend), "trained"
    out = folder / name
    if not (out / "policy.json").exists():
        net = network_from_config(cfg.model, arch, cfg.plant.i_max, seed=0)
        scale = torch.tensor([0.4, 0.4, 2.5, 2.5, 150.0, 150.0] + [1.5, 1.5] * (net.n_features > 6))
        net.set_scaling(torch.zeros(net.n_features), scale[: net.n_features])
        save_policy(net, out, name)
    return load_policy(out, backend=backend), "untrained"


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(n: int = 500, loop_traj: int = 50, mpc_traj: int = 2) -> str:
    cfg = compose(["plant.source=config"])
    if cfg.evaluate.torch_threads > 0:
        torch.set_num_threads(cfg.evaluate.torch_threads)  # as the evaluate stage does
    settings = RolloutSettings.from_config(cfg)
    plant = Plant()
    x0, params = _problem(n)
    lqr = lqr_policy(Plant(cfg.plant.params.to_params()), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, cfg.plant.i_max)
    rows: list[tuple[str, float, float | None]] = []
    notes = []
    with tempfile.TemporaryDirectory() as tmp:
        fnn, fnn_kind = _network_policy(cfg, "fnn", "fnn_nominal", "torch", Path(tmp))
        fnn_onnx, _ = _network_policy(cfg, "fnn", "fnn_nominal", "onnx", Path(tmp))
        lstm, lstm_kind = _network_policy(cfg, "lstm", "lstm_robust", "onnx", Path(tmp))
        policies = [("free (zero current)", ZeroPolicy()), ("LQR", lqr),
                    (f"FNN 3×128, PyTorch eager ({fnn_kind})", fnn),
                    (f"FNN 3×128, ONNX Runtime ({fnn_kind})", fnn_onnx),
                    (f"LSTM 2×128 {cfg.model.lstm.mode}, ONNX Runtime ({lstm_kind})", lstm)]
        rollout(lqr, x0[:2], params[:2], settings, plant)  # load the compiled batch maps once
        for label, pol in policies:
            batched = min(_timed(lambda: rollout(pol, x0, params, settings, plant)) for _ in range(2))
            looped = None
            if pol is fnn or pol is fnn_onnx or pol is lqr:
                sub = _timed(lambda: [rollout(pol, x0[i : i + 1], params[i : i + 1], settings, plant)
                                      for i in range(loop_traj)])
                looped = sub * n / loop_traj
            rows.append((label, batched, looped))
    mpc_line = _mpc(cfg, settings, plant, x0, params, mpc_traj)
    steps = settings.n_steps
    table = ["| policy | batched, 500 traj (s) | per-trajectory loop (s) | speed-up |", "|---|---|---|---|"]
    for label, b, lp in rows:
        table.append(f"| {label} | {b:.3f} | {'' if lp is None else f'{lp:.1f}'} | "
                     f"{'' if lp is None else f'**{lp / b:.0f}×**'} |")
    for runtime in ("PyTorch eager", "ONNX Runtime"):
        b, lp = next((b, lp) for label, b, lp in rows if label.startswith(f"FNN 3×128, {runtime}"))
        notes.append(f"Goal (issue 5), FNN on {runtime}: ≤ 1 s → {b:.2f} s; ≥ 50× vs the loop → {lp / b:.0f}×.")
    notes.append("The evaluate stage runs model folders on ONNX Runtime (`evaluate.backend`). Its batch-1 "
                 "calls are ~4× cheaper than eager PyTorch's, so its loop is bound by the plant step and the "
                 "ratio is lower; the batched times are the same.")
    md = "\n".join([
        "## Evaluation: closed-loop rollouts (`python benchmarks/evaluation.py`)",
        "",
        machine_line(),
        "",
        f"{n} trajectories × {steps} steps (RK4 at {settings.dt * 1e3:g} ms, speed limit and saturation on), "
        f"each on its own changed-parameter plant; torch threads: {torch.get_num_threads()} "
        f"(`evaluate.torch_threads`), ONNX Runtime 1 thread. The loop runs one "
        f"trajectory at a time through the same `rollout` ({loop_traj} measured, scaled to {n}).",
        "",
        *table,
        "",
        *notes,
        "",
        mpc_line,
    ])
    update_section("evaluation", md)
    return md


def _mpc(cfg, settings, plant, x0, params, n_traj: int) -> str:
    """MPC reference timing on ``n_traj`` trajectories (or why it was not measured)."""
    if n_traj <= 0:
        return "MPC: not measured (--mpc-traj 0)."
    try:
        from rwip.ocp import OcpProblem, build_solver
    except ImportError as exc:
        return f"MPC: not measured (OCP solver unavailable: {exc})."
    from rwip.policies.mpc import MpcPolicy

    problem = OcpProblem.from_config(cfg.ocp, horizon=cfg.evaluate.mpc.horizon)
    t0 = time.perf_counter()
    solver = build_solver(problem, cfg.ocp, max_cpu_time=cfg.evaluate.mpc.max_cpu_time)  # as the stage does
    build_s = time.perf_counter() - t0
    # Moderate initial states: the MPC's timing, not its region of attraction, is measured.
    xs = x0[:n_traj] * np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
    mpc = MpcPolicy(solver, params[:n_traj], cfg.evaluate.mpc.recompute_every)
    wall = _timed(lambda: rollout(mpc, xs, params[:n_traj], settings, plant))
    t = mpc.timing()
    per_traj = wall / n_traj
    return (f"MPC ({cfg.evaluate.mpc.horizon:g} s horizon, {problem.n_steps} intervals, re-solve every "
            f"{cfg.evaluate.mpc.recompute_every} step, solver `{cfg.ocp.solver}`): {per_traj:.1f} s per "
            f"{settings.n_steps}-step trajectory ({n_traj} measured; {t['n_solves']} solves, "
            f"{t['n_failed']} not converged; solve time mean {t['solve_time_mean_s'] * 1e3:.1f} ms, "
            f"median {t['solve_time_median_s'] * 1e3:.1f} ms, max {t['solve_time_max_s'] * 1e3:.0f} ms; "
            f"solver build {build_s:.1f} s). 500 trajectories would take about {per_traj * 500 / 60:.0f} min "
            f"on one core, against the FNN's < 1 s for all 500.")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--loop-traj", type=int, default=50)
    ap.add_argument("--mpc-traj", type=int, default=2)
    a = ap.parse_args()
    print(main(a.n, a.loop_traj, a.mpc_traj))
