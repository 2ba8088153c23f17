"""Temporaries beside an output: their names (``.NAME.HOST.PID.*.tmp``), making them with the
mode a plain ``open()``/``mkdir`` would give, telling ours from anything else, and sweeping those
of dead processes. Used by the atomic writes of :mod:`vispose.io_utils` (which re-exports these
names) and the export's staging (:mod:`vispose.export.staging`)."""

from __future__ import annotations

import contextlib
import glob
import hashlib
import os
import re
import shutil
import socket
import tempfile
from pathlib import Path

#: A folder holding this file is a temporary of ours that a sweep may remove whole.
TEMP_MARKER = ".vispose-export"

#: The longest file name (bytes) of the file systems we write to (ext4, XFS, Btrfs, tmpfs, APFS);
#: where the file system says (``pathconf``), its own figure counts for an output's name.
NAME_MAX = 255

#: The most bytes the hidden names derived from an output's name add to it: the journal
#: ``.NAME.commit`` (8) and a temporary of that, ``..NAME.commit.HOST.PID.XXXXXXXX.tmp`` (up to
#: 32 + 10 + 8 and 5 dots and ``.tmp``), with room to spare.
_DERIVED_ROOM = 80


def hidden_stem(name: str) -> str:
    """What the hidden names beside an output named ``name`` (temporaries, lock, journal) start
    from: ``name`` itself while they fit :data:`NAME_MAX`, else its first bytes (cut between
    characters) and a hash of the whole name: as unique, and any valid output name works."""
    raw = os.fsencode(name)
    if len(raw) + _DERIVED_ROOM <= NAME_MAX:
        return name
    digest = hashlib.sha256(raw).hexdigest()[:16]
    cut = NAME_MAX - _DERIVED_ROOM - len(digest) - 1
    while cut > 0 and raw[cut] & 0xC0 == 0x80:  # not inside a UTF-8 character
        cut -= 1
    return f"{os.fsdecode(raw[:cut])}~{digest}"


def _name_max(folder: Path) -> int:
    """The longest file name the file system of ``folder`` (or its nearest existing parent) takes."""
    for f in (folder, *folder.parents):
        if f.is_dir():
            with contextlib.suppress(OSError, ValueError, AttributeError):
                return min(int(os.pathconf(f, "PC_NAME_MAX")), NAME_MAX) or NAME_MAX
            break
    return NAME_MAX


def check_name_length(path: str | os.PathLike[str], what: str = "output") -> None:
    """Refuse, in one line, an output whose file name is longer than its file system allows
    (:data:`NAME_MAX` bytes, or less where the file system says so): it could not be written."""
    from vispose.errors import VisposeError

    p = Path(path)
    n, limit = len(os.fsencode(p.name)), _name_max(p.absolute().parent)
    if n > limit:
        raise VisposeError(
            f"{what} file name is {n} bytes, longer than the {limit} bytes its file system allows",
            path=p,
            hint="choose a shorter name",
        )


def _host_tag() -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:32] or "host"


