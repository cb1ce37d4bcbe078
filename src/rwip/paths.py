"""Every path rwip reads or writes, in one place.

Artifacts live under ``<root>/<area>/<stage>/<key>/`` with ``area`` one of ``data``,
``models``, ``reports``. A stage run by DVC reads and writes the project's tracked
folders; a stage run by hand (a Hydra app, possibly ``--multirun``) reads the
tracked inputs but writes under its own Hydra output folder, never over them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


def project_root(start: Path | None = None) -> Path:
    """The folder holding ``dvc.yaml`` (``RWIP_ROOT`` overrides), searched upwards."""
    env = os.environ.get("RWIP_ROOT")
    if env:
        return Path(env).resolve()
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").exists() or (folder / "conf" / "config.yaml").exists():
            return folder
    return here


def conf_dir() -> Path:
    """The Hydra configuration folder ``conf/``."""
    return project_root() / "conf"


@dataclass(frozen=True)
class Paths:
    """Where one stage run reads (``read_root``) and writes (``write_root``)."""

    read_root: Path
    write_root: Path

    @classmethod
    def tracked(cls, root: Path | None = None) -> "Paths":
        """Read and write the project's own (DVC-tracked) folders."""
        r = Path(root) if root else project_root()
        return cls(r, r)

    def _pick(self, write: bool) -> Path:
        return self.write_root if write else self.read_root

    # ----------------------------------------------------------------- stages
    def check_config(self, write: bool = False) -> Path:
        """The configuration check's stamp (``data/check_config``)."""
        return self._pick(write) / "data" / "check_config"

    def sysid_record(self, write: bool = False) -> Path:
        """Identification records (``data/sysid_record``)."""
        return self._pick(write) / "data" / "sysid_record"

    def identify(self, write: bool = False) -> Path:
        """Identified plant and Table 4.1 (``data/identify``)."""
        return self._pick(write) / "data" / "identify"

    def identified_plant(self, write: bool = False) -> Path:
        """The identified parameter set used downstream as the nominal plant."""
        return self.identify(write) / "plant.yaml"

    def ocp(self, set_name: str, write: bool = False) -> Path:
        """Raw OCP trajectories of one set (``data/ocp/<set>``)."""
        return self._pick(write) / "data" / "ocp" / set_name

    def clean(self, set_name: str, write: bool = False) -> Path:
        """Filtered trajectories and the train/test split (``data/clean/<set>``)."""
        return self._pick(write) / "data" / "clean" / set_name

    def aggregate(self, job: str, write: bool = False) -> Path:
        """Closed-loop aggregation data of one training job (``data/aggregate/<job>``)."""
        return self._pick(write) / "data" / "aggregate" / job

    def model(self, name: str, write: bool = False) -> Path:
        """A trained model (``models/<name>``)."""
        return self._pick(write) / "models" / name

    def evaluate(self, write: bool = False) -> Path:
        """Closed-loop evaluation results (``reports/evaluate``)."""
        return self._pick(write) / "reports" / "evaluate"

    def ceiling(self, write: bool = False) -> Path:
        """The achievable ceiling's solves (``data/ceiling``)."""
        return self._pick(write) / "data" / "ceiling"

    def robustness(self, write: bool = False) -> Path:
        """The robustness benchmark (``reports/robustness``)."""
        return self._pick(write) / "reports" / "robustness"

    def rig_trials(self, write: bool = False) -> Path:
        """Rig trial logs and tables (``data/rig_trials``)."""
        return self._pick(write) / "data" / "rig_trials"

    def report(self, write: bool = False) -> Path:
        """The generated report (``reports/report``)."""
        return self._pick(write) / "reports" / "report"

    def work(self, stage: str, key: str | None = None) -> Path:
        """Resumable partial work of a stage run (``.rwip/work/<stage>[@<key>]``, not a
        DVC output: :mod:`rwip.staging`)."""
        return self.write_root / ".rwip" / "work" / (f"{stage}@{key}" if key else stage)

    def benchmarks(self) -> Path:
        """``reports/benchmarks.md`` (always in the project)."""
        return self.read_root / "reports" / "benchmarks.md"
