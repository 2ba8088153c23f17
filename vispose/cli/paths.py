"""What each command reads and writes, checked by the CLI framework before the command runs.

One rule for every command of ``vispose`` and ``uwhandles`` (docs/reliability.md, "No command
destroys an input"):

1. No output may be, lie inside, or contain a path the command reads (after resolving symlinks
   and ``..``). ``--force`` never overrides this.
2. An output that exists already must be of the kind the command writes (a vispose project, a
   COCO export, an image, a run folder, a crop set, ... or an empty folder); anything else is
   refused (``--force``, where a command has it, accepts another kind of file).

Either refusal is one line naming both paths, exit status 2, and nothing is touched.

**Declaring.** A command declares each path argument once, where it adds it: :func:`add_input`
(a file, a ``folder`` read as a whole such as a folder of frames, or a ``root`` that named files
are looked up in) and ``add_output(..., kind=...)`` of :mod:`vispose.cli.framework`;
``add_camera`` and ``add_models`` declare their files themselves. For an argument added with
plain ``add_argument``, :func:`declare` says which it is. Inputs that files name (a project's
images folder, a COCO file's image folders) come from the command module's optional
``named_inputs(args) -> list[Input]``; :func:`project_inputs` and :func:`coco_image_folders`
read them for the usual cases.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError

#: how an input is read: a ``file``; a ``folder`` read as a whole (a folder of frames: nothing
#: may be written into it either); a ``root`` in which named files are looked up (only the
#: root itself and what holds it are protected; the folders actually read come from
#: ``named_inputs``)
InputKind = str
FILE, FOLDER, ROOT = "file", "folder", "root"

_DECL = "_io_declared"


@dataclass(frozen=True)
class OutputKind:
    """What a command writes: ``name`` for messages, ``folder`` or a file, and ``recognize``:
    whether an existing path is one of these (an empty folder always is)."""

    name: str
    folder: bool
    recognize: Callable[[Path], bool] = field(compare=False)


@dataclass(frozen=True)
class Input:
    """A path a command reads: ``label`` names it in messages (a flag, or what a file calls it)."""

    label: str
    path: Path
    kind: InputKind = FILE


@dataclass(frozen=True)
class _Declared:
    dest: str
    label: str
    role: str  # "in" | "out"
    kind: Any  # InputKind for inputs, OutputKind for outputs


# ---------------------------------------------------------------------------------------------
# the kinds of outputs


def _head(path: Path, limit: int = 1 << 20) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(limit)
    except OSError:
        return b""


def _json(path: Path, limit: int = 64 << 20) -> Any:
    """The parsed JSON file (``None``: not JSON, unreadable or larger than ``limit``)."""
    try:
        if not path.is_file() or path.stat().st_size > limit:
            return None
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None


def _is_project(p: Path) -> bool:
    from vispose.project.schema import FORMAT_NAME

    data = _json(p)
    if data is None:  # too large to parse: the writer puts "format" first
        return f'"format": "{FORMAT_NAME}"'.encode() in _head(p, 4096)
    return isinstance(data, dict) and data.get("format") == FORMAT_NAME


def _is_coco(p: Path) -> bool:
    data = _json(p)
    if data is None:  # too large to parse: our writers put "info" (with the tool) first
        head = _head(p, 65536)
        return head.lstrip().startswith(b"{") and head.lstrip()[1:].lstrip().startswith(b'"info"')
    return (
        isinstance(data, dict)
        and isinstance(data.get("images"), list)
        and isinstance(data.get("annotations"), list)
        and isinstance(data.get("info"), dict)
    )


_IMAGE_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"BM", b"II*\x00", b"MM\x00*", b"RIFF")


def _is_image(p: Path) -> bool:
    head = _head(p, 16)
    return any(head.startswith(m) for m in _IMAGE_MAGIC)


def file_kind(name: str, recognize: Callable[[Path], bool]) -> OutputKind:
    """An output file; an existing file must satisfy ``recognize``."""
    return OutputKind(name, False, lambda p: p.is_file() and recognize(p))


def folder_kind(name: str, markers: Sequence[str], recognize: Callable[[Path], bool] | None = None) -> OutputKind:
    """An output folder; an existing one must be empty, hold one of ``markers`` (paths
    inside it that only this command writes), or satisfy ``recognize``."""

    def ours(p: Path) -> bool:
        return any((p / m).exists() for m in markers) or (recognize is not None and recognize(p))

    return OutputKind(name, True, ours)


PROJECT = file_kind("vispose project", _is_project)
COCO = file_kind("COCO file written by vispose", _is_coco)
IMAGE = file_kind("image", _is_image)


def _is_json_list(p: Path) -> bool:
    data = _json(p)
    return isinstance(data, list) if data is not None else _head(p, 64).lstrip().startswith(b"[")


JSON_LIST = file_kind("JSON list", _is_json_list)
JSON_OBJECT = file_kind("JSON object", lambda p: isinstance(_json(p), dict))
ANY_FILE = file_kind("file", lambda p: True)


def _export_marker() -> str:
    from vispose.temp_files import TEMP_MARKER

    return TEMP_MARKER


EXPORT_FOLDER = folder_kind("folder written by vispose export", (), lambda p: (p / _export_marker()).is_file())


# ---------------------------------------------------------------------------------------------
# declaring


def _label(action: argparse.Action) -> str:
    if action.option_strings:
        longs = [s for s in action.option_strings if s.startswith("--")]
        return "/".join([s for s in action.option_strings if not s.startswith("--")][:1] + longs[:1])
    return str(action.metavar) if action.metavar is not None else action.dest.upper()


def declare(
    container: Any, action: argparse.Action, *, input: InputKind | None = None, output: OutputKind | None = None
) -> None:
    """Record that argument ``action`` (as ``add_argument`` returned it) names an input of
    kind ``input`` or an output of kind ``output``. ``container``: the parser (or a group of
    it) the argument belongs to."""
    if (input is None) == (output is None):
        raise ValueError("declare an argument as either an input or an output")
    decl = _Declared(action.dest, _label(action), "in" if input is not None else "out", input or output)
    container._defaults[_DECL] = (*container._defaults.get(_DECL, ()), decl)


def add_flag(
    container: Any, flags: Sequence[str], legacy: Sequence[str] = (), *, required: bool = False, **kwargs: Any
) -> argparse.Action:
    """``container.add_argument(*flags, **kwargs)``, plus ``legacy`` spellings of the same
    argument (same dest and type) hidden from ``--help``. A required flag with legacy spellings
    becomes a required group of them, so that either spelling satisfies it (and the error
    names only the visible one)."""
    if not legacy:
        return container.add_argument(*flags, required=required, **kwargs)
    target: Any = container.add_mutually_exclusive_group(required=True) if required else container
    action = target.add_argument(*flags, **kwargs)
    hidden = {**kwargs, "dest": action.dest, "help": argparse.SUPPRESS, "default": argparse.SUPPRESS}
    target.add_argument(*legacy, **hidden)
    return action


def add_input(
    container: Any,
    flags: Sequence[str],
    legacy: Sequence[str] = (),
    *,
    kind: InputKind = FILE,
    required: bool = False,
    **kwargs: Any,
) -> argparse.Action:
    """``add_flag(container, flags, legacy, ...)`` for an argument naming a path the command
    reads (``kind``: :data:`FILE`, :data:`FOLDER` or :data:`ROOT`); a positional name in
    ``flags`` makes a positional argument."""
    if flags and not flags[0].startswith("-"):
        action = container.add_argument(*flags, **kwargs)
    else:
        action = add_flag(container, flags, legacy, required=required, **kwargs)
    declare(container, action, input=kind)
    return action


# ---------------------------------------------------------------------------------------------
# inputs named inside files


def project_inputs(project_path: str | os.PathLike[str]) -> list[Input]:
    """The inputs a project file names: images folder, camera, poses, quality, models registry
    and the mesh files it and the objects name. ``[]`` when the file cannot be read (the
    command reports that itself)."""
    from vispose.project.schema import project_from_dict

    p = Path(project_path)
    data = _json(p)
    if not isinstance(data, dict):
        return []
    try:
        project = project_from_dict(data, base_dir=p.absolute().parent, path=p)
    except (VisposeError, ValueError, TypeError, KeyError, AttributeError):
        return []
    found = [
        Input(f"the project's {key}", Path(ref.path), FOLDER if key == "images" else FILE)
        for key, ref in project.inputs.named()
    ]
    models = project.inputs.models
    found += registry_meshes(
        models.path if models is not None else None, used={i.model for i in project.instances.values()}
    )
    for inst in project.instances.values():
        mesh = Path(inst.model)
        if mesh.suffix and not mesh.is_absolute():
            mesh = p.absolute().parent / mesh
        if mesh.suffix and mesh.is_file():
            found.append(Input(f"object {inst.id}'s model", mesh))
    return found


def registry_meshes(registry: str | os.PathLike[str] | None, used: Iterable[str] | None = None) -> list[Input]:
    """The mesh files of a models registry (``used``: only these names). ``[]`` when the
    registry cannot be read (or is the shipped one)."""
    if registry is None:
        return []
    from vispose.models import load_registry

    try:
        reg = load_registry(Path(registry))
    except (VisposeError, OSError, ValueError):
        return []
    names = reg.names() if used is None else [n for n in used if n in reg]
    return [Input(f"model {n} of {Path(registry).name}", Path(reg.get(n).path)) for n in names]


def coco_image_folders(coco_path: str | os.PathLike[str] | None, images: str | os.PathLike[str] | None) -> list[Input]:
    """The image root of a COCO file (``images``, else its ``info.image_root``) and every
    folder its ``file_name`` entries lie in, read as folders of frames. ``[]`` when the file
    cannot be read."""
    if coco_path is None:
        return []
    c = Path(coco_path)
    data = _json(c, limit=512 << 20)
    if not isinstance(data, dict):
        return []
    if images is not None:
        root = Path(images)
    else:
        info = data.get("info")
        rec = info.get("image_root") if isinstance(info, dict) else None
        if not isinstance(rec, str) or not rec or "\x00" in rec:  # the loader names a NUL
            return []
        root = Path(rec) if Path(rec).is_absolute() else c.absolute().parent / rec
    found = [Input(f"the image root of {c.name}", root, ROOT)]
    folders: dict[str, None] = {}
    entries = data.get("images")
    for img in entries if isinstance(entries, list) else ():
        name = img.get("file_name") if isinstance(img, dict) else None
        if isinstance(name, str) and name and "\x00" not in name:
            folders[os.path.dirname(name)] = None
    found += [Input(f"the image folder of {c.name}", root / d, FOLDER) for d in folders]
    return found


# ---------------------------------------------------------------------------------------------
# checking


def _values(value: Any) -> list[Path]:
    """The paths in an argument's value: a path, a list of them (``nargs``, ``append``), or
    ``(name, path)`` pairs; ``None`` and ``-`` (stdout) are none."""
    if value is None or value is argparse.SUPPRESS:
        return []
    if isinstance(value, list):
        return [p for v in value for p in _values(v)]
    if isinstance(value, tuple):
        return _values(value[-1]) if value else []
    if isinstance(value, str | os.PathLike):
        s = os.fspath(value)
        return [] if s in ("", "-") else [Path(s)]
    return []


def _real(p: Path) -> Path:
    return Path(os.path.realpath(os.path.abspath(p)))


def _inside(a: Path, b: Path) -> bool:
    """Whether ``a`` lies strictly inside ``b``."""
    return b in a.parents


def declared(args: argparse.Namespace) -> tuple[list[Input], list[tuple[str, Path, OutputKind]]]:
    """The inputs and outputs of the parsed command line: the declared arguments, plus the
    module's ``named_inputs(args)``."""
    inputs: list[Input] = []
    outputs: list[tuple[str, Path, OutputKind]] = []
    for d in getattr(args, _DECL, ()):
        for p in _values(getattr(args, d.dest, None)):
            if d.role == "in":
                inputs.append(Input(d.label, p, d.kind))
            else:
                outputs.append((d.label, p, d.kind))
    named = getattr(args, "_named_inputs", None)
    if named is not None:
        try:
            inputs += named(args)
        except VisposeError:
            pass  # the command says what is wrong with the file when it reads it
    return inputs, outputs


