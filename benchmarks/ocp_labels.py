"""Aggregation labels: the expert solved along closed-loop rollouts, warm-started from the
previous label's plan, by ``ipopt_gn`` (the baseline: how labels are solved) and by
``sqp_hpipm`` on the same states.

A label of ``train.aggregate`` is the expert's optimum from a visited state, started from
the same rollout's previous plan shifted by ``label_every`` steps
(:func:`rwip.training.aggregate.label_rollouts`). An SQP profits from a good primal
start far more than an interior point, so this is where ``sqp_hpipm`` should be at its
best. Rollouts: round 1 of ``lstm_robust``'s draws (initial states in the sampling box,
plants from ``train.aggregate.plants``), closed by the nominal LQR, or by an exported
network with ``--model`` (what the round rolls out). Each label is solved as the round
does, with the window box and the unboxed fallback (:func:`rwip.ocp.generate.solve_expert`).

Reported: CPU time of this process per label (total, median, p90), iterations, labels
handed to a fallback, and agreement with the baseline's labels (first current and cost).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/ocp_labels.py [--rollouts 12] [--model models/lstm_robust]``
(updates the ``ocp_labels`` section of reports/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from rwip.benchmarking import machine_line, update_section  # noqa: E402
from rwip.config import compose  # noqa: E402
from rwip.evaluation.rollout import RolloutSettings, rollout  # noqa: E402
from rwip.ocp import OcpProblem  # noqa: E402
from rwip.ocp.generate import expert_box, solve_expert  # noqa: E402
from rwip.ocp.solver import cached_solver, solver_settings  # noqa: E402
from rwip.policies.builtin import BuiltinPolicies  # noqa: E402
from rwip.policies.mpc import shift_plan  # noqa: E402
from rwip.training.aggregate import draw_rollouts, label_steps  # noqa: E402


def label_along(solver, x: np.ndarray, params: np.ndarray, every: int, box) -> pd.DataFrame:
    """Solve every ``every``-th state of each rollout as the round does; one row per label."""
    rows = []
    for b in range(x.shape[0]):
        plan = None
        for k in label_steps(x.shape[1] - 1, every):
            guess = None if plan is None else shift_plan(plan[0], plan[1], every, x[b, k])
            c0 = time.process_time()
            res, boxed = solve_expert(solver, x[b, k], params[b], box, guess=guess)
            rows.append({"b": b, "k": int(k), "cpu_s": time.process_time() - c0, "iterations": res.iterations,
                         "success": res.success, "fallback": res.fallback, "boxed": boxed, "warm": plan is not None,
                         "cost": res.cost, "u1": res.u[0, 0], "u2": res.u[0, 1]})
            plan = (res.x, res.u) if res.success else None
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rollouts", type=int, default=12)
    ap.add_argument("--model", default=None, help="an exported policy folder to roll out (default: the nominal LQR)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    cfg = compose(["plant.source=config"])
    problem = OcpProblem.from_config(cfg.ocp)
    box = expert_box(cfg)
    nominal = cfg.plant.params.to_params()
    agg = cfg.train.aggregate
    x0, params, _ = draw_rollouts(agg, cfg.sampling, nominal, cfg.plant.mass_holder_height, "lstm_robust", 1,
                                  range(args.rollouts))
    if args.model:
        from rwip.policies.exported import load_policy

        policy, closed_by = load_policy(args.model, name="model"), f"`{args.model}`"
    else:
        policy = BuiltinPolicies(cfg.plant.i_max, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, nominal).lqr()
        closed_by = "the nominal LQR"
    x = rollout(policy, x0, params, RolloutSettings.from_config(cfg)).x

    runs = {}
    for name in ("ipopt_gn", "sqp_hpipm"):
        solver = cached_solver(problem, **solver_settings(cfg.ocp, solver=name))
        solver.warm()
        runs[name] = label_along(solver, x, params, agg.label_every, box)

    base = runs["ipopt_gn"]
    lines = [
        "## Aggregation labels: warm-started expert solves, `ipopt_gn` against `sqp_hpipm` "
        "(`python benchmarks/ocp_labels.py`)", "", machine_line(), "",
        f"{args.rollouts} rollouts of `lstm_robust`'s round-1 draws (plants from `train.aggregate.plants`), closed by "
        f"{closed_by}; every {agg.label_every}th state labelled as the round does (window box, unboxed fallback), "
        f"each started from the previous label's plan shifted (the first of a rollout from the LQR guess). CPU "
        f"time of this process; the same states for both solvers.", "",
        "| solver | labels | CPU total (s) | vs `ipopt_gn` | median warm / cold (s) | p90 (s) | iterations median (warm) "
        "| fallbacks | converged | max \\|Δu₀\\| (A) | median rel. cost diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, df in runs.items():
        both = df.success & base.success
        du = np.abs(df[["u1", "u2"]].to_numpy() - base[["u1", "u2"]].to_numpy())[both.to_numpy()]
        rel = (np.abs(df.cost - base.cost) / base.cost)[both]
        lines.append(
            f"| `{name}` | {len(df)} | {df.cpu_s.sum():.1f} | {df.cpu_s.sum() / base.cpu_s.sum():.2f}× | "
            f"{df.cpu_s[df.warm].median():.3f} / {df.cpu_s[~df.warm].median():.3f} | {df.cpu_s.quantile(0.9):.3f} | "
            f"{df.iterations[df.warm].median():.0f} | {int(df.fallback.sum())} | {df.success.mean():.1%} | "
            f"{du.max(initial=0.0):.1e} | {rel.median():.1e} |")
    sqp = runs["sqp_hpipm"]
    plain = sqp.warm & ~sqp.fallback
    lines += ["", f"`sqp_hpipm` without a fallback: {int(plain.sum())} warm labels, median "
              f"{sqp.iterations[plain].median():.0f} SQP iterations (p90 {sqp.iterations[plain].quantile(0.9):.0f}), "
              f"{(sqp.cpu_s[plain] / sqp.iterations[plain]).median() * 1e3:.1f} ms an iteration against "
              f"`ipopt_gn`'s {(base.cpu_s[base.warm & ~base.fallback] / base.iterations[base.warm & ~base.fallback]).median() * 1e3:.1f} ms."]
    md = "\n".join(lines)
    print(md)
    if not args.no_write:
        print("updated", update_section("ocp_labels", md))


if __name__ == "__main__":
    main()
