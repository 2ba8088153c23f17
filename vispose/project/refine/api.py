"""The public refinement API: :class:`ProjectRefiner` (frames, meshes and renderer of one
project) and :func:`refine_objects`; the consistency figure is :mod:`vispose.project.refine.consistency`."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.project.model import AnnotationProject
from vispose.project.outline import choose_frames, project_box, sample_points
from vispose.project.placing import load_tag_map, pose_change
from vispose.project.refine.accept import check_change, support_plane
from vispose.project.refine.coarse import Support, coarse_search
from vispose.project.refine.levels import descend, solve
from vispose.project.refine.options import (
    MIN_GAIN_PX,
    SCORE_TRUNCATE_PX,
    RefineOptions,
    RefineResult,
    mean_finite,
)
from vispose.project.refine.problem import Frame, Problem, apply_step
from vispose.transforms import invert_T
from vispose.typing import F64, U8

#: Refine starts another round from where one ended while a round moves more than this ...
ROUND_M, ROUND_RAD = 3e-3, math.radians(1.0)
#: ... at most this many rounds; one still moving then is reverted.
MAX_ROUNDS = 4
#: A round that moved less than this is followed by a full-resolution round (:data:`POLISH`):
#: the coarse levels' optimum of a thin handle lies a few degrees off the full-resolution one, so
#: a full round from near the end of the last one first turns it away again and its two fine
#: passes bring it only part of the way back (a WHOI handle, seed 57: 4.0 -> 7.1 -> 1.7 deg,
#: then 1.7 -> 0.7 -> 0.1 deg, each round moving more than ``ROUND_RAD``: reverted as unsettled).
NEAR_M, NEAR_RAD = 3e-3, math.radians(4.0)
#: The full-resolution round: the finest level alone, no grid search, no shift-only level, up to
#: this many passes (each a new outline; they stop once a pass moves less than RERENDER_M/RAD).
POLISH_PASSES = 6
#: Another yaw about the support's normal is tried when its outline's chamfer cost is below
#: this fraction of the refined pose's.
BASIN_GAIN = 0.98
#: The settled pose is probed this far either way about each object axis (radians).
PROBE_RAD = math.radians(4.0)
#: ... each side descended and scored at the coarsest level only; from the best side the levels
#: with one pass each (2, 2, 1 found the same basins at 1.2x the time)
PROBE_LEVELS: dict[str, Any] = {"iterations": (1, 1, 1)}
NOT_SETTLED_HINT = "moving it nearer by hand (within about 2 cm and 5 deg), or Place from points, then Refine"


class ProjectRefiner:
    """Refines and scores objects of one project (frames, meshes and the renderer kept between
    calls). ``renderer``: a :class:`vispose.render.Renderer` to draw with (e.g. the annotator's
    window context); None makes a headless one (released by :meth:`close`)."""

    def __init__(
        self,
        project: AnnotationProject,
        inputs: Any,
        options: RefineOptions | None = None,
        renderer: Any = None,
        read_frame: Callable[[int], U8] | None = None,
    ) -> None:
        from vispose.render import Renderer

        self.project, self.inputs = project, inputs
        self.options = options or RefineOptions()
        self.camera = inputs.camera
        self._own = renderer is None
        # silhouettes need no sub-hundredth-pixel edges: a looser tessellation is much cheaper
        self.renderer = renderer if renderer is not None else Renderer(self.camera, tolerance_px=0.25)
        self._handles: dict[str, Any] = {}
        self._meshes: dict[str, Any] = {}
        self._points: dict[str, F64] = {}
        self._centres: dict[str, F64] = {}
        cam = self.camera
        self._read = read_frame or (lambda i: inputs.sequence.read(i, expect_size=(cam.width, cam.height)))
        self._frames: dict[int, Frame] = {}
        self._ref_cams: dict[str | None, list[F64 | None]] = {}

    def close(self) -> None:
        """Release the meshes uploaded here, and the renderer if it was made here."""
        for h in self._handles.values():
            h.release()
        self._handles.clear()
        if self._own:
            self.renderer.release()

    def _mesh_data(self, model: str) -> tuple[Any, F64, F64]:
        if model not in self._handles:
            mesh = self._meshes[model] = self.inputs.model_info(model).load_mesh()
            self._handles[model] = self.renderer.upload(mesh)
            self._points[model] = sample_points(mesh)
            lo, hi = np.asarray(mesh.bounds, dtype=np.float64)
            self._centres[model] = (lo + hi) / 2
        return self._handles[model], self._points[model], self._centres[model]

    def mesh(self, model: str) -> Any:
        """The model's mesh (metres), read once per refiner: not to be changed."""
        self._mesh_data(model)
        return self._meshes[model]

    def vertices(self, model: str) -> F64:
        """The model's mesh vertices (N, 3), object frame, metres."""
        return np.asarray(self.mesh(model).vertices, dtype=np.float64)

    def ref_T_cam(self, object_id: int) -> list[F64 | None]:
        """Per frame index, the camera pose in the frame the object's pose is refined in: the
        world for a static object (``world_T_cam``), its body for a mounted one
        (``world_T_body(frame)^-1 @ world_T_cam``, the unknown then being ``body_T_obj``); None
        where the camera, or the body, has no pose."""
        body = self.project.instance(object_id).body
        if body not in self._ref_cams:
            out: list[F64 | None] = list(self.inputs.world_T_cam)
            if body is not None:
                for i, name in enumerate(self.inputs.sequence.frames):
                    world_T_cam = self.inputs.world_T_cam[i]
                    if world_T_cam is not None:
                        world_T_body = self.project.world_T_body(body, name)
                        out[i] = None if world_T_body is None else invert_T(world_T_body) @ world_T_cam
            self._ref_cams[body] = out
        return self._ref_cams[body]

    def pose_of(self, object_id: int) -> F64:
        """The pose refine moves: ``world_T_obj``, or ``body_T_obj`` of a mounted object."""
        return np.asarray(self.project.instance(object_id).pose, dtype=np.float64)

    def bodyless_frames(self, object_id: int) -> int:
        """How many posed, not excluded frames a mounted object is left out of because its body
        has no pose there (0 for a static object)."""
        names, ref = self.inputs.sequence.frames, self.ref_T_cam(object_id)
        return sum(
            1
            for i, T in enumerate(self.inputs.world_T_cam)
            if T is not None and ref[i] is None and not self.project.is_frame_excluded(names[i])
        )

    def others_at(self, object_id: int, i: int) -> list[tuple[Any, F64]]:
        """``(instance, ref_T_other)`` of every other object in frame ``i``, in the frame
        ``object_id`` is refined in (:meth:`ref_T_cam`); one mounted on a body with no pose in
        that frame is absent there."""
        ref_T_cam, world_T_cam = self.ref_T_cam(object_id)[i], self.inputs.world_T_cam[i]
        if ref_T_cam is None or world_T_cam is None:
            return []
        ref_T_world = None if self.project.instance(object_id).body is None else ref_T_cam @ invert_T(world_T_cam)
        name = self.inputs.sequence.frames[i]
        out = []
        for o in self.project.sorted_instances():
            if o.id == object_id:
                continue
            world_T_o = self.project.world_T_obj(o.id, name)
            if world_T_o is not None:
                out.append((o, world_T_o if ref_T_world is None else ref_T_world @ world_T_o))
        return out

    def missing_occluders(self, object_id: int, frames: Sequence[int]) -> int:
        """How many of ``frames`` lack some other object (mounted on a body with no pose there),
        which then hides nothing of this one."""
        names = self.inputs.sequence.frames
        mounted = [o.id for o in self.project.sorted_instances() if o.id != object_id and o.body is not None]
        return sum(1 for i in frames if any(self.project.world_T_obj(m, names[i]) is None for m in mounted))

    def candidate_frames(self, object_id: int | None = None) -> list[int]:
        """Posed, not excluded frames (with ``object_id`` mounted: those its body is posed in)."""
        names = self.inputs.sequence.frames
        cams = self.inputs.world_T_cam if object_id is None else self.ref_T_cam(object_id)
        return [i for i, T in enumerate(cams) if T is not None and not self.project.is_frame_excluded(names[i])]

    def frames_for(self, object_id: int, k: int | None = None, world_T_obj: F64 | None = None) -> list[int]:
        """The K frames :func:`choose_frames` picks for an object (at ``world_T_obj``, default its
        pose; a mounted object's ``body_T_obj``, see :meth:`ref_T_cam`)."""
        inst = self.project.instance(object_id)
        T = self.pose_of(object_id) if world_T_obj is None else world_T_obj
        _, pts, _ = self._mesh_data(inst.model)
        names = self.inputs.sequence.frames
        cands = [
            i for i in self.candidate_frames(object_id) if not self.project.is_object_excluded(names[i], object_id)
        ]
        return choose_frames(
            self.camera,
            self.ref_T_cam(object_id),
            cands,
            np.asarray(T),
            pts,
            k or self.options.frames,
            lambda i: [(T_o, self._mesh_data(o.model)[1]) for o, T_o in self.others_at(object_id, i)],
        )

    def _frame(self, i: int) -> Frame:
        f = self._frames.get(i)
        if f is None:
            T = self.inputs.world_T_cam[i]
            assert T is not None
            f = self._frames[i] = Frame(i, self.inputs.sequence.frames[i], np.asarray(T), self._read(i))
            if len(self._frames) > 32:
                self._frames.pop(next(iter(self._frames)))
        return f

    def _problem(self, object_id: int, frames: list[int], poses: Sequence[F64] = ()) -> Problem:
        """The alignment problem over ``frames``; each frame's region covers the object at its
        pose and at each of ``poses`` (e.g. the candidates of a coarse search)."""
        from vispose.render import RenderObject

        inst = self.project.instance(object_id)
        handle, pts, centre = self._mesh_data(inst.model)
        near: dict[int, list[Any]] = {}  # per frame: the other objects that can hide part of it

        def objects_for(T: F64, f: Frame) -> list[Any]:
            return [RenderObject(handle, T, object_id), *near.get(f.index, ())]

        ref = self.ref_T_cam(object_id)
        at = [self.pose_of(object_id), *poses]  # the poses each frame's region covers
        fr = []
        for i in frames:
            f, ref_T_cam = self._frame(i), ref[i]
            if ref_T_cam is None:
                continue  # a mounted object's body has no pose there (counted by bodyless_frames)
            box = _union_box(self.camera, invert_T(ref_T_cam), at, pts)
            if box is not None:
                pad = max(0.35 * max(box[2] - box[0], box[3] - box[1]), 24.0)
                roi = (box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad)
            else:
                roi = (0.0, 0.0, float(self.camera.width), float(self.camera.height))
            fr.append(Frame(f.index, f.name, ref_T_cam, f.image, roi))
            here = near.setdefault(i, [])
            for o, ref_T_o in self.others_at(object_id, i):
                o_handle, o_pts, _ = self._mesh_data(o.model)
                ob, _, _ = project_box(self.camera, invert_T(ref_T_cam) @ ref_T_o, o_pts)
                if ob is not None and ob[0] < roi[2] and ob[2] > roi[0] and ob[1] < roi[3] and ob[3] > roi[1]:
                    here.append(RenderObject(o_handle, ref_T_o, o.id))
        return Problem(self.renderer, self.camera, fr, objects_for, object_id, centre, self.options)

    def refine(self, object_id: int, frames: list[int] | None = None) -> RefineResult:
        inst = self.project.instance(object_id)
        T0 = self.pose_of(object_id)
        chosen = self.frames_for(object_id) if frames is None else frames
        if not chosen:
            bodyless = self.bodyless_frames(object_id)
            where = f" (its body {inst.body!r} has no pose in {bodyless} of them)" if bodyless else ""
            raise VisposeError(
                f"object #{object_id} ({inst.name}) is not fully in view in any posed frame{where}",
                hint="move it onto its object in one frame first",
            )
        before = self._problem(object_id, chosen).scores(T0)
        T, after, settled = self._rounds(object_id, chosen, T0, before)
        if settled:  # a yaw tens of degrees off settles in a wrong basin: try the others
            T, after, settled = self._yaw_basins(object_id, chosen, T, after)
        if settled:  # a tilt of a few degrees can settle in a wrong basin too: probe its sides
            T, after = self._turn_probes(object_id, chosen, T, after)
        # never leave it worse, and leave it alone when the fit does not clearly improve (a pose
        # that is already right then stays exactly where the annotator put it)
        if not mean_finite(after) < mean_finite(before) - MIN_GAIN_PX:
            T, after, kept, check = T0, before, True, "unchanged: the fit did not improve"
        elif not settled:
            kept, check = False, f"reverted: still moving after {MAX_ROUNDS} rounds; try {NOT_SETTLED_HINT}"
        else:  # kept only where frames it did not fit agree (vispose.project.refine.accept)
            gain = mean_finite(before) - mean_finite(after)
            tags = self.tag_map() if inst.body is None else None  # the map's planes do not move with a body
            verdict = check_change(
                self, object_id, T0, T, chosen, tags=tags, fit_gain_px=gain, fit_after_px=mean_finite(after)
            )
            kept, check = verdict.kept, verdict.text()
        check += self._left_out(object_id, chosen)
        if not kept:
            T, after = T0, before
        moved, turned = pose_change(T0, T)
        names = tuple(self.inputs.sequence.frames[i] for i in chosen)
        return RefineResult(object_id, T, T0, names, tuple(after), tuple(before), moved, turned, kept, check)

    def _rounds(self, object_id: int, frames: list[int], T0: F64, before: list[float]) -> tuple[F64, list[float], bool]:
        """:func:`solve` again from where a round ended while it still moved far (a start tens of
        degrees off takes two or three), from near its end at full resolution alone
        (:data:`NEAR_M`); the pose, its scores and whether the last round settled. The first
        round must gain :data:`MIN_GAIN_PX` over ``before``; a later one keeps any gain and
        settles when it gains less than that."""
        T, scores, near = T0, before, False
        o = self.options
        polish = replace(
            o,
            scales=o.scales[-1:],
            iterations=(POLISH_PASSES,),
            radius_px=o.radius_px[-1:],
            shift_first=False,
            search_m=0.0,
        )
        for _ in range(MAX_ROUNDS):
            problem = self._problem(object_id, frames, [T])
            if near:  # from near where the last round ended: the finest level alone
                problem.options = polish
            T_new, new = solve(problem, T)
            gain = mean_finite(scores) - mean_finite(new)
            if not gain > (MIN_GAIN_PX if T is T0 else 0.0):  # a later round keeps any gain
                return T, scores, True
            moved, turned = pose_change(T, T_new)
            T, scores = T_new, new
            if (moved < ROUND_M and turned < ROUND_RAD) or gain <= MIN_GAIN_PX:
                return T, scores, True
            near = moved < NEAR_M and turned < NEAR_RAD
        return T, scores, False

    def _yaw_basins(
        self, object_id: int, frames: list[int], T: F64, scores: list[float]
    ) -> tuple[F64, list[float], bool]:
        """Where the object stands on a mapped tag's plane, its turns about the plane's normal
        (:func:`~vispose.project.refine.coarse.coarse_search`); when one lays the outline on the
        edges clearly better (:data:`BASIN_GAIN`), the rounds again from there, whose result
        wins if its fit is better. ``(pose, scores, settled)``."""
        inst = self.project.instance(object_id)
        if inst.body is not None:  # the tag map's planes are the world's; it moves with its body
            return T, scores, True
        verts = self.vertices(inst.model)
        plane = support_plane(self.tag_map(), verts, T)
        if plane is None:
            return T, scores, True
        support = Support(plane.point, plane.normal, T[:3, :3] @ np.array([1.0, 0.0, 0.0]))
        found = coarse_search(self, object_id, support, frames=frames, n_stable=0, start=T)
        if found.best is found.start or found.best.cost_px > BASIN_GAIN * found.start.cost_px:
            return T, scores, True
        worst = [SCORE_TRUNCATE_PX] * len(frames)  # the rounds from the other basin always start
        T2, scores2, settled = self._rounds(object_id, frames, found.best.world_T_obj, worst)
        if settled and mean_finite(scores2) < mean_finite(scores) - MIN_GAIN_PX:
            return T2, scores2, True
        return T, scores, True

    def _turn_probes(self, object_id: int, frames: list[int], T: F64, scores: list[float]) -> tuple[F64, list[float]]:
        """The coarsest level again from ``T`` turned :data:`PROBE_RAD` either way about each of
        the object's axes (through its centre), each end scored at that level; from the best of
        them, where it scores better there than ``T`` does, the levels with one pass each, whose
        end wins where it beats ``T`` by :data:`MIN_GAIN_PX` at full resolution. A start 5
        degrees off can settle in a neighbouring basin a few degrees off whose outline still
        matches 90 % (a WHOI handle 5 degrees off about its length: 0.90 px there, 0.53 px at
        the truth); its far side lies about 4 degrees away."""
        problem = self._problem(object_id, frames, [T])
        o = self.options
        coarse = replace(o, scales=o.scales[:1], iterations=(1,), radius_px=o.radius_px[:1], shift_first=False)
        problem.options = coarse  # a short descent from each side, at the coarsest scale
        centre = T[:3, :3] @ problem.centre_obj + T[:3, 3]
        best_coarse, T_best = mean_finite(problem.scores(T, o.scales[0])), None
        for axis in range(3):
            for sign in (1.0, -1.0):
                step = np.zeros(6)
                step[:3] = sign * PROBE_RAD * T[:3, axis]
                T_probe = descend(problem, apply_step(step, T, centre))
                c = mean_finite(problem.scores(T_probe, o.scales[0]))
                if c < best_coarse:
                    best_coarse, T_best = c, T_probe
        if T_best is None:
            return T, scores
        problem.options = replace(o, **PROBE_LEVELS)  # the fine levels from the best side
        T_fine = descend(problem, T_best)
        new = problem.scores(T_fine)
        if mean_finite(new) < mean_finite(scores) - MIN_GAIN_PX:
            return T_fine, new
        return T, scores

    def _left_out(self, object_id: int, chosen: Sequence[int]) -> str:
        """What the fit went without: frames without a pose of the object's body, chosen frames
        where another (mounted) object had none and so hid nothing ("" when nothing)."""
        notes = []
        bodyless = self.bodyless_frames(object_id)
        if bodyless:
            body = self.project.instance(object_id).body
            notes.append(f"{bodyless} posed frames left out: body {body!r} has no pose there")
        missing = self.missing_occluders(object_id, chosen)
        if missing:
            notes.append(f"in {missing} of its {len(chosen)} frames a mounted object has no pose and hides nothing")
        return "".join(f"; {n}" for n in notes)

    def tag_map(self) -> Any:
        """The tag-SLAM map beside the camera poses (:func:`vispose.project.placing.load_tag_map`;
        None without one, or when it cannot be read: the support-plane check is then skipped)."""
        if "_tags" not in self.__dict__:
            try:
                self.__dict__["_tags"] = load_tag_map(self.project.inputs.poses.path)
            except VisposeError:
                self.__dict__["_tags"] = None
        return self.__dict__["_tags"]

    def scores(self, object_id: int, frames: list[int], world_T_obj: F64 | None = None) -> list[float]:
        """Per-frame mean outline-to-edge distance (full-resolution px) of an object (at
        ``world_T_obj``, default its pose; a mounted object's ``body_T_obj``)."""
        T = np.asarray(self.pose_of(object_id) if world_T_obj is None else world_T_obj, dtype=np.float64)
        return self._problem(object_id, frames).scores(T)


