"""Paired comparison of policies taken from several robustness runs on the same states.

    python scripts/compare_robustness.py RESULTS:POLICY[:ALIAS] RESULTS:POLICY[:ALIAS] ...
        [--cell m0.30_k0.80 ...] [--ceiling RESULTS]

Each argument names a ``results.parquet`` written by the robustness stage
(``reports/robustness/results.parquet``, or a run by hand's copy) and one policy in it.
Runs made with the same ``robustness`` configuration share their states (the protocols
are drawn from ``robustness.seed``), so policies evaluated in different runs compare
state by state. For the random protocol's changed-parameter set, the map cells inside
the training box, those outside it, and each ``--cell`` (a map cell's name or its
prefix), this prints each policy's success and the exact McNemar test of every pair on
those states (:func:`rwip.evaluation.stats.mcnemar_exact`). It ends with the mean
J/J_ceiling over each policy's random-state successes. A run by hand made without the
ceiling (``robustness.ceiling.random_n=0``) has no ceiling costs: ``--ceiling`` names
the run whose ceiling costs to use (the same states).
"""

from __future__ import annotations

import argparse
import itertools

import pandas as pd

from rwip.evaluation.protocols import KEY_COLUMNS
from rwip.evaluation.robustness import attach_ceiling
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


def compare(title: str, rows: pd.DataFrame) -> None:
    """Success of each policy on ``rows``' states and the exact McNemar test of every pair."""
    wide = rows.pivot_table(index=list(KEY_COLUMNS), columns="policy", values="success", aggfunc="first")
    if wide.empty:
        raise SystemExit(f"{title}: no such states in these runs")
    if wide.isna().any().any():
        raise SystemExit(f"{title}: the runs do not share their states (different robustness configurations?)")
    print(f"{title} ({len(wide)} states):")
    for name in wide.columns:
        print(f"  {name}: {100 * wide[name].mean():.1f} %")
    for a, b in itertools.combinations(wide.columns, 2):
        t = mcnemar_exact(wide[a].to_numpy(bool), wide[b].to_numpy(bool))
        print(f"  {a} vs {b}: {t['a_only']} / {t['b_only']} discordant, p = {t['p_value']:.2g}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("specs", nargs="+", help="RESULTS:POLICY[:ALIAS]")
    parser.add_argument("--cell", action="append", default=[], help="a map cell (or its name's prefix) to compare on")
    parser.add_argument("--ceiling", help="results.parquet whose ceiling costs to use for J/J_ceiling")
    args = parser.parse_args()
    res = load(args.specs)
    if args.ceiling:
        # The ceiling's verdicts and costs as the robustness stage joins them, from a run that has them.
        taken = ["verdict", "achievable", "cost_ceiling", "ceiling_solved", "cost_ratio"]
        ceiling = (pd.read_parquet(args.ceiling, columns=[*KEY_COLUMNS, "verdict", "achievable", "cost_ceiling"])
                   .drop_duplicates(list(KEY_COLUMNS)).rename(columns={"cost_ceiling": "cost"}))
        res = attach_ceiling(res.drop(columns=taken, errors="ignore"), ceiling)
    rnd = res[(res["protocol"] == "random") & (res["group"] == "perturbed")]
    compare("random protocol, changed parameters", rnd)
    grid = res[res["protocol"] == "map"]
    compare("map cells inside the training box", grid[grid["in_box"]])
    compare("map cells outside the training box", grid[~grid["in_box"]])
    for cell in args.cell:
        compare(f"map cell {cell}", grid[grid["group"].str.startswith(cell)])
    ok = rnd[rnd["success"]]
    print("J/J_ceiling mean over random-state successes:", ok.groupby("policy")["cost_ratio"].mean().round(3).to_dict())


if __name__ == "__main__":
    main()
