"""Closed-loop evaluation of any Policy: rollouts, success criterion, costs, statistics.

Light to import (no matplotlib, torch or the OCP solver). The success criterion and the
cost it scores with are :mod:`rwip.criteria`, one floor below. The whole stage is
:func:`rwip.evaluation.run.run_evaluation`.
"""

from rwip.evaluation.data import TestSet, load_test_set
from rwip.evaluation.rollout import RolloutSettings, evaluate_policy, rollout, score
from rwip.evaluation.stats import ratio_summary, wilson_interval

__all__ = [
    "TestSet", "load_test_set", "RolloutSettings", "rollout", "score", "evaluate_policy",
    "wilson_interval", "ratio_summary",
]
