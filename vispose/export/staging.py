"""All-or-nothing export outputs: everything is written under temporary names next to the
targets and renamed into place only when the whole export succeeded.

A folder target (``--masks``, ``--bop``) is replaced only if it is absent, empty, or an
earlier vispose export (it holds the marker file ``.vispose-export``): never a folder of the
user's own files.

The commit is journaled: once every temporary is complete, ``.NAME.commit`` lists the renames,
which are then carried out and the journal removed. A kill in between leaves the journal; the
next export to the same file (and ``uwhandles.dataset.load_coco``, which refuses to read such a
half-committed export) completes it first, so the annotation file and its mask and BOP folders
always come from the same export. Temporaries of processes that died are swept at the start of
the next export (:func:`vispose.temp_files.sweep_stale_temporaries`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError
from vispose.io_utils import OutputLock, save_json
from vispose.temp_files import (
    TEMP_MARKER,
    fsync_dir,
    hidden_stem,
    make_temp_dir,
    make_temp_file,
    own_temporary,
    sweep_stale_temporaries,
    temporary_name,
)

MARKER = TEMP_MARKER


def journal_path(out_path: str | Path) -> Path:
    """Where a commit in progress writes down its renames: ``.NAME.commit`` beside the file."""
    p = Path(out_path)
    return p.with_name(f".{hidden_stem(p.name)}.commit")


def _old_name(tmp: Path) -> Path:
    return tmp.with_name(tmp.name[: -len(".tmp")] + ".old")


def _roll_forward(journal: dict[str, Any]) -> None:
    """Carry out a commit's renames; safe to repeat after a kill at any point (each step is
    skipped once done): every staged folder replaces its target (the old one goes aside as
    ``.NAME....old`` and is removed), then the annotation file takes its name."""
    for tmp_s, target_s in journal["folders"]:
        tmp, target = Path(tmp_s), Path(target_s)
        old = _old_name(tmp)
        if tmp.exists():
            if target.exists():
                _check_replaceable(target)
                os.replace(target, old)
            os.replace(tmp, target)
        if old.exists():
            _remove_marker_last(old)
    tmp_json, out = Path(journal["json"][0]), Path(journal["json"][1])
    if tmp_json.exists():
        os.replace(tmp_json, out)
    fsync_dir(out.parent)


def _remove_marker_last(folder: Path) -> None:
    """Remove a displaced export folder, its marker last: a kill part-way leaves a folder that is
    still recognisably ours (marker inside) or empty, so the next commit can finish the job."""
    for entry in folder.iterdir():
        if entry.name != MARKER:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
    (folder / MARKER).unlink(missing_ok=True)
    folder.rmdir()


def _same_path(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except (OSError, RuntimeError):
        return False


def _checked_journal(
    jpath: Path, out_path: Path, folders: list[tuple[str, str]], json_step: list[str], expected: list[Path]
) -> tuple[list[tuple[Path, Path]], tuple[Path, Path]]:
    """The journal's renames, each checked to name our own temporary of a target of this
    export: the annotation file is ``out_path`` itself, a folder target lies beside it or is
    one of the folders this export writes (``expected``), and every temporary is a sibling of
    its target named ``.TARGET.HOST.PID.*.tmp`` (:func:`vispose.temp_files.temporary_name`; where
    it exists, a folder holding our marker: :func:`vispose.temp_files.own_temporary`). A journal
    that names anything else did not come from us (a dataset can arrive as an archive holding
    one): it is refused, and nothing is renamed or removed."""

    def refuse(what: str) -> VisposeError:
        return VisposeError(
            f"export journal names {what}, not one of this export's own temporaries; not following it",
            path=jpath,
            hint="vispose export only journals its own files beside its output: delete this journal",
        )

    def check_temporary(tmp: Path, target: Path, folder: bool) -> None:
        for candidate in (tmp, _old_name(tmp)) if folder else (tmp,):
            named = temporary_name(candidate, target)
            if named is None or (candidate is tmp and named[1] != "tmp"):
                raise refuse(f"the temporary {candidate}")
            there = candidate.exists() or candidate.is_symlink()
            # a displaced folder whose removal was killed after its marker went is left empty
            emptied = candidate is not tmp and candidate.is_dir() and not candidate.is_symlink()
            emptied = emptied and not any(candidate.iterdir())
            ours = emptied or own_temporary(candidate, target) is not None
            if there and (not ours or candidate.is_dir() != folder):
                raise refuse(f"the temporary {candidate}")

    if len(json_step) != 2:
        raise refuse(f"{len(json_step)} paths for the annotation file")
    tmp_json, out = Path(json_step[0]), Path(json_step[1])
    if not _same_path(out, out_path) or out.is_symlink():
        raise refuse(f"the annotation file {out}")
    check_temporary(tmp_json, out, folder=False)
    checked = []
    for tmp_s, target_s in folders:
        tmp, target = Path(tmp_s), Path(target_s)
        wanted = _same_path(target.parent, out_path.parent) or any(_same_path(target, e) for e in expected)
        if not wanted or target.is_symlink() or _same_path(target, out_path.parent):
            raise refuse(f"the folder {target}")
        check_temporary(tmp, target, folder=True)
        checked.append((tmp, target))
    return checked, (tmp_json, out)


def complete_interrupted_commit(out_path: str | Path, folders: Sequence[str | Path] = ()) -> bool:
    """Finish an export into ``out_path`` that was killed while putting its files in place
    (its journal is there): afterwards the annotation file and the folders are all the new
    export's. ``folders``: the folders the export now running writes (a journal may name
    those, or folders beside ``out_path``; see :func:`_checked_journal`). Returns whether there
    was one."""
    out_path = Path(out_path)
    jpath = journal_path(out_path)
    if not jpath.is_file():
        return False
    try:
        journal = json.loads(jpath.read_text(encoding="utf-8"))
        folders_step = [(str(a), str(b)) for a, b in journal["folders"]]
        json_step = [str(v) for v in journal["json"]]
    except (OSError, ValueError, KeyError, TypeError):
        # a journal is written atomically, so a damaged one is not ours: leave everything
        raise VisposeError(
            "unreadable export journal beside the annotation file",
            path=jpath,
            hint="delete it if no export is running, then export again",
        ) from None
    checked, json_pair = _checked_journal(jpath, out_path, folders_step, json_step, [Path(f) for f in folders])
    _roll_forward({"folders": [[str(a), str(b)] for a, b in checked], "json": [str(v) for v in json_pair]})
    jpath.unlink()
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
        self._committed = False
        self._lock = OutputLock(self.out_path, "export").acquire()  # one export per output at a time
        try:
            self._check_targets(dirs)
        except BaseException:
            self._lock.release()
            raise

    def _check_targets(self, dirs: dict[str, str | Path | None]) -> None:
        complete_interrupted_commit(self.out_path, [Path(d) for d in dirs.values() if d is not None])
        sweep_stale_temporaries(self.out_path)
        sweep_stale_temporaries(journal_path(self.out_path))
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
            sweep_stale_temporaries(target)
            _check_replaceable(target)
            self.targets[key] = target
        for a in self.targets.values():
            for b in self.targets.values():
                if a is not b and a.absolute() == b.absolute():
                    raise VisposeError("two outputs name the same folder", path=a)

    def __enter__(self) -> Staging:
        try:
            for key, target in self.targets.items():
                target.parent.mkdir(parents=True, exist_ok=True)
                tmp = make_temp_dir(target)
                (tmp / MARKER).write_text("written by vispose export; safe to replace with a new export\n")
                self.staged[key] = tmp
        except BaseException:
            self._cleanup()
            self._lock.release()
            raise
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            if not self._committed:
                self._cleanup()
        finally:
            self._lock.release()

    def path(self, key: str) -> Path | None:
        """The temporary folder standing in for output ``key`` (``None`` if not requested)."""
        return self.staged.get(key)

    def _cleanup(self) -> None:
        for tmp in self.staged.values():
            shutil.rmtree(tmp, ignore_errors=True)

    def commit(self, annotations: Any) -> None:
        """Write the annotation JSON to a temporary file, then journal and carry out the
        renames: every staged folder into place, the JSON over the target last."""
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_json = make_temp_file(self.out_path)
        jpath = journal_path(self.out_path)
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
                json.dump(annotations, f, separators=(",", ":"), allow_nan=False)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            for key in self.staged:
                _check_replaceable(self.targets[key])
            journal = {
                "folders": [
                    [str(tmp.absolute()), str(self.targets[key].absolute())] for key, tmp in self.staged.items()
                ],
                "json": [str(Path(tmp_json).absolute()), str(self.out_path.absolute())],
            }
            save_json(jpath, journal)  # from here on the export completes, even after a kill
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp_json)
            raise
        self.staged = {}
        _roll_forward(journal)
        jpath.unlink()
        self._committed = True
