"""Refine an object's ``world_T_obj`` over many frames: its outline against the image edges.

The camera poses are known, so one ``world_T_obj`` is seen in every frame. :func:`refine_object`
picks K frames spread over the sequence where the object is large and not hidden by other
objects (:func:`choose_frames`), and moves the object so that its rendered silhouette edges
fall onto image edges in all of them at once, camera poses fixed:

* the silhouette comes from the renderer (:class:`vispose.render.Renderer`, the fisheye model
  on the GPU): its boundary pixels, with their distance buffer, give 3-D contour points on the
  model surface (object frame), re-extracted after every step as the outline changes;
* the contour points are projected with the camera model (``camera.project``); along each
  outline normal the residual is the distance to where the colours change from the object's to
  its surroundings' (:func:`vispose.project.regions.match_regions`: colour statistics sampled
  inside and outside the rendered silhouette, so a shaded limb or a shadow does not pull the
  match inward), or to the nearest image edge where the colours do not decide
  (:func:`vispose.project.outline.match_edges`);
* Levenberg-Marquardt steps with Huber weights, each kept only where it lowers a robust cost in
  which an unmatched point costs as much as the worst match (losing a match is not free), and a
  matching radius that shrinks coarse to fine (images and camera scaled by 1/2, 1/2, 1; a
  coarser level leaves a handle a few pixels wide, too small to turn it by); the coarsest level
  first only moves the object (``shift_first``), so that a start centimetres off is not absorbed
  by a wrong turn, a local minimum the later levels cannot leave.

``Problem.scores`` gives the per-frame mean outline-to-edge distance (pixels at full
resolution, truncated at :data:`SCORE_TRUNCATE_PX`) that refine keeps or reverts by. The
consistency figure the annotator and ``vispose project info`` show is
:mod:`~vispose.project.refine.consistency`'s, which keeps growing with the error.

The modules: :mod:`~vispose.project.refine.options` (settings, results, thresholds),
:mod:`~vispose.project.refine.problem` (outline points, edge and colour matches, residuals, scores),
:mod:`~vispose.project.refine.search` (the grid search), :mod:`~vispose.project.refine.levels`
(the Levenberg-Marquardt levels) and :mod:`~vispose.project.refine.api` (the public entry points).
"""

from __future__ import annotations

from vispose.project.outline import choose_frames
from vispose.project.refine.api import ProjectRefiner, refine_objects
from vispose.project.refine.options import SCORE_TRUNCATE_PX, RefineOptions, RefineResult

__all__ = [
    "SCORE_TRUNCATE_PX",
    "ProjectRefiner",
    "RefineOptions",
    "RefineResult",
    "choose_frames",
    "refine_objects",
]
