"""The whole pipeline as a user drives it: `dvc repro` at scale=quick in a fresh copy.

Slow by nature (a few minutes on two cores): it is the test of issue "pipeline".
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from rwip.workspace import copy_worktree

# The quick `dvc repro` behind these tests takes minutes: with the four training jobs the default
# run passed 15 min (17 min 48 s at 1a62f58), so they run in the slow pass of .ci/run.
pytestmark = [pytest.mark.integration, pytest.mark.slow]



def _env(root: Path | None = None) -> dict[str, str]:
    env = dict(os.environ)
    if root is not None:  # run the copy's code, not the editable install's
        env["PYTHONPATH"] = str(root / "src") + os.pathsep + env.get("PYTHONPATH", "")
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.pop("MLFLOW_TRACKING_URI", None)  # the embedded store inside the copy
    env["RWIP_TQDM_DISABLE"] = "1"
    return env


def sh(args: list[str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    res = subprocess.run(args, cwd=cwd, env=_env(cwd), capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({res.returncode}):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}")
    return res


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pipeline") / "rwip"
    root.mkdir()
    copy_worktree(root)
    sh(["git", "init", "-q"], root)
    sh(["git", "config", "user.email", "ci@example.invalid"], root)
    sh(["git", "config", "user.name", "ci"], root)
    params = sh([sys.executable, "-m", "rwip.config", "scale=quick"], root).stdout
    (root / "params.yaml").write_text(params)
    sh(["git", "add", "-A"], root)
    sh(["git", "commit", "-qm", "fresh clone at scale=quick"], root)
    sh(["dvc", "repro"], root, timeout=1200)
    # As a user would: commit the lock file and the git-tracked metrics and plots.
    sh(["git", "add", "-A"], root)
    sh(["git", "commit", "-qm", "dvc repro at scale=quick"], root)
    return root


def _well_formed(path: Path) -> None:
    assert path.exists(), f"declared output missing: {path}"
    if path.is_dir():
        files = [p for p in path.rglob("*") if p.is_file()]
        assert files, f"empty output folder {path}"
        for f in files[:50]:
            _well_formed(f)
        return
    suffix = path.suffix
    if suffix == ".parquet":
        assert pq.read_metadata(path).num_rows > 0, path
    elif suffix == ".json":
        json.loads(path.read_text())
    elif suffix == ".csv":
        assert len(pd.read_csv(path)) > 0, path
    elif suffix in (".yaml", ".yml"):
        assert yaml.safe_load(path.read_text()) is not None, path
    elif suffix == ".png":
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    else:
        assert path.stat().st_size > 0, path


def test_every_declared_output_exists_and_is_well_formed(pipeline):
    lock = yaml.safe_load((pipeline / "dvc.lock").read_text())["stages"]
    dvc = yaml.safe_load((pipeline / "dvc.yaml").read_text())["stages"]
    expected = set()
    for name, stage in dvc.items():
        keys = stage["foreach"] if "foreach" in stage else [None]
        expected |= {f"{name}@{k}" if k else name for k in keys}
    assert expected <= set(lock), f"stages that did not run: {sorted(expected - set(lock))}"
    for name, stage in lock.items():
        for out in stage.get("outs", []):
            _well_formed(pipeline / out["path"])
    for metrics in pipeline.glob("**/metrics.json"):
        json.loads(metrics.read_text())


def _report_table(text: str, table: str) -> list[dict[str, str]]:
    """The rows of the report's "Table <table>: …" as {column: cell} (not the robustness
    section's "Table 4.4 on random initial conditions", which has its own test below)."""
    m = re.search(rf"\*\*Table {re.escape(table)}:[^\n]*\*\*\n\n((\|.*\n)+)", text)
    assert m, f"Table {table} missing from the report"
    lines = m.group(1).splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = [dict(zip(header, (c.strip() for c in line.strip("|").split("|")))) for line in lines[2:]]
    assert rows, f"Table {table} has no rows"
    return rows


