"""The versioned JSON form of an :class:`~vispose.project.model.AnnotationProject`.

``docs/format.md`` documents every key. Reading checks each key and names it in the error;
a file written by a newer schema is refused with a hint to upgrade.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.project.model import (
    REASONS,
    AnnotationProject,
    InputRef,
    ObjectInstance,
    ProjectInputs,
    Provenance,
    check_rigid,
)
from vispose.sequence import natural_key
from vispose.transforms import pose7_to_T

FORMAT_NAME = "vispose-project"
SCHEMA_VERSION = 1
PROJECT_SUFFIX = ".vispose.json"


def _rel(path: Path, base_dir: str | Path | None) -> str:
    if base_dir is None:
        return Path(path).as_posix()
    try:
        return Path(os.path.relpath(Path(path).resolve(), Path(base_dir).resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return Path(path).resolve().as_posix()


def _abs(text: str, base_dir: str | Path | None) -> Path:
    p = Path(text)
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    return Path(os.path.normpath(p.absolute()))


def project_to_dict(project: AnnotationProject, base_dir: str | Path | None = None) -> dict[str, Any]:
    """JSON-ready dict; deterministic (sorted objects and flags)."""

    def ref(r: InputRef | None, extra: dict[str, Any] | None = None) -> dict[str, Any] | None:
        if r is None:
            return None
        out: dict[str, Any] = {"path": _rel(r.path, base_dir), "sha256": r.sha256}
        out.update(extra or {})
        return out

    inp = project.inputs
    prov = project.provenance
    return {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "name": project.name,
        "provenance": {
            "tool_version": prov.tool_version,
            "created": prov.created,
            "modified": prov.modified,
            "annotator": prov.annotator,
        },
        "inputs": {
            "images": ref(inp.images),
            "camera": ref(inp.camera, {"name": inp.camera_name}),
            "poses": ref(inp.poses),
            "quality": ref(inp.quality),
            "models": ref(inp.models),
        },
        "categories": [{"id": c.id, "name": c.name} for c in project.categories()],
        "objects": [
            {
                "id": inst.id,
                "model": inst.model,
                "name": inst.name,
                "world_T_obj": [[float(v) for v in row] for row in inst.world_T_obj],
            }
            for inst in project.sorted_instances()
        ],
        "excluded_frames": [
            {"frame": f, "reason": project.excluded_frames[f]} for f in sorted(project.excluded_frames, key=natural_key)
        ],
        "excluded_objects": [
            {"frame": f, "object_id": i}
            for f, i in sorted(project.excluded_objects, key=lambda p: (natural_key(p[0]), p[1]))
        ],
    }


class _Reader:
    """Typed access to a nested dict that names the key path in every error."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = path

    def fail(self, key: str, message: str, hint: str | None = None) -> VisposeError:
        return VisposeError(message, path=self.path, key=key, hint=hint)

    def get(self, d: Any, key: str, where: str, types: type | tuple[type, ...], optional: bool = False) -> Any:
        full = f"{where}.{key}" if where else key
        if not isinstance(d, dict):
            raise self.fail(where or "(top)", "expected a mapping")
        if key not in d or d[key] is None:
            if optional:
                return None
            raise self.fail(full, "missing key", hint="the file may be truncated; restore the .bak backup")
        value = d[key]
        if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
            raise self.fail(full, f"expected {_type_names(types)}, got a boolean")
        if not isinstance(value, types):
            raise self.fail(full, f"expected {_type_names(types)}, got {type(value).__name__}")
        return value


def _type_names(types: type | tuple[type, ...]) -> str:
    ts = types if isinstance(types, tuple) else (types,)
    return " or ".join(t.__name__ for t in ts)


