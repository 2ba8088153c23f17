"""Evaluation of pose predictions against a COCO export: per-instance errors and their summary.

Orientation errors are computed twice: on the recovered camera-frame orientation ``R`` (what a
prediction file holds) and on the apparent orientation ``R_p = R_adj(t) R`` (Eq. 17, each side with
its own translation: the prediction's ``R_p`` is exactly what the network regressed, since
``R = R_adj(t_pred)^T R_p``). ``R`` also carries the direction error of the predicted translation.
Table II reports :data:`DEFAULT_ORIENTATION` (``apparent``): the paper's orientation branch
regresses ``R_p`` and SilhoNet's evaluation compares that output with its label, and Table II
is read as the orientation branch's accuracy (the ``_direct`` variants halve its errors while their
translations are much worse, which an error on ``R`` would partly mix back in). Both are reported.

Only annotations with a pose and ``ignore: false`` are evaluated; predictions matched to an
ignored annotation are dropped (neither hit nor false positive). A missed instance has every
error ``inf``: it counts in ``n`` and never under a threshold (the paper's Tables I-III).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwhandles.metrics.auc import AUC_MAX_THRESHOLD, percent_below, vocap_auc
from uwhandles.metrics.pose_errors import DEFAULT_POINTS, AddsIndex, add_error, sample_model_points, translation_error
from uwhandles.metrics.predictions import Predictions, match_predictions
from uwhandles.metrics.symmetry import symmetric_rotation_error
from vispose import spherical
from vispose.errors import VisposeError
from vispose.export.coco_read import CocoDataset
from vispose.typing import F64

#: The paper's thresholds: Table I (metres) and Table II (degrees).
TRANSLATION_THRESHOLDS_M = (0.05, 0.10, 0.20, 0.30)
ROTATION_THRESHOLDS_DEG = (5.0, 10.0, 20.0, 30.0)
ALL = "ALL"
#: Orientation frames: ``apparent`` (``R_p``, Eq. 17) and ``camera`` (the recovered ``R``).
ORIENTATION_FRAMES = ("apparent", "camera")
#: The frame of Table II (see the module docstring for why).
DEFAULT_ORIENTATION = "apparent"


@dataclass(frozen=True)
class InstanceErrors:
    """Errors per evaluated ground-truth instance (rows of ``gt.annotations`` in ``gt_row``).

    ``translation`` and the ADD values are metres, ``rotation`` (recovered ``R``) and
    ``rotation_apparent`` (``R_p``) radians; all ``inf`` where missed, ADD/ADD-S NaN for categories
    without model points.
    """

    gt_row: NDArray[np.int64]
    category_id: NDArray[np.int64]
    matched: NDArray[np.bool_]
    translation: F64
    rotation: F64
    add: F64
    adds: F64
    n_false_positive: int
    n_duplicates: int
    rotation_apparent: F64 | None = None

    def orientation(self, frame: str) -> F64:
        """Rotation errors (radians) in ``frame`` (:data:`ORIENTATION_FRAMES`)."""
        if frame == "camera":
            return self.rotation
        if frame == "apparent":
            return self.rotation if self.rotation_apparent is None else self.rotation_apparent
        raise VisposeError(f"unknown orientation frame {frame!r}", hint=f"use {' or '.join(ORIENTATION_FRAMES)}")


def model_points(
    gt: CocoDataset,
    *,
    registry: Any = None,
    n_points: int = DEFAULT_POINTS,
    points: Mapping[str, ArrayLike] | None = None,
    allow_outside: bool = False,
) -> dict[int, F64]:
    """Model points ``(M, 3)`` (metres, model frame) per category id, for ADD/ADD-S.

    Per category, by name: ``points`` given directly; else the model of that name in
    ``registry`` (a ``vispose.models.ModelRegistry``; default: the shipped models); else the
    category's ``model_file`` (relative to the COCO file's folder, and below it unless
    ``allow_outside``: a file outside is an error, never read; in its ``model_units``, else
    scaled to the category's ``diameter``: :func:`vispose.export.coco_read.load_category_mesh`). Surface points are sampled
    deterministically (:func:`sample_model_points`). Categories with no model are left out.
    """
    from vispose.export.coco_read import category_model_units, load_category_mesh
    from vispose.io_utils import resolve_inside
    from vispose.models import default_registry

    reg = registry if registry is not None else default_registry()
    base = gt.path.parent if gt.path is not None else Path.cwd()
    out: dict[int, F64] = {}
    for cid, cat in gt.categories.items():
        if points is not None and cat.name in points:
            pts = np.asarray(points[cat.name], dtype=np.float64).reshape(-1, 3)
            if len(pts) == 0 or not np.all(np.isfinite(pts)):
                raise VisposeError(f"model points for {cat.name!r} are empty or not finite")
            out[cid] = pts
            continue
        mesh = None
        if cat.name in reg:
            mesh = reg.get(cat.name).load_mesh()
        elif cat.model_file:
            try:  # the root rule: below the COCO file's folder unless allow_outside
                path = resolve_inside(
                    base, cat.model_file, allow_outside=allow_outside, what=f"{cat.name!r}'s model_file"
                )
            except VisposeError as exc:
                raise VisposeError(exc.message, path=gt.path, key="categories", hint=exc.hint) from None
            if path.is_file():  # in its model_units (else scaled to the category's diameter), as training reads it
                mesh = load_category_mesh(path, category_model_units(gt)[cid], cat.diameter)
        if mesh is not None:
            out[cid] = sample_model_points(mesh, n_points)
    return out


def evaluate(gt: CocoDataset, pred: Predictions, points: Mapping[int, ArrayLike] | None = None) -> InstanceErrors:
    """Match ``pred`` to ``gt`` and compute every instance's errors (``points`` per category id)."""
    matching = match_predictions(gt, pred)
    ignored = gt.ignored()
    rows = np.nonzero(gt.has_pose & ~ignored)[0]
    cat = np.array([int(gt.annotations[r]["category_id"]) for r in rows], dtype=np.int64)
    pj = matching.pred_of_gt[rows]
    matched = pj >= 0
    n = len(rows)
    trans = np.full(n, np.inf)
    rot = np.full(n, np.inf)
    rot_app = np.full(n, np.inf)
    add = np.full(n, np.inf)
    adds = np.full(n, np.inf)
    m_rows, m_pred = rows[matched], pj[matched]
    trans[matched] = translation_error(pred.t[m_pred], gt.t[m_rows])
    for cid in np.unique(cat).tolist():
        in_cat = cat == cid
        sel = matched & in_cat
        has_points = points is not None and cid in points
        if not has_points:
            add[in_cat] = np.nan
            adds[in_cat] = np.nan
        if not np.any(sel):
            continue
        gr, pr = rows[sel], pj[sel]
        sym = gt.categories[cid].symmetry
        rot[sel] = symmetric_rotation_error(pred.R[pr], gt.R[gr], sym)
        rot_app[sel] = symmetric_rotation_error(
            spherical.apparent_rotation(pred.R[pr], pred.t[pr]), spherical.apparent_rotation(gt.R[gr], gt.t[gr]), sym
        )
        if has_points:
            assert points is not None
            P = np.asarray(points[cid], dtype=np.float64)
            add[sel] = add_error(P, pred.R[pr], pred.t[pr], gt.R[gr], gt.t[gr])
            adds[sel] = AddsIndex(P).adds(pred.R[pr], pred.t[pr], gt.R[gr], gt.t[gr])
    return InstanceErrors(
        rows, cat, matched, trans, rot, add, adds, matching.n_false_positive, matching.n_duplicates, rot_app
    )


