"""One annotator per project file: a lock file beside it while ``vispose annotate`` runs.

Two annotator windows on one project would autosave over each other's work. The first one
creates ``<project>.lock`` (exclusively: ``O_CREAT | O_EXCL``) holding its process id, host
and start time, and removes it when it closes. A second one is refused with a message naming
the holder. A lock left by an annotator that died (its process is gone, same host) is taken
over; a lock from another host cannot be checked, so the message says how to remove it.
Headless tools (export, stats) only read the project and take no lock.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError
from vispose.io_utils import pid_alive

LOCK_SUFFIX = ".lock"


def lock_path(project_path: str | Path) -> Path:
    p = Path(project_path)
    return p.with_name(p.name + LOCK_SUFFIX)


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}  # unreadable or half-written: treated as stale
    return data if isinstance(data, dict) else {}


def _holder_is_gone(info: dict[str, Any]) -> bool:
    """Whether the lock's owner is known to be gone (same host, process not running)."""
    pid, host = info.get("pid"), info.get("host")
    if not isinstance(pid, int) or host != socket.gethostname():
        return not isinstance(pid, int)  # no usable pid: stale; another host: cannot tell
    return pid != os.getpid() and not pid_alive(pid)


def acquire(project_path: str | Path) -> Path:
    """Create the project's lock file; returns its path. Raises :class:`VisposeError` when
    another running annotator holds it."""
    path = lock_path(project_path)
    mine = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%d %H:%M:%S")}
    for _ in range(3):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            info = _read(path)
            if info is None:
                continue  # released meanwhile
            if not _holder_is_gone(info):
                who = f"process {info.get('pid')} on {info.get('host')} since {info.get('since')}"
                raise VisposeError(
                    f"the project is open in another annotator ({who})",
                    path=project_path,
                    hint=f"close that annotator first; if it is not running, delete {path}",
                ) from None
            try:
                path.unlink()  # a dead annotator's lock (its autosave is offered on opening)
            except FileNotFoundError:
                pass
            continue
        except OSError as exc:  # a read-only folder: nobody can autosave there either
            raise VisposeError(
                f"cannot create the project's lock file: {exc.strerror or exc}",
                path=path,
                hint="the project folder must be writable",
            ) from None
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(mine, f)
        return path
    raise VisposeError("could not take the project's lock file (it keeps changing)", path=path)


def release(project_path: str | Path) -> None:
    """Remove the lock file if this process holds it."""
    path = lock_path(project_path)
    info = _read(path)
    if info and info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
        try:
            path.unlink()
        except FileNotFoundError:
            pass


@contextmanager
def project_lock(project_path: str | Path) -> Iterator[Path]:
    """Hold the project's lock for the ``with`` block."""
    path = acquire(project_path)
    try:
        yield path
    finally:
        release(project_path)


__all__ = ["LOCK_SUFFIX", "acquire", "lock_path", "project_lock", "release"]
