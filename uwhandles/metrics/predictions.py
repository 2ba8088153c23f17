"""Pose predictions (a COCO results-style list) and their matching to the ground truth.

A prediction is ``{"image_id", "category_id", "pose": [x, y, z, qw, qx, qy, qz]}`` (object in
the camera frame, metres), with optional ``"score"`` and ``"annotation_id"`` (docs/format.md).

Matching (:func:`match_predictions`) goes by score, as BOP and COCO evaluate detections: a
prediction naming an ``annotation_id`` is that annotation's (the highest score wins when several
name it; the rest are duplicates). The others, per ``(image_id, category_id)``, are taken in order
of decreasing score (ties in file order), each by the nearest (translation) ground truth still
free; once every instance is taken, the rest are false positives. So a confident wrong prediction
is scored even when a less confident right one sits beside it: the evaluation never picks the
prediction that happens to be closest. Unmatched ground truth counts as missed (error ``inf``).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.export.coco_read import CocoDataset, read_id
from vispose.io_utils import load_json
from vispose.keyed import Keyed
from vispose.typing import F64, I64


@dataclass(frozen=True)
class Predictions:
    """Validated predictions as arrays ``(N, ...)``; ``annotation_id`` is -1 where not given."""

    image_id: I64
    category_id: I64
    R: F64
    t: F64
    score: F64
    annotation_id: I64
    source: str = "<predictions>"

    def __len__(self) -> int:
        return len(self.image_id)


def predictions_from_list(data: Any, gt: CocoDataset, source: str | Path = "<predictions>") -> Predictions:
    """Validate ``data`` (the parsed JSON list) against ``gt``: unknown images, categories or
    annotations, a prediction whose ``annotation_id`` disagrees with its image/category, and
    missing or NaN poses raise :class:`VisposeError` naming the entry."""
    if isinstance(data, dict) and isinstance(data.get("annotations"), list) and "images" in data:
        raise VisposeError(
            "expected a predictions list, found a COCO dataset", path=source, hint="give the predictions file to --pred"
        )
    doc = Keyed(data, source)
    if not doc.is_list:
        raise doc.fail("predictions must be a JSON list of objects")
    n = len(data)
    image_id = np.empty(n, dtype=np.int64)
    category_id = np.empty(n, dtype=np.int64)
    R = np.empty((n, 3, 3))
    t = np.empty((n, 3))
    score = np.ones(n)
    ann_id = np.full(n, -1, dtype=np.int64)
    ann_lookup = {int(a["id"]): a for a in gt.annotations}
    for i, p in enumerate(doc.list()):
        p.expect_map(what="a prediction object")
        image_id[i] = read_id(p["image_id"])
        if image_id[i] not in gt.images:
            raise p["image_id"].fail(f"unknown image_id {p['image_id'].value!r}", hint=f"not in {gt.where}")
        category_id[i] = read_id(p["category_id"])
        if category_id[i] not in gt.categories:
            known = ", ".join(f"{c.id}={c.name}" for c in gt.categories.values())
            raise p["category_id"].fail(f"unknown category_id {p['category_id'].value!r}", hint=f"known: {known}")
        if "pose" not in p:
            raise p.fail("prediction has no 'pose' [x,y,z,qw,qx,qy,qz]")
        T = p["pose"].pose7()
        R[i], t[i] = T[:3, :3], T[:3, 3]
        score[i] = p["score"].float(1.0)
        annotation = read_id(p["annotation_id"], None)
        if annotation is not None:
            a = ann_lookup.get(annotation)
            if a is None:
                raise p["annotation_id"].fail(f"unknown annotation_id {annotation!r}")
            if a["image_id"] != image_id[i] or a["category_id"] != category_id[i]:
                raise p.fail(
                    f"annotation {a['id']} is image {a['image_id']}, category {a['category_id']}, "
                    f"but the prediction says image {image_id[i]}, category {category_id[i]}"
                )
            ann_id[i] = int(a["id"])
    return Predictions(image_id, category_id, R, t, score, ann_id, str(source))


def load_predictions(path: str | Path, gt: CocoDataset) -> Predictions:
    """Load and validate a predictions JSON file against the ground truth ``gt``."""
    return predictions_from_list(load_json(path, "predictions file"), gt, path)


@dataclass(frozen=True)
class Matching:
    """``pred_of_gt[i]``: the prediction row assigned to annotation row ``i`` (-1: missed)."""

    pred_of_gt: I64
    n_false_positive: int
    n_duplicates: int


def match_predictions(gt: CocoDataset, pred: Predictions) -> Matching:
    """One-to-one assignment of predictions to ground-truth annotations (module docstring)."""
    n_gt = len(gt.annotations)
    pred_of_gt = np.full(n_gt, -1, dtype=np.int64)
    row_of_ann = gt.annotation_index()
    used = np.zeros(len(pred), dtype=bool)
    duplicates = 0
    order = np.argsort(-pred.score, kind="stable")
    for j in order[pred.annotation_id[order] >= 0]:
        row = row_of_ann[int(pred.annotation_id[j])]
        if pred_of_gt[row] >= 0:
            duplicates += 1
            continue
        pred_of_gt[row] = j
        used[j] = True
    free_gt: dict[tuple[int, int], list[int]] = defaultdict(list)
    for row, a in enumerate(gt.annotations):
        if pred_of_gt[row] < 0 and gt.has_pose[row]:
            free_gt[(int(a["image_id"]), int(a["category_id"]))].append(row)
    free_pred: dict[tuple[int, int], list[int]] = defaultdict(list)
    for j in np.nonzero(pred.annotation_id < 0)[0]:
        free_pred[(int(pred.image_id[j]), int(pred.category_id[j]))].append(int(j))
    for key, pj in free_pred.items():
        rows = list(free_gt.get(key, ()))
        for j in sorted(pj, key=lambda k: -pred.score[k]):  # stable: ties keep file order
            if not rows:
                break
            nearest = int(np.argmin(np.linalg.norm(gt.t[rows] - pred.t[j], axis=-1)))
            pred_of_gt[rows.pop(nearest)] = j
            used[j] = True
    return Matching(pred_of_gt, int(np.count_nonzero(~used)) - duplicates, duplicates)


__all__ = ["Matching", "Predictions", "load_predictions", "match_predictions", "predictions_from_list"]
