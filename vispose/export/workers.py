"""Rendering frames for the export, in this process or in a pool of worker processes.

Each worker opens the project's inputs itself, creates its own headless EGL context and uploads
every model once; it then renders the id buffer and amodal masks of each frame it is given,
writes that frame's mask files into the staged output folders, and returns the frame's records.
Results are merged in frame order, so the output is the same for any number of workers.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.export.frame import FrameObject, MaskCrop, ObjectMasks, ObjectRecord, annotate_frame, full_mask
from vispose.export.occlusion import ModelBox, boxes_overlap, object_image_region, unoccluded
from vispose.pools import exit_if_orphaned, guard_worker, pool_context
from vispose.project.schema import project_from_dict
from vispose.project.uncertainty import camera_covariances
from vispose.transforms import invert_T
from vispose.typing import F64

#: 8-bit greyscale 0/255 PNGs, as BOP's masks (not 1-bit: bop_toolkit and most readers expect uint8)
_PNG_FLAGS = [cv2.IMWRITE_PNG_COMPRESSION, 3]


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs, picklable: the project (absolute paths) and the options."""

    project: dict[str, Any]
    masks_dir: str | None = None
    bop_scene_dir: str | None = None


@dataclass(frozen=True)
class FrameResult:
    """One exported frame: image facts and the records of its objects (instance-id order)."""

    frame_index: int
    file_name: str
    width: int
    height: int
    world_T_cam: F64
    records: tuple[ObjectRecord, ...]
    unrendered: tuple[tuple[int, str], ...] = ()  # (instance id, why) of objects in view that gave no pixel
    #: ids of objects mounted on a moving body with no pose in this frame: not drawn, no label
    unposed: tuple[int, ...] = ()
    #: ids of objects mounted on a moving body, their body_T_obj's uncertainty known, labelled
    #: without ``pose_sigma`` here: the body's pose has no covariance in this frame
    no_body_sigma: tuple[int, ...] = ()
    #: ids of those labelled with the body's world sigma plus the camera's (a sigma file without
    #: the sigmas seen from the camera: an upper bound)
    world_body_sigma: tuple[int, ...] = ()


def mask_file_name(file_name: str, instance_id: int) -> str:
    """Name of an annotation's PNG under ``--masks``: ``<image stem>_<instance id:06d>.png``."""
    return f"{Path(file_name).stem}_{instance_id:06d}.png"


def bop_mask_name(frame_index: int, gt_index: int) -> str:
    """BOP's ``{im_id:06d}_{gt_id:06d}.png``."""
    return f"{frame_index:06d}_{gt_index:06d}.png"


def write_png(path: Path, mask: NDArray[np.uint8]) -> None:
    ok, buf = cv2.imencode(".png", mask, _PNG_FLAGS)
    if not ok:
        raise VisposeError("cannot encode mask PNG", path=path)
    path.write_bytes(buf.tobytes())


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image from its header, without decoding the pixels."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise VisposeError("image of the project not found", path=path, hint="restore it, or re-create the project")
    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except (UnidentifiedImageError, OSError):
        raise VisposeError(
            "image is corrupt or not an image", path=path, hint="re-export or remove the frame"
        ) from None


def check_frame_image(path: Path, camera: CameraModel) -> tuple[int, int]:
    """``(width, height)`` of a frame's image, refused when it is missing, does not decode
    (header) or differs from the camera's size: what the export checks of every frame."""
    width, height = image_size(path)
    if (width, height) != (camera.width, camera.height):
        raise VisposeError(
            f"image is {width}x{height} but the camera is {camera.width}x{camera.height}",
            path=path,
            hint="use the calibration of this camera",
        )
    return width, height


