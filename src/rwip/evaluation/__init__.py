"""Closed-loop evaluation of any Policy: rollouts, success criterion, costs, statistics.

Light to import (no matplotlib, torch or the OCP solver): the filter stage reuses
:mod:`rwip.evaluation.success`. The whole stage is :func:`rwip.evaluation.run.run_evaluation`.
"""

from rwip.evaluation.data import TestSet, load_test_set
from rwip.evaluation.rollout import RolloutSettings, evaluate_policy, rollout, score
from rwip.evaluation.stats import ratio_summary, wilson_interval
from rwip.evaluation.success import blown_up, is_success, window_length, window_ok

__all__ = [
    "TestSet", "load_test_set", "RolloutSettings", "rollout", "score", "evaluate_policy",
    "wilson_interval", "ratio_summary", "is_success", "window_ok", "blown_up", "window_length",
]