def check_paths(args: argparse.Namespace) -> None:
    """Refuse (:class:`VisposeError`, nothing touched) an output that is, lies inside or holds
    an input, and an existing output that is not of the kind the command writes."""
    inputs, outputs = declared(args)
    force = bool(getattr(args, "force", False))
    real_inputs = [(i, _real(i.path)) for i in inputs]
    for k, (la, a, _) in enumerate(outputs):
        for lb, b, _ in outputs[k + 1 :]:
            if _real(a) == _real(b):
                raise VisposeError(f"{la} {a} and {lb} {b} are the same path", hint="give each output its own path")
    for label, out, kind in outputs:
        o = _real(out)
        for inp, r in real_inputs:
            if o == r:
                how = "is"
            elif _inside(r, o):
                how = "holds"
            elif inp.kind == FOLDER and _inside(o, r):
                how = "lies inside"
            else:
                continue
            raise VisposeError(
                f"{label} {out} {how} {inp.label} {inp.path}, which this command reads; refusing to write it",
                hint="name an output apart from every input; --force does not change this",
            )
        if force or not (o.exists() or o.is_symlink()):
            continue
        if kind.folder:
            ok = o.is_dir() and (not any(o.iterdir()) or kind.recognize(o))
            what = "a folder of other files" if o.is_dir() else "a file"
            hint = "name a new or empty folder, or one this command wrote"
        else:
            ok = not o.is_dir() and kind.recognize(o)
            what = "a folder" if o.is_dir() else "another kind of file"
            hint = "name a new file, or one this command wrote"
        if not ok:
            raise VisposeError(
                f"{label} {out} exists and is {what}, not a {kind.name}; refusing to replace it", hint=hint
            )


__all__ = [
    "ANY_FILE",
    "COCO",
    "EXPORT_FOLDER",
    "FILE",
    "FOLDER",
    "IMAGE",
    "JSON_LIST",
    "JSON_OBJECT",
    "PROJECT",
    "ROOT",
    "Input",
    "OutputKind",
    "add_flag",
    "add_input",
    "check_paths",
    "coco_image_folders",
    "declare",
    "declared",
    "file_kind",
    "folder_kind",
    "project_inputs",
    "registry_meshes",
]
