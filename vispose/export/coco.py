"""COCO 6D export: ``export_coco`` renders every posed, non-excluded frame of a project and
writes the annotation file (and optionally per-annotation masks and a BOP copy).

The export is a pure function of the project and its inputs: no clock, no widget state, so
the same project gives byte-identical files; everything is staged and renamed into place at
the end (:mod:`vispose.export.staging`). Field meanings are in ``docs/format.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vispose import __version__
from vispose.errors import VisposeError
from vispose.export.image_root import (  # re-exported: the readers of COCO files import them from here
    image_root_note as image_root_note,
)
from vispose.export.image_root import images_dir_for as images_dir_for
from vispose.export.image_root import rebase_image_root as rebase_image_root
from vispose.export.image_root import rebase_model_files as rebase_model_files
from vispose.export.image_root import recorded_image_root as recorded_image_root
from vispose.export.image_root import recorded_image_root_or as recorded_image_root_or
from vispose.export.image_root import relpath_posix as relpath_posix
from vispose.export.staging import Staging
from vispose.export.workers import FrameResult, WorkerSpec, mask_file_name, render_frames
from vispose.io_utils import is_mesh_path
from vispose.progress import progress, say
from vispose.project.inputs import OpenedInputs, open_inputs
from vispose.project.model import AnnotationProject
from vispose.project.schema import project_to_dict
from vispose.transforms import T_to_pose7

COCO_FORMAT_VERSION = 1
CAMERA_ID = 1

#: ``--ignored``: what becomes of an annotation below ``min_visibility``. ``flag``: written with
#: ``ignore: true, iscrowd: 0``; ``crowd``: ``iscrowd: 1`` and no ``ignore`` key anywhere (what
#: pycocotools' COCOeval, detectron2 and mmdet honour; detectron2 refuses ``ignore: true``);
#: ``drop``: not written.
IGNORED_MODES = ("flag", "crowd", "drop")


def ignore_fields(visib_fract: float, min_visibility: float, ignored: str) -> dict[str, Any] | None:
    """The ignore keys of an annotation whose visible fraction is ``visib_fract``: ``iscrowd``
    (1 only below ``min_visibility`` with ``--ignored crowd``) and, but with ``crowd``, ``ignore``
    (true below it); None where ``--ignored drop`` leaves it out. The one rule of the export and
    of whatever rewrites an export's visibility (``uwhandles synth``'s visible masks)."""
    low = bool(visib_fract < min_visibility)
    if low and ignored == "drop":
        return None
    return {"iscrowd": int(low and ignored == "crowd"), **({} if ignored == "crowd" else {"ignore": low})}


def annotation_ignored(ann: dict[str, Any]) -> bool:
    """Whether a COCO annotation is to be ignored: ``ignore: true`` (``--ignored flag``) or
    ``iscrowd: 1`` (``--ignored crowd``). The one rule every reader of exports uses."""
    return bool(ann.get("ignore", False)) or bool(ann.get("iscrowd", 0))


@dataclass
class ExportSummary:
    """What an export wrote (counts over exported frames)."""

    out_path: Path
    frames: int = 0
    annotations: int = 0
    ignored: int = 0
    dropped: int = 0
    fully_occluded: int = 0
    outside_view: int = 0
    excluded_frames: int = 0
    poseless_frames: int = 0  # not excluded, and without a camera pose
    unasked_frames: int = 0  # neither, and not named by --frames
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # printed after the counts, e.g. an outside image_root
    unrendered: list[str] = field(default_factory=list)  # in view, inside the image, no pixel: not annotated
    #: object-frame pairs of objects mounted on a moving body that has no pose in that frame
    no_body_pose: int = 0
    #: labels of objects mounted on a moving body, their body_T_obj's uncertainty known, without
    #: ``pose_sigma``: the body's pose has no covariance in that frame
    no_body_sigma: int = 0
    #: labels of objects on a moving body whose ``pose_sigma`` is the body's world sigma plus the
    #: camera's (a sigma file without the sigmas seen from the camera): an upper bound
    world_body_sigma: int = 0

    @property
    def left_out_frames(self) -> int:
        """The sequence's frames not exported, each counted once by its first reason."""
        return self.excluded_frames + self.poseless_frames + self.unasked_frames

    def lines(self) -> list[str]:
        out = [
            f"frames exported: {self.frames}",
            f"annotations: {self.annotations} ({self.ignored} marked ignore"
            + (f", {self.dropped} below --min-visibility left out)" if self.dropped else ")"),
            f"object-frame pairs without an annotation: {self.outside_view} outside the view, "
            f"{self.fully_occluded} fully occluded"
            + (f", {self.no_body_pose} on a moving body with no pose in that frame" if self.no_body_pose else ""),
            f"frames left out: {self.left_out_frames} ({self.excluded_frames} excluded, "
            f"{self.poseless_frames} without a camera pose"
            + (f", {self.unasked_frames} not in --frames)" if self.unasked_frames else ")"),
        ]
        if self.unrendered:
            out.append(
                f"warning: {len(self.unrendered)} object-frame pairs in view rendered nothing and are not "
                f"annotated: {'; '.join(self.unrendered[:3])}" + (" ..." if len(self.unrendered) > 3 else "")
            )
        if self.no_body_sigma:
            out.append(
                f"note: {self.no_body_sigma} labels of objects on a moving body have no pose_sigma: their body's "
                "pose has no covariance in that frame (tag SLAM writes it as trajectory_<body>_sigma.csv)"
            )
        if self.world_body_sigma:
            out.append(
                f"note: {self.world_body_sigma} labels of objects on a moving body have a pose_sigma of their body's "
                "world sigma plus the camera's, an upper bound: the sigma file has no cam_position_sigma_m column "
                "(run vispose tagslam again for the sigma seen from the camera)"
            )
        return out + self.notes + [f"warning: {w}" for w in self.warnings]


