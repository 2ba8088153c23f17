"""Comparing an export with ground truth: camera poses and boxes (``uwhandles demo``, tests).

Ground-truth boxes come from a synthetic sequence's ``ground_truth/visibility.csv``
(``image,object_id,visib_fract,px_count_visib,px_count_all,off_axis_deg`` and box columns;
see :func:`load_visibility_csv`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.io_utils import read_csv_table
from vispose.transforms import rotation_angle
from vispose.typing import F64

#: The amodal-box columns of ``visibility.csv`` ([x, y, w, h], COCO whole pixels; w = 0: not in the
#: image). Amodal, not visible: an export renders the annotated handles only, so the generator's
#: occluders (panels, bars, boulders) change its visible boxes but not the amodal ones.
_BOX = ("bbox_amodal_x", "bbox_amodal_y", "bbox_amodal_w", "bbox_amodal_h")


def box_iou(a: Any, b: Any) -> float:
    """IoU of two ``[x, y, w, h]`` boxes (whole pixels, COCO convention)."""
    ax0, ay0, aw, ah = (float(v) for v in a)
    bx0, by0, bw, bh = (float(v) for v in b)
    iw = max(0.0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    ih = max(0.0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    inter = iw * ih
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0


def load_visibility_csv(path: str | Path) -> dict[tuple[str, int], tuple[float, float, float, float]]:
    """``{(image stem, object id): [x, y, w, h]}`` of the amodal boxes in a ground-truth
    visibility file; rows without a box (not in the image) are left out."""
    _, rows = read_csv_table(path, "visibility file", required=("image", "object_id", *_BOX))
    out: dict[tuple[str, int], tuple[float, float, float, float]] = {}
    for lineno, row in rows:
        if any(row.get(k, "") in ("", "nan") for k in _BOX):
            continue
        try:
            vals = [float(row[k]) for k in _BOX]
            oid = int(row["object_id"])
        except ValueError:
            raise VisposeError("box values must be numbers", path=path, line=lineno) from None
        if vals[2] <= 0 or vals[3] <= 0:
            continue
        out[(Path(row["image"]).stem, oid)] = (vals[0], vals[1], vals[2], vals[3])
    return out


@dataclass(frozen=True)
class BoxAgreement:
    """Exported amodal boxes (``bbox_amodal``) against ground truth, over (frame, object) pairs both have."""

    matched: int
    missing: int  # ground-truth boxes of exported frames with no annotation
    extra: int  # annotations with no ground-truth box
    median_iou: float
    min_iou: float
    ious: tuple[float, ...]


def compare_boxes(coco: Mapping[str, Any], gt_boxes: Mapping[tuple[str, int], Any]) -> BoxAgreement:
    """Match COCO annotations to ground-truth boxes by (image stem, instance id)."""
    stems = {im["id"]: Path(str(im["file_name"])).stem for im in coco["images"]}
    exported_frames = set(stems.values())
    ours = {(stems[a["image_id"]], int(a["instance_id"])): a["bbox_amodal"] for a in coco["annotations"]}
    ious = [box_iou(ours[k], gt_boxes[k]) for k in sorted(ours) if k in gt_boxes]
    missing = sum(1 for k in gt_boxes if k[0] in exported_frames and k not in ours)
    extra = sum(1 for k in ours if k not in gt_boxes)
    arr = np.asarray(ious) if ious else np.zeros(0)
    return BoxAgreement(
        len(ious),
        missing,
        extra,
        float(np.median(arr)) if arr.size else math.nan,
        float(arr.min()) if arr.size else math.nan,
        tuple(float(v) for v in arr),
    )


@dataclass(frozen=True)
class PoseErrors:
    """Camera pose errors of estimated against ground-truth ``world_T_cam`` (common frames)."""

    frames: int
    median_translation_m: float
    max_translation_m: float
    median_rotation_rad: float
    max_rotation_rad: float


def compare_camera_poses(estimate: Mapping[str, F64], truth: Mapping[str, F64]) -> PoseErrors:
    """Errors over the frames (matched by file stem) both pose sets hold."""
    gt = {Path(k).stem: v for k, v in truth.items()}
    pairs = [(np.asarray(T), np.asarray(gt[Path(k).stem])) for k, T in estimate.items() if Path(k).stem in gt]
    if not pairs:
        return PoseErrors(0, math.nan, math.nan, math.nan, math.nan)
    est = np.stack([p[0] for p in pairs])
    ref = np.stack([p[1] for p in pairs])
    dt = np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    dr = rotation_angle(ref[:, :3, :3], est[:, :3, :3])
    return PoseErrors(len(pairs), float(np.median(dt)), float(dt.max()), float(np.median(dr)), float(dr.max()))
