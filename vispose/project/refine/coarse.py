"""The coarse orientation search after a placement on a support (Add at click, Place on tag).

A placement at a click knows where the object stands (the point on the support plane under the
click) but not which way it faces: the start faces the camera, tens of degrees from the truth,
outside what Refine recovers (about 15-30 degrees). This search tries the model's turns about the
support normal (``yaw_steps`` of them) for each way it can rest on the support: upright (its
``up`` axis along the normal, as the annotator stands it) and its most probable stable resting
poses (:meth:`trimesh.Trimesh.compute_stable_poses`), each with its footprint centre on the
clicked point and its lowest point on the plane. Every candidate is rendered in several frames
spread over the sequence and scored by the truncated oriented chamfer distance of its outline to
the image edges (:func:`vispose.project.refine.search.chamfer_map`); the candidates come back best
first, and Refine then starts inside the best basin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.project.refine.options import CHAMFER_TRUNCATE_PX, N_BINS
from vispose.project.refine.problem import Problem
from vispose.project.refine.search import chamfer_map
from vispose.transforms import invert_T, make_T, rotvec_to_matrix
from vispose.typing import F64

#: Yaw steps about the support normal (10 degrees apart: well inside Refine's 15-30 degree basin).
YAW_STEPS = 36
#: Stable resting poses tried besides upright (the most probable ones, each at least this likely).
N_STABLE = 3
MIN_STABLE_PROBABILITY = 0.05
#: Frames the candidates are scored over, and the image scale they are rendered at.
COARSE_FRAMES = 6
COARSE_SCALE = 0.5
#: A resting pose other than upright ranks first only below this fraction of the best upright
#: cost: the annotator stands objects upright, and a handle lying flat beside its mount hugs
#: the plate's edges nearly as well as the standing one hugs its own (measured 0.85 of it).
REST_MARGIN = 0.7
#: Resting poses whose up direction (object frame) is within this angle count as one (same yaw family).
SAME_REST_RAD = math.radians(10.0)


@dataclass(frozen=True)
class Support:
    """Where an object is put down: ``point`` (3,) on the support plane (world), the plane's
    ``normal`` (3,, toward the side the cameras see) and ``facing`` (3,): the world direction
    yaw 0 turns the model's first axis toward (e.g. the clicked camera)."""

    point: F64
    normal: F64
    facing: F64


@dataclass(frozen=True)
class Candidate:
    world_T_obj: F64
    cost_px: float  # mean truncated chamfer distance of the outline to the edges (px of the search's scale)
    rest: str  # "upright", "as placed" or "resting pose k"
    yaw_rad: float


@dataclass(frozen=True)
class CoarseResult:
    candidates: tuple[Candidate, ...]  # best first (another resting pose counted at its cost / REST_MARGIN)
    frames: tuple[int, ...]  # the frames they were scored over

    start: Candidate  # the first candidate (upright or as placed, yaw 0)

    @property
    def best(self) -> Candidate:
        return self.candidates[0]


def resting_rotations(mesh: Any, up_obj: F64, n_stable: int = N_STABLE) -> list[tuple[str, F64]]:
    """``(label, support_R_obj)``: rotations putting the model in a resting orientation, the
    support frame's ``z`` along the plane normal. Upright first (``up_obj`` along ``z``), then the
    most probable stable poses of the mesh that are not the same up to a turn about ``z``."""
    up = np.asarray(up_obj, dtype=np.float64) / np.linalg.norm(up_obj)
    out = [("upright", _rotation_onto_z(up))]
    seen = [up]
    if n_stable <= 0:
        return out
    try:
        transforms, probs = mesh.compute_stable_poses(n_samples=1)
    except Exception:  # a mesh trimesh cannot analyse (open, degenerate) still stands upright
        return out
    for T, p in zip(transforms, probs, strict=False):
        if len(out) > n_stable or p < MIN_STABLE_PROBABILITY:
            break
        R = np.asarray(T, dtype=np.float64)[:3, :3]
        u = R.T @ np.array([0.0, 0.0, 1.0])  # the object-frame direction that points up at rest
        if any(math.acos(min(1.0, float(u @ s))) < SAME_REST_RAD for s in seen):
            continue
        seen.append(u)
        out.append((f"resting pose {len(out)}", R))
    return out


