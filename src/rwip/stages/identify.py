"""Stage ``identify``: k1, k2, b1, b2 and b_w1, b_w2 from the records (Table 4.1, Fig 4-2).

Reads ``data/sysid_record`` and the CAD values in ``plant.params``; writes
``data/identify/plant.yaml`` (``{params: PlantParams.to_dict(), nuisance: …, fit: …}``,
the nominal plant of every downstream stage when ``plant.source=identified``),
``table_4_1.csv``/``.json``, ``fig_4_2.png`` and ``metrics.json``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rwip.data.episodes import DataFileError, read_episode
from rwip.stages._app import StageContext, launch, write_json
from rwip.sysid.fit import FREE_RECORDS, SPIN_RECORDS, identify
from rwip.sysid.tables import plot_fig_4_2, table_4_1

STAGE = "identify"


def _atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run(ctx: StageContext) -> dict[str, Any]:
    cfg = ctx.cfg
    rc = cfg.rig
    src = ctx.paths.sysid_record()
    info_path = src / "records.json"
    if not info_path.exists():
        raise DataFileError(f"identification records not found: {info_path} (run the sysid_record stage)")
    info = json.loads(info_path.read_text())
    records = {n: read_episode(src / f"{n}.parquet") for n in (*FREE_RECORDS, *SPIN_RECORDS)}
    base = cfg.plant.params.to_params()
    ident = identify(records, base, rc.sysid.spindown_min_speed)
    table = table_4_1(ident, info.get("truth"))

    out = ctx.paths.identify(write=True)
    fitted = ident.identified()
    doc = {
        "params": ident.params.to_dict(),
        "nuisance": {k: fitted[k] for k in ("theta1_0", "theta2_0")},
        "fit": {
            "stderr": {**ident.free.stderr, **{f"b_w{s.wheel + 1}": s.b_w_stderr for s in ident.spindown}},
            "free_response_rms_rad": ident.free.rms,
            "spindown_rms_rad_s": [s.rms for s in ident.spindown],
        },
        "source": {"records": str(src), "rig_kind": info.get("rig_kind"),
                   "identified": ["k1", "k2", "b1", "b2", "b_w1", "b_w2"], "rest": "plant.params (CAD)"},
    }
    _atomic_text(ctx.paths.identified_plant(write=True), yaml.safe_dump(doc, sort_keys=False))
    _atomic_text(out / "table_4_1.csv", table.to_csv(index=False))
    write_json(out / "table_4_1.json", json.loads(table.to_json(orient="records")))
    plot_fig_4_2(ident, out / "fig_4_2.png")
    for name in ("table_4_1.csv", "fig_4_2.png", "plant.yaml"):
        ctx.tracker.log_artifact(out / name)

    metrics: dict[str, Any] = {k: float(v) for k, v in fitted.items()}
    metrics["free_response_rms_rad"] = ident.free.rms
    metrics["function_evaluations"] = ident.free.nfev
    rel = table.set_index("key")["rel_error_vs_truth"]
    for k in fitted:
        if k in rel and np.isfinite(rel[k]):
            metrics[f"rel_error_{k}"] = float(rel[k])
    return metrics


def main() -> None:
    launch(STAGE, run, metrics_dir=lambda ctx: ctx.paths.identify(write=True))


if __name__ == "__main__":
    main()
