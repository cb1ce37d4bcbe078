"""Both cores for the trainings: the three `train@<job>` stages one at a time against the
same stages with `train.parallel_jobs=2` (rwip.training.concurrent), in one run.

Each side is a fresh copy of the project holding the same synthetic clean sets
(closed-loop LQR, 4 s at 10 ms; the loop's speed does not depend on what the currents
are), and runs the stages as `dvc repro` does (`python -m rwip.stages.train
--config-dir . --config-name params key=<job>`, in dvc.yaml's order), with the thesis
networks, `train.select` as configured and no aggregation round (its labels are OCP
solves, measured by `benchmarks/ocp.py`). The job sizes are the thesis's scaled by
`--fraction`; the epochs are `--epochs`. Both sides must give bitwise the same weights:
the benchmark fails otherwise.

Usage: ``python benchmarks/training_ahead.py [--fraction 0.25] [--epochs 2]`` (updates
reports/benchmarks.md, section ``training_ahead``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import yaml

from rwip.benchmarking import machine_line, update_section
from rwip.config import compose
from rwip.config.load import compose_dict
from rwip.paths import project_root
from rwip.training.concurrent import longest_first_makespan
from rwip.training.synthetic import lqr_rollouts, write_clean_set
from rwip.workspace import copy_worktree

JOBS = ("fnn_nominal", "rnn_nominal", "lstm_robust")


def thesis_stage_s() -> tuple[dict[str, float], str]:
    """The train stages' wall times (s) in the ``pipeline_thesis`` section of
    reports/benchmarks.md, and that section's date line; ({}, "") if it has none."""
    path = project_root() / "reports" / "benchmarks.md"
    text = path.read_text() if path.exists() else ""
    m = re.search(r"<!-- bench:pipeline_thesis -->(.*?)<!-- /bench:pipeline_thesis -->", text, re.S)
    if not m:
        return {}, ""
    body = m.group(1)
    times = {job: float(t) for job, t in re.findall(r"^\| train@(\w+) \| ([0-9.]+) \|", body, re.M)}
    date = re.search(r"^_(\d{4}-\d{2}-\d{2})", body, re.M)
    return times, date.group(1) if date else ""


def overrides(fraction: float, epochs: int, parallel: int) -> list[str]:
    thesis = compose(["plant.source=config"]).train.jobs
    out = ["plant.source=config", "tracking.enabled=false", "train.device=cpu", f"train.epochs={epochs}",
           "train.aggregate.rounds=0", f"train.parallel_jobs={parallel}"]
    for name in JOBS:
        job = thesis[name]
        out += [f"train.jobs.{name}.nominal={max(2, round(job.nominal * fraction)) if job.nominal else 0}",
                f"train.jobs.{name}.perturbed={max(2, round(job.perturbed * fraction)) if job.perturbed else 0}"]
    return out


def make_project(folder: Path, over: list[str], sets: dict) -> Path:
    copy_worktree(folder)
    (folder / "params.yaml").write_text(yaml.safe_dump(compose_dict(over), sort_keys=False))
    for name, (x, u, p, first, dt) in sets.items():
        write_clean_set(folder / "data/clean" / name, x, u, p, dt, first_id=first)
    return folder


def run_stages(folder: Path) -> dict[str, float]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RWIP_ROOT": str(folder)}
    walls = {}
    for name in JOBS:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rwip.stages.train", "--config-dir", ".", "--config-name", "params",
                        f"key={name}"], cwd=folder, env=env, check=True, stdout=subprocess.DEVNULL)
        walls[name] = time.perf_counter() - t0
    return walls


def same_weights(a: Path, b: Path) -> bool:
    for name in JOBS:
        wa = torch.load(a / "models" / name / "weights.pt", map_location="cpu", weights_only=True)
        wb = torch.load(b / "models" / name / "weights.pt", map_location="cpu", weights_only=True)
        if wa.keys() != wb.keys() or not all(torch.equal(wa[k], wb[k]) for k in wa):
            return False
    return True


