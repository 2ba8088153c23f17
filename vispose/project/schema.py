"""The versioned JSON form of an :class:`~vispose.project.model.AnnotationProject`.

``docs/format.md`` documents every key. Reading checks each key and names it in the error;
a file written by a newer schema is refused with a hint to upgrade.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path
from typing import Any

from vispose.io_utils import model_path_text
from vispose.keyed import Keyed
from vispose.project.model import (
    REASONS,
    AnnotationProject,
    InputRef,
    ObjectInstance,
    ProjectInputs,
    Provenance,
    check_rigid,
)
from vispose.project.uncertainty import PoseUncertainty
from vispose.sequence import natural_key
from vispose.transforms import T_to_pose7
from vispose.typing import F64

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
            **({} if inp.body_poses is None else {"body_poses": ref(inp.body_poses, _limits(inp.max_body_sigma))}),
        },
        "categories": [
            {"id": c.id, "name": model_path_text(c.name, base_dir, to_file=True)} for c in project.categories()
        ],
        "objects": [
            {
                "id": inst.id,
                "model": model_path_text(inst.model, base_dir, to_file=True),
                "name": inst.name,
                **(
                    {"world_T_obj": [[float(v) for v in row] for row in inst.pose]}
                    if inst.body is None
                    else {"body": inst.body, "body_T_obj": [[float(v) for v in row] for row in inst.pose]}
                ),
                "locked": inst.locked,
                **({} if inst.uncertainty is None else {"uncertainty": inst.uncertainty.to_dict()}),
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
        **({} if not project.body_poses else {"body_poses": _body_poses_to_dict(project.body_poses)}),
    }


def _limits(max_body_sigma: tuple[float, float] | None) -> dict[str, Any]:
    """The ``body_poses`` input's ``max_body_sigma`` (m, rad; null: every pose kept)."""
    if max_body_sigma is None:
        return {"max_body_sigma": None}
    return {"max_body_sigma": {"position_m": max_body_sigma[0], "rotation_rad": max_body_sigma[1]}}


def _body_poses_to_dict(body_poses: dict[str, dict[str, F64]]) -> dict[str, Any]:
    """``{body: [{frame, world_T_body: pose7}]}`` in body and frame order."""
    return {
        body: [
            {"frame": f, "world_T_body": [float(v) for v in T_to_pose7(by_frame[f])]}
            for f in sorted(by_frame, key=natural_key)
        ]
        for body, by_frame in sorted(body_poses.items())
    }


def _body_poses(doc: Keyed) -> dict[str, dict[str, F64]]:
    """The per-frame ``world_T_body`` of each moving body (absent: none)."""
    node = doc["body_poses"]
    if node.optional() is None:
        return {}
    out: dict[str, dict[str, F64]] = {}
    for body, rows in node.map().items():
        by_frame: dict[str, F64] = {}
        for row in rows.list(what="list of {frame, world_T_body}"):
            frame = row["frame"].str()
            if frame in by_frame:
                raise row["frame"].fail(f"frame {frame} has two poses of body {body!r}")
            T = row["world_T_body"].pose7(hint=_POSE_HINT)
            T.setflags(write=False)
            by_frame[frame] = T
        out[str(body)] = by_frame
    return out


_MISSING_HINT = "the file may be truncated; restore the .bak backup"
_POSE_HINT = "write a 4x4 rigid matrix (rows) or [x, y, z, qw, qx, qy, qz]"


def _world_T_obj(node: Keyed) -> F64:
    """A 4x4 rigid matrix by rows, or a pose7 row."""
    rows = node.value
    if isinstance(rows, list) and len(rows) == 4 and all(isinstance(r, list) for r in rows):
        m = node.floats(16, flatten=True, what="a 4x4 matrix", hint=_POSE_HINT).reshape(4, 4)
        return node.check(check_rigid, m, what="pose", hint=_POSE_HINT)
    return node.check(check_rigid, node.pose7(hint=_POSE_HINT), what="pose", hint=_POSE_HINT)


def _check_header(doc: Keyed, data: Any) -> None:
    """The file is a VisPose project of a schema this version reads."""
    if not isinstance(data, dict):
        raise doc.fail("a project file holds a JSON object")
    if data.get("format") != FORMAT_NAME:
        raise doc["format"].fail(
            f"not a VisPose project (format is {data.get('format')!r})", hint="expected a *.vispose.json file"
        )
    version = doc["schema_version"].int()
    if version > SCHEMA_VERSION:
        raise doc["schema_version"].fail(
            f"the project was written with schema {version}, newer than this vispose reads ({SCHEMA_VERSION})",
            hint="upgrade vispose (pip install -U vispose)",
        )
    if version < 1:
        raise doc["schema_version"].fail(f"invalid schema version {version}")


def _provenance(prov_d: Keyed) -> Provenance:
    prov_d.expect_map()
    return Provenance(
        tool_version=prov_d["tool_version"].str(),
        created=prov_d["created"].str(),
        modified=prov_d["modified"].str(),
        annotator=prov_d["annotator"].str(default=None),
    )


