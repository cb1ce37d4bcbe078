"""MLflow, in one place: every stage run is one MLflow run.

The embedded default is ``sqlite:///mlflow.db`` with artifacts in ``./mlruns``
(``conf/tracking``); ``MLFLOW_TRACKING_URI`` sends everything to a server instead.
Runs of one ``dvc repro`` share the ``rwip.pipeline`` tag — the git commit plus the
hash of the whole composed configuration, or ``RWIP_PIPELINE_ID`` when set — so the
UI groups a whole pipeline run (search ``tags.rwip.pipeline = '…'``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import subprocess
from pathlib import Path
from typing import Any, Iterator, Mapping

from rwip import interrupts

log = logging.getLogger(__name__)


def git_commit(root: Path) -> str:
    """Current commit of ``root`` (``unknown`` outside git)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def params_hash(params: Mapping[str, Any]) -> str:
    """Stable short hash of a parameter mapping."""
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:12]


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}} -> {"a.b": 1}``; lists become strings."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = json.dumps(v) if isinstance(v, (list, tuple)) else v
    return out


def store_root(root: Path) -> Path:
    """Folder of the embedded store: the project, also for queued DVC experiments.

    ``dvc queue`` runs each experiment in a temporary copy under
    ``<project>/.dvc/tmp/exps/``; its MLflow runs belong in the project's store, not
    in a copy that DVC deletes afterwards.
    """
    parts = Path(root).resolve().parts
    for i in range(len(parts) - 2):
        if parts[i : i + 3] == (".dvc", "tmp", "exps"):
            return Path(*parts[:i])
    return Path(root).resolve()


def tracking_uri(cfg_tracking: Any, root: Path) -> str:
    """``MLFLOW_TRACKING_URI`` if set, else the configured URI, made absolute under the
    project's :func:`store_root`."""
    uri = os.environ.get("MLFLOW_TRACKING_URI") or cfg_tracking.uri
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        uri = "sqlite:///" + str((store_root(root) / uri.removeprefix("sqlite:///")).resolve())
    return uri


#: Seconds the start of a stage waits for a tracking server before it stops.
PREFLIGHT_TIMEOUT_S = 5.0
#: Bounds on MLflow's own HTTP retries, so that a server lost mid-stage costs seconds, not minutes.
HTTP_LIMITS = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10",
               "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1"}


def preflight(uri: str, timeout: float = PREFLIGHT_TIMEOUT_S) -> None:
    """Check once, with a short timeout, that a tracking server answers.

    Only ``http(s)://`` URIs are checked (MLflow's ``/health``); local stores need no
    server. Raises :class:`rwip.errors.ConfigError` with one line naming the
    URI and where it came from, before the stage has done any work.
    """
    if not uri.startswith(("http://", "https://")):
        return
    import urllib.error
    import urllib.request

    from rwip.errors import ConfigError

    source = "MLFLOW_TRACKING_URI" if os.environ.get("MLFLOW_TRACKING_URI") else "tracking.uri"
    try:
        with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout) as r:  # noqa: S310 - user's server
            r.read(64)
    except urllib.error.HTTPError:
        return  # it answers (a proxy or an older server without /health): good enough
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        raise ConfigError(
            source, f"no MLflow server answers at {uri} within {timeout:g} s ({reason}); start "
            "it, unset MLFLOW_TRACKING_URI to use the project's local store, or set tracking.enabled=false"
        ) from None