def main(fraction: float, epochs: int) -> str:
    cfg = compose(overrides(fraction, epochs, 1))
    n_nom = max(j.nominal for j in cfg.train.jobs.values())
    n_per = max(j.perturbed for j in cfg.train.jobs.values())
    # Enough trajectories for every job plus the split; the sets the stages read.
    x, u, p = lqr_rollouts(cfg, n_nom, cfg.ocp.horizon, seed=0)
    xp, up, pp = lqr_rollouts(cfg, n_per, cfg.ocp.horizon, seed=1, perturbed=True)
    sets = {"nominal": (x, u, p, 0, cfg.ocp.dt), "perturbed": (xp, up, pp, 100000, cfg.ocp.dt)}
    with tempfile.TemporaryDirectory(prefix="rwip-ahead-bench-") as tmp:
        one = make_project(Path(tmp) / "one", overrides(fraction, epochs, 1), sets)
        two = make_project(Path(tmp) / "two", overrides(fraction, epochs, 2), sets)
        serial = run_stages(one)
        ahead = run_stages(two)
        identical = same_weights(one, two)
        metrics = {n: json.loads((two / "models" / n / "metrics.json").read_text()) for n in JOBS}
    if not identical:
        raise SystemExit("training ahead changed the weights: the benchmark's premise is broken")
    total_1, total_2 = sum(serial.values()), sum(ahead.values())
    jobs = cfg.train.jobs
    rows = "\n".join(
        f"| train@{n} | {jobs[n].arch} | {jobs[n].nominal} + {jobs[n].perturbed} | {serial[n]:.1f} | {ahead[n]:.1f} |"
        f" {', '.join(metrics[n].get('trained_ahead', [])) or '—'} |" for n in JOBS)
    bound = longest_first_makespan(list(serial.values()), 2)
    thesis, when = thesis_stage_s()
    projection = ""
    if set(thesis) == set(JOBS):
        t1, t2 = sum(thesis.values()), longest_first_makespan(list(thesis.values()), 2)
        listed = ", ".join(f"{j.split('_')[0]} {thesis[j]:.0f} s" for j in JOBS)
        projection = (f"At thesis scale the same schedule of the measured stage times ({listed}, {when}, "
                      f"`pipeline_thesis` below) gives {t2 / 60:.1f} min instead of {t1 / 60:.1f} min "
                      f"({t1 / t2:.2f}×), a projection, not a measurement: two trainings side by side on this "
                      "machine each run somewhat slower than alone.")
    md = f"""## Training: both cores for the three train stages (`python benchmarks/training_ahead.py --fraction {fraction:g} --epochs {epochs}`)

{machine_line()}

The three `train@<job>` stages as `dvc repro` runs them, in two fresh project copies with the same synthetic clean
sets: one job per stage (`train.parallel_jobs=1`, the baseline) and with `train.parallel_jobs=2`, where the first
stage trains the out-of-date sibling jobs at once, each in its own process, and their stages then resume the
finished work and export (`rwip.training.concurrent`). Thesis networks and selection, {epochs} epochs, the
thesis's job sizes × {fraction:g}, no aggregation round. Weights of the two runs: **{'bitwise identical' if identical else 'DIFFERENT'}**.

| stage | network | trajectories (nominal + perturbed) | one at a time (s) | `parallel_jobs=2` (s) | trained ahead by it |
|---|---|---|---|---|---|
{rows}
| **all three** | | | **{total_1:.1f}** | **{total_2:.1f}** | **{total_1 / total_2:.2f}×** |

Bound: the longest job alone (the LSTM) on one core while the other core trains the rest; the longest-first
schedule of the one-at-a-time stage times above is {bound:.1f} s ({total_1 / bound:.2f}×).
{projection}
"""
    update_section("training_ahead", md)
    return md


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fraction", type=float, default=0.25, help="the thesis's job sizes times this")
    ap.add_argument("--epochs", type=int, default=2)
    a = ap.parse_args()
    print(main(a.fraction, a.epochs))