def _floats(a: Any) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def category_entries(opened: OpenedInputs, out_dir: Path) -> tuple[list[dict[str, Any]], dict[int, Any]]:
    """COCO ``categories`` and ``{category_id: ModelInfo}`` for every category of the project.

    A category no instance uses any more is written only if its model still resolves.
    """
    project = opened.project
    used = {inst.model for inst in project.instances.values()}
    entries: list[dict[str, Any]] = []
    infos: dict[int, Any] = {}
    names = {c.name for c in project.categories() if not is_mesh_path(c.name)}
    for cat in project.categories():
        try:
            info = opened.model_info(cat.name)
        except VisposeError:
            if cat.name in used:
                raise
            continue
        name = cat.name
        if is_mesh_path(name):  # a model file: named by its stem (never a path of this machine)
            name = info.name if info.name not in names else f"{info.name}_{cat.id}"
            names.add(name)
        sym = info.symmetry
        entries.append(
            {
                "id": cat.id,
                "name": name,
                "supercategory": "object",
                "model_file": relpath_posix(Path(info.path), out_dir),
                "symmetry": {
                    "discrete": [_floats(R) for R in sym.discrete],
                    "continuous": [_floats(a) for a in sym.continuous],
                },
                "diameter": float(info.model_diameter()),
                "model_units": float(info.units),
            }
        )
        infos[cat.id] = info
    return entries, infos


def image_entry(res: FrameResult, sequence_name: str) -> dict[str, Any]:
    return {
        "id": res.frame_index + 1,
        "file_name": res.file_name,
        "width": res.width,
        "height": res.height,
        "frame_index": res.frame_index,
        "camera_id": CAMERA_ID,
        "sequence": sequence_name,
        "world_T_cam": _floats(T_to_pose7(res.world_T_cam)),
    }


def annotation_entries(
    res: FrameResult, first_id: int, min_visibility: float, with_mask_files: bool, ignored: str = "flag"
) -> list[dict[str, Any]]:
    """The COCO annotations of one frame: one per record with visible pixels (those below
    ``min_visibility`` as ``ignored`` says, :data:`IGNORED_MODES`)."""
    out: list[dict[str, Any]] = []
    for rec in res.records:
        if rec.bbox_visib is None or rec.rle is None:
            continue
        flags = ignore_fields(rec.visib_fract, min_visibility, ignored)
        if flags is None:
            continue
        R = rec.cam_T_obj[:3, :3]
        t = rec.cam_T_obj[:3, 3]
        ann: dict[str, Any] = {
            "id": first_id + len(out),
            "image_id": res.frame_index + 1,
            "category_id": rec.category_id,
            "instance_id": rec.instance_id,
            "bbox": list(rec.bbox_visib),
            "bbox_amodal": list(rec.bbox_obj),
            "area": rec.px_count_visib,
            "segmentation": rec.rle,
            "visib_fract": rec.visib_fract,
            "px_count_all": rec.px_count_all,
            "iscrowd": flags["iscrowd"],
            "pose": rec.pose7,
            "cam_R_m2c": _floats(R),
            "cam_t_m2c": _floats(t),
            "center_uv": list(rec.center_uv),
            "viewpoint": {"theta0": rec.viewpoint[0], "phi0": rec.viewpoint[1]},
            "apparent_q": list(rec.apparent_q),
            "pose_sigma": rec.pose_sigma,
        }
        if "ignore" in flags:
            ann["ignore"] = flags["ignore"]
        if with_mask_files:
            ann["mask_file"] = mask_file_name(res.file_name, rec.instance_id)
        out.append(ann)
    return out


