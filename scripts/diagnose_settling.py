"""Why a policy fails the success criterion: by angle or by rate, and by how much.

    python scripts/diagnose_settling.py lstm_robust fnn_nominal models/other/policy.onnx

Run in a project whose `params.yaml`, test sets and models are in place (after
`dvc repro evaluate`). Each argument is a policy name as `evaluate.policies` takes it
(`mpc` included: its episodes run one after another here, each exactly as the stage runs
it on a worker) or any exported model path (as `evaluate.extra_policies` takes). For
every test set it re-runs the closed loop exactly as the `evaluate` stage does and
prints, over the criterion's final window, the settled fraction, the fraction failing by
angle and by rate, the median of the largest |θ| and |θ̇| (rad, rad/s), and the mean
settling margin that `train.select.by=closed_loop` ranks epochs by
(rwip.training.selection).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import yaml

from rwip.config.schema import validate
from rwip.criteria import settling_margin, window_ok, window_peaks
from rwip.evaluation.mpc import mpc_rollout
from rwip.evaluation.policies import PolicyFactory
from rwip.evaluation.rollout import RolloutSettings, rollout
from rwip.evaluation.run import load_sets
from rwip.paths import Paths
from rwip.plant import Plant
from rwip.training.selection import MARGIN_CAP


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="model names or exported model paths")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = validate(yaml.safe_load(args.params.read_text()))
    root = args.params.resolve().parent
    paths, plant = Paths(root, root), Plant()
    settings = RolloutSettings.from_config(cfg)
    crit = cfg.evaluate.success
    factory = PolicyFactory(cfg, paths, plant)
    sets = load_sets(cfg, paths)
    for name in args.policies:
        for set_name, test_set in sets.items():
            if name == "mpc":
                ts = test_set.head(min(cfg.evaluate.mpc.n_traj, len(test_set)))
                x = mpc_rollout(factory.mpc_spec(), ts.x0, ts.params, settings)[0].x if len(ts) else None
            else:
                if Path(name).exists():
                    policy, ts = factory.extra(name, Path(name).stem), test_set
                else:
                    policy, ts = factory.build(name, test_set)
                x = rollout(policy, ts.x0, ts.params, settings, plant).x
            if x is None:
                print(f"{name} on {set_name}: no episodes (evaluate.mpc.n_traj = 0)")
                continue
            settled = window_ok(x, settings.dt, crit.window, crit.theta_max, crit.thetadot_max)
            theta, rate = window_peaks(x, settings.dt, crit.window)
            print(f"{name} on {set_name}: settled {settled.mean():.1%}, by angle {(theta > crit.theta_max).mean():.1%}, "
                  f"by rate {(rate > crit.thetadot_max).mean():.1%}; median max|θ| {np.median(theta):.4f} rad, "
                  f"median max|θ̇| {np.median(rate):.4f} rad/s, mean settling margin "
                  f"{np.minimum(settling_margin(x, settings.dt, crit), MARGIN_CAP).mean():.3f}")


if __name__ == "__main__":
    main()