def _inputs(inputs_d: Keyed, base_dir: str | Path | None) -> ProjectInputs:
    """The input references (paths resolved against ``base_dir``) and the camera entry's name."""
    inputs_d.expect_map()

    def ref(key: str, optional: bool = False) -> InputRef | None:
        d = inputs_d[key]
        if optional and d.optional() is None:
            return None
        d.expect_map()
        return InputRef(_abs(d["path"].str(), base_dir), d["sha256"].str())

    images, camera, poses = ref("images"), ref("camera"), ref("poses")
    assert images is not None and camera is not None and poses is not None
    cam_name = inputs_d["camera"]["name"].str(default=None)
    bodies = ref("body_poses", True)
    limits = None if bodies is None else inputs_d["body_poses"]["max_body_sigma"].optional()
    return ProjectInputs(
        images, camera, poses, cam_name, ref("quality", True), ref("models", True), bodies,
        None if limits is None else (limits["position_m"].float(min=0.0), limits["rotation_rad"].float(min=0.0)),
    )  # fmt: skip


def object_pose(o: Keyed, bodies: Collection[str] | None, parse: Any) -> tuple[str | None, F64]:
    """``(body, pose)`` of an object entry: ``(None, world_T_obj)`` or, for an object mounted on
    a moving body, ``(body, body_T_obj)``; exactly one of the two forms, and a body among
    ``bodies``, the names of the bodies with poses (``None``: not checked). ``parse`` reads a pose node. The one reader
    of the two forms, for projects and object maps."""
    has_world, has_body = "world_T_obj" in o, "body" in o
    if has_world and (has_body or "body_T_obj" in o):
        raise o["world_T_obj"].fail(
            "an object gives world_T_obj or body with body_T_obj, not both",
            hint="a mounted object moves with its body: give body and body_T_obj only",
        )
    if not has_body:
        if "body_T_obj" in o:
            raise o["body_T_obj"].fail("body_T_obj without a body", hint="name the moving body it is mounted on")
        return None, parse(o["world_T_obj"])  # absent: the reader's missing-key error
    body = o["body"].str()
    if bodies is not None and body not in bodies:
        known = ", ".join(sorted(bodies)) or "none (give --body-poses with its trajectory_<body>.tum)"
        raise o["body"].fail(f"unknown moving body {body!r}", hint=f"bodies with poses: {known}")
    return body, parse(o["body_T_obj"])


def _objects(
    doc: Keyed, base_dir: str | Path | None, bodies: dict[str, dict[str, F64]]
) -> tuple[dict[str, int], dict[int, ObjectInstance]]:
    """``{category name: id}`` and ``{object id: instance}`` (ids positive and unique). A model
    given as a mesh path is relative to ``base_dir`` (the project file's folder) and held absolute."""
    category_ids: dict[str, int] = {}
    for c in doc["categories"].list(what="list of categories"):
        cid = c["id"].int()
        cname = model_path_text(c["name"].str(), base_dir, to_file=False)
        if cid <= 0 or cid in category_ids.values() or cname in category_ids:
            raise c["id"].fail(f"category {cname!r} id {cid} is not positive or not unique")
        category_ids[cname] = cid

    instances: dict[int, ObjectInstance] = {}
    for o in doc["objects"].list(what="list of objects"):
        oid = o["id"].int()
        if oid <= 0 or oid in instances:
            raise o["id"].fail(f"object id {oid} is not positive or not unique")
        model = model_path_text(o["model"].str(), base_dir, to_file=False)
        if model not in category_ids:
            raise o["model"].fail(f"model {model!r} has no entry in categories")
        name = o["name"].str()
        locked = o["locked"].bool(False)  # absent in files of 0.1.0: unlocked
        unc = o["uncertainty"].optional()  # absent: unknown; on a moving body: of body_T_obj
        uncertainty = None if unc is None else PoseUncertainty.from_keyed(unc.expect_map())
        body, pose = object_pose(o, bodies, _world_T_obj)
        instances[oid] = ObjectInstance(oid, model, name, pose, locked, uncertainty, body)
    return category_ids, instances


def _exclusions(doc: Keyed, instances: dict[int, ObjectInstance]) -> tuple[dict[str, str], set[tuple[str, int]]]:
    """Excluded frames (with their reason) and excluded (frame, object id) pairs."""
    excluded_frames: dict[str, str] = {}
    for e in doc["excluded_frames"].list(what="list of excluded frames"):
        reason = e["reason"].str()
        if reason not in REASONS:
            raise e["reason"].fail(f"unknown reason {reason!r}", hint=f"use one of {', '.join(REASONS)}")
        excluded_frames[e["frame"].str()] = reason

    excluded_objects: set[tuple[str, int]] = set()
    for e in doc["excluded_objects"].list(what="list of excluded objects"):
        frame = e["frame"].str()
        oid = e["object_id"].int()
        if oid not in instances:
            raise e["object_id"].fail(f"no object with id {oid}")
        excluded_objects.add((frame, oid))
    return excluded_frames, excluded_objects


def project_from_dict(
    data: Any, base_dir: str | Path | None = None, path: str | Path | None = None
) -> AnnotationProject:
    """Build a project from its JSON form; errors name ``path`` and the key."""
    doc = Keyed(data, path, missing_hint=_MISSING_HINT)
    _check_header(doc, data)
    prov = _provenance(doc["provenance"])
    inputs = _inputs(doc["inputs"], base_dir)
    body_poses = _body_poses(doc)
    category_ids, instances = _objects(doc, base_dir, body_poses)
    excluded_frames, excluded_objects = _exclusions(doc, instances)
    return AnnotationProject(
        inputs=inputs,
        instances=instances,
        category_ids=category_ids,
        excluded_frames=excluded_frames,
        excluded_objects=excluded_objects,
        provenance=prov,
        name=doc["name"].str(default=""),
        body_poses=body_poses,
    )