class FrameWorker:
    """Renders and annotates frames of one project (one EGL context, models uploaded once)."""

    def __init__(self, spec: WorkerSpec, *, opened: Any = None) -> None:
        from vispose.project.inputs import open_inputs
        from vispose.render import Renderer, RenderObject

        if opened is None:
            opened = open_inputs(project_from_dict(spec.project), verify=False)
        self.inputs = opened
        self.project = self.inputs.project
        self.camera = self.inputs.camera
        self.masks_dir = None if spec.masks_dir is None else Path(spec.masks_dir)
        self.bop_scene_dir = None if spec.bop_scene_dir is None else Path(spec.bop_scene_dir)
        self.renderer = Renderer(self.camera)
        handles: dict[str, Any] = {}
        model_boxes: dict[str, ModelBox] = {}
        self.objects: list[tuple[FrameObject, Any]] = []
        self.camera_cov = camera_covariances(self.inputs.quality)  # tag SLAM's, per frame
        self.body_cov, self.cam_body_cov = self._body_covariances()  # tag SLAM's, per body and frame
        self.model_boxes: list[ModelBox] = []
        for inst in self.project.sorted_instances():
            if inst.model not in handles:
                mesh = self.inputs.model_info(inst.model).load_mesh()
                handles[inst.model] = self.renderer.upload(mesh)
                model_boxes[inst.model] = ModelBox.of_vertices(np.asarray(mesh.vertices))
            self.model_boxes.append(model_boxes[inst.model])
            # the pose is per frame (AnnotationProject.world_T_obj, set in run); identity until then
            fo = FrameObject(inst.id, self.project.category_ids[inst.model], np.eye(4), uncertainty=inst.uncertainty)
            self.objects.append((fo, RenderObject(handles[inst.model], np.eye(4), inst.id)))

    def _body_covariances(self) -> tuple[dict[str, dict[str, F64]], dict[str, dict[str, F64]]]:
        """``{body: {frame: covariance}}`` of ``world_T_body`` and of the body seen from the
        camera, where an object on a moving body has a known uncertainty
        (:attr:`vispose.project.bodies.BodyPoses.cov`, ``cam_cov``); empty otherwise."""
        from vispose.project.bodies import load_body_poses

        ref = self.project.inputs.body_poses
        if ref is None or not any(
            i.body is not None and i.uncertainty is not None for i in self.project.sorted_instances()
        ):
            return {}, {}
        read = load_body_poses(ref.path, self.inputs.sequence.frames, limits=None)
        return read.cov, read.cam_cov

    def _frame_uncertainty(self, fo: FrameObject, file_name: str) -> tuple[Any, str]:
        """An object's label uncertainty in this frame (:func:`vispose.project.bodies.mounted_label`
        for one on a moving body) and what it rests on: "" (a static object's, or none known),
        "camera" (the body seen from the camera), "world" (the body's world sigma: the camera's
        is added), "none" (unknown here only for want of the body's covariance)."""
        from vispose.project.bodies import mounted_label

        body = self.project.instance(fo.instance_id).body
        if body is None or fo.uncertainty is None:
            return fo.uncertainty, ""
        world_T_body = self.project.world_T_body(body, file_name)
        if world_T_body is None:
            return None, "none"
        unc, relative = mounted_label(
            fo.uncertainty,
            world_T_body,
            self.cam_body_cov.get(body, {}).get(file_name),
            self.body_cov.get(body, {}).get(file_name),
        )
        return unc, ("none" if unc is None else "camera" if relative else "world")

    def _frame_objects(
        self, file_name: str
    ) -> tuple[list[FrameObject], list[Any], list[ModelBox], list[int], dict[str, list[int]]]:
        """The objects posed in this frame (their frame objects, render objects and model boxes),
        the ids of those mounted on a body with no pose here, and ``{"none": ids, "world": ids}``
        of the labelled (not excluded) mounted objects whose uncertainty is unknown here or rests
        on the body's world sigma (:meth:`_frame_uncertainty`)."""
        render_objects: list[Any] = []
        frame_objects: list[FrameObject] = []
        model_boxes: list[ModelBox] = []
        unposed: list[int] = []
        notes: dict[str, list[int]] = {"none": [], "world": []}
        for (fo, ro), model_box in zip(self.objects, self.model_boxes, strict=True):
            world_T_obj = self.project.world_T_obj(fo.instance_id, file_name)
            if world_T_obj is None:  # mounted on a body with no pose here: not drawn, no label
                unposed.append(fo.instance_id)
                continue
            excluded = self.project.is_object_excluded(file_name, fo.instance_id)
            uncertainty, rests_on = self._frame_uncertainty(fo, file_name)
            if not excluded and rests_on in notes:
                notes[rests_on].append(fo.instance_id)
            relative = rests_on == "camera"
            frame_objects.append(
                replace(
                    fo, world_T_obj=world_T_obj, excluded=excluded, uncertainty=uncertainty, camera_relative=relative
                )
            )
            render_objects.append(replace(ro, world_T_obj=world_T_obj))
            model_boxes.append(model_box)
        return frame_objects, render_objects, model_boxes, unposed, notes

    def run(self, frame_index: int) -> FrameResult:
        seq = self.inputs.sequence
        file_name = seq.frames[frame_index]
        width, height = check_frame_image(seq.path(frame_index), self.camera)
        world_T_cam = self.inputs.world_T_cam[frame_index]
        if world_T_cam is None:
            raise VisposeError("frame has no camera pose", path=seq.path(frame_index))
        world_T_cam = np.asarray(world_T_cam, dtype=np.float64)
        frame_objects, render_objects, model_boxes, unposed, rests_on = self._frame_objects(file_name)
        no_sigma, world_sigma = rests_on["none"], rests_on["world"]
        cam_T_world = invert_T(world_T_cam)
        boxes: dict[int, tuple[int, int, int, int]] = {}
        amodal: dict[int, Any] = {}
        if render_objects:
            ids, _distance, stats = self.renderer.render_stats(world_T_cam, render_objects)
            boxes = {k: s.bbox for k, s in stats.items()}
            pending: list[tuple[Any, Any]] = []
            for fo, ro, model_box in zip(frame_objects, render_objects, model_boxes):
                if fo.excluded:
                    continue
                region = object_image_region(self.camera, cam_T_world @ fo.world_T_obj, model_box)
                if region is not None and unoccluded(ids, fo.instance_id, region, boxes.get(fo.instance_id)):
                    if fo.instance_id in boxes:
                        amodal[fo.instance_id] = None  # amodal = visible: no render needed
                else:
                    pending.append((ro, None if region is None else region.box))
            amodal.update(self._amodal(world_T_cam, pending))
        else:
            ids = np.zeros((height, width), np.int32)
        keep = self.masks_dir is not None or self.bop_scene_dir is not None
        records, masks = annotate_frame(
            np.asarray(ids),
            amodal,
            self.camera,
            cam_T_world,
            frame_objects,
            boxes=boxes,
            keep_masks=keep,
            camera_cov=self.camera_cov.get(file_name),
        )
        if keep:
            self._write_masks(frame_index, file_name, records, masks, height, width)
        unrendered = self._unrendered(cam_T_world, frame_objects, model_boxes, {r.instance_id for r in records})
        labelled = {r.instance_id for r in records}
        no_sigma = [i for i in no_sigma if i in labelled]
        world_sigma = [i for i in world_sigma if i in labelled]
        return FrameResult(
            frame_index,
            file_name,
            width,
            height,
            world_T_cam,
            tuple(records),
            unrendered,
            tuple(unposed),
            tuple(no_sigma),
            tuple(world_sigma),
        )

    def _unrendered(
        self,
        cam_T_world: F64,
        frame_objects: Sequence[FrameObject],
        model_boxes: Sequence[ModelBox],
        recorded: set[int],
    ) -> tuple[tuple[int, str], ...]:
        """Objects whose centre is in view and inside the image but that rendered to nothing, with
        the test that culled them (:func:`vispose.render.visibility.cull_reason`)."""
        from vispose.render.visibility import cull_reason, expected_in_view

        out = []
        for fo, box in zip(frame_objects, model_boxes, strict=True):
            if fo.excluded or fo.instance_id in recorded:
                continue
            cam_T_obj = cam_T_world @ fo.world_T_obj
            if expected_in_view(self.camera, cam_T_obj[:3, 3]):
                corners = box.corners() @ cam_T_obj[:3, :3].T + cam_T_obj[:3, 3]
                out.append((fo.instance_id, cull_reason(self.camera, corners)))
        return tuple(out)

    def _amodal(self, world_T_cam: F64, pending: Sequence[tuple[Any, Any]]) -> dict[int, Any]:
        """Amodal masks of ``(render object, image box or None)`` pairs. Objects whose image
        boxes are disjoint cannot overlap, so they share one render (greedy grouping)."""
        groups: list[list[tuple[Any, Any]]] = []
        for ro, region in pending:
            for g in groups:
                if region is not None and all(r is not None and not boxes_overlap(region, r) for _, r in g):
                    g.append((ro, region))
                    break
            else:
                groups.append([(ro, region)])
        out: dict[int, Any] = {}
        for g in groups:
            ids, _, stats = self.renderer.render_stats(world_T_cam, [ro for ro, _ in g])
            for ro, _ in g:
                s = stats.get(ro.object_id)
                if s is not None:  # no pixel at all: outside the view, no record
                    x0, y0, x1, y1 = s.bbox
                    out[ro.object_id] = MaskCrop(ids[y0 : y1 + 1, x0 : x1 + 1] == ro.object_id, x0, y0)
        return out

    def _write_masks(
        self,
        frame_index: int,
        file_name: str,
        records: Sequence[ObjectRecord],
        masks: Sequence[ObjectMasks],
        height: int,
        width: int,
    ) -> None:
        for gt_index, (rec, m) in enumerate(zip(records, masks)):
            visible = full_mask(m.visible, m.x0, m.y0, height, width)
            if self.masks_dir is not None and rec.px_count_visib > 0:
                write_png(self.masks_dir / mask_file_name(file_name, rec.instance_id), visible)
            if self.bop_scene_dir is not None:
                name = bop_mask_name(frame_index, gt_index)
                write_png(self.bop_scene_dir / "mask_visib" / name, visible)
                write_png(self.bop_scene_dir / "mask" / name, full_mask(m.amodal, m.x0, m.y0, height, width))


