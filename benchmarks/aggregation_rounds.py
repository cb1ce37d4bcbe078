"""The expert's label solves per aggregation round of runs made by hand, from their ``rounds.json``.

    python benchmarks/aggregation_rounds.py --section aggregation_rounds_dec19 \\
        "the defaults=docs/results/thesis_scale_dec19/two_rounds/rounds.json" …

Each argument is ``LABEL=PATH`` to a round record (``data/aggregate/<job>/rounds.json``).
The rows are written to ``reports/benchmarks.md`` (section ``--section``) with the same
columns as the pipeline benchmark's aggregation table, plus the epoch each round kept.
Nothing is timed here: the times are those the rounds recorded.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rwip.benchmarking import AGGREGATION_HEADER, aggregation_cells, update_section


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=PATH to a rounds.json")
    ap.add_argument("--section", required=True, help="section name in reports/benchmarks.md")
    ap.add_argument("--title", required=True, help="the section's heading")
    ap.add_argument("--note", default="", help="a paragraph under the heading")
    args = ap.parse_args()
    rows, idle = [], []
    for spec in args.runs:
        label, _, path = spec.rpartition("=")  # a label may hold "=" (an override), a path does not
        if not label or not Path(path).is_file():
            ap.error(f"{spec!r}: expected LABEL=PATH to an existing rounds.json")
        for r in json.loads(Path(path).read_text())["rounds"]:
            rows.append(f"| {label}, round {r['round']} | {' | '.join(aggregation_cells(r))} | {r['kept_epoch']} |")
            if r["kept_epoch"] == 0:
                idle.append(f"{label}, round {r['round']}: {r['label_solve_s']:.0f} s of solver time and "
                            f"{r['label_wall_s'] + r['finetune_s']:.0f} s of wall")
    md = "\n".join([
        f"## {args.title}", "", *([args.note, ""] if args.note else []),
        f"| round | {' | '.join(AGGREGATION_HEADER)} | kept epoch |", "|---" * (len(AGGREGATION_HEADER) + 2) + "|",
        *rows, "",
        *([f"Kept epoch 0 (the round's starting model; the round changed nothing): {'; '.join(idle)}."] if idle else []),
    ])
    update_section(args.section, md)
    print(md)


if __name__ == "__main__":
    main()