def _finite_stat(x: F64, fn: Any) -> float | None:
    f = x[np.isfinite(x)]
    return float(fn(f)) if f.size else None


def _rotation_pct(ro: F64) -> dict[str, float | None]:
    return {
        f"{th:g}deg": float(v) if ro.size else None
        for th, v in zip(ROTATION_THRESHOLDS_DEG, percent_below(np.degrees(ro), ROTATION_THRESHOLDS_DEG))
    }


def _median_deg(ro: F64) -> float | None:
    m = _finite_stat(ro, np.median)
    return None if m is None else math.degrees(m)


def _summary(err: InstanceErrors, sel: NDArray[np.bool_], max_threshold: float, orientation: str) -> dict[str, Any]:
    tr = err.translation[sel]
    ro = {frame: err.orientation(frame)[sel] for frame in ORIENTATION_FRAMES}
    add, adds = err.add[sel], err.adds[sel]
    has_points = bool(sel.any()) and not np.any(np.isnan(adds))
    return {
        "n": int(np.count_nonzero(sel)),
        "matched": int(np.count_nonzero(err.matched[sel])),
        "translation_pct": {
            f"{th * 100:g}cm": float(v) if tr.size else None
            for th, v in zip(TRANSLATION_THRESHOLDS_M, percent_below(tr, TRANSLATION_THRESHOLDS_M))
        },
        "rotation_pct": _rotation_pct(ro[orientation]),
        "rotation_apparent_pct": _rotation_pct(ro["apparent"]),
        "rotation_camera_pct": _rotation_pct(ro["camera"]),
        "adds_auc": 100.0 * vocap_auc(adds, max_threshold) if has_points else None,
        "add_auc": 100.0 * vocap_auc(add, max_threshold) if has_points else None,
        "translation_median_m": _finite_stat(tr, np.median),
        "rotation_median_deg": _median_deg(ro[orientation]),
        "rotation_apparent_median_deg": _median_deg(ro["apparent"]),
        "rotation_camera_median_deg": _median_deg(ro["camera"]),
        "adds_mean_m": _finite_stat(adds, np.mean) if has_points else None,
        "add_mean_m": _finite_stat(add, np.mean) if has_points else None,
    }


