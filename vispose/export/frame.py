"""Per-frame core of the export: rendered id buffer + amodal masks -> object records.

Pure numpy (and pycocotools for RLE); no GL here, so it is tested on hand-made buffers.

Pixel conventions: boxes are ``[x, y, w, h]`` in whole pixels as COCO and BOP write them:
``x`` is the column index of the leftmost pixel of the mask, ``w`` the number of columns it
spans (so the box covers pixel edges ``x - 0.5 .. x + w - 0.5`` in OpenCV centre coordinates).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.transforms import T_to_pose7, matrix_to_quat
from vispose.typing import F64, Mask


@dataclass(frozen=True)
class FrameObject:
    """What the core needs of one instance in one frame."""

    instance_id: int
    category_id: int
    world_T_obj: F64
    excluded: bool = False
    uncertainty: Any = None  # the pose's PoseUncertainty (vispose.project.uncertainty), None: unknown
    #: the uncertainty is of the pose seen from the camera (an object on a moving body,
    #: vispose.project.bodies.mounted_label): the frame's camera covariance is not added
    camera_relative: bool = False


@dataclass(frozen=True)
class ObjectRecord:
    """One object in one frame, in the field of view (``px_count_all > 0``).

    ``bbox_visib``/``rle`` are ``None`` when no pixel is visible (fully occluded).
    ``viewpoint`` is the paper's (theta0, phi0) of the object centre (Eqs. 10-11) and
    ``apparent_q`` the quaternion (w, x, y, z) of ``R_p = R_adj R`` (Eq. 16).
    """

    instance_id: int
    category_id: int
    cam_T_obj: F64
    bbox_visib: tuple[int, int, int, int] | None
    bbox_obj: tuple[int, int, int, int]
    px_count_visib: int
    px_count_all: int
    visib_fract: float
    rle: dict[str, object] | None
    center_uv: tuple[float, float]
    viewpoint: tuple[float, float]
    apparent_q: tuple[float, float, float, float]
    pose_sigma: dict[str, Any] | None = None  # PoseUncertainty.annotation_fields, None: unknown

    @property
    def pose7(self) -> list[float]:
        return [float(v) for v in T_to_pose7(self.cam_T_obj)]


def mask_box(mask: Mask) -> tuple[int, int, int, int] | None:
    """Tight ``[x, y, w, h]`` of the true pixels of ``mask`` (H, W); ``None`` if it is empty."""
    cols = np.flatnonzero(mask.any(axis=0))
    if cols.size == 0:
        return None
    rows = np.flatnonzero(mask.any(axis=1))
    return int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)


def rle_from_crop(crop: Mask, x0: int, y0: int, height: int, width: int) -> dict[str, object]:
    """COCO compressed RLE ``{"size": [H, W], "counts": str}`` of a full ``height x width`` mask
    that is false outside ``crop`` (placed with its top-left pixel at column ``x0``, row ``y0``).

    Runs are counted column-major over only the crop's columns (the cost scales with the box, not
    the image); pycocotools compresses them.
    """
    from pycocotools import mask as mask_util

    h, w = crop.shape
    strip = np.zeros((w, height), dtype=np.bool_)  # column-major: one row per image column
    strip[:, y0 : y0 + h] = crop.T
    flat = strip.ravel()
    lead = x0 * height
    tail = (width - x0 - w) * height
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate(([0], change, [flat.size]))
    runs = np.diff(bounds).astype(np.int64)
    if flat[0]:  # COCO counts start with a run of zeros
        runs = np.concatenate(([0], runs))
    counts = runs.tolist()
    counts[0] += lead
    if len(counts) % 2 == 1:  # last run is zeros
        counts[-1] += tail
    elif tail:
        counts.append(tail)
    rle = mask_util.frPyObjects({"size": [height, width], "counts": counts}, height, width)
    c = rle["counts"]
    return {"size": [int(height), int(width)], "counts": c.decode("ascii") if isinstance(c, bytes) else str(c)}


@dataclass(frozen=True)
class MaskCrop:
    """A full-image mask that is false outside ``mask`` (placed with its top-left pixel at
    column ``x0``, row ``y0``); ``mask`` is the tight crop."""

    mask: Mask
    x0: int
    y0: int


@dataclass(frozen=True)
class ObjectMasks:
    """The crops a record came from, for mask files: both share ``(x0, y0)`` of the amodal box."""

    x0: int
    y0: int
    amodal: Mask
    visible: Mask


def _object_crops(
    ids: NDArray[np.integer],
    full: Mask | MaskCrop | None,
    instance_id: int,
    boxes: Mapping[int, tuple[int, int, int, int]] | None,
) -> tuple[tuple[int, int, int, int], Mask, Mask] | None:
    """``(amodal box [x, y, w, h], amodal crop, visible crop)`` of one object (see
    :func:`annotate_frame` for ``full``), or None when it has no pixel in the image."""
    if full is None:  # unoccluded: the amodal mask is the visible one
        vb = None if boxes is None else boxes.get(instance_id)
        if vb is None:
            return None
        x0, y0 = int(vb[0]), int(vb[1])
        bw, bh = int(vb[2]) - x0 + 1, int(vb[3]) - y0 + 1
        vis_crop = ids[y0 : y0 + bh, x0 : x0 + bw] == instance_id
        return (x0, y0, bw, bh), vis_crop, vis_crop
    if isinstance(full, MaskCrop):
        h0, w0 = full.mask.shape
        x0, y0 = full.x0, full.y0
        am_crop = full.mask
        if not am_crop.any():
            return None
        return (x0, y0, w0, h0), am_crop, (ids[y0 : y0 + h0, x0 : x0 + w0] == instance_id) & am_crop
    found = mask_box(full)
    if found is None:
        return None
    x0, y0, bw, bh = found
    am_crop = full[y0 : y0 + bh, x0 : x0 + bw]
    return found, am_crop, (ids[y0 : y0 + bh, x0 : x0 + bw] == instance_id) & am_crop


def annotate_frame(
    ids: NDArray[np.integer],
    amodal: Mapping[int, Mask | MaskCrop | None],
    camera: CameraModel,
    cam_T_world: F64,
    objects: Sequence[FrameObject],
    *,
    boxes: Mapping[int, tuple[int, int, int, int]] | None = None,
    keep_masks: bool = False,
    camera_cov: F64 | None = None,
) -> tuple[list[ObjectRecord], list[ObjectMasks]]:
    """Records of every non-excluded object with at least one pixel in the image.

    ``ids`` (H, W): rendered instance ids (0 background), with inter-object occlusion;
    ``amodal[instance_id]`` (H, W) bool or :class:`MaskCrop`: the object rendered alone, or
    ``None`` when it is known
    to be unoccluded (amodal = visible; then ``boxes[instance_id]``, its inclusive visible box
    ``(x0, y0, x1, y1)``, locates it without scanning the frame). The visible mask is
    ``ids == instance_id`` (inside the amodal mask). Objects absent from ``amodal`` or with an
    empty amodal mask (outside the field of view, behind the camera) get no record. Returns the
    records in ``objects`` order and, with ``keep_masks``, their crops. ``camera_cov``: this
    frame's camera-pose covariance (tag SLAM's), added to each known pose uncertainty but those
    of the pose seen from the camera (``FrameObject.camera_relative``).
    """
    from vispose.spherical import apparent_rotation, viewpoint

    height, width = ids.shape
    records: list[ObjectRecord] = []
    masks: list[ObjectMasks] = []
    for obj in objects:
        if obj.excluded:
            continue
        if obj.instance_id not in amodal:
            continue
        crops = _object_crops(ids, amodal[obj.instance_id], obj.instance_id, boxes)
        if crops is None:
            continue
        box_obj, am_crop, vis_crop = crops
        x0, y0 = box_obj[0], box_obj[1]
        px_all = int(np.count_nonzero(am_crop))
        px_vis = int(np.count_nonzero(vis_crop))
        vbox = mask_box(vis_crop)
        bbox_visib = None if vbox is None else (vbox[0] + x0, vbox[1] + y0, vbox[2], vbox[3])
        rle = rle_from_crop(vis_crop, x0, y0, height, width) if px_vis else None
        cam_T_obj = np.asarray(cam_T_world, dtype=np.float64) @ np.asarray(obj.world_T_obj, dtype=np.float64)
        t = cam_T_obj[:3, 3]
        R = cam_T_obj[:3, :3]
        uv = np.asarray(camera.project(t[None, :]), dtype=np.float64)[0]  # type: ignore[attr-defined]
        theta0, phi0 = viewpoint(t)
        q_p = matrix_to_quat(apparent_rotation(R, t))
        records.append(
            ObjectRecord(
                instance_id=obj.instance_id,
                category_id=obj.category_id,
                cam_T_obj=cam_T_obj,
                bbox_visib=bbox_visib,
                bbox_obj=box_obj,
                px_count_visib=px_vis,
                px_count_all=px_all,
                visib_fract=px_vis / px_all,
                rle=rle,
                center_uv=(float(uv[0]), float(uv[1])),
                viewpoint=(float(theta0), float(phi0)),
                apparent_q=(float(q_p[0]), float(q_p[1]), float(q_p[2]), float(q_p[3])),
                pose_sigma=None
                if obj.uncertainty is None
                else obj.uncertainty.annotation_fields(cam_T_world, None if obj.camera_relative else camera_cov),
            )
        )
        if keep_masks:
            masks.append(ObjectMasks(x0, y0, am_crop, vis_crop))
    return records, masks


def full_mask(crop: Mask, x0: int, y0: int, height: int, width: int) -> NDArray[np.uint8]:
    """A ``height x width`` uint8 image, 255 on the crop's true pixels, 0 elsewhere."""
    out = np.zeros((height, width), dtype=np.uint8)
    h, w = crop.shape
    out[y0 : y0 + h, x0 : x0 + w][crop] = 255
    return out
