"""Robustness benchmark throughput: the whole parameter map through every policy.

The map of ``conf/robustness`` (30 cells × 200 states by default) rolled out by six
policies — free, the nominal LQR, the oracle LQR (one design per cell), and the three
networks (trained ``models/<name>`` when present, else untrained networks of the
configured size: speed does not depend on the weights) — one batch per map cell, as
:func:`rwip.evaluation.robustness.run_policies` runs them. The baseline, measured in the
same run, rolls the whole map out as one batch of 6000 states (the obvious alternative,
and slower for the recurrent networks). The ceiling's window-constrained OCP solves are timed
separately on a few states per cell kind (they run once per configuration, in the
``ceiling`` stage, not per policy).

Usage: ``python benchmarks/robustness.py [--ceiling-states 3]`` (updates the
``robustness`` section of reports/benchmarks.md).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluation import _network_policy  # noqa: E402  (the same model choice as benchmarks/evaluation.py)

from rwip.benchmarking import machine_line, update_section  # noqa: E402
from rwip.config import compose  # noqa: E402
from rwip.evaluation import RolloutSettings, rollout  # noqa: E402
from rwip.evaluation.ceiling import ceiling_spec, select_states, solve_ceiling_shard  # noqa: E402
from rwip.evaluation.protocols import map_groups  # noqa: E402
from rwip.evaluation.robustness import concat_groups  # noqa: E402
from rwip.plant import Plant  # noqa: E402
from rwip.policies import ZeroPolicy, lqr_policy  # noqa: E402
from rwip.policies.base import plant_lqr_policy  # noqa: E402


def main(ceiling_states: int = 3) -> str:
    cfg = compose(["plant.source=config"])
    if cfg.evaluate.torch_threads > 0:
        torch.set_num_threads(cfg.evaluate.torch_threads)
    settings = RolloutSettings.from_config(cfg)
    plant = Plant()
    nominal = cfg.plant.params.to_params()
    cells = map_groups(cfg.robustness, cfg.sampling, nominal, cfg.plant.mass_holder_height)
    batch = concat_groups(cells)
    n_states = len(batch)

    def builders(tmp: Path):
        nets = {name: _network_policy(cfg, arch, name, cfg.evaluate.backend, tmp)[0]
                for arch, name in (("fnn", "fnn_nominal"), ("rnn", "rnn_nominal"), ("lstm", "lstm_robust"))}
        lqr = lqr_policy(Plant(nominal), cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt, cfg.plant.i_max)
        return [("free", lambda g: ZeroPolicy()), ("lqr (nominal)", lambda g: lqr),
                ("lqr_true (per cell)", lambda g: plant_lqr_policy(plant, g.params, cfg.ocp.Q, cfg.ocp.R, cfg.ocp.dt,
                                                                   cfg.plant.i_max)),
                *((name, (lambda g, p=p: p)) for name, p in nets.items())]

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        policies = builders(Path(tmp))
        rollout(ZeroPolicy(), batch.x0[:2], batch.params[:2], settings, plant)  # load compiled maps once
        for label, make in policies:
            t0 = time.perf_counter()
            rollout(make(batch), batch.x0, batch.params, settings, plant)
            one = time.perf_counter() - t0
            t0 = time.perf_counter()
            for g in cells:
                rollout(make(g), g.x0, g.params, settings, plant)
            per_cell = time.perf_counter() - t0
            rows.append((label, one, per_cell))
    total_one = sum(r[1] for r in rows)
    total_cells = sum(r[2] for r in rows)
    table = ["| policy | per-cell batches, as the stage (s) | baseline: one batch of all (s) | speed-up |",
             "|---|---|---|---|"]
    table += [f"| {label} | {b:.2f} | {a:.2f} | {a / b:.2f}× |" for label, a, b in rows]
    table.append(f"| **all {len(rows)}** | **{total_cells:.1f}** | {total_one:.1f} | {total_one / total_cells:.2f}× |")

    spec = ceiling_spec(cfg, cells)
    picks = [g for g in cells if (g.cell["mass_frac"], g.cell["spring_scale"]) in ((0.0, 1.0), (0.3, 0.8), (0.6, 0.6))]
    timing = []
    for g in picks:
        states = select_states([g], 0, ceiling_states)
        t0 = time.perf_counter()
        _, _, meta = solve_ceiling_shard(0, spec.problem, spec.solver, spec.box, spec.criterion, states)
        timing.append(f"{g.name}: {(time.perf_counter() - t0) / len(states):.2f} s per state "
                      f"({', '.join(meta['verdict'])})")
    md = "\n".join([
        "## Robustness benchmark: the parameter map (`python benchmarks/robustness.py`)",
        "",
        machine_line(),
        "",
        f"{len(cells)} cells × {cfg.robustness.map.n} states = {n_states} rollouts of {settings.n_steps} steps per "
        f"policy (RK4 at {settings.dt * 1e3:g} ms, saturation and speed limit on), networks on "
        f"`{cfg.evaluate.backend}`, torch threads {torch.get_num_threads()}. Baseline: the same rollouts, one batch "
        "for the whole map, measured in the same run.",
        "",
        *table,
        "",
        f"Goal (issue 12): the whole map, six policies, ≤ 60 s on 2 cores without the ceiling → {total_cells:.1f} s "
        "(one process; the stage runs the policies one after another).",
        "",
        "Ceiling (window-constrained OCP, solved once per configuration by the `ceiling` stage, on Dask), "
        f"{ceiling_states} states per cell, one core: " + "; ".join(timing) + ". The stage's own `metrics.json` "
        "gives the median and total at the configured size.",
    ])
    update_section("robustness", md)
    return md


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ceiling-states", type=int, default=3)
    a = ap.parse_args()
    print(main(a.ceiling_states))
