"""The acceptance test of every automatic pose change (a refine, a placement, a coarse search).

A fit scored on the frames it was fitted to can look better while the pose got worse: a thin
handle turned off its truth hugs other edges in those frames. So a new pose is kept only when a
score it did not optimise agrees:

* **held-out frames**: the outline-to-edge distance (:meth:`Problem.scores
  <vispose.project.refine.problem.Problem.scores>`) over ``HELD_OUT`` frames spread over the
  sequence that the fit did not use must be lower at the new pose than at the old one, and (where
  the fit's own score is given) not far above the fit's own frames' (:data:`GAP_RATIO`): a right
  pose fits the frames it was not fitted to about as well as its own, a wrong one that hugs
  other edges in its own frames only gets less bad elsewhere than the start was;
* **the depth-check views** (the Depth check panel's frames, :func:`choose_frames` over the
  whole sequence, the viewpoints spread apart) must not get worse by more than
  ``DEPTH_TOLERANCE_PX``;
* **plausibility**: the object stays in front of every camera that saw it, and when it stood on
  a mapped tag's plane (its lowest point within ``ON_PLANE_M`` of it), it is not sunk below that
  plane by more than ``SINK_M``.

Otherwise the change is reverted, and the :class:`Verdict` says which check failed and what to try.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from vispose.project.outline import choose_frames
from vispose.project.refine.options import SCORE_TRUNCATE_PX
from vispose.transforms import invert_T
from vispose.typing import F64

#: Frames held out of a fit to check it on, and the Depth check's views.
HELD_OUT = 4
DEPTH_FRAMES = 6
#: The held-out frames must show at least this fraction of the gain (px) the fitted frames show,
#: or improve by this fraction of their own score: a pose that only hugs other edges in its own
#: frames gains there, hardly elsewhere (a handle 30 deg off, its ADD-S 11 -> 15 mm: 0.22 px on
#: its frames, 0.04 px = 1 % held out). Right fits measured 0.85-1.4 of the fit's gain, one
#: 0.31 (then 22 % of its held-out score).
CONFIRM_FRACTION = 0.5
CONFIRM_RELATIVE = 0.1
#: The held-out frames' score at the new pose may be at most ``GAP_RATIO`` times the fit's own
#: frames' plus ``GAP_PX``. Right fits measured 0.71-1.20 times, median 1.04, each at least
#: 0.47 px inside the bound (76 kept results: bench/refine_bench.py from 2 cm / 5 deg and from
#: 30 deg on seeds 5, 17, 23, 57, bench/place_bench.py's placements and refines); a handle fitted in one frame and 30-40 mm off along its
#: viewing ray (ADD-S 11 -> 25-35 mm from a start 30 deg off) 1.02 px on its frame, 2.01 px
#: held out, a fall from 2.88 px there that the gain tests alone accepted.
GAP_RATIO = 1.5
GAP_PX = 0.3
#: The depth-check views may get this much worse (px) and the change still count (noise).
DEPTH_TOLERANCE_PX = 0.05
#: An object whose lowest point is within this of a tag's plane stands on it ...
ON_PLANE_M = 0.01
#: ... and may not sink below it by more than this.
SINK_M = 0.004
#: Tags this far (m, along the plane) from the object's foot are not its support.
SUPPORT_REACH_M = 0.3


@dataclass(frozen=True)
class Plane:
    """A support plane: a point on it and its unit normal (toward the cameras' side); ``tag``: its tag id."""

    point: F64
    normal: F64
    tag: int | None = None
    floor: float = 0.0  # how far (m, <= 0) the object already reached below it where it was found


@dataclass(frozen=True)
class Verdict:
    """Whether a pose change is kept, with the independent scores behind it (mean px, NaN: none)."""

    kept: bool
    reason: str = ""  # what failed (empty when kept)
    hint: str = ""  # what to try
    held_before_px: float = math.nan
    held_after_px: float = math.nan
    n_held: int = 0
    depth_before_px: float = math.nan
    depth_after_px: float = math.nan
    n_depth: int = 0
    fit_after_px: float = math.nan  # the fit's own frames at the new pose (NaN: not given)

    def text(self) -> str:
        """One line: ``kept (...)`` or ``reverted: <reason>; try <hint>``."""
        if not self.kept:
            return f"reverted: {self.reason}; try {self.hint}"
        held = f"held-out {self.held_before_px:.2f} -> {self.held_after_px:.2f} px over {self.n_held} frames"
        if math.isfinite(self.fit_after_px):
            held += f" (its own {self.fit_after_px:.2f} px)"
        depth = f"depth views {self.depth_before_px:.2f} -> {self.depth_after_px:.2f} px over {self.n_depth}"
        return f"kept ({held}; {depth})"


def _mean_scores(values: Sequence[float]) -> float:
    """Mean per-frame score, a frame where the outline is not in view costing the truncation."""
    v = np.asarray(values, dtype=np.float64)
    return float(np.where(np.isfinite(v), v, SCORE_TRUNCATE_PX).mean()) if len(v) else math.nan


def _pair_scores(refiner: Any, object_id: int, frames: Sequence[int], before: F64, after: F64) -> tuple[float, float]:
    """Mean outline-to-edge distance of both poses over the same ``frames`` (the same image regions)."""
    if not frames:
        return math.nan, math.nan
    problem = refiner._problem(object_id, list(frames), [before, after])
    return _mean_scores(problem.scores(before)), _mean_scores(problem.scores(after))


def held_out_frames(
    refiner: Any, object_id: int, fit_frames: Sequence[int], world_T_obj: F64, n: int = HELD_OUT
) -> list[int]:
    """``n`` frames spread over the sequence, not among ``fit_frames``, where the object (at
    ``world_T_obj``) is in view and not hidden (:func:`choose_frames` over the rest)."""
    project, inputs = refiner.project, refiner.inputs
    names = inputs.sequence.frames
    used = set(fit_frames)
    cands = [
        i
        for i in refiner.candidate_frames(object_id)
        if i not in used and not project.is_object_excluded(names[i], object_id)
    ]
    inst = project.instance(object_id)
    pts = refiner._mesh_data(inst.model)[1]

    def others(i: int) -> list[tuple[F64, F64]]:
        return [(T_o, refiner._mesh_data(o.model)[1]) for o, T_o in refiner.others_at(object_id, i)]

    ref = refiner.ref_T_cam(object_id)  # a mounted object's pose is its body_T_obj
    return choose_frames(refiner.camera, ref, cands, np.asarray(world_T_obj), pts, n, others)


def support_plane(tags: Any, vertices: F64, world_T_obj: F64) -> Plane | None:
    """The mapped tag plane the object stands on at ``world_T_obj`` (its lowest point within
    ``ON_PLANE_M`` of the plane, its foot within ``SUPPORT_REACH_M`` of the tag), or None."""
    if tags is None:
        return None
    v = vertices @ world_T_obj[:3, :3].T + world_T_obj[:3, 3]
    best: tuple[float, Plane] | None = None
    for tag, T_tag in tags.world_T_tag.items():
        n = np.asarray(T_tag[:3, 2], dtype=np.float64)
        p = np.asarray(T_tag[:3, 3], dtype=np.float64)
        h = (v - p) @ n
        if h.mean() < 0:  # orient the normal to the side the object is on
            n, h = -n, -h
        low = float(h.min())
        foot = v[int(np.argmin(h))]
        reach = float(np.linalg.norm((foot - p) - n * float((foot - p) @ n)))
        if abs(low) <= ON_PLANE_M and reach <= SUPPORT_REACH_M and (best is None or reach < best[0]):
            best = (reach, Plane(p, n, int(tag), min(0.0, low)))
    return best[1] if best else None


def implausible(refiner: Any, object_id: int, world_T_obj: F64, frames: Sequence[int], plane: Plane | None) -> str:
    """Why ``world_T_obj`` cannot be right ("" when it can): behind a camera of ``frames``, or
    sunk below its support ``plane`` (more than :data:`SINK_M` past where it already reached)."""
    inst = refiner.project.instance(object_id)
    verts = refiner.vertices(inst.model)
    centre = refiner._mesh_data(inst.model)[2]
    c_world = world_T_obj[:3, :3] @ centre + world_T_obj[:3, 3]
    for i in frames:
        cam_T_world = invert_T(refiner.ref_T_cam(object_id)[i])
        if float(cam_T_world[2, :3] @ c_world + cam_T_world[2, 3]) <= 0.0:
            return f"it would be behind the camera of frame {refiner.inputs.sequence.frames[i]}"
    if plane is not None:
        low = float(((verts @ world_T_obj[:3, :3].T + world_T_obj[:3, 3] - plane.point) @ plane.normal).min())
        if low < plane.floor - SINK_M:
            return f"it would sink {1000 * -low:.0f} mm below the plane of tag {plane.tag} it stands on"
    return ""


def check_change(
    refiner: Any,
    object_id: int,
    before: F64,
    after: F64,
    fit_frames: Sequence[int],
    *,
    tags: Any = None,
    require_gain: bool = True,
    fit_gain_px: float | None = None,
    fit_after_px: float | None = None,
) -> Verdict:
    """Keep ``after`` (a new ``world_T_obj`` of ``object_id``, fitted over ``fit_frames``) only
    when it scores better than ``before`` on held-out frames (``require_gain``; else: not worse),
    no worse on the depth-check views, and is plausible (``tags``: the tag map, for the support
    plane). ``fit_gain_px``: how much the fit's own score improved; the held-out frames must
    then show :data:`CONFIRM_FRACTION` of it or improve by :data:`CONFIRM_RELATIVE`.
    ``fit_after_px``: the fit's own mean score at ``after``; the held-out frames' may then be at
    most :data:`GAP_RATIO` times it plus :data:`GAP_PX`. ``before`` and ``after`` are scored on
    the same frames."""
    before, after = np.asarray(before, dtype=np.float64), np.asarray(after, dtype=np.float64)
    inst = refiner.project.instance(object_id)
    verts = refiner.vertices(inst.model)
    held = held_out_frames(refiner, object_id, fit_frames, before)  # chosen where the old pose is in view
    depth = refiner.frames_for(object_id, DEPTH_FRAMES, world_T_obj=before)
    why = implausible(refiner, object_id, after, [*fit_frames, *held], support_plane(tags, verts, before))
    if why:
        return Verdict(False, why, "placing it again (Add at click, Place on tag or from points), then Refine")
    hb, ha = _pair_scores(refiner, object_id, held, before, after)
    db, da = _pair_scores(refiner, object_id, depth, before, after)
    fit_after = math.nan if fit_after_px is None else float(fit_after_px)
    ok = Verdict(True, "", "", hb, ha, len(held), db, da, len(depth), fit_after)
    if not held and not depth:
        return replace(ok, kept=False, reason="no frame left to check it on", hint=_MORE_FRAMES)
    if held and (ha >= hb if require_gain else ha > hb + DEPTH_TOLERANCE_PX):
        why = f"the outline fits the {len(held)} held-out frames worse ({hb:.2f} -> {ha:.2f} px)"
        return replace(ok, kept=False, reason=why, hint=_NEARER)
    if held and fit_gain_px is not None and hb - ha < min(CONFIRM_FRACTION * fit_gain_px, CONFIRM_RELATIVE * hb):
        why = (
            f"the {len(held)} held-out frames confirm {hb - ha:.2f} px of the {fit_gain_px:.2f} px its own frames "
            "gained: it fits other edges there"
        )
        return replace(ok, kept=False, reason=why, hint=_NEARER)
    if held and math.isfinite(fit_after) and ha > GAP_RATIO * fit_after + GAP_PX:
        why = (
            f"the {len(held)} held-out frames fit {ha:.2f} px against {fit_after:.2f} px on its own "
            "frames: it fits other edges there"
        )
        return replace(ok, kept=False, reason=why, hint=_NEARER)
    if depth and da > db + DEPTH_TOLERANCE_PX:
        why = f"the depth-check views agree less ({db:.2f} -> {da:.2f} px over {len(depth)} frames)"
        return replace(ok, kept=False, reason=why, hint=_DEPTH)
    return ok


_MORE_FRAMES = "a sequence that shows the object in more frames"
_NEARER = "moving it nearer by hand (within about 2 cm and 5 deg) and Refine again, or Place from points"
_DEPTH = "checking the Depth check panel and moving it along the viewing ray, then Refine again"


__all__ = [
    "CONFIRM_FRACTION",
    "CONFIRM_RELATIVE",
    "DEPTH_FRAMES",
    "GAP_PX",
    "GAP_RATIO",
    "HELD_OUT",
    "Plane",
    "Verdict",
    "check_change",
    "held_out_frames",
    "implausible",
    "support_plane",
]
