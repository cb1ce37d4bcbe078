"""MPC reference episodes: one process (the baseline) against the Dask workers the stages use.

The evaluate stage runs ``evaluate.mpc.n_traj`` MPC episodes per test set and the
robustness stage ``robustness.mpc.random_n`` (thesis: 20 + 20 and 10 + 10, 400 solves
of the 1 s MPC each); everything else they roll out costs seconds. Both stages now give
each episode to a Dask worker (:mod:`rwip.evaluation.mpc`). This measures, on the same
episodes in one run:

* baseline: every episode one after another in this process (``client=None``), which is
  what a single core does and what the stages did before;
* workers: the same episodes on a ``parallel``-configured LocalCluster (one worker per
  core by default), cluster start included;

and checks that both give bitwise the same rollouts. States: the first ``--n`` of the
``nominal`` and ``perturbed`` sets as the generate stage draws them, on their plants.

Usage: ``python benchmarks/mpc.py [--n 4]`` (updates the ``mpc`` section of
reports/benchmarks.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rwip.benchmarking import machine_line, update_section
from rwip.config import compose
from rwip.evaluation.mpc import mpc_client, mpc_rollout, mpc_solver, mpc_spec
from rwip.evaluation.rollout import RolloutSettings
from rwip.ocp.sampling import sample_trajectory


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4, help="episodes of each set")
    ap.add_argument("--no-write", action="store_true", help="print only, leave reports/benchmarks.md")
    args = ap.parse_args()

    cfg = compose(["plant.source=config"])
    nominal, h = cfg.plant.params.to_params(), cfg.plant.mass_holder_height
    samples = [sample_trajectory(cfg.sampling, s, i, nominal, h) for s in ("nominal", "perturbed") for i in range(args.n)]
    x0 = np.stack([s.x0 for s in samples])
    params = np.stack([np.asarray(s.params, dtype=float) for s in samples])
    settings = RolloutSettings.from_config(cfg)
    spec = mpc_spec(cfg)
    t0 = time.perf_counter()
    mpc_solver(spec).warm()  # compiled before either run is timed
    build_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    here, t_here = mpc_rollout(spec, x0, params, settings, None)
    base_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with mpc_client(cfg.parallel, len(x0)) as client:
        workers = 1 if client is None else len(client.scheduler_info()["workers"])
        there, _ = mpc_rollout(spec, x0, params, settings, client)
    par_s = time.perf_counter() - t0
    same = all(np.array_equal(getattr(here, f), getattr(there, f)) for f in ("x", "u", "u_cmd", "speed_limited"))

    b = len(x0)
    md = "\n".join([
        "## MPC reference episodes: one process against the stages' Dask workers (`python benchmarks/mpc.py`)", "",
        machine_line(), "",
        f"The thesis MPC (`evaluate.mpc`: {cfg.evaluate.mpc.horizon} s horizon, re-solved every "
        f"{cfg.evaluate.mpc.recompute_every} step(s), {settings.n_steps} steps an episode) on the first {args.n} "
        f"nominal and {args.n} perturbed states of the generate stage's draws; solver built and compiled before "
        f"timing ({build_s:.1f} s). Workers: `parallel` (a LocalCluster, its start included).", "",
        "| run | episodes | wall (s) | per episode (s) | speed-up |",
        "|---|---|---|---|---|",
        f"| baseline: one process, one episode after another | {b} | {base_s:.1f} | {base_s / b:.2f} | 1.0× |",
        f"| {workers} Dask worker(s), an episode per task | {b} | {par_s:.1f} | {par_s / b:.2f} | "
        f"**{base_s / par_s:.2f}×** |", "",
        f"Rollouts bitwise equal: **{'yes' if same else 'NO'}**; {t_here['n_solves']} solves, "
        f"{t_here['n_failed']} not converged, median {t_here['solve_time_median_s'] * 1e3:.1f} ms a solve. "
        f"At thesis scale the evaluate stage runs 40 episodes and the robustness stage 20, so the speed-up applies "
        f"to nearly all of their time (docs/evaluation.md).",
    ])
    print(md)
    if not args.no_write:
        print("updated", update_section("mpc", md))
    if not same:
        raise SystemExit("the two runs differ")


if __name__ == "__main__":
    main()