def _close(cell: str, value: float) -> bool:
    """A printed number (4 significant digits, or a percentage) against the stage's value."""
    number = float(cell.rstrip(" %"))
    return abs(number - value) <= 5e-4 * max(abs(value), 1e-12) + 1e-12


def test_report_tables_print_the_numbers_of_the_stage_metrics(pipeline):
    text = (pipeline / "reports" / "report" / "report.md").read_text()
    assert (pipeline / "reports" / "report" / "report.html").stat().st_size > 1000
    sets = {"nominal parameters": "nominal", "changed parameters": "perturbed"}
    ev = json.loads((pipeline / "reports" / "evaluate" / "metrics.json").read_text())
    cfg = yaml.safe_load((pipeline / "params.yaml").read_text())["evaluate"]
    assert cfg["table_n"] == cfg["n_test"], "Tables 4.2/4.3 use the first table_n: compare them only when all"
    checked = 0
    for table in ("4.2", "4.3", "4.4"):
        for row in _report_table(text, table):
            if row["policy"] not in ev["policies"]:
                continue
            m = ev["policies"][row["policy"]][sets[row["parameters"]]]
            assert int(row["n"]) == m["n"], (table, row)
            if table == "4.4":
                assert int(row["successes"]) == m["successes"], (table, row)
                assert _close(row["success rate"], 100 * m["success_rate"]), (table, row)
            else:
                assert int(row["failures"]) == m["n"] - m["successes"], (table, row)
            checked += 1
    rig = json.loads((pipeline / "data" / "rig_trials" / "metrics.json").read_text())
    for row in _report_table(text, "4.5"):
        assert int(row["successes"]) == rig[f"successes.{row['policy']}.{row['added mass [g]']}g"], row
        checked += 1
    for row in _report_table(text, "4.6"):
        assert _close(row["mean cost"], rig[f"mean_cost.{row['policy']}.{row['added mass [g]']}g"]), row
        checked += 1
    ident = json.loads((pipeline / "data" / "identify" / "metrics.json").read_text())
    fitted = [r for r in _report_table(text, "4.1") if r["source"] == "fit"]
    for row in fitted:
        key = re.sub(r"^([kb])_(\d)$", r"\1\2", row["symbol"])  # k_1 -> k1; b_w1, theta1_0 as they are
        assert _close(row["ours"], ident[key]), row
    assert fitted and checked >= 12, checked


def test_the_first_train_stage_trains_its_siblings_ahead_and_they_only_resume(pipeline):
    """`train.parallel_jobs: 2` under `dvc repro`: whichever train stage DVC runs first
    trains the other two jobs at once; their own stages find a finished first fit."""
    params = yaml.safe_load((pipeline / "params.yaml").read_text())["train"]
    metrics = {job: json.loads((pipeline / "models" / job / "metrics.json").read_text()) for job in params["jobs"]}
    first = [job for job, m in metrics.items() if m["trained_ahead"]]
    assert len(first) == 1, {job: m["trained_ahead"] for job, m in metrics.items()}
    assert sorted([*first, *metrics[first[0]]["trained_ahead"]]) == sorted(params["jobs"])
    for job, m in metrics.items():
        assert m["resumed_from_epoch"] == params["epochs"], (job, m["resumed_from_epoch"])
        meta = json.loads((pipeline / "models" / job / "policy.json").read_text())
        assert meta["trained"]["identity"], job


def test_second_repro_has_nothing_to_do(pipeline):
    out = sh(["dvc", "status"], pipeline).stdout
    assert "up to date" in out, out


