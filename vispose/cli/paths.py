"""What each command reads and writes, checked by the CLI framework before the command runs.

One rule for every command of ``vispose`` and ``uwhandles`` (docs/reliability.md, "No command
destroys an input"):

1. No output may be, lie inside, or contain a path the command reads (after resolving symlinks
   and ``..``). ``--force`` never overrides this.
2. An output that exists already must be of the kind the command writes (a vispose project, a
   COCO export, an image, a run folder, a crop set, ... or an empty folder), told by the
   command's own marker or file format (:mod:`vispose.cli.output_kinds`); anything else is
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
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vispose.cli.output_kinds import (
    ANY_FILE,
    COCO,
    EXPORT_FOLDER,
    IMAGE,
    JSON_LIST,
    PROJECT,
    OutputKind,
    check_existing,
    file_kind,
    folder_kind,
    json_format_kind,
    json_key,
    parsed_json,
)
from vispose.errors import VisposeError
from vispose.temp_files import check_name_length

#: how an input is read: a ``file``; a ``folder`` read as a whole (a folder of frames: nothing
#: may be written into it either); a ``root`` in which named files are looked up (only the
#: root itself and what holds it are protected; the folders actually read come from
#: ``named_inputs``)
InputKind = str
FILE, FOLDER, ROOT = "file", "folder", "root"

_DECL = "_io_declared"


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
    data = parsed_json(p)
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
        reg = load_registry(Path(registry), allow_outside=True)  # every file it names, inside or not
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
    data = parsed_json(c, limit=512 << 20)
    if not isinstance(data, dict):
        return []
    if images is not None:
        root = Path(images)
    else:  # what the file records, wherever it points: outside or not, it is protected
        from vispose.export.coco import recorded_image_root

        try:
            root = recorded_image_root(c, data.get("info"), allow_outside=True)
        except VisposeError:  # none recorded, or a NUL: the loader names it
            return []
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
    return inputs + obj_inputs(inputs), outputs


def obj_inputs(inputs: Iterable[Input]) -> list[Input]:
    """What the OBJ meshes among ``inputs`` read besides themselves: their material files and
    textures (:func:`vispose.models.obj_references`), which the command reads as well."""
    found = []
    for i in inputs:
        if i.kind == FILE and i.path.suffix.lower() == ".obj" and i.path.is_file():
            from vispose.models import obj_references  # trimesh: only when there is an OBJ

            try:
                refs = obj_references(i.path, allow_outside=True)
            except (VisposeError, OSError):
                continue  # the command says what is wrong with the mesh when it loads it
            found += [Input(f"the {what} of {i.label} {i.path.name}", p) for what, p in refs]
    return found


def check_paths(args: argparse.Namespace) -> None:
    """Refuse (:class:`VisposeError`, nothing touched) an output that is, lies inside or holds
    an input, and an existing output that is not of the kind the command writes."""
    inputs, outputs = declared(args)
    for label, out, _ in outputs:
        check_name_length(out, label)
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
            elif (inp.kind == FOLDER or (inp.kind == FILE and r.is_dir())) and _inside(o, r):  # a ROS2 bag
                how = "lies inside"
            else:
                continue
            raise VisposeError(
                f"{label} {out} {how} {inp.label} {inp.path}, which this command reads; refusing to write it",
                hint="name an output apart from every input; --force does not change this",
            )
        if force or not (o.exists() or o.is_symlink()):
            continue
        check_existing(label, out, o, kind, hasattr(args, "force"))


def mark_folder_outputs(args: argparse.Namespace) -> None:
    """Write the command's marker into each of its folder outputs (of a ``marked`` kind) that
    exists and holds something, so that a later run recognises the folder as its own. The CLI
    framework calls it after :func:`check_paths` and again when the command ends, however it
    ends; a folder left empty stays empty."""
    from vispose.output_marker import mark_output

    for d in getattr(args, _DECL, ()):
        kind = d.kind
        for o in [_real(p) for p in _values(getattr(args, d.dest, None))] if d.role == "out" else []:
            if kind.folder and kind.marked and o.is_dir() and any(o.iterdir()):
                mark_output(o, kind.name)


__all__ = [
    "ANY_FILE",
    "COCO",
    "EXPORT_FOLDER",
    "FILE",
    "FOLDER",
    "IMAGE",
    "JSON_LIST",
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
    "json_format_kind",
    "json_key",
    "mark_folder_outputs",
    "obj_inputs",
    "parsed_json",
    "project_inputs",
    "registry_meshes",
]
