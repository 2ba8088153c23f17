"""Reading and writing ``*.vispose.json`` project files, and checking their inputs.

``save_project`` writes atomically (temporary file, then rename) and keeps the previous file
as ``<name>.bak``. ``load_project`` refuses a newer schema, and by default a missing input or
an input whose sha256 changed since the project accepted it (``vispose project rehash``
accepts the current inputs).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from vispose.errors import VisposeError
from vispose.io_utils import is_mesh_path, load_json, not_a_file_error, resolve_inside, save_bytes, save_json
from vispose.project.bodies import load_body_poses, sha256_trajectories
from vispose.project.lock import writing
from vispose.project.model import AnnotationProject, InputRef, ProjectInputs
from vispose.project.schema import PROJECT_SUFFIX, project_from_dict, project_to_dict
from vispose.sequence import ImageSequence
from vispose.temp_files import sweep_stale_temporaries

Verify = Literal["error", "skip"]

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            chunk = f.read(_CHUNK)
            if not chunk:
                break
            h.update(chunk)
    return h.hexdigest()


def sha256_image_folder(folder: str | Path) -> str:
    """Hex sha256 of an image folder's listing: one ``name<TAB>size<LF>`` line per image, in
    frame order. Cheap (no pixels are read) yet it notices frames added, removed, renamed or
    re-encoded."""
    seq = ImageSequence.from_folder(folder)
    h = hashlib.sha256()
    for name in seq.frames:
        h.update(f"{name}\t{(seq.folder / name).stat().st_size}\n".encode())
    return h.hexdigest()


def hash_input(path: str | Path, *, folder: bool = False) -> str:
    """sha256 of an input: a file's bytes, or an image folder's listing."""
    return sha256_image_folder(path) if folder else sha256_file(path)


def body_poses_ref(folder: str | Path) -> InputRef:
    """The input reference of a body poses folder (its trajectory files hashed now)."""
    p = Path(os.path.normpath(Path(folder).absolute()))
    return InputRef(p, sha256_trajectories(p))


def _input_ref(key: str, path: Path) -> InputRef:
    """A fresh reference of the input ``key`` (how each kind of input is hashed)."""
    if key == "body_poses":
        return body_poses_ref(path)
    return make_ref(path, folder=key == "images", what=key)


def make_ref(path: str | Path, *, folder: bool = False, what: str = "input") -> InputRef:
    """An :class:`InputRef` for an existing file (or image folder), hashed now."""
    p = Path(os.path.normpath(Path(path).absolute()))
    if folder:
        if not p.is_dir():
            raise not_a_file_error(p, f"{what} folder", folder=True)
    elif not p.is_file():
        raise not_a_file_error(p, what)
    return InputRef(p, hash_input(p, folder=folder))


@dataclass(frozen=True)
class InputProblem:
    """One input that is missing or changed: ``kind`` is ``"missing"`` or ``"changed"``."""

    key: str
    path: Path
    kind: str

    def error(self, project_path: str | Path | None = None) -> VisposeError:
        where = f" (project {project_path})" if project_path else ""
        if self.kind == "missing":
            return VisposeError(
                f"project input {self.key} is missing{where}",
                path=self.path,
                key=f"inputs.{self.key}",
                hint=f"restore it, or fix inputs.{self.key}.path in the project file",
            )
        return VisposeError(
            f"project input {self.key} changed since the project was saved (sha256 differs){where}",
            path=self.path,
            key=f"inputs.{self.key}",
            hint="if the change is intended, run: vispose project rehash PROJECT",
        )


def check_inputs(project: AnnotationProject) -> list[InputProblem]:
    """Every input that is missing or whose sha256 no longer matches (empty when all is well)."""
    problems: list[InputProblem] = []
    for key, ref in project.inputs.named():
        folder = key in ("images", "body_poses")
        exists = ref.path.is_dir() if folder else ref.path.is_file()
        if not exists:
            problems.append(InputProblem(key, ref.path, "missing"))
            continue
        try:
            digest = _input_ref(key, ref.path).sha256
        except VisposeError:
            problems.append(InputProblem(key, ref.path, "missing"))
            continue
        if digest != ref.sha256:
            problems.append(InputProblem(key, ref.path, "changed"))
    return sorted(problems, key=lambda p: p.kind != "missing")  # missing first, else schema order


def rehash_inputs(project: AnnotationProject) -> list[str]:
    """Accept the inputs as they are now: record fresh sha256s; returns the keys that changed.
    Missing inputs are still an error. Changed body trajectories (or frames) are read again:
    the per-frame body poses follow them, and an object on a body that is gone is an error."""
    changed: list[str] = []
    fields: dict[str, InputRef] = {}
    for key, ref in project.inputs.named():
        fresh = _input_ref(key, ref.path)
        if fresh.sha256 != ref.sha256:
            changed.append(key)
        fields[key] = fresh
    if changed:
        if project.inputs.body_poses is not None and {"body_poses", "images"} & set(changed):
            frames = ImageSequence.from_folder(project.inputs.images.path).frames
            poses = load_body_poses(project.inputs.body_poses.path, frames, project.inputs.max_body_sigma).poses
            for inst in project.sorted_instances():
                if inst.body is not None and inst.body not in poses:
                    raise VisposeError(
                        f"object {inst.id} is mounted on body {inst.body!r}, which has no trajectory now",
                        path=project.inputs.body_poses.path,
                        hint=f"restore trajectory_{inst.body}.tum",
                    )
            project.body_poses = poses
        project.inputs = replace(project.inputs, **fields)  # type: ignore[arg-type]
        project._changed()
    return changed


def load_project(path: str | Path, *, verify: Verify = "error", allow_outside: bool = False) -> AnnotationProject:
    """Read a project file. ``verify="error"`` raises on a missing or changed input;
    ``"skip"`` leaves that to :func:`check_inputs` (the GUI asks the user).

    Input paths must lie below the project file's folder unless ``allow_outside`` (the CLIs'
    ``--allow-outside``): a project file cannot make the tools read elsewhere on the machine.
    """
    p = Path(path)
    data = load_json(p, "project file")
    project = project_from_dict(data, base_dir=p.absolute().parent, path=p)
    check_inputs_inside(project, p, allow_outside=allow_outside)
    if not project.name:
        project.name = project_stem(p)
    if verify == "error":
        problems = check_inputs(project)
        if problems:
            raise problems[0].error(p)
    return project


def check_inputs_inside(project: AnnotationProject, project_path: str | Path, *, allow_outside: bool = False) -> None:
    """Refuse inputs outside the project file's folder (see :func:`vispose.io_utils.resolve_inside`): the
    ``inputs.*`` paths and the objects' model files (a model given as a mesh path, not a registry name);
    and the paths those files name outside their own folders: the models registry's ``file:``
    entries, and an OBJ's material files and textures (:func:`_check_named_files`)."""
    root = Path(project_path).absolute().parent
    for key, ref in project.inputs.named():
        try:
            resolve_inside(root, str(ref.path), allow_outside=allow_outside, what=f"input {key}")
        except VisposeError as exc:
            raise VisposeError(exc.message, path=project_path, key=f"inputs.{key}", hint=exc.hint) from None
    for i, inst in enumerate(project.sorted_instances()):
        model = inst.model
        # a model that is not a registry name is read as a mesh file (vispose.models.resolve_model),
        # held as an absolute path resolved against the project file's folder: the same root rule
        # as every other input
        if is_mesh_path(model):
            try:
                resolve_inside(root, model, allow_outside=allow_outside, what=f"object {inst.id}'s model file")
            except VisposeError as exc:
                raise VisposeError(exc.message, path=project_path, key=f"objects[{i}].model", hint=exc.hint) from None
    _check_named_files(project, allow_outside)


