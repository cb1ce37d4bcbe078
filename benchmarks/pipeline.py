"""Wall time of a whole `dvc repro`, per stage, in a fresh copy of the project.

    python benchmarks/pipeline.py                 # scale=quick, and a linear projection to scale=thesis
    python benchmarks/pipeline.py --scale thesis  # the real thing (hours on two cores)

Each stage's `metrics.json` carries its own `wall_time_s`. For a quick run, the thesis
column scales each stage by the ratio of the counts that drive it (trajectories,
trajectories × epochs, test trajectories, trials); fixed start-up costs are scaled
too, so the projection errs on the long side. Figures go to reports/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from rwip.benchmarking import AGGREGATION_HEADER, aggregation_cells, machine_line, update_section
from rwip.config.load import compose_dict
from rwip.training.concurrent import longest_first_makespan
from rwip.workspace import copy_worktree


def projected_s(stage: str, wall: float, metrics: dict, quick: dict, thesis: dict) -> float:
    """Seconds ``stage`` would take at thesis scale, from its quick-scale run.

    The part that grows with the work (solving, training, rollouts) is scaled by the
    ratio of the counts that drive it; the rest (imports, compiling, exporting, MLflow)
    is kept as measured.
    """
    name, _, key = stage.partition("@")
    if name == "generate":
        ratio = thesis["sampling"]["sets"][key]["n"] / quick["sampling"]["sets"][key]["n"]
        solving = metrics.get("solve_wall_s", wall)
        return wall - solving + solving * ratio
    if name == "filter":
        return wall * thesis["sampling"]["sets"][key]["n"] / quick["sampling"]["sets"][key]["n"]
    if name == "train":
        def work(c):
            job = c["train"]["jobs"][key]
            return (job["nominal"] + job["perturbed"]) * c["train"]["epochs"]

        def labels(c):
            a = c["train"]["aggregate"]
            return a["rounds"] * a["rollouts"] * (c["ocp"]["horizon"] / c["ocp"]["dt"]) / a["label_every"]
        rounds = (metrics.get("aggregation") or {}).values()
        label = sum(r.get("label_wall_s", 0.0) for r in rounds)
        training = metrics.get("train_time_s", wall)
        scaled = training * work(thesis) / work(quick)
        if label:
            scaled += label * labels(thesis) / max(1.0, labels(quick))
        return wall - training - label + scaled
    if name == "evaluate":
        mpc = sum(v.get("rollout_s", 0.0) for v in (metrics.get("mpc_timing") or {}).values())
        rest = wall - mpc
        return (rest * thesis["evaluate"]["n_test"] / quick["evaluate"]["n_test"]
                + mpc * thesis["evaluate"]["mpc"]["n_traj"] / max(1, quick["evaluate"]["mpc"]["n_traj"]))
    if name in ("ceiling", "robustness"):
        def cells(c):
            m = c["robustness"]["map"]
            return len(m["mass_frac"]) * len(m["spring_scale"]) * len(m["friction_scale"]) * len(m["rest_offset"])

        r = lambda c: c["robustness"]  # noqa: E731
        if name == "ceiling":
            states = lambda c: r(c)["ceiling"]["random_n"] * len(r(c)["random"]["sets"]) + r(c)["ceiling"]["map_n"] * cells(c)  # noqa: E731,E501
            solving = metrics.get("solve_wall_s", wall)
            return wall - solving + solving * states(thesis) / max(1, states(quick))
        states = lambda c: r(c)["random"]["n"] * len(r(c)["random"]["sets"]) + r(c)["map"]["n"] * cells(c)  # noqa: E731
        per = metrics.get("rollout_s") or {}
        mpc = per.get("mpc", 0.0)
        rest = sum(v for k, v in per.items() if k != "mpc")
        mpc_ratio = thesis["robustness"]["mpc"]["random_n"] / max(1, quick["robustness"]["mpc"]["random_n"])
        return wall - mpc - rest + rest * states(thesis) / states(quick) + mpc * mpc_ratio
    if name == "rig_trials":
        return wall * thesis["rig"]["trials"]["n_positions"] / quick["rig"]["trials"]["n_positions"]
    if name == "sysid_record":
        s = lambda c: c["rig"]["sysid"]["duration"] * 2 + c["rig"]["sysid"]["spindown_time"] * 2  # noqa: E731
        return wall * s(thesis) / s(quick)
    return wall


def stage_times(root: Path) -> tuple[dict[str, float], dict[str, dict]]:
    """Wall time and metrics of every stage recorded in ``root``'s dvc.lock."""
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    times, stage_metrics = {}, {}
    for stage, entry in lock.items():
        for m in entry.get("outs", []):
            if m["path"].endswith("metrics.json") and (root / m["path"]).exists():
                stage_metrics[stage] = json.loads((root / m["path"]).read_text())
                times[stage] = stage_metrics[stage].get("wall_time_s")
    return times, stage_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="quick", choices=["quick", "thesis"])
    ap.add_argument("--keep", type=Path, help="run in this folder and keep it (to read the report)")
    ap.add_argument("--from-run", type=Path,
                    help="tabulate a project folder where `dvc repro` (or part of it) already ran")
    ap.add_argument("--wall-s", type=float,
                    help="with --from-run: the whole `dvc repro`'s wall time, s, as the shell's `time` gave it (the "
                         "stages' own times overlap where trainings ran ahead, so their sum is not the wall time)")
    ap.add_argument("--note", default="",
                    help="how that run was made (e.g. which stages ran by hand, concurrently), printed under the table")
    args = ap.parse_args()
    total = None
    if args.from_run:
        root = args.from_run.resolve()
        times, stage_metrics = stage_times(root)
        total = args.wall_s
        title = f"stages that ran in a scale={args.scale} project"
    else:
        env = dict(os.environ)
        env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env["PATH"]
        env.pop("MLFLOW_TRACKING_URI", None)
        with tempfile.TemporaryDirectory(prefix="rwip-bench-") as tmp:
            root = copy_worktree(args.keep.resolve() if args.keep else Path(tmp) / "rwip")
            env["PYTHONPATH"] = str(root / "src")
            run = lambda *a: subprocess.run(a, cwd=root, env=env, check=True, capture_output=True, text=True)  # noqa: E731
            run("git", "init", "-q")
            # A quick run projects stage by stage, so its trainings run one per stage; the
            # thesis-scale run is the real thing, trainings ahead included.
            over = [f"scale={args.scale}"] + (["train.parallel_jobs=1"] if args.scale == "quick" else [])
            (root / "params.yaml").write_text(yaml.safe_dump(compose_dict(over), sort_keys=False))
            t0 = time.perf_counter()
            run("dvc", "repro")
            total = time.perf_counter() - t0
            times, stage_metrics = stage_times(root)
        title = f"`dvc repro` at scale={args.scale}"
    quick, thesis = compose_dict(["scale=quick"]), compose_dict(["scale=thesis"])
    project = args.scale == "quick"
    rows = ["| stage | wall time (s) |" + (" projected at scale=thesis (min) |" if project else ""),
            "|---|---|" + ("---|" if project else "")]
    projected = 0.0
    train_projected = []
    for stage, t in times.items():
        if project:
            p = projected_s(stage, t, stage_metrics[stage], quick, thesis) / 60
            projected += p
            if stage.startswith("train@"):
                train_projected.append(p)
            rows.append(f"| {stage} | {t:.1f} | {p:.1f} |")
        else:
            rows.append(f"| {stage} | {t:.1f} |")
    aggregation = []
    for stage, m in stage_metrics.items():
        for name, r in (m.get("aggregation") or {}).items():
            aggregation.append(f"| {stage} {name.replace('_', ' ')} | {' | '.join(aggregation_cells(r))} |")
    if total is None or args.from_run:
        rows.append(f"| **sum of these stages** | **{sum(times.values()):.0f}** |"
                    + (f" **{projected:.0f}** |" if project else ""))
    if total is not None:
        rows.append(f"| **whole `dvc repro` (incl. DVC and start-up)** | **{total:.0f}** |")
    ahead = [f"{stage} ({', '.join(m['trained_ahead'])})"
             for stage, m in stage_metrics.items() if m.get("trained_ahead")]
    if ahead:
        rows += ["", "A train stage's time includes the jobs it trained ahead, each in its own process beside its "
                 f"own job: {'; '.join(ahead)}. Those jobs' own stages then only resumed and exported."]
    concurrent = ""
    if project and len(train_projected) > 1:
        workers = thesis["train"]["parallel_jobs"]
        serial, makespan = sum(train_projected), longest_first_makespan(train_projected, workers)
        concurrent = (f"The projection runs the trainings one per stage. With the default `train.parallel_jobs={workers}` "
                      f"they run at once, longest first (`rwip.training.concurrent`; measured by "
                      f"`benchmarks/training_ahead.py`): {makespan:.0f} min instead of {serial:.0f}, so the projected "
                      f"whole is **{projected - serial + makespan:.0f} min**.")
    md = "\n".join([
        f"## Pipeline: {title} (`python benchmarks/pipeline.py"
        + (f" --scale {args.scale} --from-run DIR" if args.from_run else "") + "`)", "",
        machine_line(), "", *rows, "",
        "Projection: each stage's work-dependent part (solving, training, rollouts) scaled by the counts that "
        "drive it; start-up, compilation, export and tracking kept as measured." if project else "",
        *([args.note, ""] if args.note else [""]),
        *([concurrent, ""] if concurrent else []),
        *(["Closed-loop aggregation (in the train stages above; `train.aggregate`): the expert's label solves "
           "per round.", "",
           f"| round | {' | '.join(AGGREGATION_HEADER)} |", "|---" * (len(AGGREGATION_HEADER) + 1) + "|",
           *aggregation, ""]
          if aggregation else []),
        "Goal (issue 'pipeline'): the whole thesis-scale `dvc repro` in ≤ 60 min on this 2-core machine.",
    ])
    update_section(f"pipeline_{args.scale}", md)
    print(md)


if __name__ == "__main__":
    main()
