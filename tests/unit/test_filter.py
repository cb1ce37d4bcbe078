"""Filter rules and the train/test split, on constructed data with known verdicts."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rwip.config import compose
from rwip.criteria import window_ok
from rwip.data.filtering import apply_rules, settled
from rwip.data.split import split_ids
from rwip.errors import ConfigError


@pytest.fixture(scope="module")
def flt():
    return compose([]).filter


def _meta(success, viol, cost):
    return pd.DataFrame({"traj_id": np.arange(len(cost)), "success": success,
                         "constraint_violation": viol, "cost": cost})


def test_each_rule_rejects_what_it_should_and_counts_add_up(flt):
    n = 20
    success = np.ones(n, bool)
    viol = np.full(n, 1e-7)
    cost = np.exp(np.linspace(8.0, 8.4, n))  # log-costs spread over 0.4
    flags = np.ones(n, bool)
    success[0] = False                         # non-converged
    viol[1] = 1e-2                             # violates the dynamics
    flags[2] = flags[3] = False                # not settled
    cost[4] = cost[5] = 1e6                    # far outliers (log 13.8 vs ~8.2)
    flags[0] = False                           # fails two rules: counted once, by the first
    res = apply_rules(_meta(success, viol, cost), flags, flt)
    assert res.keep.tolist() == [i not in (0, 1, 2, 3, 4, 5) for i in range(n)]
    t = res.table.set_index("rule")
    assert t.loc["converged", "rejected"] == 1 and t.loc["constraints", "rejected"] == 1
    assert t.loc["final", "rejected"] == 2 and t.loc["cost_outlier", "rejected"] == 2
    assert t.loc["final", "failed_alone"] == 3
    assert t["remaining"].tolist() == [19, 18, 16, 14]


def test_rules_can_be_disabled():
    flt = compose(["filter.require_converged=false", "filter.cost_outlier_mad=null"]).filter
    cost = np.array([1.0, 1.0, 1.0, 1e9])
    res = apply_rules(_meta([False, True, True, True], [0.0] * 4, cost), np.ones(4, bool), flt)
    assert res.keep.all()
    assert not res.table.set_index("rule").loc["cost_outlier", "enabled"]


def test_final_rule_is_the_evaluation_success_window(flt):
    dt = 0.01
    t = np.arange(401) * dt
    x = np.zeros((3, 401, 6))
    x[0, :, 0] = 0.5 * np.exp(-3 * t)          # settles well before the last 0.5 s
    x[1, :, 1] = 0.5 * np.exp(-0.5 * t)        # still 0.07 rad at 4 s: not settled
    x[2, :, 0] = 0.5 * np.exp(-3 * t)
    x[2, -1, 3] = 0.2                          # one fast sample in the window
    flags = settled(x, dt, flt.final)
    assert flags.tolist() == [True, False, False]
    f = flt.final
    assert np.array_equal(flags, window_ok(x, dt, f.window, f.theta_max, f.thetadot_max))


def test_split_is_seeded_disjoint_and_complete():
    ids = np.arange(0, 200, 3)
    tr, te = split_ids(ids, 10, seed=7)
    tr2, te2 = split_ids(ids[::-1], 10, seed=7)
    assert np.array_equal(te, te2) and np.array_equal(tr, tr2)
    assert len(te) == 10 and not set(tr) & set(te) and set(tr) | set(te) == set(ids)
    assert not np.array_equal(te, split_ids(ids, 10, seed=8)[1])
    with pytest.raises(ConfigError, match="filter.test_size"):
        split_ids(ids[:5], 5, seed=7)
