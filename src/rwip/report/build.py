"""Assemble the whole report from the upstream outputs and write it.

:func:`build_report` reads every stage's outputs through :class:`~rwip.report.inputs.Inputs`
(missing files become notes), builds the tables of :mod:`rwip.report.tables`, the
methods of :mod:`rwip.report.methods`, collects the figures that exist, and writes
``report.md`` and ``report.html`` with :func:`rwip.report.render.write_report`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rwip.config.schema import RwipConfig
from rwip.paths import Paths
from rwip.report import tables as T
from rwip.report.inputs import Inputs
from rwip.report.methods import errata_text, methods_text
from rwip.report.published import Published, load_published
from rwip.report.render import Figure, Section, write_report
from rwip.thesis import THESIS_ROLES
from rwip.tracking import git_commit, params_hash

log = logging.getLogger(__name__)

TITLE = "rwip: the thesis's tables regenerated"

#: Simulation figures of the evaluate stage: file stem -> caption (thesis numbering).
EVAL_FIGURES: tuple[tuple[str, str], ...] = (
    ("fig_4_3", "Fig 4-3: nominal NN vs free response, θ1"),
    ("fig_4_4", "Fig 4-4: nominal NN vs free response, θ2"),
    ("fig_4_5", "Fig 4-5: histogram of the relative costs J/J_OCP of the nominal and robust NN"),
    ("fig_4_6", "Fig 4-6: nominal NN on the nominal parameters (blue successful, red failed)"),
    ("fig_4_7", "Fig 4-7: robust NN on the nominal parameters (blue successful, red failed)"),
    ("fig_4_8", "Fig 4-8: nominal NN on the changed parameters (blue successful, red failed)"),
    ("fig_4_9", "Fig 4-9: robust NN on the changed parameters (blue successful, red failed)"),
)



def rig_figure_numbers(pub: Published) -> list[tuple[int, str, int]]:
    """``(figure number, role, added mass g)`` of Figs 4-10..4-17: the thesis draws one
    figure per role of Table 4.5 and mass, nominal NN first, in the numbering that
    :func:`rwip.rig.trials.figure_name` gives the files."""
    _, successes = pub.table_4_5()
    out = []
    for r, role in enumerate(THESIS_ROLES):
        masses = sorted(successes.get(role, {}))
        out += [(10 + len(masses) * r + m, role, mass) for m, mass in enumerate(masses)]
    return out


@dataclass
class ReportResult:
    """What :func:`build_report` produced.

    Attributes
    ----------
    markdown, html : Path
        The written files.
    figures : list of Path
        Figures embedded (for the MLflow run).
    metrics : dict
        The stage's metrics (see :func:`report_metrics`).
    inputs : Inputs
        What was read and what was missing.
    """

    markdown: Path
    html: Path
    figures: list[Path]
    metrics: dict[str, Any]
    inputs: Inputs
    built: dict[str, T.Built] = field(default_factory=dict)


def _section(title: str, built: list[T.Built], text: str = "", figures: list[Figure] | None = None) -> Section:
    notes = [n for b in built for n in b.notes]
    body = "\n\n".join(p for p in [text.strip(), *(f"_Note:_ {n}" for n in dict.fromkeys(notes))] if p)
    items = [b.table for b in built if b.table is not None] + list(figures or [])
    return Section(title, body, items)


def _figures(inputs: Inputs, specs: list[tuple[Path, str]]) -> tuple[list[Figure], list[str]]:
    found, missing = [], []
    for path, caption in specs:
        p = inputs.figure(path)
        if p is None:
            missing.append(caption.split(":")[0])
        else:
            found.append(Figure(caption, p))
    return found, missing


def _missing_figures_text(missing: list[str], stage: str) -> str:
    if not missing:
        return ""
    return f"Not drawn (the `{stage}` stage has not produced them): {', '.join(missing)}."


def evaluation_figures(inputs: Inputs, paths: Paths) -> tuple[list[Figure], list[Figure], list[str]]:
    """Figs 4-3..4-9, then the success planes of every further policy, and what is missing."""
    folder = paths.evaluate() / "figures"
    thesis, missing = _figures(inputs, [(folder / f"{stem}.png", cap) for stem, cap in EVAL_FIGURES])
    extra = []
    for p in sorted(folder.glob("plane_*.png")) if folder.is_dir() else []:
        # plane_<policy>_<set>.png; policy names may hold underscores, set names come last.
        policy, _, set_name = p.stem.removeprefix("plane_").rpartition("_")
        fig = inputs.figure(p)
        if fig is not None:
            extra.append(Figure(f"Initial states of {policy} on the {T.set_title(set_name)} "
                                "(blue successful, red failed)", fig))
    return thesis, extra, missing


def rig_figures(inputs: Inputs, paths: Paths, pub: Published) -> tuple[list[Figure], list[Figure], list[str]]:
    """Figs 4-10..4-17 (``fig_4_<n>_<policy>_<mass>g.png``), the other policies' trial
    figures (``fig_trials_*.png``), and what is missing."""
    folder = paths.rig_trials() / "figures"
    thesis, missing, extra = [], [], []
    for number, role, mass_g in rig_figure_numbers(pub):
        hits = sorted(folder.glob(f"fig_4_{number}_*.png")) if folder.is_dir() else []
        fig = inputs.figure(hits[0]) if hits else None
        if fig is None:
            missing.append(f"Fig 4-{number}")
        else:
            policy, _ = _policy_mass(hits[0].stem.split("_", 3)[3])
            mass = f"{mass_g} g attached" if mass_g else "no mass attached"
            thesis.append(Figure(f"Fig 4-{number}: rig trials of the {T.role_title(role)} ({policy}), {mass}", fig))
    for p in sorted(folder.glob("fig_trials_*.png")) if folder.is_dir() else []:
        fig = inputs.figure(p)
        if fig is not None:
            policy, mass = _policy_mass(p.stem.removeprefix("fig_trials_"))
            extra.append(Figure(f"Rig trials of {policy}, {mass} added (blue successful, red failed)", fig))
    return thesis, extra, missing


#: Why the filtered protocol is kept, and what it does not measure.
FILTERED_TEXT = (
    "These are the held-out *filtered* trajectories: initial states whose 4 s optimum settled. The filter keeps "
    "mostly easy, stiff plants, so this protocol cannot tell a robust controller from a nominal one; it is kept "
    "for continuity with earlier runs. The thesis's Table 4.4 is headed 'random initial conditions': the "
    "robustness section above measures that.")


def robustness_figures(inputs: Inputs, paths: Paths, roles: dict[str, str]) -> tuple[list[Figure], str]:
    """The map figures (robust NN, nominal NN, the LQRs, the ceiling) and the findings text."""
    folder = paths.robustness() / "figures"
    by_role = {v: k for k, v in roles.items()}
    wanted = [(by_role.get("robust_nn"), "robust NN"), (by_role.get("nominal_nn"), "nominal NN"),
              ("lqr", "nominal LQR"), ("lqr_true", "oracle LQR (each plant's own)")]
    specs = [(folder / f"map_{p}.png", f"Parameter map, {title} ({p}): success % per cell, the cell's ceiling "
              "in brackets; the training box outlined") for p, title in wanted if p]
    specs.append((folder / "map_ceiling.png", "Parameter map: the achievable ceiling per cell"))
    found, missing = _figures(inputs, specs)
    notes: list[str] = []
    doc = inputs.json(paths.robustness() / "metrics.json", "robustness", notes)
    text = " ".join((doc or {}).get("findings", [])) if doc else " ".join(notes)
    misses = (doc or {}).get("ceiling_misses") or {}
    if any(misses.values()):
        text += (" The ceiling found no certificate on some states a policy settles ("
                 + ", ".join(f"{p}: {n}" for p, n in misses.items() if n)
                 + "); they are counted as not achievable, so the ceiling here is a lower bound.")
    if missing:
        text += " " + _missing_figures_text(missing, "robustness")
    return found, ("_Generated from the numbers below._ " + text).strip()


def _policy_mass(rest: str) -> tuple[str, str]:
    """``lstm_robust_100g`` -> (``lstm_robust``, ``100 g``): the trial figures' file names."""
    policy, _, mass = rest.rpartition("_")
    return policy, mass.removesuffix("g") + " g"


