"""Table cells of the benchmark reports (rwip.benchmarking)."""

from __future__ import annotations

from rwip.benchmarking import AGGREGATION_HEADER, aggregation_cells

ROUND = {"rollouts": 200, "labels": 4000, "label_failures": 50, "label_solve_s": 1958.86, "label_wall_s": 1415.64,
         "finetune_s": 1393.63, "settled": 0.605, "shards_resumed": 0}


def test_a_rounds_cells_follow_the_header():
    cells = aggregation_cells(ROUND)
    assert len(cells) == len(AGGREGATION_HEADER)
    assert cells == ["200", "4000", "50", "1959", "1416", "1394", "60.5%"]


def test_a_round_resumed_from_earlier_shards_says_so_instead_of_zero_seconds():
    resumed = aggregation_cells({**ROUND, "label_solve_s": 0.0, "label_wall_s": 0.0, "shards_resumed": 8})
    assert resumed[3:5] == ["0 (shards re-used)", "0"]
    # Partly resumed: the solves it made are real and shown as they are.
    part = aggregation_cells({**ROUND, "shards_resumed": 3})
    assert part[3:5] == ["1959", "1416"]
