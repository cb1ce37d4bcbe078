"""Tolerant reading of the upstream stages' files.

The report runs last but is also run by hand while stages are missing; a missing or
unreadable file must become a sentence in the report, not a traceback. Every read is
recorded, so the stage can say what it used and what it lacked.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

log = logging.getLogger(__name__)


@dataclass
class Inputs:
    """Reads files under ``root`` and keeps notes of what was missing.

    Attributes
    ----------
    root : Path
        The project root the upstream outputs live under (``Paths.read_root``).
    used : list of Path
        Files read successfully.
    missing : list of (Path, str)
        Files absent or unreadable, with the stage that writes them.
    """

    root: Path
    used: list[Path] = field(default_factory=list)
    missing: list[tuple[Path, str]] = field(default_factory=list)

    def rel(self, path: Path) -> str:
        """``path`` relative to the root where possible (for notes)."""
        try:
            return Path(path).resolve().relative_to(Path(self.root).resolve()).as_posix()
        except ValueError:
            return str(path)

    def note(self, path: Path, stage: str, problem: str = "not found") -> str:
        """The sentence a section shows for a file it could not use."""
        return f"`{self.rel(path)}` {problem}: run the `{stage}` stage (`dvc repro {stage}`) to fill this in."

    def _fail(self, path: Path, stage: str, problem: str, notes: list[str]) -> None:
        self.missing.append((Path(path), stage))
        notes.append(self.note(path, stage, problem))
        log.warning("report: %s %s (stage %s)", self.rel(path), problem, stage)

    def json(self, path: Path, stage: str, notes: list[str]) -> Any | None:
        """Parsed JSON of ``path``, or ``None`` with a note appended to ``notes``."""
        path = Path(path)
        if not path.is_file():
            self._fail(path, stage, "not found", notes)
            return None
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            self._fail(path, stage, f"could not be read ({exc})", notes)
            return None
        self.used.append(path)
        return data

    def csv(self, path: Path, stage: str, notes: list[str]) -> pd.DataFrame | None:
        """``path`` as a DataFrame, or ``None`` with a note appended to ``notes``."""
        path = Path(path)
        if not path.is_file():
            self._fail(path, stage, "not found", notes)
            return None
        try:
            frame = pd.read_csv(path)
        except (OSError, ValueError) as exc:
            self._fail(path, stage, f"could not be read ({exc})", notes)
            return None
        self.used.append(path)
        return frame

    def figure(self, path: Path) -> Path | None:
        """``path`` if it is a PNG file that exists (figures are optional: no note here)."""
        path = Path(path)
        if path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n":
            self.used.append(path)
            return path
        return None


__all__ = ["Inputs"]
