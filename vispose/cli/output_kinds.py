"""The kinds of outputs a command writes, and how an existing path is recognised as one of them
(:mod:`vispose.cli.paths` checks every declared output against its kind before the command runs).

An existing output is recognised only by the command's own marker (a folder's
:data:`vispose.output_marker.OUTPUT_MARKER`) or its own file format (a project's ``format``, a
COCO file's ``info.tool``, a detections or statistics file's ``format``), never by a common file
name or because it parses.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError


@dataclass(frozen=True)
class OutputKind:
    """What a command writes: ``name`` for messages, ``folder`` or a file, and ``recognize``:
    whether an existing path is one of these (an empty folder always is). ``marked``: a folder
    the command marks as its own (:data:`vispose.output_marker.OUTPUT_MARKER` naming ``name``);
    ``legacy``: files an earlier release's folder of this kind held (named in the refusal)."""

    name: str
    folder: bool
    recognize: Callable[[Path], bool] = field(compare=False)
    marked: bool = False
    legacy: tuple[str, ...] = ()


def _head(path: Path, limit: int = 1 << 20) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(limit)
    except OSError:
        return b""


def parsed_json(path: Path, limit: int = 64 << 20) -> Any:
    """The parsed JSON file (``None``: not JSON, unreadable or larger than ``limit``)."""
    try:
        if not path.is_file() or path.stat().st_size > limit:
            return None
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None


def json_key(path: Path, key: str) -> Any:
    """The value of ``key`` in the JSON object file ``path`` (``None``: no such key, not an
    object, not JSON, unreadable or over 64 MB)."""
    data = parsed_json(path)
    return data.get(key) if isinstance(data, dict) else None


def _has_format(p: Path, key: str, value: str) -> bool:
    """Whether the JSON file ``p`` is an object whose ``key`` is ``value`` (our writers put that
    key first, so a file too large to parse is told by its first bytes)."""
    data = parsed_json(p)
    if data is None:
        return f'"{key}": "{value}"'.encode() in _head(p, 4096)
    return isinstance(data, dict) and data.get(key) == value


def _is_project(p: Path) -> bool:
    from vispose.project.schema import FORMAT_NAME

    return _has_format(p, "format", FORMAT_NAME)


#: ``info`` of a COCO file one of our tools wrote: ``vispose export`` writes ``tool`` and
#: ``format_version`` (``split`` and ``cull`` carry them on), ``uwhandles merge`` its ``tool``
#: (earlier releases: its ``description``)
_OUR_COCO_TOOLS = (b'"tool": "vispose', b'"tool": "uwhandles', b'"description": "merged by uwhandles merge"')


def _ours_info(info: Any) -> bool:
    if not isinstance(info, dict):
        return False
    tool = info.get("tool")
    return (
        (isinstance(tool, str) and tool.split(" ")[0] in ("vispose", "uwhandles"))
        or "format_version" in info
        or info.get("description") == "merged by uwhandles merge"
    )


def _is_coco(p: Path) -> bool:
    """A COCO file our tools wrote: ``images``, ``annotations`` and an ``info`` naming one of
    them (any other COCO file, someone's own export, is not replaced)."""
    data = parsed_json(p)
    if data is None:  # too large to parse: our writers put "info" (with the tool) first
        head = _head(p, 65536)
        first = head.lstrip().startswith(b"{") and head.lstrip()[1:].lstrip().startswith(b'"info"')
        return first and any(t in head for t in _OUR_COCO_TOOLS)
    return (
        isinstance(data, dict)
        and isinstance(data.get("images"), list)
        and isinstance(data.get("annotations"), list)
        and _ours_info(data.get("info"))
    )


_IMAGE_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"BM", b"II*\x00", b"MM\x00*", b"RIFF")


def _is_image(p: Path) -> bool:
    head = _head(p, 16)
    return any(head.startswith(m) for m in _IMAGE_MAGIC)


def file_kind(name: str, recognize: Callable[[Path], bool]) -> OutputKind:
    """An output file; an existing file must satisfy ``recognize``."""
    return OutputKind(name, False, lambda p: p.is_file() and recognize(p))


def folder_kind(
    name: str, legacy: Sequence[str] = (), recognize: Callable[[Path], bool] | None = None, *, marked: bool = True
) -> OutputKind:
    """An output folder; an existing one must be empty, hold the command's marker
    (:data:`vispose.output_marker.OUTPUT_MARKER` naming ``name``, written by the CLI framework
    into the folder of every run, :func:`mark_folder_outputs`), or satisfy ``recognize`` (a
    file in the command's own format). A common file name inside a folder never makes it ours:
    ``legacy`` (what an earlier release's folder held, before the marker) only changes the
    message of the refusal. ``marked=False``: the command writes no marker (``recognize``
    must tell its folders)."""
    from vispose.output_marker import output_marked

    def ours(p: Path) -> bool:
        return (marked and output_marked(p, name)) or (recognize is not None and recognize(p))

    return OutputKind(name, True, ours, marked, tuple(legacy))


PROJECT = file_kind("vispose project", _is_project)
COCO = file_kind("COCO file written by vispose", _is_coco)
IMAGE = file_kind("image", _is_image)


def _is_json_list(p: Path) -> bool:
    data = parsed_json(p)
    return isinstance(data, list) if data is not None else _head(p, 64).lstrip().startswith(b"[")


JSON_LIST = file_kind("JSON list", _is_json_list)
ANY_FILE = file_kind("file", lambda p: True)


def _export_marker() -> str:
    from vispose.temp_files import TEMP_MARKER

    return TEMP_MARKER


EXPORT_FOLDER = folder_kind(
    "folder written by vispose export", (), lambda p: (p / _export_marker()).is_file(), marked=False
)


def json_format_kind(name: str, key: str, value: str) -> OutputKind:
    """An output JSON file of our own format: an object whose ``key`` is ``value`` (any other
    file, even one that parses to an object, is refused)."""
    return file_kind(name, lambda p: _has_format(p, key, value))


# ---------------------------------------------------------------------------------------------
# refusing an existing output of another kind


def check_existing(label: str, out: Path, o: Path, kind: OutputKind, has_force: bool) -> None:
    """Refuse the existing output ``out`` (resolved: ``o``) unless it is of ``kind``."""
    force = " or pass --force" if has_force else ""
    if kind.folder:
        if o.is_dir() and (not any(o.iterdir()) or kind.recognize(o)):
            return
        what = "a folder of other files" if o.is_dir() else "a file"
        hint = f"name a new or empty folder, or one this command wrote{force}"
        old = [n for n in kind.legacy if (o / n).exists()] if o.is_dir() else []
        if old:
            raise VisposeError(
                f"{label} {out} holds {old[0]} but not the marker {_output_marker()} of a {kind.name}: "
                "someone else's folder, or one an earlier release wrote; refusing to write into it",
                hint=f"if an earlier release of this command wrote it, delete the folder{force} and run again",
            )
    else:
        if not o.is_dir() and kind.recognize(o):
            return
        what = "a folder" if o.is_dir() else "another kind of file"
        hint = f"name a new file, or one this command wrote{force}"
    raise VisposeError(f"{label} {out} exists and is {what}, not a {kind.name}; refusing to replace it", hint=hint)


def _output_marker() -> str:
    from vispose.output_marker import OUTPUT_MARKER

    return OUTPUT_MARKER