def _union_box(camera: Any, cam_T_world: F64, poses: Sequence[F64], pts: F64) -> F64 | None:
    """The image box (u0, v0, u1, v1) around the object's projections at every pose (None: in view at none)."""
    boxes = [b for b in (project_box(camera, cam_T_world @ T, pts)[0] for T in poses) if b is not None]
    if not boxes:
        return None
    b = np.asarray(boxes)
    return np.array([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])


def refine_objects(
    project: AnnotationProject,
    inputs: Any,
    object_ids: Iterable[int],
    options: RefineOptions | None = None,
    then: Callable[[ProjectRefiner, list[RefineResult]], None] | None = None,
) -> list[RefineResult]:
    """:meth:`ProjectRefiner.refine` for each object in turn (each later one sees the earlier
    ones at their refined poses, for occlusion). The project itself is not changed.
    ``object_ids`` may be a progress-bar iterable; ``then(refiner, results)`` runs on the same
    refiner (its project holding every refined pose) before it is released, e.g. to measure."""
    work = project.copy()
    refiner = ProjectRefiner(work, inputs, options)
    out = []
    try:
        for oid in object_ids:
            res = refiner.refine(oid)
            work.set_pose(oid, res.world_T_obj)
            out.append(res)
        if then is not None:
            then(refiner, out)
    finally:
        refiner.close()
    return out
