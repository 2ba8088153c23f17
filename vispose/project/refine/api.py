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
#: Another yaw about the support's normal is tried when its outline's chamfer cost is below
#: this fraction of the refined pose's.
BASIN_GAIN = 0.98
#: The settled pose is probed this far either way about each object axis (radians).
PROBE_RAD = math.radians(4.0)
#: ... and descended from there by the levels with one pass each (2, 2, 1 found the same basins
#: at 1.2x the time)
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

    def candidate_frames(self) -> list[int]:
        names = self.inputs.sequence.frames
        return [
            i
            for i, T in enumerate(self.inputs.world_T_cam)
            if T is not None and not self.project.is_frame_excluded(names[i])
        ]

    def frames_for(self, object_id: int, k: int | None = None, world_T_obj: F64 | None = None) -> list[int]:
        """The K frames :func:`choose_frames` picks for an object (at ``world_T_obj``, default its pose)."""
        inst = self.project.instance(object_id)
        T = inst.world_T_obj if world_T_obj is None else world_T_obj
        _, pts, _ = self._mesh_data(inst.model)
        names = self.inputs.sequence.frames
        cands = [i for i in self.candidate_frames() if not self.project.is_object_excluded(names[i], object_id)]
        others = [
            (o.world_T_obj, self._mesh_data(o.model)[1]) for o in self.project.sorted_instances() if o.id != object_id
        ]
        return choose_frames(
            self.camera, self.inputs.world_T_cam, cands, np.asarray(T), pts, k or self.options.frames, others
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
        handle, _, centre = self._mesh_data(inst.model)
        others = [o for o in self.project.sorted_instances() if o.id != object_id]
        near: list[Any] = []  # other objects that can hide part of it in some chosen frame

        def objects_for(T: F64) -> list[Any]:
            return [RenderObject(handle, T, object_id), *near]

        _, pts, _ = self._mesh_data(inst.model)
        fr = []
        for i in frames:
            f = self._frame(i)
            box = _union_box(self.camera, invert_T(f.world_T_cam), [inst.world_T_obj, *poses], pts)
            if box is not None:
                pad = max(0.35 * max(box[2] - box[0], box[3] - box[1]), 24.0)
                roi = (box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad)
            else:
                roi = (0.0, 0.0, float(self.camera.width), float(self.camera.height))
            fr.append(Frame(f.index, f.name, f.world_T_cam, f.image, roi))
            for o in others:
                ob, _, _ = project_box(
                    self.camera, invert_T(f.world_T_cam) @ o.world_T_obj, self._mesh_data(o.model)[1]
                )
                overlaps = ob is not None and ob[0] < roi[2] and ob[2] > roi[0] and ob[1] < roi[3] and ob[3] > roi[1]
                if overlaps and all(n.object_id != o.id for n in near):
                    near.append(RenderObject(self._mesh_data(o.model)[0], o.world_T_obj, o.id))
        return Problem(self.renderer, self.camera, fr, objects_for, object_id, centre, self.options)

    def refine(self, object_id: int, frames: list[int] | None = None) -> RefineResult:
        inst = self.project.instance(object_id)
        T0 = np.asarray(inst.world_T_obj, dtype=np.float64)
        chosen = self.frames_for(object_id) if frames is None else frames
        if not chosen:
            raise VisposeError(
                f"object #{object_id} ({inst.name}) is not fully in view in any posed frame",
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
            verdict = check_change(self, object_id, T0, T, chosen, tags=self.tag_map(), fit_gain_px=gain)
            kept, check = verdict.kept, verdict.text()
        if not kept:
            T, after = T0, before
        moved, turned = pose_change(T0, T)
        names = tuple(self.inputs.sequence.frames[i] for i in chosen)
        return RefineResult(object_id, T, T0, names, tuple(after), tuple(before), moved, turned, kept, check)

    def _rounds(self, object_id: int, frames: list[int], T0: F64, before: list[float]) -> tuple[F64, list[float], bool]:
        """:func:`solve` again from where a round ended while it still moved far (a start tens of
        degrees off takes two or three); the pose, its scores and whether the last round settled."""
        T, scores = T0, before
        for _ in range(MAX_ROUNDS):
            T_new, new = solve(self._problem(object_id, frames, [T]), T)
            if not mean_finite(new) < mean_finite(scores) - MIN_GAIN_PX:
                return T, scores, True
            moved, turned = pose_change(T, T_new)
            T, scores = T_new, new
            if moved < ROUND_M and turned < ROUND_RAD:
                return T, scores, True
        return T, scores, False

    def _yaw_basins(
        self, object_id: int, frames: list[int], T: F64, scores: list[float]
    ) -> tuple[F64, list[float], bool]:
        """Where the object stands on a mapped tag's plane, its turns about the plane's normal
        (:func:`~vispose.project.refine.coarse.coarse_search`); when one lays the outline on the
        edges clearly better (:data:`BASIN_GAIN`), the rounds again from there, whose result
        wins if its fit is better. ``(pose, scores, settled)``."""
        inst = self.project.instance(object_id)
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
        """The levels again from ``T`` turned :data:`PROBE_RAD` either way about each of the
        object's axes (through its centre); the best-scoring end wins where it beats ``T`` by
        :data:`MIN_GAIN_PX`. A start 5 degrees off can settle in a neighbouring basin a few
        degrees off whose outline still matches 90 % (a WHOI handle 5 degrees off about its
        length: 0.90 px there, 0.53 px at the truth); its far side lies about 4 degrees away."""
        problem = self._problem(object_id, frames, [T])
        problem.options = replace(self.options, **PROBE_LEVELS)  # a short descent from each side
        centre = T[:3, :3] @ problem.centre_obj + T[:3, 3]
        best = (mean_finite(scores), T, scores)
        for axis in range(3):
            for sign in (1.0, -1.0):
                step = np.zeros(6)
                step[:3] = sign * PROBE_RAD * T[:3, axis]
                T_probe = descend(problem, apply_step(step, T, centre))
                new = problem.scores(T_probe)
                if mean_finite(new) < best[0] - MIN_GAIN_PX:
                    best = (mean_finite(new), T_probe, new)
        return best[1], best[2]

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
        """Per-frame mean outline-to-edge distance (full-resolution px) of an object."""
        inst = self.project.instance(object_id)
        T = np.asarray(inst.world_T_obj if world_T_obj is None else world_T_obj, dtype=np.float64)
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
            work.set_world_T_obj(oid, res.world_T_obj)
            out.append(res)
        if then is not None:
            then(refiner, out)
    finally:
        refiner.close()
    return out
