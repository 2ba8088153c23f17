"""A synthetic sequence's COCO export, made true to its images: the generator's visible masks.

``vispose export`` renders the annotated handles only (a real project knows nothing else of the
scene), so a handle hidden by a mount panel or a boulder keeps its whole silhouette as "visible"
there. The generator knows every occluder: its ``ground_truth/masks/<image stem>.png`` hold each
handle's object id on the pixels the frame shows of it, and ``ground_truth/visibility.csv`` its
amodal pixel count (the same renderer's). :func:`apply_visible_masks` rewrites each
annotation's visible mask (RLE), box, area, ``px_count_all`` and ``visib_fract`` from them, and
its ignore flag from the export's own ``min_visibility`` / ``ignored`` rule; the amodal box and
the pose stay the export's. Annotations with no visible pixel left are removed and counted
(``fully_occluded``), as the export does with handles hidden by handles.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vispose.errors import VisposeError
from vispose.export.coco import annotation_ignored, ignore_fields
from vispose.export.frame import mask_box, rle_from_crop
from vispose.io_utils import load_json, read_csv_table, save_json


def _mask(masks_dir: Path, file_name: str, shape: tuple[int, int]) -> np.ndarray:
    path = masks_dir / (Path(file_name).stem + ".png")
    if not path.is_file():
        raise VisposeError("ground-truth mask missing", path=path, hint="regenerate the sequence (uwhandles synth)")
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None or mask.ndim != 2 or mask.shape != shape:
        raise VisposeError(
            f"ground-truth mask is not a {shape[1]} x {shape[0]} grey image", path=path, hint="regenerate the sequence"
        )
    return mask


def _amodal_counts(ground_truth: Path) -> dict[tuple[str, int], int]:
    path = ground_truth / "visibility.csv"
    _, rows = read_csv_table(path, "visibility file", required=("image", "object_id", "px_count_all"))
    try:
        return {(Path(r["image"]).stem, int(r["object_id"])): int(r["px_count_all"]) for _, r in rows}
    except ValueError:
        raise VisposeError("object_id and px_count_all must be whole numbers", path=path) from None


def apply_visible_masks(coco_path: str | Path, ground_truth: str | Path, summary: Any = None) -> dict[str, int]:
    """Rewrite the COCO file ``coco_path`` (an export of a synthetic sequence's ground truth) with
    the generator's ``ground_truth`` folder (``masks/``, ``visibility.csv``; see the module
    docstring). ``summary``:
    the export's :class:`vispose.export.coco.ExportSummary`, whose counts are brought up to date.
    Returns ``{"annotations", "lowered", "fully_occluded", "ignored", "dropped"}``: annotations
    kept, those whose visible fraction the occluders lowered, and those removed or newly ignored."""
    path = Path(coco_path)
    coco = load_json(path)
    info = coco.get("info", {})
    min_vis = float(info.get("min_visibility", 0.0))
    mode = str(info.get("ignored", "flag"))
    images = {im["id"]: im for im in coco["images"]}
    gt = Path(ground_truth)
    amodal = _amodal_counts(gt)
    cache: dict[int, np.ndarray] = {}
    kept: list[dict[str, Any]] = []
    counts = {"annotations": 0, "lowered": 0, "fully_occluded": 0, "ignored": 0, "dropped": 0}
    for ann in coco["annotations"]:
        im = images[ann["image_id"]]
        height, width = int(im["height"]), int(im["width"])
        if ann["image_id"] not in cache:
            cache.clear()  # annotations come frame by frame: one mask in memory
            cache[ann["image_id"]] = _mask(gt / "masks", str(im["file_name"]), (height, width))
        visible = cache[ann["image_id"]] == int(ann["instance_id"])
        box = mask_box(visible)
        if box is None:
            counts["fully_occluded"] += 1
            continue
        x0, y0, bw, bh = box
        n_vis = int(np.count_nonzero(visible[y0 : y0 + bh, x0 : x0 + bw]))
        key = (Path(str(im["file_name"])).stem, int(ann["instance_id"]))
        if key not in amodal:
            raise VisposeError(f"no row for image {key[0]} object {key[1]}", path=gt / "visibility.csv")
        n_all = max(amodal[key], n_vis)
        fract = n_vis / n_all
        if fract < float(ann["visib_fract"]) - 1e-9:
            counts["lowered"] += 1
        flags = ignore_fields(fract, min_vis, mode)  # the export's own rule
        if flags is None:
            counts["dropped"] += 1
            continue
        ann.update(
            bbox=[x0, y0, bw, bh],
            area=n_vis,
            segmentation=rle_from_crop(visible[y0 : y0 + bh, x0 : x0 + bw], x0, y0, height, width),
            visib_fract=fract,
            px_count_all=n_all,
        )
        ann.update(flags)
        counts["ignored"] += int(annotation_ignored(ann))
        ann["id"] = len(kept) + 1
        kept.append(ann)
    coco["annotations"] = kept
    counts["annotations"] = len(kept)
    save_json(path, coco)
    if summary is not None:
        summary.annotations = len(kept)
        summary.ignored = counts["ignored"]
        summary.dropped += counts["dropped"]
        summary.fully_occluded += counts["fully_occluded"]
    return counts


__all__ = ["apply_visible_masks"]
