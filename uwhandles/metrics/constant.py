"""The constant predictor: the floor a trained network must clear.

Per category it predicts, for every test instance, the training instances' mean translation and
their medoid apparent orientation ``R_p`` (the training ``R_p`` with the smallest median symmetric
error to all others; a mean would average symmetric equivalents). The orientation is returned
in the camera frame through that translation (``R = R_adj(t)^T R_p``, Eq. 17), so its apparent
orientation is the medoid exactly. A network's errors on held-out frames should be well below
this predictor's; if not, it has learnt nothing from the image.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwhandles.metrics.symmetry import symmetric_rotation_error
from vispose import spherical
from vispose.export.coco_read import CocoDataset
from vispose.transforms import T_to_pose7, make_T

F64 = NDArray[np.float64]
#: Training instances used per category to find the medoid (a deterministic subsample).
MAX_MEDOID_SAMPLES = 400


def _medoid(R_p: F64, symmetry: Any) -> F64:
    n = len(R_p)
    idx = np.linspace(0, n - 1, min(n, MAX_MEDOID_SAMPLES)).round().astype(int)
    cand = R_p[idx]
    cost = [np.median(symmetric_rotation_error(np.broadcast_to(c, cand.shape), cand, symmetry)) for c in cand]
    return np.asarray(cand[int(np.argmin(cost))], dtype=np.float64)


def category_ids(ds: CocoDataset) -> NDArray[np.int64]:
    """``(N,)``: the category id of each annotation row of ``ds``."""
    return np.array([int(a["category_id"]) for a in ds.annotations], dtype=np.int64)


def constant_pose(train: CocoDataset) -> dict[int, tuple[F64, F64]]:
    """Per category id of ``train``: the constant ``(R, t)`` (camera frame) predicted for it."""
    usable = train.has_pose & ~train.ignored()
    cats = category_ids(train)
    out: dict[int, tuple[F64, F64]] = {}
    for cid, cat in train.categories.items():
        sel = usable & (cats == cid)
        if not np.any(sel):
            continue
        t = train.t[sel].mean(axis=0)
        R_p = _medoid(spherical.apparent_rotation(train.R[sel], train.t[sel]), cat.symmetry)
        out[cid] = (spherical.rotation_from_apparent(R_p, t), t)
    return out


def constant_predictions(train: CocoDataset, test: CocoDataset) -> list[dict[str, Any]]:
    """A predictions list (the toolkit's format) giving every posed test annotation its category's
    constant pose from ``train`` (matched by category name)."""
    by_name = {c.name: pose for cid, pose in constant_pose(train).items() for c in [train.categories[cid]]}
    preds = []
    for i, ann in enumerate(test.annotations):
        name = test.categories[int(ann["category_id"])].name
        if not test.has_pose[i] or name not in by_name:
            continue
        R, t = by_name[name]
        preds.append(prediction_entry(ann, R, t))
    return preds


def prediction_entry(ann: dict[str, Any], R: F64, t: F64) -> dict[str, Any]:
    """One entry of a predictions list (the toolkit's format) for the annotation ``ann``: the
    camera-frame pose ``(R, t)`` with score 1 (the image-free references' form)."""
    return {
        "image_id": int(ann["image_id"]),
        "category_id": int(ann["category_id"]),
        "annotation_id": int(ann["id"]),
        "pose": [float(v) for v in T_to_pose7(make_T(R, t))],
        "score": 1.0,
    }


__all__ = ["category_ids", "constant_pose", "constant_predictions", "prediction_entry"]