def check_exportable(opened: OpenedInputs, frames: Sequence[int] | None = None) -> list[int]:
    """Everything :func:`export_coco` refuses before it renders, with the same messages: frame
    indices that do not exist or have no camera pose, no frame to export at all, an image that
    is missing, does not decode or has another size than the camera, a model an object uses
    that does not resolve or load. (Pose rows and quaternions were checked on opening.)
    ``vispose project new`` runs it so that it never writes a project export would refuse.
    Returns the frames to export."""
    project = opened.project
    todo = opened.export_frames() if frames is None else sorted(set(int(i) for i in frames))
    for i in todo:
        if not (0 <= i < len(opened.sequence)) or opened.world_T_cam[i] is None:
            raise VisposeError(f"frame {i} cannot be exported (no such frame, or no camera pose)")
    if not todo:
        raise VisposeError(
            "no frame to export: every frame is excluded or has no camera pose",
            path=project.inputs.poses.path,
            hint="check the pose file matches the image names",
        )
    from vispose.export.workers import check_frame_image

    for i in todo:
        check_frame_image(opened.sequence.path(i), opened.camera)
    for model in dict.fromkeys(inst.model for inst in project.sorted_instances()):
        info = opened.model_info(model)
        info.load_mesh()
    return todo


def export_coco(
    project: AnnotationProject,
    out_path: str | Path,
    masks_dir: str | Path | None = None,
    bop_dir: str | Path | None = None,
    min_visibility: float = 0.1,
    workers: int = 1,
    *,
    verify: bool = True,
    frames: Sequence[int] | None = None,
    ignored: str = "flag",
    bop_link: str = "hardlink",
) -> ExportSummary:
    """Render and write the COCO 6D annotation file of ``project`` (see ``docs/format.md``).

    ``masks_dir``: per-annotation PNG masks; ``bop_dir``: the same annotations in BOP layout;
    ``min_visibility``: annotations below this visible fraction get ``ignore: true``;
    ``workers``: processes rendering frames in parallel (each its own EGL context);
    ``verify``: refuse inputs whose sha256 changed; ``frames``: a subset of frame indices
    (default: every posed, non-excluded frame); ``ignored``: ``flag`` | ``crowd`` | ``drop``
    for annotations below ``min_visibility`` (:data:`IGNORED_MODES`); ``bop_link``: how the BOP
    ``rgb/`` holds the images (``hardlink`` falling back to a copy, ``copy``, ``symlink``).
    Nothing is replaced unless all succeeds.

    With ``workers > 1`` the worker processes are started with ``spawn`` (about a second or two
    each, once per export), so a script calling this needs the usual
    ``if __name__ == "__main__":`` guard.
    """
    from vispose.export.bop import prepare_bop, write_bop

    _check_options(min_visibility, ignored, bop_link)
    out = Path(out_path)
    opened = open_inputs(project, verify=verify)
    summary = ExportSummary(out)
    todo = _frames_to_export(opened, frames, summary)
    if bop_dir is not None:
        _check_bop_camera(opened)
    categories, infos = category_entries(opened, out.absolute().parent)

    with Staging(out, {"masks": masks_dir, "bop": bop_dir}) as staging:
        bop_scene = prepare_bop(staging.path("bop"))
        spec = WorkerSpec(
            project=project_to_dict(project),
            masks_dir=None if staging.path("masks") is None else str(staging.path("masks")),
            bop_scene_dir=None if bop_scene is None else str(bop_scene),
        )
        images: list[dict[str, Any]] = []
        annotations: list[dict[str, Any]] = []
        results: list[FrameResult] = []
        for res in progress(
            render_frames(spec, todo, workers, opened=opened), desc="export", total=len(todo), unit="frame"
        ):
            images.append(image_entry(res, project.name))
            anns = annotation_entries(res, len(annotations) + 1, min_visibility, masks_dir is not None, ignored)
            annotations.extend(anns)
            _count_frame(summary, project, res, anns, min_visibility, ignored)
            if bop_scene is not None:
                results.append(res)
        summary.frames = len(images)
        summary.annotations = len(annotations)
        coco = {
            "info": _info(project, out, min_visibility, ignored),
            "images": images,
            "cameras": [{"id": CAMERA_ID, **opened.camera.to_dict()}],
            "annotations": annotations,
            "categories": categories,
        }
        note = image_root_note(out, coco["info"])
        if note:  # the file's readers will need --images or --allow-outside: say so now
            summary.notes.append(note)
        if bop_scene is not None:
            assert bop_dir is not None
            write_bop(staging.path("bop"), bop_scene, Path(bop_dir), opened, results, infos, bop_link)  # type: ignore[arg-type]
        staging.commit(coco)
    for w in summary.warnings:
        say(f"warning: {w}")
    return summary