def summarize(
    err: InstanceErrors,
    gt: CocoDataset,
    max_threshold: float = AUC_MAX_THRESHOLD,
    orientation: str = DEFAULT_ORIENTATION,
) -> dict[str, Any]:
    """Per category (by name, in category-id order) and ``ALL`` (pooled instances): counts,
    percentages under the paper's thresholds, ADD-S / ADD AUC (percent), medians and means.

    ``rotation_pct`` / ``rotation_median_deg`` are in ``orientation``'s frame (Table II); both
    frames are also given (``rotation_apparent_*``, ``rotation_camera_*``).
    """
    err.orientation(orientation)  # validates the frame name
    per: dict[str, Any] = {}
    for cid in sorted(gt.categories):
        sel = err.category_id == cid
        if np.any(sel):
            per[gt.categories[cid].name] = _summary(err, sel, max_threshold, orientation)
    per[ALL] = _summary(err, np.ones(len(err.category_id), dtype=bool), max_threshold, orientation)
    return {
        "categories": per,
        "orientation": orientation,
        "false_positives": err.n_false_positive,
        "duplicates": err.n_duplicates,
        "auc_max_threshold_m": max_threshold,
    }


def evaluate_methods(
    gt: CocoDataset,
    methods: Sequence[tuple[str, Predictions]],
    points: Mapping[int, ArrayLike] | None = None,
    orientation: str = DEFAULT_ORIENTATION,
) -> tuple[dict[str, dict[str, Any]], dict[str, InstanceErrors]]:
    """Summaries and instance errors for several named prediction sets (one per method)."""
    summaries: dict[str, dict[str, Any]] = {}
    errors: dict[str, InstanceErrors] = {}
    for name, pred in methods:
        errors[name] = evaluate(gt, pred, points)
        summaries[name] = summarize(errors[name], gt, orientation=orientation)
    return summaries, errors


__all__ = [
    "ALL",
    "DEFAULT_ORIENTATION",
    "ORIENTATION_FRAMES",
    "ROTATION_THRESHOLDS_DEG",
    "TRANSLATION_THRESHOLDS_M",
    "InstanceErrors",
    "evaluate",
    "evaluate_methods",
    "model_points",
    "summarize",
]