_WORKER: FrameWorker | None = None
_SPEC: WorkerSpec | None = None


def _init(spec: WorkerSpec) -> None:
    global _SPEC
    guard_worker()
    _SPEC = spec  # the worker itself is built on the first frame, so a failure there is reported


def _run_chunk(frame_indices: list[int]) -> list[FrameResult]:
    global _WORKER
    if _WORKER is None:
        assert _SPEC is not None
        _WORKER = FrameWorker(_SPEC)
    out = [_WORKER.run(i) for i in frame_indices]
    exit_if_orphaned()  # the export was killed: no result to send, no traceback
    return out


def render_frames(
    spec: WorkerSpec, frames: Sequence[int], workers: int = 1, *, opened: Any = None
) -> Iterator[FrameResult]:
    """Yield a :class:`FrameResult` per frame of ``frames``, in that order.

    ``workers <= 1`` renders in this process. Otherwise this process renders too, beside
    ``workers - 1`` helper processes (started with ``spawn``: a GL context does not survive
    ``fork``). Work is handed out a small chunk at a time, so this process keeps rendering while
    the helpers start up, and results are put back in frame order.
    """
    frames = list(frames)
    worker = FrameWorker(spec, opened=opened)
    helpers = min(int(workers), len(frames)) - 1
    if helpers <= 0:
        for i in frames:
            yield worker.run(i)
        return
    chunk = max(1, min(4, len(frames) // (8 * (helpers + 1))))
    results: dict[int, FrameResult] = {}
    in_flight: list[tuple[list[int], Any]] = []
    next_pos = 0  # next position of ``frames`` not yet handed out
    done_pos = 0  # next position to yield
    ctx = pool_context("spawn")
    with ctx.Pool(helpers, initializer=_init, initargs=(spec,)) as pool:
        while done_pos < len(frames):
            while len(in_flight) < 2 * helpers and next_pos < len(frames):  # keep each helper fed
                positions = list(range(next_pos, min(next_pos + chunk, len(frames))))
                next_pos = positions[-1] + 1
                in_flight.append((positions, pool.apply_async(_run_chunk, ([frames[p] for p in positions],))))
            for entry in [e for e in in_flight if e[1].ready()]:
                in_flight.remove(entry)
                results.update(zip(entry[0], entry[1].get()))
            if done_pos not in results:
                if next_pos < len(frames):  # render one frame here meanwhile
                    results[next_pos] = worker.run(frames[next_pos])
                    next_pos += 1
                else:  # all handed out: wait for the helper that holds the next frame
                    owner = next(e for e in in_flight if done_pos in e[0])
                    in_flight.remove(owner)
                    results.update(zip(owner[0], owner[1].get()))
            while done_pos in results:
                yield results.pop(done_pos)
                done_pos += 1