def _check_named_files(project: AnnotationProject, allow_outside: bool) -> None:
    """The root rule for what the project's files name: the registry's model files below the
    registry's folder, an OBJ's ``mtllib`` and textures below the OBJ's (each error names the
    file that names the path). A registry or mesh that is not there is left to the input check."""
    from vispose.models import load_registry, obj_references

    used = {inst.model for inst in project.instances.values()}
    meshes = [Path(m) for m in used if is_mesh_path(m)]
    models = project.inputs.models
    if models is not None and Path(models.path).is_file():
        registry = load_registry(models.path, allow_outside=allow_outside)
        meshes += [registry.get(n).path for n in sorted(used) if n in registry]
    for mesh in meshes:
        if mesh.suffix.lower() == ".obj" and mesh.is_file():
            obj_references(mesh, allow_outside=allow_outside)


def backup_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.name + ".bak")


def save_project(project: AnnotationProject, path: str | Path) -> Path:
    """Write the project atomically; the file it replaces is kept as ``<path>.bak`` (one
    backup, replaced on every save). Returns the path written. Refused while another process
    holds the project's lock (:func:`vispose.project.lock.writing`)."""
    p = Path(path)
    if p.is_dir():
        raise VisposeError("project path is a folder", path=p, hint=f"name a file ending in {PROJECT_SUFFIX}")
    data = project_to_dict(project, base_dir=p.absolute().parent)
    p.parent.mkdir(parents=True, exist_ok=True)
    with writing(p):  # never under another annotator or writer (vispose.project.lock)
        for target in (p, backup_path(p)):  # what killed saves left behind
            sweep_stale_temporaries(target)
        if p.is_file():
            save_bytes(backup_path(p), p.read_bytes())
        save_json(p, data)
    return p


def project_stem(path: str | Path) -> str:
    """``scene`` for ``scene.vispose.json``."""
    name = Path(path).name
    return name[: -len(PROJECT_SUFFIX)] if name.endswith(PROJECT_SUFFIX) else Path(name).stem


__all__ = [
    "InputProblem",
    "ProjectInputs",
    "backup_path",
    "check_inputs",
    "hash_input",
    "load_project",
    "make_ref",
    "project_stem",
    "rehash_inputs",
    "save_project",
    "sha256_file",
    "sha256_image_folder",
]
