"""How often the OCP expert itself settles, by horizon, against the achievable ceiling.

    python scripts/expert_horizon.py --n 100 --experts 4 4:lqr 6:lqr 4:lqr:box 4:lqr:q20 [--set perturbed] [--plant config]

For the first ``--n`` states of a random-protocol set (``conf/robustness``: unfiltered,
uniform in the sampling box, each on its own plant) it solves the data's OCP for each
expert — ``H`` (horizon H s, the thesis's cost), ``H:lqr`` (horizon H s, the final
state weighted by the plant's own Riccati cost-to-go, ``ocp.terminal=lqr``), either with
``:box`` (the success criterion's final window imposed as bounds, as the ceiling does,
tightened by ``robustness.ceiling.tighten``; H = ``ocp.horizon`` only), either with ``:qF`` (the
expert optimises ``ocp.expert_Q`` = Q with the weights of the angles and their rates times F;
without it the thesis's own weights, whatever ``ocp.expert_Q`` says; the reported cost
stays the thesis's) — keeps the first ``ocp.horizon`` seconds
of the optimum (what data generation would imitate), and checks the success criterion
on that part's final window. The nominal plant is the identified one
(``data/identify/plant.yaml``, as the pipeline uses it) unless ``--plant config`` (the
CAD values of ``conf/plant``): changed plants are scaled from it, so the choice matters
(the identified k2 is 4 % softer).
The ceiling (the window-constrained OCP, ``rwip.evaluation.ceiling``) is solved on the
same states. Printed per expert: the settled fraction with its Wilson interval, the
agreement with the ceiling's verdicts, the thesis's cost of the kept part against the
ceiling's optimum (median over the states both settle) and the median solve time. This measures the
expert the networks imitate, not a network.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rwip.config import compose
from rwip.criteria import is_success, trajectory_cost
from rwip.evaluation.ceiling import ceiling_spec, select_states, solve_ceiling_shard
from rwip.evaluation.protocols import random_groups
from rwip.evaluation.stats import wilson_interval
from rwip.ocp import OcpProblem, build_solver


def main(n: int, experts: list[str], set_name: str, plant: str, overrides: list[str]) -> None:
    from rwip.config import load_plant_params
    from rwip.paths import Paths

    cfg = compose([*(["plant.source=config"] if plant == "config" else []), f"robustness.random.n={n}",
                   f"robustness.ceiling.random_n={n}", *overrides])
    nominal = load_plant_params(cfg, Paths.tracked())
    group = next(g for g in random_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
                 if g.name == set_name)
    spec = ceiling_spec(cfg, [group])
    _, _, ceiling = solve_ceiling_shard(0, spec.problem, spec.solver, spec.box, spec.criterion,
                                        select_states([group], n, 0))
    ach = ceiling["achievable"].to_numpy(bool)
    lo, hi = wilson_interval(int(ach.sum()), n)
    print(f"{set_name}, {n} unfiltered random states: ceiling {ach.mean():.1%} [{lo:.1%}, {hi:.1%}], "
          f"solve time median {ceiling['solve_time'].median():.2f} s")
    keep = cfg.ocp.n_steps
    for expert in experts:
        parts = expert.split(":")
        h = float(parts[0])
        terminal = "lqr" if "lqr" in parts[1:] else "none"
        boxed = "box" in parts[1:]
        scale = next((float(t[1:]) for t in parts[1:] if t.startswith("q")), None)
        q = cfg.ocp.Q
        expert_q = None if scale is None else tuple([v * scale for v in q[:4]] + list(q[4:]))
        problem = OcpProblem.from_config(cfg.ocp, horizon=h, terminal=terminal, expert_Q=expert_q)
        solver = build_solver(problem, cfg.ocp)
        if boxed and abs(h - cfg.ocp.horizon) > 1e-9:
            raise SystemExit(f"{expert}: the window box is the final window of the horizon; use H = {cfg.ocp.horizon:g}")
        box = spec.box
        ok, times, conv, costs = [], [], [], []
        for x0, p in zip(group.x0, group.params):
            t0 = time.perf_counter()
            res = solver.solve(x0, p, box=box if boxed else None)
            times.append(time.perf_counter() - t0)
            conv.append(res.success)
            ok.append(bool(is_success(res.x[: keep + 1], cfg.ocp.dt, cfg.evaluate.success)))
            costs.append(trajectory_cost(res.x[: keep + 1], res.u[:keep], cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt))
        ok = np.array(ok)
        both = ok & ach
        ratio = np.asarray(costs)[both] / ceiling["cost"].to_numpy(float)[both]
        lo, hi = wilson_interval(int(ok.sum()), n)
        agree = float((ok == ach).mean())
        weights = "" if scale is None else f", expert_Q = Q x {scale:g} on the angles and rates"
        print(f"horizon {h:g} s, terminal {problem.terminal}{', window box' if boxed else ''}{weights} "
              f"(first {cfg.ocp.horizon:g} s kept): settles {ok.mean():.1%} [{lo:.1%}, {hi:.1%}], "
              f"agrees with the ceiling on {agree:.1%} of states, settles where not achievable: "
              f"{int((ok & ~ach).sum())}, converged {np.mean(conv):.1%}, thesis cost / ceiling's median "
              f"{np.median(ratio) if len(ratio) else float('nan'):.4f}, solve time median {np.median(times):.2f} s "
              f"p90 {np.percentile(times, 90):.2f} s")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--experts", nargs="+", default=["4", "4:lqr", "6:lqr", "4:lqr:box"],
                    help="H (horizon in s), H:lqr (with the Riccati terminal weight), either with :box "
                         "and/or :qF (angle and rate weights x F, ocp.expert_Q)")
    ap.add_argument("--set", default="perturbed", choices=["nominal", "perturbed"])
    ap.add_argument("--plant", default="identified", choices=["identified", "config"],
                    help="nominal plant: data/identify/plant.yaml (the pipeline's) or conf/plant's CAD values")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. sampling.seed=1")
    a = ap.parse_args()
    main(a.n, a.experts, a.set, a.plant, a.overrides)
