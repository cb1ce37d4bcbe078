"""Resumable work kept outside DVC's outputs, so that the run cache stays on.

A stage that can be killed and resumed (OCP shards, ceiling solves, a training's
checkpoints and aggregation rounds, rig recordings and trial logs) writes its partial
work under ``.rwip/work/<stage>[@<key>]/`` (:meth:`rwip.paths.Paths.work`, ignored by
git and undeclared in ``dvc.yaml``) and *publishes* the finished result into its
declared outputs at the end. DVC deletes a stage's outputs before it runs it; the
work folder survives, so a killed run resumes. The outputs are ordinary (not
``persist``), so DVC's run cache records every stage run and restores it when the
same stage with the same dependencies and parameters comes again: a queued
experiment that only changes ``train.lr`` takes the OCP data from the cache instead
of solving them again.

Deleting ``.rwip/work`` is always safe: it only costs the resumption.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Iterable


def adopt(out: Path, work: Path) -> None:
    """Move a finished output into an absent work folder (a stage run again by hand, or
    a project from before work folders), so that the run resumes from it."""
    out, work = Path(out), Path(work)
    if out.exists() and not work.exists():
        work.parent.mkdir(parents=True, exist_ok=True)
        os.replace(out, work)


def publish(work: Path, out: Path, keep: bool = False, exclude: Iterable[str] = ()) -> None:
    """Make ``work`` (a file or folder) the declared output ``out``.

    Parameters
    ----------
    work, out : Path
    keep : bool
        Copy, keeping the work for a later run to continue from (a training's
        checkpoints); otherwise rename (same file system: atomic, no copy).
    exclude : iterable of str
        With ``keep``: glob patterns of files not copied (resume state such as ``*.pt``).
    """
    work, out = Path(work), Path(out)
    if exclude and not keep:
        raise ValueError("publish: exclude needs keep=True (a rename publishes everything)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.publish")
    _remove(tmp)
    if not keep:
        os.replace(work, tmp)
    elif work.is_dir():
        shutil.copytree(work, tmp, ignore=shutil.ignore_patterns(*exclude) if exclude else None)
    else:
        shutil.copy2(work, tmp)
    _remove(out)
    os.replace(tmp, out)


def discard(work: Path) -> None:
    """Remove a work folder whose result has been published in full."""
    _remove(Path(work))


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