def _rotation_onto_z(u: F64) -> F64:
    """A rotation taking the unit vector ``u`` onto ``z``."""
    z = np.array([0.0, 0.0, 1.0])
    a = np.cross(u, z)
    s, c = float(np.linalg.norm(a)), float(u @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = a / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def support_frame(support: Support) -> F64:
    """``world_R_support``: ``z`` along the normal, ``x`` toward ``facing`` in the plane."""
    n = np.asarray(support.normal, dtype=np.float64) / np.linalg.norm(support.normal)
    f = np.asarray(support.facing, dtype=np.float64) - n * float(np.dot(support.facing, n))
    if np.linalg.norm(f) < 1e-9:
        f = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    f /= np.linalg.norm(f)
    return np.stack([f, np.cross(n, f), n], axis=1)


def standing_pose(vertices: F64, world_R_obj: F64, support: Support) -> F64:
    """``world_T_obj`` with rotation ``world_R_obj``, its lowest point on the support plane and
    the centre of its footprint (the vertices within 1 mm of the lowest) on ``support.point``."""
    n = np.asarray(support.normal, dtype=np.float64) / np.linalg.norm(support.normal)
    v = vertices @ world_R_obj.T
    h = v @ n
    foot = v[h <= h.min() + 1e-3].mean(axis=0)
    p = np.asarray(support.point, dtype=np.float64)
    return make_T(world_R_obj, p - foot + n * (float(np.dot(foot, n)) - float(h.min())))


def yaw_turns(symmetry: Any, axis_obj: F64, yaw_steps: int) -> list[float]:
    """The yaws (radians) worth trying about the object-frame ``axis_obj``: none but 0 when the
    model is continuously symmetric about it, one period of its discrete symmetry about it
    otherwise (a T-handle turned half a turn about its post looks the same), ``2 pi / yaw_steps`` apart."""
    a = np.asarray(axis_obj, dtype=np.float64) / np.linalg.norm(axis_obj)
    if symmetry is not None and any(abs(float(np.dot(c, a))) > 0.999 for c in symmetry.continuous):
        return [0.0]
    fold = 1
    if symmetry is not None:
        fold = max(1, sum(1 for R in symmetry.discrete if float(np.dot(np.asarray(R) @ a, a)) > 0.999))
    n = max(1, yaw_steps // fold)
    return [2 * math.pi * k / (n * fold) for k in range(n)]


def candidate_poses(
    mesh: Any,
    up_obj: F64,
    support: Support,
    yaw_steps: int = YAW_STEPS,
    n_stable: int = N_STABLE,
    start: F64 | None = None,
    symmetry: Any = None,
) -> list[tuple[str, float, F64]]:
    """``(rest, yaw, world_T_obj)`` of every resting orientation turned by each yaw step about
    the support normal (:func:`yaw_turns`: one period of the model's ``symmetry`` about it).
    ``start`` (a pose already put on the support, e.g. at a tag's mount offset): its own
    orientation comes first ("as placed", turned about the normal through its foot, yaw 0 being
    ``start`` itself) and stands for upright."""
    W = support_frame(support)
    n = W[:, 2]
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    out = []
    rests = resting_rotations(mesh, up_obj, n_stable)
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        v = verts @ start[:3, :3].T + start[:3, 3]
        h = v @ n
        foot = v[h <= h.min() + 1e-3].mean(axis=0)
        for yaw in yaw_turns(symmetry, start[:3, :3].T @ n, yaw_steps):
            R = rotvec_to_matrix(n * yaw)
            T = make_T(R @ start[:3, :3], R @ (start[:3, 3] - foot) + foot)
            lift = h.min() - float(((verts @ T[:3, :3].T + T[:3, 3]) @ n).min())  # its lowest point stays as high
            T[:3, 3] += lift * n
            out.append(("as placed", yaw, T))
        rests = rests[1:]  # the start's own orientation replaces upright
    for rest, R_rest in rests:
        for yaw in yaw_turns(symmetry, R_rest.T @ np.array([0.0, 0.0, 1.0]), yaw_steps):
            c, s = math.cos(yaw), math.sin(yaw)
            Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            out.append((rest, yaw, standing_pose(verts, W @ Rz @ R_rest, support)))
    return out


def outline_cost(problem: Problem, T: F64, scale: float = COARSE_SCALE) -> float:
    """Mean over the frames of the truncated oriented chamfer distance (px of ``scale``) of the
    outline rendered at ``T`` to the image edges; a frame without outline costs the truncation."""
    obs = {id(o[0]): o for o in problem.observations(T, scale)}
    costs = []
    for f in problem.frames:
        o = obs.get(id(f))
        if o is None:
            costs.append(CHAMFER_TRUNCATE_PX)
            continue
        _, pts_obj, normals, cam, s, _ = o
        dt = chamfer_map(problem, f, s, cam)
        cam_T_obj = invert_T(f.world_T_cam) @ T
        uv, ok = cam.project_valid(pts_obj @ cam_T_obj[:3, :3].T + cam_T_obj[:3, 3])
        uv = uv - np.asarray(f.maps[s].origin, dtype=np.float64)
        h, w = dt.shape[1:]
        inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        ui = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
        vi = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
        bins = np.rint(np.mod(np.arctan2(normals[:, 1], normals[:, 0]), np.pi) / np.pi * N_BINS).astype(int) % N_BINS
        costs.append(float(np.where(inside, dt[bins, vi, ui], CHAMFER_TRUNCATE_PX).mean()))
    return float(np.mean(costs)) if costs else math.inf


def coarse_search(
    refiner: Any,
    object_id: int,
    support: Support,
    *,
    frames: list[int] | None = None,
    yaw_steps: int = YAW_STEPS,
    n_stable: int = N_STABLE,
    start: F64 | None = None,
) -> CoarseResult:
    """Every resting orientation and yaw of object ``object_id`` (a
    :class:`~vispose.project.refine.ProjectRefiner`'s) standing at ``support`` (``start``: see
    :func:`candidate_poses`), scored over ``frames`` (default: :data:`COARSE_FRAMES` spread
    frames where the first candidate is in view), best first. The project is not changed."""
    inst = refiner.project.instance(object_id)
    info = refiner.inputs.model_info(inst.model)
    up = np.asarray(info.up, dtype=np.float64)
    poses = candidate_poses(refiner.mesh(inst.model), up, support, yaw_steps, n_stable, start, info.symmetry)
    chosen = list(frames) if frames is not None else refiner.frames_for(object_id, COARSE_FRAMES, poses[0][2])
    if not chosen:
        raise VisposeError(
            f"object #{object_id} ({inst.name}) is not fully in view in any posed frame",
            hint="click nearer the middle of a frame that shows all of it",
        )
    problem = refiner._problem(object_id, chosen, [T for _, _, T in poses])
    scored = [Candidate(T, outline_cost(problem, T), rest, yaw) for rest, yaw, T in poses]
    first = scored[0]
    ranked = sorted(scored, key=lambda c: c.cost_px if c.rest == first.rest else c.cost_px / REST_MARGIN)
    return CoarseResult(tuple(ranked), tuple(chosen), first)


__all__ = [
    "COARSE_FRAMES",
    "YAW_STEPS",
    "Candidate",
    "CoarseResult",
    "Support",
    "candidate_poses",
    "coarse_search",
    "outline_cost",
    "resting_rotations",
    "standing_pose",
    "support_frame",
    "yaw_turns",
]
