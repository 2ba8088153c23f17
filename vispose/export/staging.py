"""All-or-nothing export outputs: everything is written under temporary names next to the
targets and renamed into place only when the whole export succeeded.

A folder target (``--masks``, ``--bop``) is replaced only if it is absent, empty, or an
earlier vispose export (it holds the marker file ``.vispose-export``): never a folder of the
user's own files.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError

MARKER = ".vispose-export"


def recover_interrupted_swap(target: Path) -> bool:
    """Undo a swap killed between its two renames: the old folder then sits beside ``target`` as
    ``.NAME.*.old`` (with our marker) and nothing has ``target``'s name. Puts it back; returns
    whether it did."""
    if target.exists() or not target.parent.is_dir():
        return False
    olds = [o for o in sorted(target.parent.glob(f".{target.name}.*.old")) if (o / MARKER).is_file()]
    if len(olds) != 1:
        return False
    os.replace(olds[0], target)
    return True


def _check_replaceable(target: Path) -> None:
    if not target.exists():
        return
    if not target.is_dir():
        raise VisposeError("export folder exists and is a file", path=target, hint="name a folder")
    entries = list(target.iterdir())
    if entries and not (target / MARKER).is_file():
        raise VisposeError(
            "folder exists, is not empty and is not an earlier vispose export; not replacing it",
            path=target,
            hint="name a new or empty folder",
        )


class Staging:
    """Temporary twins of the output file and folders, committed together.

    Use as a context manager: on an exception every temporary is removed and the targets are
    untouched; :meth:`commit` renames them into place (folders first, the annotation file last).
    """

    def __init__(self, out_path: str | Path, dirs: dict[str, str | Path | None]) -> None:
        self.out_path = Path(out_path)
        if self.out_path.is_dir():
            raise VisposeError("output path is a folder", path=self.out_path, hint="name a .json file")
        self.targets: dict[str, Path] = {}
        self.staged: dict[str, Path] = {}
        for key, d in dirs.items():
            if d is None:
                continue
            target = Path(d)
            if target.absolute() in self.out_path.absolute().parents:
                raise VisposeError(
                    f"the {key} folder would hold the annotation file; it is replaced as a whole",
                    path=target,
                    hint="write the annotation file beside the folder",
                )
            recover_interrupted_swap(target)
            _check_replaceable(target)
            self.targets[key] = target
        for a in self.targets.values():
            for b in self.targets.values():
                if a is not b and a.absolute() == b.absolute():
                    raise VisposeError("two outputs name the same folder", path=a)
        self._committed = False

    def __enter__(self) -> Staging:
        try:
            for key, target in self.targets.items():
                target.parent.mkdir(parents=True, exist_ok=True)
                tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
                (tmp / MARKER).write_text("written by vispose export; safe to replace with a new export\n")
                self.staged[key] = tmp
        except BaseException:
            self._cleanup()
            raise
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if not self._committed:
            self._cleanup()

    def path(self, key: str) -> Path | None:
        """The temporary folder standing in for output ``key`` (``None`` if not requested)."""
        return self.staged.get(key)

    def _cleanup(self) -> None:
        for tmp in self.staged.values():
            shutil.rmtree(tmp, ignore_errors=True)

    def commit(self, annotations: Any) -> None:
        """Write the annotation JSON to a temporary file, swap every staged folder into place,
        then rename the JSON over the target."""
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_json = tempfile.mkstemp(prefix=f".{self.out_path.name}.", suffix=".tmp", dir=self.out_path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
                json.dump(annotations, f, separators=(",", ":"), allow_nan=False)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            for key, tmp in list(self.staged.items()):
                self._swap(self.targets[key], tmp)
                del self.staged[key]
            os.replace(tmp_json, self.out_path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp_json)
            raise
        self._committed = True

    @staticmethod
    def _swap(target: Path, tmp: Path) -> None:
        old = None
        if target.exists():
            _check_replaceable(target)
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
            os.rmdir(old)
            os.replace(target, old)
        try:
            os.replace(tmp, target)
        except BaseException:
            if old is not None:
                with contextlib.suppress(OSError):
                    os.replace(old, target)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
