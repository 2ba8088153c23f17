"""Creating projects: ``new_project`` from inputs, objects from a known map, frame flags."""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

import cv2

from vispose.io_utils import model_path_text
from vispose.keyed import load_yaml
from vispose.project.bodies import MAX_BODY_SIGMAS, load_body_poses
from vispose.project.model import AnnotationProject, ExcludeReason, ProjectInputs, fresh_provenance
from vispose.project.quality import bad_frames, load_quality_csv
from vispose.project.schema import object_pose
from vispose.project.store import body_poses_ref, make_ref
from vispose.sequence import ImageSequence


def load_objects_yaml(path: str | Path, bodies: Collection[str] | None = None) -> list[dict[str, Any]]:
    """Read an object map: ``objects: [{id: 1, model: NAME, world_T_obj: [x,y,z,qw,qx,qy,qz],
    name: optional}, ...]`` (the synthetic generator's ``ground_truth/objects.yaml``). An object
    mounted on a moving body gives ``body: NAME`` and ``body_T_obj`` (pose7) in place of
    ``world_T_obj``; with ``bodies`` (the names with poses) an unknown body is an error.

    Returns ``[{"id", "model", "name" or None, "world_T_obj" (4, 4) or "body" and "body_T_obj"}]``
    in file order.
    """
    doc = load_yaml(path, "object map", missing_hint="give id, model, world_T_obj")
    objects = doc["objects"] if doc.is_map else doc
    out: list[dict[str, Any]] = []
    seen: set[int] = set()
    for o in objects.list(what="a mapping with an 'objects' list"):
        oid = o["id"].int()
        if oid <= 0 or oid in seen:
            raise o["id"].fail(f"object id {oid} is not positive or not unique")
        seen.add(oid)
        # a mesh path is relative to the object map's folder (held absolute, as in a project)
        model = model_path_text(o["model"].str(), Path(path).absolute().parent, to_file=False)
        name = o["name"].str(None)
        body, pose = object_pose(o.expect_map(), bodies, lambda n: n.pose7())
        pose_key = {"world_T_obj": pose} if body is None else {"body": body, "body_T_obj": pose}
        out.append({"id": oid, "model": model, "name": name, **pose_key})
    return out


def blurry_frames(sequence: ImageSequence, threshold: float, *, scale: float = 0.25) -> list[str]:
    """Frames whose variance of the Laplacian (grayscale, resized by ``scale``) is below
    ``threshold``: a standard sharpness measure; tune the threshold per camera."""
    from vispose.progress import progress

    out: list[str] = []
    for i in progress(range(len(sequence)), desc="blur check", unit="frame"):
        gray: Any = sequence.read(i, color=False)
        if scale != 1.0:
            gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if float(cv2.Laplacian(gray, cv2.CV_64F).var()) < threshold:
            out.append(sequence.frames[i])
    return out


def new_project(
    images: str | Path,
    camera: str | Path,
    poses: str | Path,
    *,
    camera_name: str | None = None,
    quality: str | Path | None = None,
    models: str | Path | None = None,
    objects: str | Path | Sequence[dict[str, Any]] | None = None,
    name: str = "",
    annotator: str | None = None,
    exclude_bad_quality: bool = True,
    max_rms: float | None = None,
    blur_threshold: float | None = None,
    body_poses: str | Path | None = None,
    max_body_sigma: tuple[float, float] | None = MAX_BODY_SIGMAS,
    report: Callable[[str], None] | None = None,
) -> AnnotationProject:
    """A new project over these inputs (each hashed now).

    ``objects`` is an object-map YAML (see :func:`load_objects_yaml`) or its loaded list.
    With ``quality``, frames tag SLAM flagged (when ``exclude_bad_quality``) and frames whose
    RMS exceeds ``max_rms`` px are excluded with reason ``tagslam_quality``; with ``blur_threshold``,
    blurry frames with reason ``blur``. ``body_poses``: tag SLAM's output folder with a
    ``trajectory_<body>.tum`` per moving body, giving objects mounted on a body (``body`` and
    ``body_T_obj`` in the object map) their pose per frame (:mod:`vispose.project.bodies`; what
    it read is given to ``report``, one line per body); its poses held worse than ``max_body_sigma``
    (m, rad; 1 sigma seen from the camera; None: every pose kept) leave their frames without a pose
    of the body, named in those lines. The camera, the poses and the models registry are
    read when the project is opened (:func:`vispose.project.inputs.open_inputs`, once): ``project
    new`` and the annotator open a new project before they write it.
    """
    sequence = ImageSequence.from_folder(images)
    inputs = ProjectInputs(
        images=make_ref(images, folder=True, what="image"),
        camera=make_ref(camera, what="camera file"),
        poses=make_ref(poses, what="pose file"),
        camera_name=camera_name,
        quality=None if quality is None else make_ref(quality, what="quality file"),
        models=None if models is None else make_ref(models, what="models registry"),
        body_poses=None if body_poses is None else body_poses_ref(body_poses),
        max_body_sigma=None if body_poses is None else max_body_sigma,
    )
    project = AnnotationProject(inputs=inputs, provenance=fresh_provenance(annotator), name=name)
    summary: list[str] = []
    if body_poses is not None:
        read = load_body_poses(body_poses, sequence.frames, max_body_sigma)
        project.body_poses = read.poses
        summary = read.summary()
    if objects is not None:
        if isinstance(objects, (str, Path)):
            entries = load_objects_yaml(objects, project.body_poses)
        else:
            entries = list(objects)
        for e in entries:
            project.add_instance(
                e["model"],
                e.get("world_T_obj"),
                name=e.get("name"),
                instance_id=e.get("id"),
                body=e.get("body"),
                body_T_obj=e.get("body_T_obj"),
            )
    if quality is not None and (exclude_bad_quality or max_rms is not None):
        frames = []
        for image in bad_frames(load_quality_csv(quality), max_rms, use_flags=exclude_bad_quality):
            idx = sequence.index_of(image)
            if idx is not None:
                frames.append(sequence.frames[idx])
        if frames:
            project.exclude_frames(frames, ExcludeReason.TAGSLAM_QUALITY)
    if blur_threshold is not None:
        blurry = [f for f in blurry_frames(sequence, blur_threshold) if not project.is_frame_excluded(f)]
        if blurry:
            project.exclude_frames(blurry, ExcludeReason.BLUR)
    project.revision = 0
    if report is not None:
        for line in summary:
            report(line)
    return project