def project_from_dict(
    data: Any, base_dir: str | Path | None = None, path: str | Path | None = None
) -> AnnotationProject:
    """Build a project from its JSON form; errors name ``path`` and the key."""
    rd = _Reader(path)
    if not isinstance(data, dict):
        raise VisposeError("a project file holds a JSON object", path=path)
    if data.get("format") != FORMAT_NAME:
        raise rd.fail(
            "format", f"not a VisPose project (format is {data.get('format')!r})", hint="expected a *.vispose.json file"
        )
    version = rd.get(data, "schema_version", "", int)
    if version > SCHEMA_VERSION:
        raise rd.fail(
            "schema_version",
            f"the project was written with schema {version}, newer than this vispose reads ({SCHEMA_VERSION})",
            hint="upgrade vispose (pip install -U vispose)",
        )
    if version < 1:
        raise rd.fail("schema_version", f"invalid schema version {version}")

    prov_d = rd.get(data, "provenance", "", dict)
    prov = Provenance(
        tool_version=str(rd.get(prov_d, "tool_version", "provenance", str)),
        created=str(rd.get(prov_d, "created", "provenance", str)),
        modified=str(rd.get(prov_d, "modified", "provenance", str)),
        annotator=rd.get(prov_d, "annotator", "provenance", str, optional=True),
    )

    inputs_d = rd.get(data, "inputs", "", dict)

    def ref(key: str, optional: bool = False) -> InputRef | None:
        d = rd.get(inputs_d, key, "inputs", dict, optional=optional)
        if d is None:
            return None
        p = rd.get(d, "path", f"inputs.{key}", str)
        sha = rd.get(d, "sha256", f"inputs.{key}", str)
        return InputRef(_abs(p, base_dir), sha)

    images, camera, poses = ref("images"), ref("camera"), ref("poses")
    assert images is not None and camera is not None and poses is not None
    cam_name = rd.get(inputs_d["camera"], "name", "inputs.camera", str, optional=True)
    inputs = ProjectInputs(images, camera, poses, cam_name, ref("quality", True), ref("models", True))

    category_ids: dict[str, int] = {}
    for i, c in enumerate(rd.get(data, "categories", "", list)):
        where = f"categories[{i}]"
        cid = rd.get(c, "id", where, int)
        cname = rd.get(c, "name", where, str)
        if cid <= 0 or cid in category_ids.values() or cname in category_ids:
            raise rd.fail(f"{where}.id", f"category {cname!r} id {cid} is not positive or not unique")
        category_ids[cname] = cid

    instances: dict[int, ObjectInstance] = {}
    for i, o in enumerate(rd.get(data, "objects", "", list)):
        where = f"objects[{i}]"
        oid = rd.get(o, "id", where, int)
        if oid <= 0 or oid in instances:
            raise rd.fail(f"{where}.id", f"object id {oid} is not positive or not unique")
        model = rd.get(o, "model", where, str)
        if model not in category_ids:
            raise rd.fail(f"{where}.model", f"model {model!r} has no entry in categories")
        name = rd.get(o, "name", where, str)
        pose = rd.get(o, "world_T_obj", where, list)
        try:
            arr = np.asarray(pose, dtype=np.float64)
            T = check_rigid(pose7_to_T(arr) if arr.shape == (7,) else arr)
        except (VisposeError, ValueError, TypeError) as exc:
            msg = exc.message if isinstance(exc, VisposeError) else str(exc)
            raise rd.fail(
                f"{where}.world_T_obj",
                f"bad pose: {msg}",
                hint="write a 4x4 rigid matrix (rows) or [x, y, z, qw, qx, qy, qz]",
            ) from None
        instances[oid] = ObjectInstance(oid, model, name, T)

    excluded_frames: dict[str, str] = {}
    for i, e in enumerate(rd.get(data, "excluded_frames", "", list)):
        where = f"excluded_frames[{i}]"
        frame = rd.get(e, "frame", where, str)
        reason = rd.get(e, "reason", where, str)
        if reason not in REASONS:
            raise rd.fail(f"{where}.reason", f"unknown reason {reason!r}", hint=f"use one of {', '.join(REASONS)}")
        excluded_frames[frame] = reason

    excluded_objects: set[tuple[str, int]] = set()
    for i, e in enumerate(rd.get(data, "excluded_objects", "", list)):
        where = f"excluded_objects[{i}]"
        frame = rd.get(e, "frame", where, str)
        oid = rd.get(e, "object_id", where, int)
        if oid not in instances:
            raise rd.fail(f"{where}.object_id", f"no object with id {oid}")
        excluded_objects.add((frame, oid))

    name = rd.get(data, "name", "", str, optional=True) or ""
    return AnnotationProject(
        inputs=inputs,
        instances=instances,
        category_ids=category_ids,
        excluded_frames=excluded_frames,
        excluded_objects=excluded_objects,
        provenance=prov,
        name=name,
    )
