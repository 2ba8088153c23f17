"""Placements with the coarse orientation search and its acceptance test: Add at click and Place
on tag, shared by the annotator (:mod:`vispose.gui.place_actions`) and ``vispose project place``.

:func:`add_at_click` drops a model on the ray under a pixel, standing on the nearest mapped
tag's plane (:func:`vispose.project.placing.place_at_pixel`), then tries its turns about the
plane's normal and its resting poses (:func:`~vispose.project.refine.coarse.coarse_search`); the
best is kept only when frames the search did not score agree
(:func:`~vispose.project.refine.accept.check_change`), else the start stays and the message
says why. :func:`search_on_tag` does the same from a tag's mount pose. Neither changes the
project: the caller adds or moves the object (one undo step in the annotator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vispose.project.model import AnnotationProject
from vispose.project.placing import TagMap, place_at_pixel
from vispose.project.refine.accept import check_change
from vispose.project.refine.api import ProjectRefiner
from vispose.project.refine.coarse import (
    CoarseResult,
    Support,
    coarse_search,
    resting_rotations,
    standing_pose,
    support_frame,
)
from vispose.project.refine.options import mean_finite
from vispose.typing import F64


@dataclass(frozen=True)
class Placement:
    """Where a placement put an object: ``world_T_obj`` (the search's best, or ``start`` when it
    was reverted or not run), the tag whose plane it stands on, and one line saying what happened."""

    world_T_obj: F64
    start: F64
    tag: int | None
    kept: bool
    message: str
    search: CoarseResult | None = None


def _up_and_base(info: Any, verts: F64) -> tuple[F64, float]:
    """The model's unit up axis and its lowest point along it (object frame)."""
    up = np.asarray(info.up, dtype=np.float64)
    up /= np.linalg.norm(up)
    return up, float(np.min(verts @ up))


def add_at_click(
    project: AnnotationProject,
    inputs: Any,
    model: str,
    frame: int,
    pixel_uv: ArrayLike,
    tags: TagMap | None,
    *,
    renderer: Any = None,
    search: bool = True,
) -> Placement:
    """The pose of a new ``model`` clicked at ``pixel_uv`` of frame ``frame`` (index), with the
    orientation search (``search``) when it stands on a tag's plane."""
    T_cam = inputs.world_T_cam[frame]
    if T_cam is None:
        from vispose.errors import VisposeError

        name = inputs.sequence.frames[frame]
        raise VisposeError(f"frame {name} has no camera pose", hint="click in a posed frame")
    info = inputs.model_info(model)
    verts = np.asarray(info.load_mesh().vertices, dtype=np.float64)  # once: its base and its poses
    up, base = _up_and_base(info, verts)
    diameter = info.model_diameter()
    T0, tag = place_at_pixel(
        inputs.camera, T_cam, pixel_uv, tags, up_obj=up, base_obj=base, fallback_depth=max(0.3, 3.0 * diameter)
    )
    if tag is None:
        msg = "in front of the camera (no mapped tag in view): orientation not searched; try Place from points"
        return Placement(T0, T0, None, False, msg)
    where = f"on the plane of tag {tag}"
    if not search:
        return Placement(T0, T0, tag, False, where)
    up_world = T0[:3, :3] @ up
    support = Support(T0[:3, 3] + base * up_world, up_world, np.asarray(T_cam)[:3, 3] - T0[:3, 3])
    # the search's first candidate (upright, yaw 0: facing the camera, its footprint centred on
    # the clicked point) is the start, so that "the start is the best" means what it says
    T0 = standing_pose(verts, support_frame(support) @ resting_rotations(None, up, 0)[0][1], support)
    return _searched(project, inputs, model, None, T0, support, tags, renderer, tag)


def search_on_tag(
    project: AnnotationProject,
    inputs: Any,
    object_id: int,
    world_T_obj: ArrayLike,
    tag: int,
    tags: TagMap,
    *,
    renderer: Any = None,
) -> Placement:
    """The orientation search about the normal of tag ``tag`` from ``world_T_obj`` (object
    ``object_id`` at its mount offset from the tag): the mount pose is yaw 0 and stays unless a
    turn or resting pose is clearly better on frames the search did not score."""
    T0 = np.asarray(world_T_obj, dtype=np.float64)
    T_tag = tags.world_T_tag[int(tag)]
    n = np.asarray(T_tag[:3, 2], dtype=np.float64)
    posed = [T for T in inputs.world_T_cam if T is not None]
    if posed and float(np.mean([(T[:3, 3] - T_tag[:3, 3]) @ n for T in posed])) < 0:
        n = -n  # the side the cameras see
    support = Support(T_tag[:3, 3], n, T0[:3, :3] @ np.array([1.0, 0.0, 0.0]))
    model = project.instance(object_id).model
    return _searched(project, inputs, model, object_id, T0, support, tags, renderer, int(tag))


def _searched(
    project: AnnotationProject,
    inputs: Any,
    model: str,
    object_id: int | None,
    T0: F64,
    support: Support,
    tags: TagMap | None,
    renderer: Any,
    tag: int,
) -> Placement:
    """The coarse search for object ``object_id`` (None: a new ``model`` instance) at ``T0``, on
    a copy of the project, checked; with an ``object_id``, ``T0`` is the start ("as placed")."""
    work = project.copy()
    if object_id is None:
        oid, start = work.add_instance(model, T0).id, None
    else:
        oid, start = object_id, T0
        work.set_world_T_obj(oid, T0)
    refiner = ProjectRefiner(work, inputs, renderer=renderer)
    try:
        result = coarse_search(refiner, oid, support, start=start)
        best = result.best
        n = len(result.candidates)
        where = f"on tag {tag}" if start is not None else f"on the plane of tag {tag}"
        if best is result.start:
            line = f"{where}; orientation search: the start is the best of {n} orientations over {len(result.frames)} frames"
            return Placement(T0, T0, tag, True, line, result)
        own = mean_finite(refiner.scores(oid, list(result.frames), best.world_T_obj))  # for the gap test
        verdict = check_change(refiner, oid, T0, best.world_T_obj, list(result.frames), tags=tags, fit_after_px=own)
    finally:
        refiner.close()
    what = f"{best.rest}, turned {math.degrees(best.yaw_rad):.0f} deg" if best.yaw_rad else best.rest
    line = f"{where}; orientation search: {what} is the best of {n} over {len(result.frames)} frames"
    T = best.world_T_obj if verdict.kept else T0
    return Placement(T, T0, tag, verdict.kept, f"{line}, {verdict.text()}", result)


__all__ = ["Placement", "add_at_click", "search_on_tag"]
