"""Work is never lost: atomic autosave to a recovery file, and recovery after a crash.

Within ``delay`` seconds of an edit the annotator writes the whole project, atomically, to the
*recovery file* next to it: ``scene.vispose.json`` -> ``scene.vispose.json.autosave`` (same
JSON schema, input paths relative to the same folder, so it loads with
:func:`vispose.project.load_project`). An explicit save (Ctrl+S) writes the project itself
(:func:`vispose.project.save_project`, atomic, one backup) and removes the recovery file; so
does quitting with "discard". A recovery file that is still there when the project is opened
means the last session ended without saving (a crash, a kill, a power cut): the annotator
offers to restore it.

A project that has never been saved (started from ``--images/--camera/--poses``) autosaves the
same way next to the path it will be saved to.
"""

from __future__ import annotations

import contextlib
import datetime
import os
from dataclasses import dataclass
from pathlib import Path

from vispose.io_utils import save_json
from vispose.project import AnnotationProject, load_project
from vispose.project.lock import writing
from vispose.project.schema import project_to_dict
from vispose.temp_files import sweep_stale_temporaries

RECOVERY_SUFFIX = ".autosave"


def recovery_path(project_path: str | Path) -> Path:
    """``<project>.autosave`` next to the project file."""
    p = Path(project_path)
    return p.with_name(p.name + RECOVERY_SUFFIX)


def write_recovery(project: AnnotationProject, project_path: str | Path) -> Path:
    """Atomically write ``project`` to the recovery file of ``project_path``."""
    target = recovery_path(project_path)
    with writing(project_path):  # the annotator holds the lock; anyone else is refused
        sweep_stale_temporaries(target)  # what killed autosaves left behind
        save_json(target, project_to_dict(project, base_dir=Path(project_path).absolute().parent))
    return target


@dataclass(frozen=True)
class RecoveryInfo:
    """A recovery file left behind by an earlier session."""

    path: Path
    modified: datetime.datetime
    newer_than_project: bool

    def describe(self) -> str:
        when = self.modified.strftime("%Y-%m-%d %H:%M:%S")
        rel = "newer than" if self.newer_than_project else "older than"
        return f"unsaved work autosaved at {when} ({rel} the project file) was found: {self.path.name}"


def find_recovery(project_path: str | Path) -> RecoveryInfo | None:
    """The recovery file of ``project_path`` if one exists."""
    rec = recovery_path(project_path)
    if not rec.is_file():
        return None
    mtime = rec.stat().st_mtime
    proj = Path(project_path)
    newer = not proj.is_file() or mtime >= proj.stat().st_mtime
    return RecoveryInfo(rec, datetime.datetime.fromtimestamp(mtime), newer)


def load_recovery(project_path: str | Path, *, allow_outside: bool = False) -> AnnotationProject:
    """The project stored in the recovery file (inputs checked later, as for the project;
    input paths held to the project's folder unless ``allow_outside``)."""
    return load_project(recovery_path(project_path), verify="skip", allow_outside=allow_outside)


def discard_recovery(project_path: str | Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(recovery_path(project_path))


class Autosaver:
    """Schedules recovery writes: call :meth:`edited` after each change and :meth:`tick` often.

    A write happens at most ``delay`` seconds after the first unsaved edit (edits in between do
    not postpone it, so a long drag is still saved within ``delay``). ``clock`` times are in
    seconds (``time.monotonic()`` in the app; tests pass their own).
    """

    def __init__(self, project_path: str | Path, delay: float = 2.0) -> None:
        self.project_path = Path(project_path)
        self.delay = float(delay)
        self._due: float | None = None
        self.writes = 0
        self.last_error: str | None = None
        self.last_write: float | None = None

    @property
    def pending(self) -> bool:
        return self._due is not None

    def edited(self, now: float) -> None:
        if self._due is None:
            self._due = now + self.delay

    def saved(self) -> None:
        """The project itself was saved: nothing left to recover."""
        self._due = None
        discard_recovery(self.project_path)

    def tick(self, now: float, project: AnnotationProject, *, force: bool = False) -> bool:
        """Write the recovery file if one is due (or ``force``); returns True if it wrote."""
        if self._due is None or (now < self._due and not force):
            return False
        try:
            write_recovery(project, self.project_path)
        except OSError as exc:  # disk full, read-only folder: keep trying, tell the user
            self.last_error = f"autosave failed: {exc}"
            self._due = now + self.delay
            return False
        self.last_error = None
        self._due = None
        self.writes += 1
        self.last_write = now
        return True


__all__ = [
    "RECOVERY_SUFFIX",
    "Autosaver",
    "RecoveryInfo",
    "discard_recovery",
    "find_recovery",
    "load_recovery",
    "recovery_path",
    "write_recovery",
]
