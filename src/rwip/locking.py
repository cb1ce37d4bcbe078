"""One writer at a time for a folder of resumable work: ``<folder>/.writer.lock``.

A writer holds the lock file (its host, process id, start time and configuration
fingerprint) from before it touches the folder until it stops, so a second process
that would write the same folder — another configuration, a Hydra multirun, a command
typed twice, a run by hand beside ``dvc repro`` — stops at once naming the first
instead of mixing their work. A lock left by a process that no longer runs on this
host is taken over with a warning. Used by :class:`rwip.data.shards.ShardStore` (OCP,
ceiling and aggregation shards) and by a training job's work folder
(:func:`rwip.training.job.fit_job`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import time
from pathlib import Path
from typing import Iterator

from rwip.errors import DataError

log = logging.getLogger(__name__)

#: The lock file's name inside the folder it guards.
LOCK = ".writer.lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: it exists
        return True
    return True


@contextlib.contextmanager
def writer_lock(folder: Path, fingerprint: str) -> Iterator[None]:
    """Hold ``folder``'s writer lock while the block runs (the folder is created).

    Parameters
    ----------
    folder : Path
        The folder of resumable work.
    fingerprint : str
        The writer's configuration, named to a second writer that is refused.

    Raises
    ------
    DataError
        Another live process holds it; the message names it and the lock file.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK
    me = {"host": socket.gethostname(), "pid": os.getpid(), "since": time.strftime("%Y-%m-%d %H:%M:%S"),
          "fingerprint": fingerprint}
    while True:
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                owner = json.loads(path.read_text())
            except (OSError, ValueError):
                owner = {}
            if owner.get("host") == me["host"] and isinstance(owner.get("pid"), int) and not _alive(owner["pid"]):
                log.warning("%s: taking over the lock of process %s, which no longer runs", folder, owner["pid"])
                path.unlink(missing_ok=True)
                continue
            raise DataError(
                f"{folder}: another writer is at work (process {owner.get('pid', '?')} on "
                f"{owner.get('host', '?')} since {owner.get('since', '?')}, configuration "
                f"{owner.get('fingerprint', '?')}); wait for it or stop it, and delete {path} only if it is "
                "gone") from None
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(me) + "\n")
        break
    try:
        yield
    finally:
        try:
            if json.loads(path.read_text()).get("pid") == me["pid"]:
                path.unlink()
        except (OSError, ValueError):
            pass