def test_changing_a_training_parameter_reruns_only_training_and_downstream(pipeline):
    params = pipeline / "params.yaml"
    original = params.read_text()
    try:
        data = yaml.safe_load(original)
        data["train"]["lr"] = data["train"]["lr"] * 2
        params.write_text(yaml.safe_dump(data, sort_keys=False))
        changed = set(json.loads(sh(["dvc", "status", "--json"], pipeline).stdout))
        # check_config depends on every parameter; its output never changes.
        assert changed - {"check_config"} and all(s.startswith("train@") for s in changed - {"check_config"}), changed
        dry = sh(["dvc", "repro", "--dry"], pipeline).stdout
        ran = set(re.findall(r"Running stage '([^']+)'", dry))
        upstream = {s for s in ran if s.split("@")[0] in ("sysid_record", "identify", "generate", "filter")}
        assert not upstream, f"data stages would re-run: {upstream}"
        assert any(s.startswith("train@") for s in ran), dry
    finally:
        params.write_text(original)


def _output_files(root: Path) -> dict[str, str]:
    """sha256 of every file under every output the lock file records."""
    import hashlib

    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    out: dict[str, str] = {}
    for stage in lock.values():
        for o in stage.get("outs", []):
            p = root / o["path"]
            for f in [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file()):
                out[str(f.relative_to(root))] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def test_a_rejected_override_stops_before_any_output_is_removed(pipeline):
    before = _output_files(pipeline)
    assert before
    res = subprocess.run(["dvc", "exp", "run", "-S", "scale=quick", "-S", "ocp.dt=-1"], cwd=pipeline,
                         env=_env(pipeline), capture_output=True, text=True, timeout=600)
    try:
        assert res.returncode != 0
        assert "config error: ocp.dt" in res.stdout + res.stderr, res.stdout[-2000:] + res.stderr[-2000:]
        ran = set(re.findall(r"Running stage '([^']+)'", res.stdout + res.stderr))
        assert ran == {"check_config"}, ran
        assert _output_files(pipeline) == before  # nothing removed, nothing changed
    finally:
        sh(["git", "checkout", "--", "params.yaml"], pipeline)
    assert "up to date" in sh(["dvc", "status"], pipeline).stdout


def test_without_the_lock_file_every_stage_comes_from_the_run_cache(pipeline):
    """A project whose dvc.lock was never committed (or `dvc exp run` from a stale
    one): every stage restores its outputs from DVC's run cache, none runs again. With
    `persist` outputs the run cache was off and everything was recomputed."""
    lock = pipeline / "dvc.lock"
    saved = lock.read_text()
    lock.unlink()
    try:
        out = sh(["dvc", "repro"], pipeline, timeout=600).stdout
        # check_config always runs (its stamp is persist, dvc.yaml); nothing else does.
        assert set(re.findall(r"Running stage '([^']+)'", out)) <= {"check_config"}, out[-3000:]
        assert "skipping run, checking out outputs" in out, out[-3000:]
    finally:
        lock.write_text(saved)
    assert "up to date" in sh(["dvc", "status"], pipeline).stdout


@pytest.mark.slow
def test_a_queued_learning_rate_sweep_reuses_the_data_stages(pipeline):
    """The README's sweep: `dvc exp run --queue -S scale=quick -S train.lr=…` after a
    quick `dvc repro`; no queued experiment solves or filters OCP data again."""
    import time

    lr = yaml.safe_load((pipeline / "params.yaml").read_text())["train"]["lr"]
    values = f"{lr * 2:g},{lr / 2:g}"
    sh(["dvc", "exp", "run", "--queue", "-S", "scale=quick", "-S", f"train.lr={values}"], pipeline)
    # The queue's worker outlives `dvc queue start` and inherits its output: through pipes,
    # run() would wait until the experiments end (and time out on a loaded machine). A file
    # lets the command return at once; the loop below does the waiting.
    with open(pipeline.parent / "queue-start.log", "w") as out:
        started = subprocess.run(["dvc", "queue", "start", "-j", "1"], cwd=pipeline, env=_env(pipeline), stdout=out,
                                 stderr=subprocess.STDOUT, timeout=300)
    assert started.returncode == 0, (pipeline.parent / "queue-start.log").read_text()[-4000:]
    deadline = time.time() + 2400
    while time.time() < deadline:
        status = sh(["dvc", "queue", "status"], pipeline).stdout
        if not re.search(r"\b(Queued|Running)\b", status):
            break
        time.sleep(10)
    assert "Failed" not in status and "Success" in status, status
    tasks = re.findall(r"^([0-9a-f]{7})\s", status, re.M)
    assert len(tasks) == 2, status
    for task in tasks:
        log = sh(["dvc", "queue", "logs", task], pipeline).stdout
        ran = set(re.findall(r"Running stage '([^']+)'", log))
        assert any(s.startswith("train@") for s in ran), log[-3000:]
        data = {s for s in ran if s.split("@")[0] in ("sysid_record", "identify", "generate", "filter", "ceiling")}
        assert not data, f"experiment {task} re-ran {data}"
    shown = json.dumps(json.loads(sh(["dvc", "exp", "show", "--json"], pipeline).stdout))
    assert f'"lr": {lr * 2:g}' in shown or f'"lr": {lr * 2}' in shown, shown[:2000]