def _check_options(min_visibility: float, ignored: str, bop_link: str) -> None:
    from vispose.export.bop import LINK_MODES

    if not (0.0 <= min_visibility <= 1.0) or not math.isfinite(min_visibility):
        raise VisposeError(f"min_visibility must be in [0, 1], got {min_visibility}", key="--min-visibility")
    if ignored not in IGNORED_MODES:
        raise VisposeError(
            f"unknown --ignored mode {ignored!r}", key="--ignored", hint=f"one of {', '.join(IGNORED_MODES)}"
        )
    if bop_link not in LINK_MODES:
        raise VisposeError(
            f"unknown --bop-link mode {bop_link!r}", key="--bop-link", hint=f"one of {', '.join(LINK_MODES)}"
        )


def _frames_to_export(opened: OpenedInputs, frames: Sequence[int] | None, summary: ExportSummary) -> list[int]:
    """The frames to export (:func:`check_exportable`), with the frames left out and the
    warnings in ``summary``."""
    project = opened.project
    poseless = opened.poseless_frames()
    if poseless:
        names = ", ".join(opened.sequence.frames[i] for i in poseless[:3])
        more = f" and {len(poseless) - 3} more" if len(poseless) > 3 else ""
        summary.warnings.append(f"{len(poseless)} frames have no camera pose and are skipped ({names}{more})")
    if opened.unmatched_poses:
        summary.warnings.append(
            f"{len(opened.unmatched_poses)} pose rows name images not in the folder (e.g. {opened.unmatched_poses[0]})"
        )
    todo = check_exportable(opened, frames)
    exported = set(todo)
    for i, name in enumerate(opened.sequence.frames):  # each frame left out counted once, by its first reason
        if i in exported:
            continue
        if project.is_frame_excluded(name):
            summary.excluded_frames += 1
        elif opened.world_T_cam[i] is None:
            summary.poseless_frames += 1
        else:
            summary.unasked_frames += 1
    if not project.instances:
        summary.warnings.append("the project has no objects: images only, no annotations")
    return todo


def _check_bop_camera(opened: OpenedInputs) -> None:
    """A camera BOP cannot describe is refused before any rendering."""
    from vispose.export.bop import bop_camera

    try:
        bop_camera(opened.camera)
    except VisposeError as exc:
        raise VisposeError(
            exc.message, path=opened.project.inputs.camera.path, key="--bop", hint="export without --bop"
        ) from None


def _count_frame(
    summary: ExportSummary,
    project: AnnotationProject,
    res: FrameResult,
    anns: list[dict[str, Any]],
    min_visibility: float,
    ignored: str,
) -> None:
    """Add one exported frame's annotations and left-out object-frame pairs to ``summary``."""
    if ignored == "drop":
        summary.dropped += sum(1 for r in res.records if r.px_count_visib > 0 and r.visib_fract < min_visibility)
    summary.ignored += sum(1 for a in anns if annotation_ignored(a))
    summary.fully_occluded += sum(1 for r in res.records if r.px_count_visib == 0)
    unposed = set(res.unposed)  # mounted on a body with no pose in this frame: no label, counted apart
    excluded_here = sum(
        1 for iid in project.instances if iid not in unposed and project.is_object_excluded(res.file_name, iid)
    )
    summary.no_body_pose += len(unposed)
    summary.no_body_sigma += len(res.no_body_sigma)
    summary.world_body_sigma += len(res.world_body_sigma)
    summary.outside_view += len(project.instances) - excluded_here - len(unposed) - len(res.records)
    summary.unrendered += [f"{res.file_name} object {iid}: {why}" for iid, why in res.unrendered]


def _info(project: AnnotationProject, out: Path, min_visibility: float, ignored: str) -> dict[str, Any]:
    """The COCO file's ``info`` block."""
    return {
        "description": f"VisPose COCO 6D export of {project.name or 'a project'}",
        "format_version": COCO_FORMAT_VERSION,
        "tool": f"vispose {__version__}",
        "project": project.name,
        "project_modified": project.provenance.modified,
        "annotator": project.provenance.annotator,
        "image_root": relpath_posix(project.inputs.images.path, out.absolute().parent),
        "min_visibility": float(min_visibility),
        "ignored": ignored,
        "units": "metres, radians",
    }
