"""The marker of a folder a command wrote: ``.vispose-output.json`` naming the kind of output
(a run folder, a split, a set of overlays or plots). An existing folder is written into again
only when it holds the marker of the same kind (:mod:`vispose.cli.paths`): a common file name
inside it (a ``config.yaml``, a ``results.json``, TagSLAM's ``camera_poses.yaml``) never makes a
folder ours."""

from __future__ import annotations

import contextlib
import json
import os
import stat
from pathlib import Path

#: The marker file inside a folder one of our commands wrote.
OUTPUT_MARKER = ".vispose-output.json"


def output_marked(folder: str | os.PathLike[str], kind: str) -> bool:
    """Whether ``folder`` holds :data:`OUTPUT_MARKER` naming ``kind`` (a regular file, not a
    symlink, of a few hundred bytes)."""
    marker = Path(folder) / OUTPUT_MARKER
    try:
        st = os.lstat(marker)
        if not stat.S_ISREG(st.st_mode) or st.st_size > 4096:
            return False
        data = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("kind") == kind


def mark_output(folder: str | os.PathLike[str], kind: str) -> None:
    """Write :data:`OUTPUT_MARKER` naming ``kind`` into the existing ``folder`` (nothing when it
    is there already). A symlink of that name is removed, never followed."""
    if output_marked(folder, kind):
        return
    marker = Path(folder) / OUTPUT_MARKER
    with contextlib.suppress(FileNotFoundError):
        if marker.is_symlink():
            marker.unlink()
    text = json.dumps({"written_by": "vispose", "kind": kind}) + "\n"
    fd = os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0), 0o666)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


__all__ = ["OUTPUT_MARKER", "mark_output", "output_marked"]