@contextlib.contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    """An exclusive lock beside a local SQLite store (``<db>.lock``); nothing for a server."""
    if not uri.startswith("sqlite:///"):
        yield
        return
    import fcntl

    db = Path(uri.removeprefix("sqlite:///"))
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class Tracker:
    """One MLflow run; a no-op when ``tracking.enabled`` is false.

    Once a run has started, tracking never costs the stage its work: a logging call
    that fails (a server that went away) is reported once as a warning and tracking is
    switched off for the rest of the run.

    Use as ``with Tracker.start(cfg, stage, key, root, params) as tr: tr.log_metrics(...)``.
    """

    #: The alias of the registered model version the pipeline serves (``models:/<name>@pipeline``).
    PIPELINE_ALIAS = "pipeline"

    def __init__(self, mlflow_module: Any | None, pipeline: bool = False) -> None:
        self.mlflow = mlflow_module
        self.pipeline = pipeline

    @property
    def active(self) -> bool:
        return self.mlflow is not None

    @classmethod
    @contextlib.contextmanager
    def start(
        cls, cfg: Any, stage: str, key: str | None, root: Path, params: Mapping[str, Any], pipeline: bool = False
    ) -> Iterator["Tracker"]:
        """``pipeline``: the run writes the project's tracked outputs (``dvc repro``, ``dvc
        exp run``): only such runs move the registered models' ``@pipeline`` alias."""
        if not cfg.tracking.enabled:
            yield cls(None)
            return
        uri = tracking_uri(cfg.tracking, root)
        preflight(uri)
        if uri.startswith(("http://", "https://")):
            for k, v in HTTP_LIMITS.items():
                os.environ.setdefault(k, v)
        import mlflow

        mlflow.set_tracking_uri(uri)
        with _store_lock(uri), interrupts.deferred():
            # Two stages starting on a fresh local store at once (`dvc queue start -j 2`)
            # both ran MLflow's schema creation, and one failed ("table … already
            # exists"): create the store and the experiment one process at a time.
            exp = mlflow.get_experiment_by_name(cfg.tracking.experiment)
            if exp is None:
                artifacts = None
                if uri.startswith("sqlite:///"):
                    # Artifacts beside the database, not in whatever folder we run from.
                    db = Path(uri.removeprefix("sqlite:///"))
                    artifacts = (db.parent / cfg.tracking.artifact_location).resolve().as_uri()
                mlflow.create_experiment(cfg.tracking.experiment, artifact_location=artifacts)
            mlflow.set_experiment(cfg.tracking.experiment)
        commit = git_commit(root)
        name = f"{stage}@{key}" if key else stage
        tags = {
            "rwip.stage": stage,
            "rwip.key": key or "",
            "rwip.git_commit": commit,
            "rwip.params_hash": params_hash(params),
            "rwip.pipeline": os.environ.get("RWIP_PIPELINE_ID")
            or f"{commit[:10]}-{params_hash({k: v for k, v in params.items() if k != 'key'})}",
            "rwip.scale": str(getattr(cfg, "scale_name", "")),
            "rwip.run_kind": "pipeline" if pipeline else "by_hand",
            # DVC names each `dvc exp run` (and queued) experiment in the environment.
            "rwip.dvc_exp": os.environ.get("DVC_EXP_NAME", ""),
        }
        with interrupts.deferred():
            run = mlflow.start_run(run_name=name, tags=tags)
        tracker = cls(mlflow, pipeline=pipeline)
        status = "FAILED"
        try:
            flat = flatten(params)
            items = list(flat.items())
            for i in range(0, len(items), 100):  # MLflow caps a batch at 100 params
                tracker._guard("log_params", mlflow.log_params, dict(items[i : i + 100]))
            yield tracker
            status = "FINISHED"
        finally:
            if tracker.active:
                tracker._guard("end_run", mlflow.end_run, status)
            elif mlflow.active_run() is not None and mlflow.active_run().info.run_id == run.info.run_id:
                with contextlib.suppress(Exception), interrupts.deferred():
                    mlflow.end_run(status)

    def _guard(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> None:
        """Call an MLflow function; on failure warn once and stop tracking this run."""
        if not self.active:
            return
        try:
            with interrupts.deferred():  # a signal mid-commit would leave the store locked
                fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - MLflow and its HTTP client raise many types
            log.warning("tracking: %s failed (%s: %s); the stage goes on without MLflow for this run",
                        what, type(exc).__name__, str(exc).splitlines()[0][:200] if str(exc) else "")
            self.mlflow = None

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        if not self.active:
            return
        numeric = {k: float(v) for k, v in flatten(metrics).items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
        if numeric:
            self._guard("log_metrics", self.mlflow.log_metrics, numeric, step=step)

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        if self.active and Path(path).exists():
            if Path(path).is_dir():
                self._guard("log_artifacts", self.mlflow.log_artifacts, str(path), artifact_path)
            else:
                self._guard("log_artifact", self.mlflow.log_artifact, str(path), artifact_path)

    def log_torch_model(self, model: Any, name: str, input_example: Any, dynamic_axes: tuple[int, ...] = (0,)) -> None:
        """Log a PyTorch model with signature and input example, registered as ``name``.

        Parameters
        ----------
        model : torch.nn.Module
            The eager network; it is pickled with rwip's own source beside it
            (``code_paths``), so the registered model loads where rwip is not installed.
            MLflow's default format (torch.export, "pt2") specialises every non-batch
            dimension to the example's size, and the stride guards to its memory layout,
            so a stateful network logged that way refuses sequences of any other length.
        name : str
            Registered model name.
        input_example : numpy.ndarray
            An input of the model's forward, e.g. (B, W, F) or, stateful, (B, T, F).
        dynamic_axes : tuple of int
            Input axes of any size in the signature (batch; stateful networks also time).
        """
        if not self.active:
            return
        import mlflow.pytorch
        import numpy as np
        import torch
        from mlflow.models import ModelSignature
        from mlflow.types import Schema, TensorSpec

        example = np.ascontiguousarray(input_example, dtype=np.float32)
        with torch.no_grad():
            with_out = model(torch.as_tensor(example)).numpy()

        def spec(a: np.ndarray, axes: tuple[int, ...]) -> Schema:
            return Schema([TensorSpec(a.dtype, tuple(-1 if i in axes else n for i, n in enumerate(a.shape)))])

        out_axes = tuple(i for i in dynamic_axes if i < with_out.ndim - 1)
        signature = ModelSignature(inputs=spec(example, dynamic_axes), outputs=spec(with_out, out_axes))
        # Naming the requirements spares MLflow a ~17 s subprocess that infers them.
        requirements = [f"torch=={torch.__version__.split('+')[0]}", f"mlflow=={self.mlflow.__version__}"]
        logged: list[Any] = []
        self._guard(
            "log_model", lambda **kw: logged.append(mlflow.pytorch.log_model(**kw)),
            pytorch_model=model, name="model", signature=signature, input_example=example,
            registered_model_name=name, pip_requirements=requirements,
            serialization_format="pickle", code_paths=[str(Path(__file__).parent)],
        )
        version = getattr(logged[0], "registered_model_version", None) if logged else None
        if version is None or not self.active:
            return
        client = self.mlflow.MlflowClient()
        kind = "pipeline" if self.pipeline else "by_hand"
        self._guard("set_model_version_tag", client.set_model_version_tag, name, str(version), "rwip.run_kind", kind)
        if self.pipeline:
            # Hand runs and multiruns register versions too; only a stage run of the
            # pipeline moves what `models:/<name>@pipeline` serves.
            self._guard("set_registered_model_alias", client.set_registered_model_alias, name,
                        self.PIPELINE_ALIAS, str(version))


def ui_url(base: str, experiment_id: str) -> str:
    """The MLflow UI page of an experiment's runs table.

    MLflow 3's UI opens in its GenAI mode (a "send your first trace" page); training
    runs show under the "Model training" switch, which the UI takes from the
    ``workflowType`` query parameter before its stored preference.
    """
    return f"{base.rstrip('/')}/#/experiments/{experiment_id}?workflowType=machine_learning"


def main(argv: list[str] | None = None) -> None:
    """``python -m rwip.tracking ui [--port N] [--host H]``: the MLflow UI on the project's
    store, printing the address of rwip's runs table first."""
    import argparse
    import sys

    from mlflow.tracking import MlflowClient

    from rwip.config import compose
    from rwip.paths import project_root

    ap = argparse.ArgumentParser(prog="python -m rwip.tracking", description=main.__doc__)
    ap.add_argument("command", choices=["ui"])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=5000)
    args = ap.parse_args(argv)
    cfg = compose([])
    root = project_root()
    uri = tracking_uri(cfg.tracking, root)
    exp = MlflowClient(tracking_uri=uri).get_experiment_by_name(cfg.tracking.experiment)
    base = f"http://{args.host}:{args.port}"
    if uri.startswith(("http://", "https://")):
        base = uri
    if exp is None:
        print(f"no experiment {cfg.tracking.experiment!r} in {uri} yet (run a stage first); the UI opens at {base}")
    else:
        print(f"rwip's runs: {ui_url(base, exp.experiment_id)}", flush=True)
    if uri.startswith(("http://", "https://")):
        return  # a tracking server already serves its own UI
    mlflow_bin = Path(sys.executable).with_name("mlflow")
    os.execv(str(mlflow_bin), [str(mlflow_bin), "ui", "--backend-store-uri", uri, "--host", args.host,
                               "--port", str(args.port)])


if __name__ == "__main__":
    main()
