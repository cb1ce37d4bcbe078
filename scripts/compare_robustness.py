"""Paired comparison of policies taken from several robustness runs on the same states.

    python scripts/compare_robustness.py RESULTS:POLICY[:ALIAS] RESULTS:POLICY[:ALIAS] ...

Each argument names a ``results.parquet`` written by the robustness stage
(``reports/robustness/results.parquet``, or a run by hand's copy) and one policy in it.
Runs made with the same ``robustness`` configuration share their states (the protocols
are drawn from ``robustness.seed``), so policies evaluated in different runs compare
state by state: this prints each policy's success on the random protocol's
changed-parameter set, the exact McNemar test of every pair on those states
(:func:`rwip.evaluation.stats.mcnemar_exact`), the pooled success over the map cells
inside the training box, and the mean J/J_ceiling over each policy's successes.
"""

from __future__ import annotations

import argparse
import itertools

import pandas as pd

from rwip.evaluation.protocols import KEY_COLUMNS
from rwip.evaluation.stats import mcnemar_exact


def load(specs: list[str]) -> pd.DataFrame:
    frames = []
    for spec in specs:
        path, policy, *alias = spec.split(":")
        df = pd.read_parquet(path)
        part = df[df["policy"] == policy].copy()
        if part.empty:
            raise SystemExit(f"{path}: no rows of policy {policy!r} (it has {sorted(df['policy'].unique())})")
        part["policy"] = alias[0] if alias else policy
        frames.append(part)
    return pd.concat(frames, ignore_index=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("specs", nargs="+", help="RESULTS:POLICY[:ALIAS]")
    args = parser.parse_args()
    res = load(args.specs)
    rnd = res[(res["protocol"] == "random") & (res["group"] == "perturbed")]
    wide = rnd.pivot_table(index=list(KEY_COLUMNS), columns="policy", values="success", aggfunc="first")
    if wide.isna().any().any():
        raise SystemExit("the runs do not share their random states (different robustness configurations?)")
    names = list(wide.columns)
    print(f"random protocol, changed parameters ({len(wide)} states):")
    for name in names:
        print(f"  {name}: {100 * wide[name].mean():.1f} %")
    for a, b in itertools.combinations(names, 2):
        t = mcnemar_exact(wide[a].to_numpy(bool), wide[b].to_numpy(bool))
        print(f"  {a} vs {b}: {t['a_only']} / {t['b_only']} discordant, p = {t['p_value']:.2g}")
    in_box = res[(res["protocol"] == "map") & res["in_box"]]
    print("map cells inside the training box:",
          {k: f"{100 * v:.1f} %" for k, v in in_box.groupby("policy")["success"].mean().items()})
    ok = rnd[rnd["success"]]
    print("J/J_ceiling mean over successes:", ok.groupby("policy")["cost_ratio"].mean().round(3).to_dict())


if __name__ == "__main__":
    main()