def report_metrics(built: dict[str, T.Built], inputs: Inputs, figures: list[Figure]) -> dict[str, Any]:
    """The stage's metrics.

    ``tables_with_numbers`` counts the six thesis tables with at least one number of
    ours; ``tables_complete`` is true when all six have one beside *every* row the
    thesis prints; ``tables.<id>`` gives each table's ``matched`` / ``thesis_rows``.
    """
    thesis = {k: built[k] for k in T.THESIS_TABLES}
    return {
        "tables_with_numbers": sum(b.has_numbers for b in thesis.values()),
        "tables_complete": all(b.complete for b in thesis.values()),
        "tables": {k: {"has_numbers": b.has_numbers, "complete": b.complete, "matched": b.matched,
                       "thesis_rows": b.thesis_rows} for k, b in thesis.items()},
        "extra_tables_with_numbers": sum(b.has_numbers for k, b in built.items() if k not in T.THESIS_TABLES),
        "figures_embedded": len(figures),
        "inputs_read": len(dict.fromkeys(inputs.used)),
        "inputs_missing": len(dict.fromkeys(p for p, _ in inputs.missing)),
    }


def _intro(cfg: RwipConfig, root: Path, raw: dict[str, Any] | None, metrics: dict[str, Any], pub: Published,
           inputs: Inputs) -> str:
    missing = [k for k, v in metrics["tables"].items() if not v["has_numbers"]]
    partial = [k for k, v in metrics["tables"].items() if v["has_numbers"] and not v["complete"]]
    status = (f"All {len(T.THESIS_TABLES)} thesis tables have numbers of this run beside every published row."
              if metrics["tables_complete"] else
              f"Tables with numbers: {metrics['tables_with_numbers']} of {len(T.THESIS_TABLES)}"
              + (f"; without: {', '.join(missing)}" if missing else "")
              + (f"; with thesis rows lacking ours: {', '.join(partial)}" if partial else "") + ".")
    ident = f"git commit `{git_commit(root)[:12]}`" + (f", params hash `{params_hash(raw)}`" if raw else "")
    return (
        "Generated by the `report` stage from this run's outputs; the thesis's published values (columns "
        f"'thesis …') are read from `{inputs.rel(pub.path)}`, the only hand-typed numbers in this report. "
        f"{status} Generated at {ident}, `scale={cfg.scale_name}`."
    )


