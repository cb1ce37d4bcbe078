"""Fresh copies of the project, as a clone would have it (integration tests, benchmarks)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from rwip.paths import project_root


def copy_worktree(dest: Path, source: Path | None = None) -> Path:
    """Copy the files git tracks or would track (not ignored outputs) into ``dest``."""
    src_root = source or project_root()
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=src_root,
                           capture_output=True, text=True, check=True).stdout.split("\0")
    for rel in filter(None, files):
        src = src_root / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest
