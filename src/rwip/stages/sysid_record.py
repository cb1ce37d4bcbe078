"""Stage ``sysid_record``: free responses and wheel spin-downs on the rig (thesis §4.1).

``python -m rwip.stages.sysid_record --config-dir . --config-name params`` (DVC) or
``python -m rwip.stages.sysid_record [rig=daq] [overrides]`` by hand. Writes
``data/sysid_record/{free_theta1,free_theta2,spindown_w1,spindown_w2}.parquet``
(:mod:`rwip.data.episodes` logs), ``records.json`` and ``metrics.json``. A killed run
resumes: finished records with the same configuration fingerprint are kept.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rwip.rig.recording import record_all
from rwip.rig.session import rig_session
from rwip.rig.twin import DigitalTwin
from rwip.staging import adopt, publish
from rwip.stages._app import StageContext, launch, write_json
from rwip.sysid.fit import FREE_RECORDS, SPIN_RECORDS
from rwip.tracking import params_hash

STAGE = "sysid_record"


def run(ctx: StageContext) -> dict[str, Any]:
    cfg = ctx.cfg
    rc = cfg.rig
    out = ctx.paths.sysid_record(write=True)
    out.mkdir(parents=True, exist_ok=True)
    # Records are taken into the work folder, a killed session keeps the finished ones,
    # and published at the end (rwip.staging).
    work = ctx.paths.work(STAGE)
    for name in (*FREE_RECORDS, *SPIN_RECORDS):
        adopt(out / f"{name}.parquet", work / f"{name}.parquet")
    work.mkdir(parents=True, exist_ok=True)
    # What the records depend on: the rig (not its trials) and the true plant (not
    # which nominal plant downstream stages use).
    fingerprint = params_hash({"rig": rc.model_dump(exclude={"trials"}), "plant": cfg.plant.model_dump(exclude={"source"})})
    meta = {"fingerprint": fingerprint, "rig_kind": rc.kind}
    with rig_session(cfg, rc) as (rig, estimator):
        records = record_all(rig, estimator, rc.sysid, work, meta, prompt=rc.operator)
        truth = rig.rig.truth if isinstance(rig.rig, DigitalTwin) else None
    info: dict[str, Any] = {
        "rig_kind": rc.kind, "period": rc.period, "fingerprint": fingerprint,
        "records": {n: f"{n}.parquet" for n in (*FREE_RECORDS, *SPIN_RECORDS)},
        "sysid": rc.sysid.model_dump(),
        # The twin's truth is stored for Table 4.1's comparison column only; identify
        # never uses it for fitting.
        "truth": None if truth is None else {**truth.to_dict(), "I_xx": truth.inertia[0, 0]},
    }
    for name in (*FREE_RECORDS, *SPIN_RECORDS):
        publish(work / f"{name}.parquet", out / f"{name}.parquet", keep=True)
    write_json(out / "records.json", info)
    metrics: dict[str, Any] = {"n_records": len(records), "rig_kind": rc.kind}
    for name in FREE_RECORDS:
        th = records[name].frame[["enc_theta1", "enc_theta2"]].to_numpy()
        metrics[f"{name}_initial_rad"] = float(np.max(np.abs(th[0])))
        metrics[f"{name}_final_abs_rad"] = float(np.max(np.abs(th[-1])))
    for w, name in enumerate(SPIN_RECORDS):
        metrics[f"{name}_peak_speed"] = float(np.nanmax(np.abs(records[name].frame[f"phi{w + 1}_dot"])))
    ctx.tracker.log_artifact(out)
    return metrics


def main() -> None:
    launch(STAGE, run, metrics_dir=lambda ctx: ctx.paths.sysid_record(write=True))


if __name__ == "__main__":
    main()