def build_report(cfg: RwipConfig, paths: Paths, out_dir: Path, thesis_path: Path | None = None,
                 raw: dict[str, Any] | None = None) -> ReportResult:
    """Build and write the report.

    Parameters
    ----------
    cfg : RwipConfig
        The validated configuration (methods, sets, jobs, roles).
    paths : Paths
        Where the upstream outputs are read (``read_root``).
    out_dir : Path
        Folder for ``report.md`` and ``report.html`` (created).
    thesis_path : Path, optional
        The thesis values file (default: ``src/rwip/report/thesis_values.yaml``).
    raw : dict, optional
        The composed configuration as a mapping, for its hash in the header.

    Returns
    -------
    ReportResult
    """
    pub = load_published(thesis_path)
    inputs = Inputs(paths.read_root)
    sets = list(cfg.sampling.sets)
    jobs = list(cfg.train.jobs)
    roles = cfg.evaluate.roles.by_policy()

    def guarded(key: str, fn: Any, *args: Any) -> T.Built:
        """A table whose input has an unexpected format becomes a note, not a crash; a
        thesis table that is not there says so by its number."""
        try:
            b = fn(*args)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            log.warning("report: table %s could not be built: %r", key, exc)
            b = T.Built(notes=[f"could not be built from its input ({type(exc).__name__}: {exc}); check that "
                               "the upstream stage and this report are of the same version."])
        if b.table is None and b.notes:
            label = f"**Table {key}**" if key in T.THESIS_TABLES else f"The {key.replace('_', ' ')} table"
            b.notes = [f"{label} is not available: " + " ".join(b.notes)]
        return b

    built: dict[str, T.Built] = {
        "4.1": guarded("4.1", T.table_4_1, inputs, paths, pub),
        "4.2": guarded("4.2", T.table_failures, inputs, paths, pub, "4.2"),
        "4.3": guarded("4.3", T.table_failures, inputs, paths, pub, "4.3"),
        "4.4": guarded("4.4", T.table_4_4, inputs, paths, pub),
        "4.5": guarded("4.5", T.table_4_5, inputs, paths, pub),
        "4.6": guarded("4.6", T.table_4_6, inputs, paths, pub),
        "data": guarded("data", T.data_table, inputs, paths, pub, sets),
        "solver": guarded("solver", T.solver_table, inputs, paths, sets),
        "rules": guarded("rules", T.rules_table, inputs, paths, sets),
        "training": guarded("training", T.training_table, inputs, paths, pub, jobs, roles),
        "cost_ratio": guarded("cost_ratio", T.cost_ratio_table, inputs, paths, pub, roles),
        "wall_time": guarded("wall_time", T.wall_time_table, inputs, paths, sets, jobs),
        "4.4_random": guarded("4.4_random", T.table_4_4_random, inputs, paths, pub),
        "paired": guarded("paired", T.paired_table, inputs, paths),
        "map": guarded("map", T.map_cells_table, inputs, paths, roles),
        "ceiling": guarded("ceiling", T.ceiling_table, inputs, paths),
    }

    fig_4_2, miss_4_2 = _figures(inputs, [(paths.identify() / "fig_4_2.png",
                                           "Fig 4-2: recorded (blue dashed) vs simulated (red) free responses, "
                                           "and the wheel spin-downs with their fits (eq 4.2)")])
    ev_figs, ev_extra, ev_missing = evaluation_figures(inputs, paths)
    rig_figs, rig_extra, rig_missing = rig_figures(inputs, paths, pub)
    sysid = inputs.json(paths.sysid_record() / "metrics.json", "sysid_record", built["4.1"].notes)
    sysid_text = (f"Identification records: {sysid.get('n_records', '?')} from the `{sysid.get('rig_kind', '?')}` rig."
                  if sysid else "")
    bench = paths.benchmarks()
    bench_text = ("Speed benchmarks (ratios against baselines measured in the same run) are kept in "
                  f"`{inputs.rel(bench)}`, written by the `benchmarks/` scripts, not by the pipeline."
                  if bench.is_file() else "")

    rb_figs, rb_text = robustness_figures(inputs, paths, roles)
    sections = [
        _section("Robustness: random initial states, the parameter map and the achievable ceiling",
                 [built["4.4_random"], built["paired"], built["ceiling"], built["map"]], rb_text, rb_figs),
        Section("Methods", methods_text(cfg)),
        Section("Errata and differences from the thesis", errata_text(cfg, pub)),
        _section("Data (§4.2.1)", [built["data"], built["solver"], built["rules"]]),
        _section("System identification (§4.1)", [built["4.1"]], sysid_text + " "
                 + _missing_figures_text(miss_4_2, "identify"), fig_4_2),
        _section("Training (§4.2.2-4.2.3)", [built["training"]]),
        _section("Nominal networks, FNN vs RNN (§4.2.3)", [built["4.2"], built["4.3"]]),
        _section("Simulations on the filtered test trajectories (§4.3.1)", [built["4.4"], built["cost_ratio"]],
                 FILTERED_TEXT + " " + _missing_figures_text(ev_missing, "evaluate"), ev_figs + ev_extra),
        _section("Experiments on the rig (§4.3.2)", [built["4.5"], built["4.6"]],
                 _missing_figures_text(rig_missing, "rig_trials"), rig_figs + rig_extra),
        _section("Wall time per stage", [built["wall_time"]], bench_text),
    ]
    figures = rb_figs + fig_4_2 + ev_figs + ev_extra + rig_figs + rig_extra
    metrics = report_metrics(built, inputs, figures)
    intro = _intro(cfg, paths.read_root, raw, metrics, pub, inputs)
    md, page = write_report(Path(out_dir), TITLE, intro, sections)
    log.info("report: %d of %d thesis tables with numbers (complete: %s), %d figures, %d input(s) missing",
             metrics["tables_with_numbers"], len(T.THESIS_TABLES), metrics["tables_complete"],
             metrics["figures_embedded"], metrics["inputs_missing"])
    return ReportResult(md, page, [f.path for f in figures], metrics, inputs, built)


__all__ = ["build_report", "ReportResult", "report_metrics", "EVAL_FIGURES", "rig_figure_numbers", "TITLE"]
