"""One writer per project file: a lock beside it while ``vispose annotate`` runs, and for the
moment of every other write of the project.

Two annotator windows on one project would autosave over each other's work, and ``project
rehash`` or ``project new --force`` would replace the project under a running annotator. The
lock is an OS lock (``flock``) on ``<project>.lock``, beside the project file with its symlinks
resolved (so a project opened through a link has the same lock; a project file with a second
name, a hard link, is refused: that name would have a second lock). Taking it is atomic: whoever
holds the ``flock`` holds the lock, and the OS drops it when the holder's process ends, however
it ends. The holder writes its process id, host and start time into the file for the message a
second one gets, and removes the file when it is done. A lock file left by a process of this
host that is gone (no ``flock`` held) is taken over; a lock file naming another host cannot be
checked from here (network file systems do not always share locks), so the message says how to
remove it.

:func:`vispose.project.save_project` (and the annotator's autosave) write only while holding
the lock: the annotator holds it for its whole session; every other writer (``project new``,
``project rehash``, ``uwhandles demo``) takes it for the write and is refused while someone else
holds it. Headless tools that only read the project (export, stats) take no lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError
from vispose.temp_files import pid_alive

LOCK_SUFFIX = ".lock"

#: the locks this process holds: lock path -> the open file that carries the ``flock``
_HELD: dict[Path, int] = {}


def lock_path(project_path: str | Path) -> Path:
    """``<project>.lock`` beside the project file, symlinks resolved."""
    p = Path(project_path).resolve()
    return p.with_name(p.name + LOCK_SUFFIX)


def _read_fd(fd: int) -> dict[str, Any] | None:
    """The holder information in the lock file (``None``: empty or unreadable)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = json.loads(os.read(fd, 65536).decode("utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _read(path: Path) -> dict[str, Any] | None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        return _read_fd(fd)
    finally:
        os.close(fd)


def _holder_may_live(info: dict[str, Any] | None) -> bool:
    """Whether the process a lock file names (found without a ``flock``) might still hold it:
    another host's cannot be checked; a live process of this host is an annotator of an older
    version (which took no ``flock``)."""
    if info is None:
        return False
    pid, host = info.get("pid"), info.get("host")
    if not isinstance(pid, int) or isinstance(pid, bool):
        return False
    if host != socket.gethostname():
        return True
    return pid != os.getpid() and pid_alive(pid)


def _refusal(project_path: str | Path, path: Path, info: dict[str, Any] | None) -> VisposeError:
    if info:
        who = f"process {info.get('pid')} on {info.get('host')} since {info.get('since')}"
    else:
        who = "a process that is just starting"
    return VisposeError(
        f"the project is open in another annotator or being written ({who})",
        path=project_path,
        hint=f"close that annotator first; if it is not running, delete {path}",
    )


def _refuse_hard_links(project_path: str | Path) -> None:
    """A project file with a second name (a hard link) would have a second lock beside that
    name: refused, so that one file has one lock (a symlink resolves to the same lock)."""
    try:
        links = os.stat(project_path).st_nlink
    except OSError:
        return  # a project still to be written
    if links > 1:
        raise VisposeError(
            f"the project file has {links} names (hard links), and each name would have a lock of its own",
            path=project_path,
            hint="remove the other names, or copy the file (cp) to keep a separate project",
        )


def acquire(project_path: str | Path) -> Path:
    """Take the project's lock; returns the lock file's path. Raises :class:`VisposeError`
    when another annotator or writer (this process included) holds it."""
    path = lock_path(project_path)
    if path in _HELD:
        raise _refusal(project_path, path, _read(path))
    _refuse_hard_links(project_path)
    mine = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%d %H:%M:%S")}
    for _ in range(20):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:  # a read-only folder: nobody can autosave there either
            raise VisposeError(
                f"cannot create the project's lock file: {exc.strerror or exc}",
                path=path,
                hint="the project folder must be writable",
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            info = _read_fd(fd)
            os.close(fd)
            raise _refusal(project_path, path, info) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the file was removed by its holder between our open and our flock
            os.close(fd)
            continue
        info = _read_fd(fd)
        if _holder_may_live(info):
            os.close(fd)
            raise _refusal(project_path, path, info)
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(mine).encode("utf-8"))  # for messages only: no fsync needed
        _HELD[path] = fd
        return path
    raise VisposeError("could not take the project's lock file (it keeps changing)", path=path)


def release(project_path: str | Path) -> None:
    """Give the lock back and remove its file, if this process holds it."""
    path = lock_path(project_path)
    fd = _HELD.pop(path, None)
    if fd is None:
        return
    with contextlib.suppress(OSError):
        if os.fstat(fd).st_ino == os.stat(path).st_ino:
            path.unlink()  # while still holding the flock: see acquire's inode check
    os.close(fd)


def holds(project_path: str | Path) -> bool:
    """Whether this process holds the project's lock."""
    return lock_path(project_path) in _HELD


@contextmanager
def project_lock(project_path: str | Path) -> Iterator[Path]:
    """Hold the project's lock for the ``with`` block."""
    path = acquire(project_path)
    try:
        yield path
    finally:
        release(project_path)


@contextmanager
def writing(project_path: str | Path) -> Iterator[None]:
    """For a write of the project (or its autosave): go ahead if this process holds the lock
    (the annotator), else take it for the block; refused while anyone else holds it."""
    if holds(project_path):
        yield
        return
    with project_lock(project_path):
        yield


__all__ = ["LOCK_SUFFIX", "acquire", "holds", "lock_path", "project_lock", "release", "writing"]
