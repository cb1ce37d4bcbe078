"""The shared wrapper that turns ``run(ctx) -> metrics`` into a Hydra app."""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from rwip import interrupts
from rwip.config.schema import RwipConfig, validate
from rwip.errors import ConfigError, DataError
from rwip.interrupts import Interrupted
from rwip.paths import Paths, project_root
from rwip.tracking import Tracker

log = logging.getLogger("rwip")


@dataclass
class StageContext:
    """What a stage's ``run`` gets.

    Attributes
    ----------
    cfg : RwipConfig
        The validated configuration.
    raw : dict
        The same configuration as a plain mapping (for logging and saving).
    stage, key : str
        The DVC stage name and its ``foreach`` key (``None`` if it has none).
    paths : Paths
        Where to read inputs and write outputs.
    tracker : Tracker
        The MLflow run of this stage run.
    """

    cfg: RwipConfig
    raw: dict[str, Any]
    stage: str
    key: str | None
    paths: Paths
    tracker: Tracker = field(default_factory=lambda: Tracker(None))


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=float) + "\n")
    tmp.replace(path)


#: Exit codes of an interrupted stage: 128 + the signal number, as shells report them.
EXIT_SIGINT, EXIT_SIGTERM = 130, 143


def _dvc_mode() -> bool:
    return "params" in sys.argv and "--config-name" in sys.argv


def execute(
    stage: str,
    run: Callable[[StageContext], dict[str, Any]],
    raw: dict[str, Any],
    paths: Paths,
    metrics_dir: Callable[[StageContext], Path] | None = None,
) -> dict[str, Any]:
    """Validate ``raw``, run the stage inside an MLflow run, write ``metrics.json``."""
    cfg = validate(raw)
    key = cfg.key
    ctx = StageContext(cfg=cfg, raw=raw, stage=stage, key=key, paths=paths)
    t0 = time.perf_counter()
    # Writing the tracked folders is what a pipeline run does (DVC, or --config-name params).
    pipeline = paths.write_root == paths.read_root
    with Tracker.start(cfg, stage, key, paths.read_root, raw, pipeline=pipeline) as tracker:
        ctx.tracker = tracker
        metrics = run(ctx)
        metrics = {**metrics, "wall_time_s": round(time.perf_counter() - t0, 3)}
        # The stage's own record first: tracking after it may fail without losing it.
        out = metrics_dir(ctx) / "metrics.json" if metrics_dir is not None else None
        if out is not None:
            write_json(out, metrics)
        tracker.log_metrics(metrics)
        if out is not None:
            tracker.log_artifact(out)
    name = f"{stage}@{key}" if key else stage
    summary = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in metrics.items()
                        if isinstance(v, (int, float, str)) and not isinstance(v, bool))
    log.info("%s done: %s", name, summary)
    return metrics


def launch(
    stage: str,
    run: Callable[[StageContext], dict[str, Any]],
    metrics_dir: Callable[[StageContext], Path] | None = None,
) -> None:
    """Command-line entry point of a stage (a Hydra app)."""
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    dvc_mode = _dvc_mode()
    if dvc_mode:
        # Under DVC the stage writes only its declared outputs: no Hydra run folder.
        sys.argv += ["hydra.run.dir=.", "hydra.output_subdir=null", "hydra/job_logging=stdout"]
    root = project_root()

    @hydra.main(config_path=str(root / "conf"), config_name="config", version_base=None)
    def _main(cfg: Any) -> None:
        raw = OmegaConf.to_container(cfg, resolve=True)
        if dvc_mode:
            paths = Paths.tracked(root)
        else:
            paths = Paths(read_root=root, write_root=Path(HydraConfig.get().runtime.output_dir))
        name = f"{stage}@{raw.get('key')}" if raw.get("key") else stage
        try:
            execute(stage, run, raw, paths, metrics_dir)
        except (ConfigError, DataError) as exc:
            # One line naming the key or file; finished outputs stay where they are.
            print(str(exc), file=sys.stderr)
            raise SystemExit(2) from None
        except (KeyboardInterrupt, Interrupted) as exc:
            term = isinstance(exc, Interrupted)
            print(f"{name}: interrupted ({'SIGTERM' if term else 'SIGINT'}); finished work is kept, run the "
                  "stage again (or dvc repro) to resume", file=sys.stderr)
            raise SystemExit(EXIT_SIGTERM if term else EXIT_SIGINT) from None

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    interrupts.install()
    _main()
