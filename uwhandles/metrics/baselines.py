"""Image-free references: what the annotated box alone gives, without looking at a pixel.

The networks are handed the annotated box (the ROI). These predictors use nothing else, so a
network's errors mean something only next to theirs (issue #28 §3):

* **box-only translation** (:func:`box_translation`): the ray through the box centre (through the
  image's own camera model, fisheye included) at a distance fitted per category on the *training*
  set as a power law of the box's angular size, ``log d = a + b log s`` (``s``: the geometric mean
  of the angles the box spans horizontally and vertically, measured through the camera model);
  an object of fixed size at distance ``d`` spans ``s ~ diameter / d``, so ``b`` is near -1.
* **box-kNN orientation** (:func:`knn_apparent`): the apparent orientation ``R_p`` (Eq. 17,
  :func:`vispose.spherical.apparent_rotation`, what the networks regress) of the nearest training
  ROIs of the same category by box geometry (the centre ray's direction, ``log s`` and the log
  aspect, each scaled by its training spread): the symmetric medoid of the ``k`` nearest.
* the **constant** predictor: :mod:`uwhandles.metrics.constant`.

Which box: ``roi_box`` as training's ``roi_box`` (``bbox``: the visible pixels' box;
``bbox_amodal``: all projected mesh vertices, the paper's), falling back to ``bbox`` where an
annotation has no amodal box, as training does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uwhandles.metrics.constant import category_ids, constant_predictions, prediction_entry
from uwhandles.metrics.symmetry import symmetric_rotation_error
from vispose import spherical
from vispose.errors import VisposeError
from vispose.export.coco import annotation_ignored
from vispose.export.coco_read import CocoDataset
from vispose.typing import F64

ROI_BOXES = ("bbox", "bbox_amodal")
KINDS = ("box", "constant")
#: neighbours whose medoid ``R_p`` the box-kNN orientation takes
DEFAULT_K = 5


@dataclass(frozen=True)
class BoxGeometry:
    """Per annotation row: the centre ray ``(N, 3)``, angular size ``s`` and aspect (radians, ratio),
    and whether the row has a usable box (``ok``)."""

    ray: F64
    size: F64
    aspect: F64
    ok: np.ndarray

    def features(self) -> F64:
        """``(N, 5)``: centre ray, ``log s``, ``log aspect`` (what the kNN compares)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.column_stack([self.ray, np.log(self.size), np.log(self.aspect)])


def _angle(a: F64, b: F64) -> F64:
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def _span(rays: F64, valid: np.ndarray, a: int, b: int) -> float:
    """The angle between edge rays ``a`` and ``b`` through the centre ray 0; an edge past the lens's
    field of view (a box clipped by the image corner) counts as far from the centre as the other."""
    half = [float(_angle(rays[0], rays[i])) if valid[i] else np.nan for i in (a, b)]
    if all(np.isnan(half)):
        return float("nan")
    return float(np.nansum(half)) if not any(np.isnan(half)) else 2.0 * float(np.nanmax(half))


def box_geometry(ds: CocoDataset, roi_box: str = "bbox_amodal") -> BoxGeometry:
    """The box of every annotation of ``ds`` measured through its image's camera model."""
    if roi_box not in ROI_BOXES:
        raise VisposeError(f"unknown roi_box {roi_box!r}", hint=f"use one of {', '.join(ROI_BOXES)}")
    n = len(ds.annotations)
    ray = np.full((n, 3), np.nan)
    size = np.full(n, np.nan)
    aspect = np.full(n, np.nan)
    for i, ann in enumerate(ds.annotations):
        box = ann.get(roi_box) or ann.get("bbox")
        cam = ds.camera_of(int(ann["image_id"]))
        if box is None or cam is None:
            continue
        x, y, w, h = (float(v) for v in box)
        if not (w > 0 and h > 0):
            continue
        u0, v0, u1, v1 = x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5  # pixel centres at integers
        uc, vc = (u0 + u1) / 2, (v0 + v1) / 2
        rays, valid = cam.unproject_valid(np.array([[uc, vc], [u0, vc], [u1, vc], [uc, v0], [uc, v1]]))
        if not valid[0]:
            continue
        aw, ah = _span(rays, valid, 1, 2), _span(rays, valid, 3, 4)
        if aw > 0 and ah > 0:  # (False for NaN)
            ray[i], size[i], aspect[i] = rays[0], np.sqrt(aw * ah), aw / ah
    ok = np.isfinite(size)
    return BoxGeometry(ray, size, aspect, ok)


def _training_rows(train: CocoDataset, geo: BoxGeometry) -> dict[str, np.ndarray]:
    """Per category name: the training rows with a pose, a usable box and not ignored."""
    usable = train.has_pose & ~train.ignored() & geo.ok
    cats = category_ids(train)
    out = {}
    for cid, cat in train.categories.items():
        rows = np.nonzero(usable & (cats == cid))[0]
        if rows.size:
            out[cat.name] = rows
    return out


def fit_distance(size: F64, distance: F64) -> tuple[float, float]:
    """``(a, b)`` of ``log d = a + b log s`` by least squares (one point: ``b = -1``, a pinned scale)."""
    ls, ld = np.log(size), np.log(distance)
    if len(ls) < 2 or np.ptp(ls) < 1e-9:
        return float(np.mean(ld + ls)), -1.0
    b, a = np.polyfit(ls, ld, 1)
    return float(a), float(b)