def temp_prefix(target: str | os.PathLike[str]) -> str:
    """Prefix of the temporaries written beside ``target``: ``.NAME.HOST.PID.`` (hidden, and
    naming the process, so that :func:`sweep_stale_temporaries` can tell a dead one's)."""
    return f".{hidden_stem(Path(target).name)}.{_host_tag()}.{os.getpid()}."


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this host (someone else's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def temporary_name(entry: str | os.PathLike[str], target: str | os.PathLike[str]) -> tuple[int, str] | None:
    """Whether ``entry`` is named as one of our temporaries of ``target``: a sibling of it (the
    same folder, as written) named ``.NAME.HOST.PID.*.tmp`` or
    ``.NAME.HOST.PID.*.old`` (:func:`temp_prefix`, any host). Returns ``(pid, "tmp"|"old")``,
    else ``None``. Looks at names only (see :func:`own_temporary`)."""
    e, t = Path(entry), Path(target)
    if t.name in ("", ".", "..") or os.path.normpath(e.parent) != os.path.normpath(t.parent):
        return None
    pattern = re.compile(re.escape(f".{hidden_stem(t.name)}.") + r"[A-Za-z0-9-]{1,32}\.(\d+)\.[^/]*\.(tmp|old)")
    m = pattern.fullmatch(e.name)
    return None if m is None else (int(m.group(1)), m.group(2))


def own_temporary(entry: str | os.PathLike[str], target: str | os.PathLike[str]) -> tuple[int, str] | None:
    """Whether ``entry`` exists and is one of our temporaries of ``target``: named so
    (:func:`temporary_name`), not a symlink, and, when it is a folder, holding
    :data:`TEMP_MARKER`. Returns ``(pid, "tmp"|"old")`` of the process that made it, else
    ``None``. The one rule for what a sweep may remove and what a commit journal may rename
    (:mod:`vispose.export.staging`): nothing else is ever touched."""
    e = Path(entry)
    named = temporary_name(e, target)
    if named is None or e.is_symlink() or not e.exists():
        return None
    if e.is_dir() and not (e / TEMP_MARKER).is_file():
        return None
    return named


def sweep_stale_temporaries(target: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries beside ``target`` left by processes of this host that no longer
    run (a SIGKILL cannot clean up after itself): files ``.NAME.HOST.PID.*.tmp`` and folders
    ``.NAME.HOST.PID.*.tmp|.old`` holding :data:`TEMP_MARKER` (:func:`own_temporary`; a
    symlink of that name is never followed), and such a folder still empty (a kill between its
    ``mkdir`` and its marker; ``rmdir`` removes nothing else). Returns what was removed."""
    t = Path(target)
    if not t.parent.is_dir():
        return []
    stem = hidden_stem(t.name)
    host = f".{stem}.{_host_tag()}."
    removed = []
    for entry in t.parent.glob(f".{glob.escape(stem)}.*"):
        own = own_temporary(entry, t) if entry.name.startswith(host) else None
        if own is None and entry.name.startswith(host):  # killed between mkdir and its marker
            named = temporary_name(entry, t)
            if named is not None and not entry.is_symlink() and not pid_alive(named[0]):
                with contextlib.suppress(OSError):  # rmdir: only ever an empty folder
                    entry.rmdir()
                    removed.append(entry)
            continue
        if own is None or pid_alive(own[0]):
            continue
        with contextlib.suppress(OSError):
            if entry.is_dir():
                shutil.rmtree(entry)
                removed.append(entry)
            elif own[1] == "tmp":
                entry.unlink()
                removed.append(entry)
    return removed


def current_umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def make_temp_file(target: str | os.PathLike[str]) -> tuple[int, str]:
    """``(fd, path)`` of a new temporary file beside ``target`` (:func:`temp_prefix`) with the
    mode a plain ``open()`` would give it: ``0666 & ~umask`` (0644 under umask 022), or the mode
    of the file it will replace. (``mkstemp`` alone makes it 0600, so a dataset shared with a
    colleague or a web server could not be read.)"""
    t = Path(target)
    check_name_length(t)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(t), suffix=".tmp", dir=t.parent)
    try:
        mode = (t.stat().st_mode & 0o7777) if t.is_file() else (0o666 & ~current_umask())
        os.chmod(tmp, mode)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return fd, tmp


def make_temp_dir(target: str | os.PathLike[str]) -> Path:
    """A new temporary folder beside ``target`` with the mode ``mkdir`` would give it:
    ``0777 & ~umask`` (0755 under umask 022; ``mkdtemp`` alone makes it 0700)."""
    t = Path(target)
    check_name_length(t)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(t), suffix=".tmp", dir=t.parent))
    os.chmod(tmp, 0o777 & ~current_umask())
    return tmp


def fsync_dir(folder: str | os.PathLike[str]) -> None:
    """Flush a folder's entries (renames into it) to disk, where the platform allows it."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
