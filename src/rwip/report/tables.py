"""The report's tables: the thesis's Tables 4.1-4.6 rebuilt from this run's outputs,
the thesis's published values (:mod:`rwip.report.published`) in adjacent columns, plus
the data, solver, filter, training, cost-ratio and wall-time tables.

Every builder returns a :class:`Built`: the table (or ``None``), the notes the section
shows (a missing upstream file, a thesis row without a counterpart), and how many of the
thesis's rows got a number of ours, which the stage's metrics report. Rates carry
Wilson 95 % score intervals (:func:`rwip.evaluation.stats.wilson_interval`), the
thesis's counts too, so the two can be read against each other.

Input formats (written by the upstream stages):

* ``data/identify/table_4_1.json`` — records of :func:`rwip.sysid.tables.table_4_1`;
* ``reports/evaluate/tables/table_4_{2,3,4}.json`` — ``{..., "rows": [...]}`` with the
  columns of :data:`rwip.evaluation.summary.TABLE_COLUMNS`;
* ``reports/evaluate/metrics.json`` — ``{"policies": {policy: {set: group_stats}}}``
  (:func:`rwip.evaluation.summary.group_stats`);
* ``data/rig_trials/table_4_{5,6}.json`` — records of :func:`rwip.rig.trials.table_4_5`,
  :func:`rwip.rig.trials.table_4_6`;
* ``data/ocp/<set>/metrics.json`` (:meth:`rwip.ocp.generate.GenerateReport.metrics`),
  ``data/clean/<set>/metrics.json`` and ``rules.csv`` (stage ``filter``),
  ``models/<job>/metrics.json`` (:func:`rwip.training.train_job`), and every stage's
  ``metrics.json`` ``wall_time_s`` (:func:`rwip.stages._app.execute`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import pandas as pd

from rwip.evaluation.figures import SET_TITLES
from rwip.evaluation.stats import wilson_interval
from rwip.paths import Paths
from rwip.policies.builtin import BUILTIN
from rwip.report.inputs import Inputs
from rwip.report.published import Published
from rwip.report.render import Table

#: How the report names the thesis's roles (``evaluate.roles``) and the other rows.
ROLE_TITLES = {"nominal_nn": "nominal NN", "rnn_nn": "RNN nominal NN", "robust_nn": "robust NN",
               "baseline": "baseline", "other": "other"}

#: The six thesis tables, in order; their ids key the stage's metrics.
THESIS_TABLES = ("4.1", "4.2", "4.3", "4.4", "4.5", "4.6")

CI = "95 % CI"


@dataclass
class Built:
    """One table as the report shows it.

    Attributes
    ----------
    table : Table or None
        ``None`` when its inputs are missing (``notes`` says which).
    notes : list of str
        Sentences the section shows: missing inputs, thesis rows without ours.
    has_numbers : bool
        Whether any cell of *ours* (not a thesis column) holds a number.
    thesis_rows, matched : int
        Rows (or cells) the thesis prints, and how many of them got our number beside.
    """

    table: Table | None = None
    notes: list[str] = field(default_factory=list)
    has_numbers: bool = False
    thesis_rows: int = 0
    matched: int = 0

    @property
    def complete(self) -> bool:
        """Numbers of ours beside every row the thesis prints."""
        return self.has_numbers and self.matched == self.thesis_rows


# ------------------------------------------------------------------ helpers
def _num(v: Any) -> float:
    """A JSON/CSV cell as float (null, blanks and text become NaN)."""
    if v is None or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _finite(v: Any) -> bool:
    """Whether a cell holds a finite number."""
    return math.isfinite(_num(v))


def pct(rate: float) -> str:
    """A rate as ``95.6 %`` (blank for NaN)."""
    return "" if not math.isfinite(rate) else f"{100 * rate:.1f} %"


def ci_text(k: int, n: int) -> str:
    """Wilson 95 % interval of ``k`` out of ``n`` as ``[93.7, 97.1] %``."""
    if n <= 0:
        return ""
    lo, hi = wilson_interval(int(k), int(n))
    return f"[{100 * lo:.1f}, {100 * hi:.1f}] %"


def overlap(k1: int, n1: int, k2: int, n2: int) -> bool:
    """Whether the Wilson 95 % intervals of two proportions overlap (a quick consistency
    read, not a test: intervals can overlap while the difference is significant)."""
    a, b = wilson_interval(int(k1), int(n1)), wilson_interval(int(k2), int(n2))
    return a[0] <= b[1] and b[0] <= a[1]


def thesis_success_cells(k: int, n: int, thesis_k: int | None, thesis_n: int) -> dict[str, Any]:
    """The thesis columns of a success-count row: blanks, or the published count with its
    rate, Wilson interval and whether it overlaps ours (``k`` of ``n``)."""
    if thesis_k is None or not n:
        return {"thesis n": "", "thesis successes": "", "thesis success rate": "", f"thesis {CI}": "",
                "CIs overlap": ""}
    return {"thesis n": thesis_n, "thesis successes": thesis_k, "thesis success rate": pct(thesis_k / thesis_n),
            f"thesis {CI}": ci_text(thesis_k, thesis_n), "CIs overlap": overlap(k, n, thesis_k, thesis_n)}


def set_title(name: str) -> str:
    """``perturbed`` -> ``changed parameters`` (the thesis's words), others unchanged."""
    return SET_TITLES.get(name, name)


def role_title(role: Any) -> str:
    """``nominal_nn`` -> ``nominal NN`` (:data:`ROLE_TITLES`); blank for null/NaN."""
    # NaN != NaN: a role read back from a CSV/JSON null must print as blank.
    return ROLE_TITLES.get(str(role), str(role)) if role is not None and role == role else ""


def _has_numbers(frame: pd.DataFrame, ours: Iterable[str]) -> bool:
    cols = [c for c in ours if c in frame.columns]
    return any(_finite(v) for c in cols for v in frame[c].tolist())


def _rows(doc: Any) -> list[dict[str, Any]]:
    """Rows of an upstream table file: a list of records, or ``{"rows": [...]}``."""
    if isinstance(doc, dict):
        doc = doc.get("rows")
    if not isinstance(doc, list):
        raise ValueError("expected a list of rows")
    return doc


# ---------------------------------------------------------------- Table 4.1
def table_4_1(inputs: Inputs, paths: Paths, pub: Published) -> Built:
    """Table 4.1: identified parameters beside the thesis's nominal values."""
    out = Built()
    doc = inputs.json(paths.identify() / "table_4_1.json", "identify", out.notes)
    if doc is None:
        out.thesis_rows = len(pub.table_4_1())
        return out
    published = pub.table_4_1()
    rows = []
    seen = set()
    for r in _rows(doc):
        key = r["key"]
        seen.add(key)
        ours = _num(r.get("identified"))
        thesis = published.get(key, (math.nan, ""))[0]
        rows.append({
            "parameter": r.get("parameter", key), "symbol": r.get("symbol", key), "unit": r.get("unit", ""),
            "ours": ours, "std. error": _num(r.get("stderr")), "source": r.get("source", ""),
            "twin truth": _num(r.get("truth")), "thesis": thesis,
            "ours / thesis": ours / thesis if math.isfinite(thesis) and thesis != 0 else math.nan,
        })
        if key in published and math.isfinite(ours):
            out.matched += 1
    out.thesis_rows = len(published)
    absent = [k for k in published if k not in seen]
    if absent:
        out.notes.append(f"The thesis prints {', '.join(absent)}, which the identification table lacks.")
    frame = pd.DataFrame(rows)
    out.has_numbers = _has_numbers(frame, ["ours"])
    out.table = Table(
        "Table 4.1: nominal system parameters, identified on the rig vs the thesis", frame,
        "source: fit = identified from the records (k, b, b_w), CAD = taken from the mass properties; "
        "twin truth: the digital twin's true value (blank on the real rig). The I_w row differs by the "
        "thesis's factor-10 typo (see Errata).")
    return out


# ------------------------------------------------------- Tables 4.2 and 4.3
def table_failures(inputs: Inputs, paths: Paths, pub: Published, which: str) -> Built:
    """Table 4.2 (``which="4.2"``, FNN) or 4.3 (``"4.3"``, RNN): failures of the nominal
    network over the first ``evaluate.table_n`` test trajectories, baselines below."""
    name = "table_" + which.replace(".", "_")
    role = {"4.2": "nominal_nn", "4.3": "rnn_nn"}[which]
    out = Built()
    t_n, t_fail = pub.failures(name)
    out.thesis_rows = len(t_fail)
    doc = inputs.json(paths.evaluate() / "tables" / f"{name}.json", "evaluate", out.notes)
    if doc is None:
        return out
    rows = []
    for r in _rows(doc):
        n, k = int(r["n"]), int(r["failures"])
        row = {"policy": r["policy"], "role": role_title(r["role"]), "parameters": set_title(r["set"]), "n": n,
               "failures": k, "failure rate": pct(k / n), CI: ci_text(k, n),
               "thesis n": "", "thesis failures": "", "thesis failure rate": "", f"thesis {CI}": "",
               "CIs overlap": ""}
        runs = t_fail.get(r["set"]) if r["role"] == role else None
        if runs:
            out.matched += 1
            row.update({
                "thesis n": t_n, "thesis failures": " / ".join(str(f) for f in runs),
                "thesis failure rate": " / ".join(pct(f / t_n) for f in runs),
                f"thesis {CI}": " / ".join(ci_text(f, t_n) for f in runs),
                "CIs overlap": any(overlap(k, n, f, t_n) for f in runs),
            })
        rows.append(row)
    frame = pd.DataFrame(rows)
    if out.matched < out.thesis_rows:
        out.notes.append(f"No {ROLE_TITLES[role]} rows for every parameter set: the policy of "
                         f"`evaluate.roles.{role}` was not evaluated on all of them.")
    out.has_numbers = bool(len(frame))
    net = {"4.2": "FNN", "4.3": "RNN"}[which]
    table_n = doc.get("table_n", "") if isinstance(doc, dict) else ""
    runs_printed = max((len(v) for v in t_fail.values()), default=0)
    out.table = Table(
        f"Table {which}: failures of the {net} based nominal NN over the first {table_n} "
        "test trajectories of each set", frame,
        f"The thesis prints {runs_printed} runs per cell (shown as run 1 / run 2); 'CIs overlap': ours "
        "overlaps the Wilson interval of at least one printed run. Baselines run the same trajectories "
        "(MPC only its first evaluate.mpc.n_traj).")
    return out


# ---------------------------------------------------------------- Table 4.4
def _success_rows(doc: Any, pub: Published, out: Built, extra: Any) -> pd.DataFrame:
    """Rows of a Table 4.4 (either protocol): policy, role, set, k of n with its interval,
    ``extra(r)``'s columns, and the thesis's cells for the roles it printed."""
    t_n, t_succ = pub.table_4_4()
    out.thesis_rows = sum(len(v) for v in t_succ.values())
    rows = []
    for r in _rows(doc):
        n, k = int(r["n"]), int(r["successes"])
        role = r.get("role") or ""
        row = {"policy": r["policy"], "role": role_title(role), "parameters": set_title(r["set"]), "n": n,
               "successes": k, "success rate": pct(k / n) if n else "", CI: ci_text(k, n), **extra(r)}
        tk = t_succ.get(role, {}).get(r["set"])
        out.matched += tk is not None and bool(n)
        row.update(thesis_success_cells(k, n, tk, t_n))
        rows.append(row)
    return pd.DataFrame(rows)


def table_4_4(inputs: Inputs, paths: Paths, pub: Published) -> Built:
    """Table 4.4: successes over every test trajectory; nominal and robust NN, then the
    baselines and every further evaluated policy."""
    out = Built()
    out.thesis_rows = sum(len(v) for v in pub.table_4_4()[1].values())
    doc = inputs.json(paths.evaluate() / "tables" / "table_4_4.json", "evaluate", out.notes)
    if doc is None:
        return out
    frame = _success_rows(doc, pub, out, lambda r: {"J/J_OCP mean": _num(r.get("cost_ratio_mean"))})
    if out.matched < out.thesis_rows:
        out.notes.append("Some thesis rows have no counterpart: the policies of `evaluate.roles.nominal_nn` / "
                         "`robust_nn` were not evaluated on every set.")
    out.has_numbers = bool(len(frame))
    out.table = Table(
        "Table 4.4: success rate of the nominal NN and the robust NN on the test trajectories", frame,
        "J/J_OCP mean: relative cost over the successful runs. Rows 'baseline' and 'other' go beyond the "
        "thesis; MPC runs on its first evaluate.mpc.n_traj trajectories only (its own n).")
    return out


# ---------------------------------------------------------------- Table 4.5
def _rig_role(r: Mapping[str, Any]) -> str:
    role = r.get("thesis_role")
    if role:
        return role_title(role)
    return "baseline" if r.get("policy") in BUILTIN else "other"


def table_4_5(inputs: Inputs, paths: Paths, pub: Published) -> Built:
    """Table 4.5: rig successes per policy and added mass."""
    out = Built()
    t_n, t_succ = pub.table_4_5()
    out.thesis_rows = sum(len(v) for v in t_succ.values())
    doc = inputs.json(paths.rig_trials() / "table_4_5.json", "rig_trials", out.notes)
    if doc is None:
        return out
    rows = []
    for r in _rows(doc):
        n, k, mass = int(r["n"]), int(r["successes"]), int(r["mass_g"])
        row = {"policy": r["policy"], "role": _rig_role(r), "added mass [g]": mass, "n": n, "successes": k,
               "aborted": int(r.get("aborted") or 0), "success rate": pct(k / n) if n else "",
               CI: ci_text(k, n)}
        tk = t_succ.get(r.get("thesis_role") or "", {}).get(mass)
        out.matched += tk is not None and bool(n)
        row.update(thesis_success_cells(k, n, tk, t_n))
        rows.append(row)
    frame = pd.DataFrame(rows)
    if out.matched < out.thesis_rows:
        out.notes.append("Some thesis cells have no counterpart: a role of `evaluate.roles` is not in "
                         "`rig.trials.policies`, or a thesis mass is not in `rig.trials.masses_g`.")
    out.has_numbers = bool(len(frame))
    out.table = Table(
        "Table 4.5: rig trials, successes per added mass", frame,
        "aborted: trials stopped by the safety layer (they count as failures).")
    return out


# ---------------------------------------------------------------- Table 4.6
def table_4_6(inputs: Inputs, paths: Paths, pub: Published) -> Built:
    """Table 4.6: average rig cost per policy and added mass, with the trend relative to
    the same policy at its lightest mass (the thesis does not define its cost's
    normalisation, so trends compare; levels need not)."""
    out = Built()
    scale, t_cost = pub.table_4_6()
    out.thesis_rows = sum(len(v) for v in t_cost.values())
    doc = inputs.json(paths.rig_trials() / "table_4_6.json", "rig_trials", out.notes)
    if doc is None:
        return out
    recs = _rows(doc)
    printed_col = f"thesis (printed, ×{scale:.0e})".replace("e-0", "e-").replace("e+0", "e")
    lightest: dict[str, float] = {}
    for r in sorted(recs, key=lambda r: int(r["mass_g"])):
        lightest.setdefault(r["policy"], _num(r.get("mean_cost")))
    rows = []
    for r in recs:
        mass, role = int(r["mass_g"]), r.get("thesis_role") or ""
        ours = _num(r.get("mean_cost"))
        row = {"policy": r["policy"], "role": _rig_role(r), "added mass [g]": mass,
               "completed": int(r.get("n_completed") or 0), "mean cost": ours, "std": _num(r.get("std_cost")),
               "vs lightest": ours / lightest[r["policy"]] if lightest.get(r["policy"]) else math.nan,
               printed_col: math.nan, "thesis": math.nan, "thesis vs lightest": math.nan}
        per = t_cost.get(role, {})
        if mass in per:
            printed = per[mass]
            base = per[min(per)]
            row.update({printed_col: printed, "thesis": printed * scale,
                        "thesis vs lightest": printed / base if base else math.nan})
            out.matched += int(math.isfinite(ours))
        rows.append(row)
    frame = pd.DataFrame(rows)
    out.has_numbers = _has_numbers(frame, ["mean cost"])
    if out.matched < out.thesis_rows:
        out.notes.append("Some thesis cells have no counterpart of ours (role not run, mass not run, or no "
                         "completed trial).")
    out.table = Table(
        "Table 4.6: rig trials, average cost per added mass", frame,
        "Cost: rwip.criteria.trajectory_cost of the measured states and written currents (see Methods). "
        "The thesis does not define its cost's normalisation: compare the trends ('vs lightest'), not "
        "the levels.")
    return out


# ------------------------------------------------------------ data counts
def data_table(inputs: Inputs, paths: Paths, pub: Published, sets: Iterable[str]) -> Built:
    """Generated, solved, kept, train and test trajectories per set vs the thesis's."""
    out = Built()
    t_sets, t_test = pub.data_counts()
    rows = []
    for s in sets:
        gen = inputs.json(paths.ocp(s) / "metrics.json", f"generate@{s}", out.notes) or {}
        clean = inputs.json(paths.clean(s) / "metrics.json", f"filter@{s}", out.notes) or {}
        n = gen.get("n")
        n_f, kept = clean.get("n", n), clean.get("kept")
        t = t_sets.get(s, {})
        tg, tk = t.get("generated"), t.get("kept")
        rows.append({
            "set": s, "generated": n if n is not None else "", "kept": kept if kept is not None else "",
            "kept rate": pct(kept / n_f) if n_f and kept is not None else "",
            f"kept {CI}": ci_text(kept, n_f) if n_f and kept is not None else "",
            "train": clean.get("n_train", ""), "test": clean.get("n_test", ""),
            "thesis generated": tg if tg is not None else "", "thesis kept": tk if tk is not None else "",
            "thesis kept rate": pct(tk / tg) if tg and tk is not None else "",
            f"thesis kept {CI}": ci_text(tk, tg) if tg and tk is not None else "",
            "thesis test": t_test if s in t_sets else "",
        })
        if s in t_sets:
            out.thesis_rows += 1
            out.matched += int(kept is not None and n is not None)
    frame = pd.DataFrame(rows)
    out.has_numbers = any(r["generated"] != "" or r["kept"] != "" for r in rows)
    out.table = Table(
        "Data: OCP trajectories generated, kept by the filter, and split, per set", frame,
        "The thesis states 'around' its kept counts and does not say its filter; ours is in Methods. "
        "Kept rate: kept out of generated.")
    return out


def solver_table(inputs: Inputs, paths: Paths, sets: Iterable[str]) -> Built:
    """OCP solve statistics per set (``data/ocp/<set>/metrics.json``; missing notes come
    from :func:`data_table`, which reads the same files)."""
    out = Built()
    rows = []
    for s in sets:
        path = paths.ocp(s) / "metrics.json"
        gen = inputs.json(path, f"generate@{s}", []) if path.is_file() else None
        if not gen:
            continue
        status = gen.get("status_counts") or {}
        n, solved = int(gen["n"]), int(gen["solved"])
        rows.append({
            "set": s, "n": n, "solved": solved, "solved rate": pct(solved / n) if n else "",
            CI: ci_text(solved, n),
            "solve time median [s]": _num(gen.get("solve_time_median_s")),
            "p90 [s]": _num(gen.get("solve_time_p90_s")), "max [s]": _num(gen.get("solve_time_max_s")),
            "iterations median": _num(gen.get("iterations_median")), "p90": _num(gen.get("iterations_p90")),
            "wall [s]": _num(gen.get("solve_wall_s")), "workers": gen.get("n_workers", ""),
            "wall per trajectory [s]": _num(gen.get("wall_per_traj_s")),
            "statuses": ", ".join(f"{k}: {v}" for k, v in status.items()),
        })
    if rows:
        frame = pd.DataFrame(rows)
        out.has_numbers = True
        out.table = Table("OCP solver statistics per set", frame,
                          "Wall per trajectory counts this run's solves only (resumed shards excluded).")
    return out


def rules_table(inputs: Inputs, paths: Paths, sets: Iterable[str]) -> Built:
    """Kept / rejected counts per filter rule and set (``data/clean/<set>/rules.csv``)."""
    out = Built()
    frames = []
    for s in sets:
        path = paths.clean(s) / "rules.csv"
        if not path.is_file():
            continue  # data_table already notes a filter stage that did not run
        df = inputs.csv(path, f"filter@{s}", out.notes)
        if df is not None and len(df):
            frames.append(df.assign(set=s)[["set", *[c for c in df.columns]]])
    if frames:
        frame = pd.concat(frames, ignore_index=True)
        frame = frame.rename(columns={"failed_alone": "failed alone"})
        out.has_numbers = True
        out.table = Table("Filter rules: trajectories each rule rejected, in order", frame,
                          "rejected: removed by the rule after the rules above it; failed alone: would fail "
                          "the rule on its own; remaining: kept after it.")
    return out


# ----------------------------------------------------------------- training
def training_table(inputs: Inputs, paths: Paths, pub: Published, jobs: Iterable[str],
                   roles: Mapping[str, str]) -> Built:
    """Each trained model's data and training summary beside what the thesis states."""
    out = Built()
    t_train = pub.training()
    rows = []
    for job in jobs:
        m = inputs.json(paths.model(job) / "metrics.json", f"train@{job}", out.notes)
        if m is None:
            continue
        role = roles.get(job, "")
        t = t_train.get(role, {})
        rows.append({
            "model": job, "arch": m.get("arch", ""), "role": role_title(role) if role else "",
            "nominal traj": m.get("n_traj_nominal", ""), "perturbed traj": m.get("n_traj_perturbed", ""),
            "thesis nominal": t.get("nominal", ""), "thesis perturbed": t.get("perturbed", ""),
            "epochs": m.get("epochs", ""), "thesis epochs": t.get("epochs", ""),
            "selected by": m.get("selected_by", "val_loss"), "best epoch": m.get("best_epoch", ""),
            "val success": _num(m.get("best_val_success")), "best val loss": _num(m.get("best_val_loss")),
            "train time [s]": _num(m.get("train_time_s")), "device": m.get("device", ""),
            "ONNX parity": _num(m.get("parity_onnx")),
        })
    if rows:
        out.has_numbers = True
        out.table = Table("Training: data and epochs of every model", pd.DataFrame(rows),
                          "Trajectories: the training set including the validation split. The thesis states "
                          "its counts for the nominal (FNN) and robust (LSTM) networks only. Best epoch: the "
                          "one kept, chosen by lowest validation MSE (val_loss) or by closed-loop success from "
                          "the validation trajectories' initial states (closed_loop, train.select); val "
                          "success: that epoch's closed-loop success rate on them.")
    return out


# --------------------------------------------------------------- cost ratio
def cost_ratio_table(inputs: Inputs, paths: Paths, pub: Published, roles: Mapping[str, str]) -> Built:
    """Relative cost J/J_OCP per policy and set (successful runs) vs the thesis's Fig 4-5 text."""
    out = Built()
    means, std = pub.cost_ratio()
    doc = inputs.json(paths.evaluate() / "metrics.json", "evaluate", out.notes)
    if doc is None:
        out.thesis_rows = len(means)
        return out
    rows = []
    matched_roles = set()
    for policy, per in (doc.get("policies") or {}).items():
        role = roles.get(policy, "")
        shown = role_title(role) if role else ("baseline" if policy in BUILTIN else "other")
        for s, st in per.items():
            t_mean = means.get(role)
            rows.append({
                "policy": policy, "role": shown, "parameters": set_title(s),
                "successful runs": st.get("cost_ratio_n", ""), "mean": _num(st.get("cost_ratio_mean")),
                "std": _num(st.get("cost_ratio_std")), "median": _num(st.get("cost_ratio_median")),
                "median, all runs": _num(st.get("cost_ratio_median_all")),
                "thesis mean": t_mean if t_mean is not None else math.nan,
                "thesis std": std if t_mean is not None else math.nan,
            })
            if t_mean is not None and _finite(st.get("cost_ratio_mean")):
                matched_roles.add(role)
    out.thesis_rows, out.matched = len(means), len(matched_roles)
    frame = pd.DataFrame(rows)
    out.has_numbers = _has_numbers(frame, ["mean"])
    out.table = Table(
        "Relative cost J/J_OCP (Fig 4-5): mean, std, median per policy and set", frame,
        "Over the successful runs (a failed run's cost measures how far it fell); 'median, all runs' "
        "includes failures. The thesis gives one mean per network and one std for both, without saying "
        "which parameter set its histogram covers: its values stand beside every set.")
    return out


# ---------------------------------------------------------------- wall time
def stage_names(sets: Iterable[str], jobs: Iterable[str]) -> list[tuple[str, str]]:
    """``(stage name, DVC stage to run)`` of every upstream stage, in pipeline order."""
    sets, jobs = list(sets), list(jobs)
    return ([("sysid_record", "sysid_record"), ("identify", "identify")]
            + [(f"generate@{s}", f"generate@{s}") for s in sets]
            + [(f"filter@{s}", f"filter@{s}") for s in sets]
            + [(f"train@{j}", f"train@{j}") for j in jobs]
            + [("evaluate", "evaluate"), ("rig_trials", "rig_trials")])


def metrics_path(paths: Paths, stage: str) -> Any:
    """Where a stage writes its ``metrics.json``."""
    name, _, key = stage.partition("@")
    folder = {
        "sysid_record": lambda: paths.sysid_record(), "identify": lambda: paths.identify(),
        "generate": lambda: paths.ocp(key), "filter": lambda: paths.clean(key),
        "train": lambda: paths.model(key), "evaluate": lambda: paths.evaluate(),
        "rig_trials": lambda: paths.rig_trials(),
    }[name]()
    return folder / "metrics.json"


def wall_time_table(inputs: Inputs, paths: Paths, sets: Iterable[str], jobs: Iterable[str]) -> Built:
    """Wall time of every stage run (``wall_time_s`` of its ``metrics.json``) and the total."""
    out = Built()
    rows = []
    for stage, dvc_name in stage_names(sets, jobs):
        # Blank cells say enough here; the sections that need these stages carry the notes.
        m = inputs.json(metrics_path(paths, stage), dvc_name, [])
        w = _num((m or {}).get("wall_time_s"))
        rows.append({"stage": stage, "wall time [s]": w, "[min]": w / 60 if math.isfinite(w) else math.nan})
    done = [r["wall time [s]"] for r in rows if math.isfinite(r["wall time [s]"])]
    total = sum(done)
    rows.append({"stage": f"total ({len(done)} of {len(rows)} stages)", "wall time [s]": total,
                 "[min]": total / 60})
    frame = pd.DataFrame(rows)
    out.has_numbers = bool(done)
    out.table = Table("Wall time per stage (this run)", frame,
                      "From each stage's metrics.json; a stage DVC did not re-run keeps the time of its last run.")
    return out


__all__ = [
    "Built", "THESIS_TABLES", "ROLE_TITLES", "table_4_1", "table_failures", "table_4_4", "table_4_5",
    "table_4_6", "data_table", "solver_table", "rules_table", "training_table", "cost_ratio_table",
    "wall_time_table", "stage_names", "metrics_path", "pct", "ci_text", "overlap", "set_title",
]


# ------------------------------------------------------------ robustness
def table_4_4_random(inputs: Inputs, paths: Paths, pub: Published) -> Built:
    """Table 4.4 on the ``random`` protocol (unfiltered random initial states), with the
    achievable ceiling and the fraction of it each policy reaches, the thesis beside."""
    out = Built()
    out.thesis_rows = sum(len(v) for v in pub.table_4_4()[1].values())
    doc = inputs.json(paths.robustness() / "tables" / "random.json", "robustness", out.notes)
    if doc is None:
        return out

    def ceiling_cells(r: Mapping[str, Any]) -> dict[str, Any]:
        return {"ceiling": pct(_num(r["ceiling_rate"])), "ceiling n": int(r["ceiling_n"]),
                f"ceiling {CI}": ci_text(int(r["ceiling_k"]), int(r["ceiling_n"])),
                "of ceiling": pct(_num(r["of_ceiling"])),
                f"of ceiling {CI}": ci_text(int(r["of_ceiling_k"]), int(r["of_ceiling_n"])),
                "J/J_ceiling mean": _num(r.get("cost_ratio_mean"))}

    frame = _success_rows(doc, pub, out, ceiling_cells)
    out.has_numbers = bool(len(frame))
    out.table = Table(
        "Table 4.4 on random initial conditions (the thesis's protocol): unfiltered states, the achievable ceiling",
        frame,
        "States uniform in the sampling box, none filtered; 'changed parameters': a plant per state drawn from "
        "sampling.perturbation. Ceiling: share of the first 'ceiling n' states from which the success criterion "
        "can be met at all (a feasible OCP with the final window as bounds); 'of ceiling': share of those "
        "achievable states the policy settles. J/J_ceiling: cost over successful runs relative to the cheapest "
        "control that meets the criterion. MPC runs on its first robustness.mpc.random_n states only.")
    return out


def _p_cell(p: float) -> str:
    return "" if math.isnan(p) else f"{p:.2g}"


def paired_table(inputs: Inputs, paths: Paths) -> Built:
    """Exact McNemar tests of ``robustness.compare`` on the random sets and pooled map scopes."""
    out = Built()
    doc = inputs.json(paths.robustness() / "tables" / "paired.json", "robustness", out.notes)
    if doc is None:
        return out
    scope_titles = {"in_box": "map, inside the training box", "out_of_box": "map, outside the training box"}
    rows = []
    for r in _rows(doc):
        if r["protocol"] == "map" and r["scope"] not in scope_titles:
            continue
        scope = scope_titles.get(r["scope"], f"random, {set_title(r['scope'])}")
        rows.append({"states": scope, "A": r["a"], "B": r["b"], "n": int(r["n"]), "A rate": pct(_num(r["rate_a"])),
                     "B rate": pct(_num(r["rate_b"])), "A only": int(r["a_only"]), "B only": int(r["b_only"]),
                     "p (exact McNemar)": f"{_num(r['p_value']):.2g}",
                     "smallest attainable p": _p_cell(_num(r.get("p_attainable")))})
    frame = pd.DataFrame(rows)
    out.has_numbers = bool(len(frame))
    out.table = Table("Paired comparisons on the same states (exact McNemar test)", frame,
                      "A only / B only: states where exactly one of the two settles (the discordant pairs); "
                      "p: two-sided exact binomial test on them. Smallest attainable p: what A would reach "
                      "settling every state the ceiling settles and every state B settles (none: ceiling not "
                      "solved on these states); above a goal's level, no policy meets that goal on these states.")
    return out


def map_cells_table(inputs: Inputs, paths: Paths, roles: Mapping[str, str]) -> Built:
    """Per map cell: ceiling and the success of the nominal NN, the robust NN and the LQRs."""
    out = Built()
    doc = inputs.json(paths.robustness() / "tables" / "map.json", "robustness", out.notes)
    if doc is None:
        return out
    frame = pd.DataFrame(_rows(doc))
    if frame.empty:
        out.notes.append("The map is empty (robustness.map has no cells).")
        return out
    by_role = {v: k for k, v in roles.items()}
    shown = [p for p in (by_role.get("nominal_nn"), by_role.get("robust_nn"), "lqr", "lqr_true")
             if p in set(frame["policy"])]
    cells = frame.drop_duplicates("cell").set_index("cell")
    table = pd.DataFrame({
        "added mass": cells["mass_frac"], "spring scale": cells["spring_scale"],
        "friction scale": cells["friction_scale"], "rest offset (rad)": cells["rest_offset"],
        "training box": cells["in_box"].map({True: "inside", False: "outside"}),
        "ceiling": [f"{pct(_num(v))} of {int(n)} {ci_text(int(k), int(n))}"
                    for v, n, k in zip(cells["ceiling_rate"], cells["ceiling_n"], cells["ceiling_k"])]})
    for p in shown:
        part = frame[frame["policy"] == p].set_index("cell").reindex(table.index)
        table[f"{p} success"] = [f"{pct(_num(v))} {ci_text(round(_num(v) * int(n)), int(n))}"
                                 for v, n in zip(part["success_rate"], part["n"])]
        table[f"{p} of ceiling"] = [pct(_num(v)) for v in part["of_ceiling"]]
    out.has_numbers = bool(len(table))
    out.table = Table("The parameter map: success per cell, and the share of the cell's ceiling",
                      table.reset_index(drop=True),
                      "The same initial states in every cell; the ceiling is solved on the first states of each "
                      "cell ('of n'); 'of ceiling' is the share of those achievable states the policy settles.")
    return out


def ceiling_table(inputs: Inputs, paths: Paths) -> Built:
    """Verdicts and solve times of the ceiling stage."""
    out = Built()
    doc = inputs.json(paths.ceiling() / "metrics.json", "ceiling", out.notes)
    if doc is None:
        return out
    rows = []
    for protocol in ("random", "map"):
        d = doc.get(protocol)
        if isinstance(d, dict):
            rows.append({"protocol": protocol, "states solved": d.get("n"), "achievable": d.get("achievable"),
                         "infeasible": d.get("infeasible"), "undecided": d.get("undecided"),
                         "solve time median (s)": _num(d.get("solve_time_median_s"))})
    frame = pd.DataFrame(rows)
    out.has_numbers = bool(len(frame))
    out.table = Table("The achievable ceiling: verdicts of the window-constrained OCP", frame,
                      f"Total solve time {_num(doc.get('solve_time_total_s')):.0f} s of CPU. Undecided: no verdict "
                      "within robustness.ceiling.max_cpu_time; counted as not achievable.")
    return out