def box_translation(train: CocoDataset, test: CocoDataset, roi_box: str = "bbox_amodal") -> F64:
    """``(N, 3)`` box-only translations of ``test``'s annotations (NaN where its box or category
    has nothing to go on)."""
    return _box_translation(train, test, box_geometry(train, roi_box), box_geometry(test, roi_box))


def _box_translation(train: CocoDataset, test: CocoDataset, tr_geo: BoxGeometry, te_geo: BoxGeometry) -> F64:
    fits = {
        name: fit_distance(tr_geo.size[rows], np.linalg.norm(train.t[rows], axis=1))
        for name, rows in _training_rows(train, tr_geo).items()
    }
    out = np.full((len(test.annotations), 3), np.nan)
    for i, ann in enumerate(test.annotations):
        fit = fits.get(test.categories[int(ann["category_id"])].name)
        if fit is not None and te_geo.ok[i]:
            out[i] = np.exp(fit[0] + fit[1] * np.log(te_geo.size[i])) * te_geo.ray[i]
    return out


def _medoid(R: F64, symmetry: Any) -> F64:
    if len(R) <= 2:  # one neighbour, or two (either is the medoid): the nearest
        return np.asarray(R[0], dtype=np.float64)
    cost = [np.sum(symmetric_rotation_error(np.broadcast_to(r, R.shape), R, symmetry)) for r in R]
    return np.asarray(R[int(np.argmin(cost))], dtype=np.float64)


def knn_apparent(train: CocoDataset, test: CocoDataset, roi_box: str = "bbox_amodal", k: int = DEFAULT_K) -> F64:
    """``(N, 3, 3)`` box-kNN apparent orientations ``R_p`` of ``test``'s annotations (NaN where none)."""
    return _knn_apparent(train, test, box_geometry(train, roi_box), box_geometry(test, roi_box), k)


def _knn_apparent(train: CocoDataset, test: CocoDataset, tr_geo: BoxGeometry, te_geo: BoxGeometry, k: int) -> F64:
    if k < 1:
        raise VisposeError("k must be at least 1")
    R_p_train = spherical.apparent_rotation(train.R, train.t)
    tr_feat, te_feat = tr_geo.features(), te_geo.features()
    out = np.full((len(test.annotations), 3, 3), np.nan)
    by_name = train.category_by_name()
    for name, rows in _training_rows(train, tr_geo).items():
        scale = np.std(tr_feat[rows], axis=0)
        scale = np.where(scale > 1e-9, scale, 1.0)
        ref = tr_feat[rows] / scale
        for i, ann in enumerate(test.annotations):
            if test.categories[int(ann["category_id"])].name != name or not te_geo.ok[i]:
                continue
            d = np.linalg.norm(ref - te_feat[i] / scale, axis=1)
            near = rows[np.argsort(d, kind="stable")[:k]]
            out[i] = _medoid(R_p_train[near], by_name[name].symmetry)
    return out


def box_predictions(
    train: CocoDataset, test: CocoDataset, roi_box: str = "bbox_amodal", k: int = DEFAULT_K
) -> list[dict[str, Any]]:
    """The image-free box predictor as a predictions list (the toolkit's format, what
    ``uwhandles predict`` writes): box-only translation, box-kNN ``R_p`` turned into the camera
    frame through that translation (``R = R_adj(t)^T R_p``), so its apparent orientation is the
    neighbours' exactly. Every annotation that is not ignored and has a usable box is predicted
    (its pose is never read)."""
    tr_geo, te_geo = box_geometry(train, roi_box), box_geometry(test, roi_box)  # once for both
    t = _box_translation(train, test, tr_geo, te_geo)
    R_p = _knn_apparent(train, test, tr_geo, te_geo, k)
    preds = []
    for i, ann in enumerate(test.annotations):
        if annotation_ignored(ann) or not (np.all(np.isfinite(t[i])) and np.all(np.isfinite(R_p[i]))):
            continue
        preds.append(prediction_entry(ann, spherical.rotation_from_apparent(R_p[i], t[i]), t[i]))
    return preds


def baseline_predictions(
    kind: str, train: CocoDataset, test: CocoDataset, roi_box: str = "bbox_amodal", k: int = DEFAULT_K
) -> list[dict[str, Any]]:
    """``kind`` ``box`` (:func:`box_predictions`) or ``constant`` (:mod:`uwhandles.metrics.constant`)."""
    if kind == "box":
        return box_predictions(train, test, roi_box, k)
    if kind == "constant":
        return constant_predictions(train, test)
    raise VisposeError(f"unknown baseline kind {kind!r}", hint=f"use one of {', '.join(KINDS)}")


#: The references' names in every table (``uwhandles study``, the GPU pilot's score).
BOX_ONLY, CONSTANT = "Box-only", "Constant"


def reference_predictions(
    train: CocoDataset, test: CocoDataset, roi_box: str = "bbox_amodal"
) -> list[tuple[str, list[dict[str, Any]]]]:
    """Both image-free references for ``test``, fitted on ``train``: ``[(BOX_ONLY, predictions),
    (CONSTANT, predictions)]`` (``roi_box``: the box the networks compared were handed)."""
    return [(BOX_ONLY, box_predictions(train, test, roi_box)), (CONSTANT, constant_predictions(train, test))]


__all__ = [
    "BOX_ONLY",
    "CONSTANT",
    "DEFAULT_K",
    "KINDS",
    "ROI_BOXES",
    "BoxGeometry",
    "baseline_predictions",
    "reference_predictions",
    "box_geometry",
    "box_predictions",
    "box_translation",
    "fit_distance",
    "knn_apparent",
]