def test_report_leads_with_the_robustness_benchmark_and_quotes_its_numbers(pipeline):
    md = (pipeline / "reports" / "report" / "report.md").read_text()
    first = re.search(r"^## (.+)$", md, re.M)
    assert first and first.group(1).startswith("Robustness"), first
    metrics = json.loads((pipeline / "reports" / "robustness" / "metrics.json").read_text())
    rows = json.loads((pipeline / "reports" / "robustness" / "tables" / "random.json").read_text())["rows"]
    res = pd.read_parquet(pipeline / "reports" / "robustness" / "results.parquet")
    for r in rows:
        part = res[(res["protocol"] == "random") & (res["group"] == r["set"]) & (res["policy"] == r["policy"])]
        assert r["successes"] == int(part["success"].sum()) and r["n"] == len(part)
        s = metrics["summary"]["random"][r["set"]][r["policy"]]["success"]
        assert s["k"] == r["successes"]
        # The report prints the same count in the row of that policy and set.
        assert re.search(rf"\| {re.escape(r['policy'])} \|[^\n]*\| {r['n']} \| {r['successes']} \|", md), r
    assert metrics["findings"], "no generated sentences"
    for sentence in metrics["findings"]:
        assert sentence in md
    ceiling = json.loads((pipeline / "data" / "ceiling" / "metrics.json").read_text())
    assert ceiling["n"] == ceiling["achievable"] + ceiling["infeasible"] + ceiling["undecided"] > 0


def _chromium() -> str | None:
    import shutil

    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")) if p), None)


@pytest.mark.skipif(_chromium() is None, reason="no headless Chromium on this machine")
def test_dvc_plots_render_offline_in_headless_chromium(pipeline, tmp_path):
    """`dvc plots show` writes a page that needs no network: every vega plot draws its marks."""
    sh(["dvc", "plots", "show", "-o", str(tmp_path / "plots")], pipeline)
    page = (tmp_path / "plots" / "index.html").read_text()
    assert "cdn.jsdelivr" not in page and not re.search(r"<script[^>]+src=", page)
    n_vega = page.count("vegaEmbed(")
    assert n_vega >= 4  # the training curves and the evaluation plots
    # --dump-dom prints the DOM after the scripts ran; no network for the browser at all.
    res = subprocess.run(
        [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--proxy-server=127.0.0.1:9",
         "--virtual-time-budget=20000", "--dump-dom", (tmp_path / "plots" / "index.html").as_uri()],
        capture_output=True, text=True, timeout=180)
    dom = res.stdout
    # vega-embed's canvas renderer draws into <canvas class="marks">, one per plot.
    drawn = len(re.findall(r'<canvas[^>]*class="marks"', dom)) + len(re.findall(r'<svg[^>]*class="marks"', dom))
    assert drawn == n_vega, (drawn, n_vega, res.stderr[-2000:])
