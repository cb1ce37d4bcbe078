"""Resumable, atomic Parquet shards of one trajectory set.

Layout of a set folder (``Paths.ocp(set)``)::

    steps/shard-00000.parquet   steps table (rwip.data.trajectories), trajectories 0..S-1
    meta/shard-00000.parquet    one metadata row per trajectory of the same shard
    meta/manifest.json          what the data depend on (config hash, shard size, count)

Shard ``i`` holds trajectory ids ``[i·S, min((i+1)·S, n))`` with ``S = shard_size``, so
its content depends only on ``i``, never on which worker solved it or when. Each file
is written atomically (temporary name, then rename) and the metadata file last: a
shard is finished exactly when its metadata file exists. A killed run therefore
leaves only finished shards (plus, at most, a steps file without metadata, which is
redone), and a restarted run solves the missing shards only.

If the manifest differs (a changed configuration), the folder never mixes the two: a
run that finds finished shards of another configuration stops and keeps them, naming
what differs, unless it is told to discard them (``shards.overwrite=true``).

One writer at a time: a writer holds ``<folder>/.writer.lock``
(:mod:`rwip.locking`) from before it touches the manifest until it stops, so a second
``generate`` of the same set — another configuration, a Hydra multirun, a command
typed twice — stops at once naming the first instead of mixing shards.

A finished shard is checked before it is trusted (:meth:`ShardStore.repair`): both
files readable Parquet, the metadata holding exactly the shard's ids, the steps the
same trajectories with the same number of rows each. A shard that fails (a truncated
or zero-byte file, a disk error) is removed with a warning and solved again.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import shutil
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from rwip.data.trajectories import read_parquet, write_parquet
from rwip.errors import DataError
from rwip.locking import writer_lock

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"


def _differences(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """Top-level manifest keys whose values differ (``["the manifest"]`` if none do)."""
    def text(v: Any) -> str:
        return json.dumps(v, sort_keys=True, default=str)

    keys = sorted(k for k in set(stored) | set(wanted)
                  if k != "fingerprint" and text(stored.get(k)) != text(wanted.get(k)))
    return keys or ["the manifest"]


def shard_ranges(n: int, shard_size: int) -> list[range]:
    """Trajectory ids of every shard: ``[range(0, S), range(S, 2S), …]`` covering ``0..n-1``."""
    if n < 1 or shard_size < 1:
        raise ValueError(f"need n >= 1 and shard_size >= 1, got {n}, {shard_size}")
    return [range(s, min(s + shard_size, n)) for s in range(0, n, shard_size)]


class ShardStore:
    """The shards of one set under ``folder``.

    Parameters
    ----------
    folder : Path
        The set folder (``Paths.ocp(set, write=True)``).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.steps_dir = self.folder / "steps"
        self.meta_dir = self.folder / "meta"

    def steps_path(self, index: int) -> Path:
        return self.steps_dir / f"shard-{index:05d}.parquet"

    def meta_path(self, index: int) -> Path:
        return self.meta_dir / f"shard-{index:05d}.parquet"

    # -------------------------------------------------------------------- lock
    @contextlib.contextmanager
    def writer(self, manifest: Mapping[str, Any]) -> Iterator[None]:
        """Hold the folder's writer lock (:func:`rwip.locking.writer_lock`) while the block
        runs; :class:`DataError` naming the other writer if a live one holds it."""
        with writer_lock(self.folder, self.fingerprint(manifest)):
            yield

    def check_manifest(self, manifest: Mapping[str, Any], what: str) -> None:
        """Raise :class:`DataError` unless the folder was written for ``manifest``.

        ``what`` names the stage that writes the folder, for the recovery line.
        """
        stored = self.manifest()
        if stored.get("fingerprint") != self.fingerprint(manifest):
            raise DataError(f"{self.folder}: written for another configuration (differs in: "
                            f"{', '.join(_differences(stored, manifest))}); rerun {what} with this configuration")

    # ---------------------------------------------------------------- manifest
    @staticmethod
    def fingerprint(manifest: Mapping[str, Any]) -> str:
        """Stable hash of a manifest mapping."""
        return hashlib.sha256(json.dumps(manifest, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def prepare(self, manifest: Mapping[str, Any], overwrite: bool = False) -> int:
        """Make the folder hold only shards of ``manifest``; return how many are finished.

        Parameters
        ----------
        manifest : mapping
            What the shards depend on.
        overwrite : bool
            ``shards.overwrite``: discard finished shards of another configuration.

        Raises
        ------
        DataError
            The folder holds finished shards of another configuration (or of an unknown
            one) and ``overwrite`` is false; nothing is deleted.
        """
        wanted = {"fingerprint": self.fingerprint(manifest), **manifest}
        path = self.meta_dir / MANIFEST
        stale = None
        if path.exists():
            try:
                old = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError):
                old = {}
            if old.get("fingerprint") != wanted["fingerprint"]:
                stale = _differences(old, manifest)
        elif self.steps_dir.exists() or self.meta_dir.exists():
            stale = ["no manifest"]
        if stale is not None:
            n = len(self.finished())
            if n and not overwrite:
                raise DataError(
                    f"{self.folder}: holds {n} finished shard(s) of another configuration (differs in: "
                    f"{', '.join(stale)}); they are kept. Go back to that configuration to resume them, or rerun "
                    "with shards.overwrite=true to discard them and start over")
            if n:
                log.warning("%s: discarding %d finished shard(s) of another configuration (shards.overwrite)",
                            self.folder, n)
            self.clear()
        self.meta_dir.mkdir(parents=True, exist_ok=True)
        self.steps_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{MANIFEST}.tmp")
        tmp.write_text(json.dumps(wanted, indent=2, sort_keys=True, default=str) + "\n")
        tmp.replace(path)
        # Leftover temporary files of a killed writer are never valid data.
        for stale in list(self.steps_dir.glob(".*.tmp")) + list(self.meta_dir.glob(".*.tmp")):
            stale.unlink(missing_ok=True)
        return len(self.finished())

    def clear(self) -> None:
        """Delete all shards (and the manifest)."""
        for d in (self.steps_dir, self.meta_dir):
            if d.exists():
                shutil.rmtree(d)

    # ------------------------------------------------------------------ shards
    def finished(self) -> set[int]:
        """Indices of shards whose metadata (written last) and steps both exist."""
        done = set()
        for p in self.meta_dir.glob("shard-*.parquet"):
            i = int(p.stem.split("-")[1])
            if self.steps_path(i).exists():
                done.add(i)
        return done

    def problem(self, index: int, ids: Sequence[int] | None = None) -> str | None:
        """Why finished shard ``index`` cannot be used, or ``None`` if it can.

        Parameters
        ----------
        index : int
        ids : sequence of int, optional
            The trajectory ids the shard must hold, in any order (:func:`shard_ranges`, or
            the draw indices an aggregation round chose).
        """
        try:
            meta_ids = pq.read_table(self.meta_path(index), columns=["traj_id"]).column(0).to_numpy()
            steps_ids = pq.read_table(self.steps_path(index), columns=["traj_id"]).column(0).to_numpy()
        except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a damaged file
            return f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
        held = np.sort(meta_ids)
        if ids is not None and not np.array_equal(held, want := np.sort(np.asarray(ids))):
            return f"it holds trajectories {held[:3].tolist()}… instead of {want[:3].tolist()}…"
        unique, counts = np.unique(steps_ids, return_counts=True)
        if len(held) == 0 or not np.array_equal(unique, held):
            return "its steps and metadata hold different trajectories"
        if counts.min() != counts.max():
            return "its trajectories have different numbers of steps"
        return None

    def repair(self, ranges: Sequence[Sequence[int]]) -> dict[int, str]:
        """Check every finished shard; remove the unusable ones so that they are solved again.

        ``ranges[i]``: the trajectory ids shard ``i`` must hold.

        Returns
        -------
        dict
            ``{shard index: reason}`` of the shards removed.
        """
        removed = {}
        for i in sorted(self.finished()):
            why = self.problem(i, ranges[i] if i < len(ranges) else None)
            if why is not None:
                log.warning("%s: shard %d: %s; removed, it is solved again", self.folder, i, why)
                self.meta_path(i).unlink(missing_ok=True)
                self.steps_path(i).unlink(missing_ok=True)
                removed[i] = why
        return removed

    def write(self, index: int, steps: pd.DataFrame, meta: pd.DataFrame) -> None:
        """Write shard ``index``: steps first, metadata last (each atomic)."""
        write_parquet(steps, self.steps_path(index))
        write_parquet(meta, self.meta_path(index))

    def read_meta(self, expect_n: int | None = None) -> pd.DataFrame:
        """Metadata of all finished shards, sorted by ``traj_id``.

        Parameters
        ----------
        expect_n : int, optional
            Check that exactly trajectories ``0..expect_n-1`` are present, once each.

        Raises
        ------
        DataError
            Missing folder or shards, duplicates or gaps; names the folder.
        """
        if not (self.meta_dir / MANIFEST).exists():
            raise DataError(f"{self.folder}: no OCP shards here (run the generate stage first)")
        files = sorted(self.meta_path(i) for i in self.finished())
        if not files:
            raise DataError(f"{self.meta_dir}: no finished shards (run the generate stage first)")
        for i in sorted(self.finished()):
            why = self.problem(i)
            if why is not None:
                raise DataError(f"{self.folder}: shard {i}: {why}; rerun the stage that wrote it "
                                "(e.g. dvc repro generate@<set>): it checks its shards and solves a damaged one again")
        meta = pd.concat([read_parquet(f, required=("traj_id",)) for f in files], ignore_index=True)
        meta = meta.sort_values("traj_id", kind="stable").reset_index(drop=True)
        ids = meta["traj_id"].to_numpy()
        if len(np.unique(ids)) != len(ids):
            raise DataError(f"{self.meta_dir}: duplicate traj_id values")
        if expect_n is not None and not np.array_equal(ids, np.arange(expect_n)):
            missing = np.setdiff1d(np.arange(expect_n), ids)
            raise DataError(
                f"{self.meta_dir}: expected trajectories 0..{expect_n - 1}, {len(missing)} missing "
                f"(first {missing[:5].tolist()}); rerun the generate stage to finish it"
            )
        return meta

    def read(self, expect_n: int | None = None, traj_ids: np.ndarray | None = None
             ) -> tuple[pd.DataFrame, pd.DataFrame]:
        """Steps and metadata of all finished shards (or only ``traj_ids``), sorted.

        Raises
        ------
        DataError
            As :meth:`read_meta`, or steps that do not match the metadata.
        """
        meta = self.read_meta(expect_n)
        index = sorted(self.finished())
        if traj_ids is not None:
            meta = meta[meta["traj_id"].isin(traj_ids)].reset_index(drop=True)
        frames = []
        for i in index:
            part = read_parquet(self.steps_path(i), required=("traj_id", "k"))
            if traj_ids is not None:
                part = part[part["traj_id"].isin(traj_ids)]
            frames.append(part)
        steps = pd.concat(frames, ignore_index=True).sort_values(["traj_id", "k"], kind="stable")
        if not np.array_equal(np.unique(steps["traj_id"].to_numpy()), meta["traj_id"].to_numpy()):
            raise DataError(f"{self.folder}: steps and metadata hold different trajectories")
        return steps.reset_index(drop=True), meta

    def manifest(self) -> dict[str, Any]:
        """The manifest written by :meth:`prepare`."""
        path = self.meta_dir / MANIFEST
        if not path.exists():
            raise DataError(f"{path}: not found (run the generate stage first)")
        return json.loads(path.read_text())
