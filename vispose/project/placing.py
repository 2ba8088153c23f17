"""Placing an object: from clicked correspondences, on a tag it is mounted on, or at a pixel.

Pure numpy (no GL, no widgets): the annotator, ``vispose project place`` and the demo call
these. Every pose is ``world_T_obj``; camera poses (``world_T_cam``) are known and fixed, and
every projection goes through the project's camera model (:meth:`CameraModel.project`).

* :func:`solve_from_clicks`: the least-squares pose that best projects model points onto the
  pixels clicked for them, over every clicked frame at once (``clicks.csv``: ``image,u,v,
  x_obj,y_obj,z_obj``), with each click's residual.
* :func:`place_on_tags`: the pose at a known offset ``tag_T_obj`` from one tag, or the rigid
  fit over several tags' corners (how the demo places each handle from its mount plate).
* :func:`place_at_pixel`: on the ray under a pixel, at the depth of the nearest tag's plane,
  standing upright on that plane.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vispose.errors import VisposeError
from vispose.io_utils import read_csv_table
from vispose.transforms import (
    MAX_TRANSLATION_M,
    invert_T,
    make_T,
    matrix_to_rotvec,
    pose7_to_T,
    rigid_fit,
    rotvec_to_matrix,
    transform_points,
)
from vispose.typing import F64, Mask

#: Pixel residual scale of the robust (Cauchy) loss of the click solve: a mis-click far beyond
#: this hardly pulls the pose, and shows as a large residual of its own.
CLICK_LOSS_SCALE_PX = 2.0

#: The most clicks one solve takes: a person clicks tens, and each click costs a projection per
#: solver step (2,000 consistent clicks solve in 1.7 s on one core, 10,000 in 7.7 s; 2,000
#: random ones in 10 s).
MAX_CLICKS = 2_000

#: Model points whose spread across (or off) a line is below this fraction of their extent
#: are collinear: the rotation about that line is not determined.
COLLINEAR_RATIO = 1e-3

#: The smallest spread (metres) of clicked model points that can determine a pose.
MIN_POINT_SPREAD_M = 1e-6

#: SQPnP refuses (asserts on) image points whose variance in normalised coordinates is below
#: 1e-5; frames with less spread than this margin give no starting pose.
MIN_RAY_VARIANCE = 1e-4


# ------------------------------------------------------------------------------ correspondences


@dataclass(frozen=True)
class Click:
    """A model point ``point_obj`` (3,) metres seen at pixel ``pixel_uv`` (2,) in image ``image``."""

    image: str
    pixel_uv: F64
    point_obj: F64


@dataclass(frozen=True)
class ClickFit:
    """The solved ``world_T_obj`` and each click's reprojection residual (pixels, NaN where the
    point falls outside the camera's field of view)."""

    world_T_obj: F64
    residuals_px: F64
    clicks: tuple[Click, ...]

    @property
    def rms_px(self) -> float:
        r = self.residuals_px[np.isfinite(self.residuals_px)]
        return float(np.sqrt(np.mean(r * r))) if len(r) else math.inf


def load_clicks_csv(path: str | Path) -> list[Click]:
    """Rows ``image,u,v,x_obj,y_obj,z_obj`` (the image's file name, the pixel, the model point in metres)."""
    cols = ("image", "u", "v", "x_obj", "y_obj", "z_obj")
    _, rows = read_csv_table(path, "clicks file", required=cols)
    if len(rows) > MAX_CLICKS:
        raise VisposeError(f"{len(rows)} clicks, more than {MAX_CLICKS}", path=path, hint=_TOO_MANY_HINT)
    out = []
    for lineno, row in rows:
        try:
            vals = [float(row[c]) for c in cols[1:]]
        except ValueError:
            raise VisposeError("u, v, x_obj, y_obj, z_obj must be numbers", path=path, line=lineno) from None
        if not all(math.isfinite(v) for v in vals):
            raise VisposeError("values must be finite", path=path, line=lineno)
        if max(abs(v) for v in vals[2:]) > MAX_TRANSLATION_M:
            raise VisposeError(
                f"model point ({', '.join(f'{v:g}' for v in vals[2:])}) is beyond {MAX_TRANSLATION_M:g} m",
                path=path,
                line=lineno,
                hint="x_obj, y_obj, z_obj are metres in the model's frame",
            )
        if not row["image"]:
            raise VisposeError("row has no image name", path=path, line=lineno)
        out.append(Click(row["image"], np.array(vals[:2]), np.array(vals[2:])))
    if not out:
        raise VisposeError("clicks file has no rows", path=path, hint="write rows image,u,v,x_obj,y_obj,z_obj")
    return out


_TOO_MANY_HINT = "a pose needs a few clicks in a few frames; keep the best ones"


def _spread(points: F64) -> F64:
    """Singular values (descending) of ``points`` (N, D) about their mean, over sqrt(N): the
    RMS spread along each principal axis."""
    centred = points - points.mean(axis=0)
    return np.asarray(np.linalg.svd(centred, compute_uv=False), dtype=np.float64) / math.sqrt(len(points))


def _check_clicks(camera: Any, clicks: Sequence[Click]) -> None:
    """Refuse what no solve can use: too many clicks, pixels outside the image, model points
    beyond :data:`MAX_TRANSLATION_M`, or model points that are one point or on one line (the
    pose is then not determined)."""
    if len(clicks) > MAX_CLICKS:
        raise VisposeError(f"{len(clicks)} clicks, more than {MAX_CLICKS}", hint=_TOO_MANY_HINT)
    uv = np.array([c.pixel_uv for c in clicks], dtype=np.float64)
    pts = np.array([c.point_obj for c in clicks], dtype=np.float64)
    outside = ~(np.all(np.isfinite(uv), axis=1) & camera.in_image(np.nan_to_num(uv, posinf=-1e9, neginf=-1e9)))
    if outside.any():
        k = int(np.argmax(outside))
        raise VisposeError(
            f"click {k + 1} ({clicks[k].image}) at pixel ({uv[k, 0]:g}, {uv[k, 1]:g}) is outside the "
            f"{camera.width}x{camera.height} image",
            hint="click inside the image; u, v are pixels (centres at integers)",
        )
    far = ~np.all(np.isfinite(pts) & (np.abs(pts) <= MAX_TRANSLATION_M), axis=1)
    if far.any():
        k = int(np.argmax(far))
        raise VisposeError(f"click {k + 1} ({clicks[k].image}): model point beyond {MAX_TRANSLATION_M:g} m")
    s = _spread(pts)
    if s[0] < MIN_POINT_SPREAD_M:
        raise VisposeError(
            f"the {len(clicks)} clicked model points are one point: the pose is not determined",
            hint="click at least 3 different points of the model, not on one line",
        )
    if s[1] < COLLINEAR_RATIO * s[0]:
        raise VisposeError(
            f"the {len(clicks)} clicked model points lie on one line: the turn about it is not determined",
            hint="click at least one more point of the model off that line",
        )


def _project_world(camera: Any, cam_T_world: F64, points_world: F64) -> tuple[F64, Mask]:
    uv, ok = camera.project_valid(points_world @ cam_T_world[:3, :3].T + cam_T_world[:3, 3])
    return np.asarray(uv, dtype=np.float64), np.asarray(ok, dtype=bool)


def _pnp_candidates(camera: Any, clicks: Sequence[Click], world_T_cam: Mapping[str, F64]) -> list[F64]:
    """Starting poses: a perspective-n-point solve in each frame with >= 4 clicks, on the
    clicks' rays (normalised image coordinates of the unprojected pixels)."""
    import cv2

    out = []
    by_image: dict[str, list[Click]] = {}
    for c in clicks:
        by_image.setdefault(c.image, []).append(c)
    for image, cs in by_image.items():
        if len(cs) < 4:
            continue
        rays, ok = camera.unproject_valid(np.array([c.pixel_uv for c in cs]))
        keep = ok & (rays[:, 2] > 0.1)
        if keep.sum() < 4:
            continue
        img_pts = (rays[keep, :2] / rays[keep, 2:3]).astype(np.float64)
        obj_pts = np.array([c.point_obj for c in cs])[keep]
        spread = _spread(obj_pts)
        if float(np.sum(_spread(img_pts) ** 2)) < MIN_RAY_VARIANCE or spread[1] < COLLINEAR_RATIO * spread[0]:
            continue  # the clicks of this frame cannot fix a pose on their own
        # PnP on the model points centred and scaled to unit spread (SQPnP's thresholds are
        # absolute), then back: cam = R (p - mean) / s + t'  <=>  cam * s = R p + (s t' - R mean)
        mean, scale = obj_pts.mean(axis=0), float(np.sqrt(np.sum(spread**2)))
        found, rvec, tvec = cv2.solvePnP((obj_pts - mean) / scale, img_pts, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
        if found:
            R = cv2.Rodrigues(rvec)[0]
            cam_T_obj = make_T(R, scale * tvec.reshape(3) - R @ mean)
            out.append(np.asarray(world_T_cam[image], dtype=np.float64) @ cam_T_obj)
    return out


def solve_from_clicks(
    camera: Any,
    clicks: Sequence[Click],
    world_T_cam: Mapping[str, F64],
    initial_world_T_obj: ArrayLike | None = None,
) -> ClickFit:
    """The ``world_T_obj`` minimising the (robust) squared pixel distances between each click
    and the projection of its model point, over every clicked frame (camera poses fixed). The
    camera poses may be in any frame: against a moving body's ``body_T_cam`` per image
    (:func:`vispose.project.bodies.body_T_cam`) the result is the object's ``body_T_obj``.

    Needs >= 4 clicks, of which >= 4 in one frame unless ``initial_world_T_obj`` is given."""
    from scipy.optimize import least_squares

    clicks = list(clicks)
    missing = sorted({c.image for c in clicks if c.image not in world_T_cam})
    if missing:
        raise VisposeError(
            f"no camera pose for clicked image(s) {', '.join(missing[:3])}", hint="click only in posed frames"
        )
    if len(clicks) < 4:
        raise VisposeError(f"need at least 4 clicks to place an object, got {len(clicks)}")
    _check_clicks(camera, clicks)
    starts = _pnp_candidates(camera, clicks, world_T_cam)
    if initial_world_T_obj is not None:
        starts.append(np.asarray(initial_world_T_obj, dtype=np.float64))
    if not starts:
        raise VisposeError(
            "cannot start the solve: no frame has 4 clicks in front of the camera, apart in the image, "
            "on model points off one line",
            hint="click at least 4 points in one frame, or start from the object's current pose",
        )
    cam_T_world = [invert_T(world_T_cam[c.image]) for c in clicks]
    Rs = np.stack([T[:3, :3] for T in cam_T_world])
    ts = np.stack([T[:3, 3] for T in cam_T_world])
    pts_obj = np.stack([c.point_obj for c in clicks])
    target = np.stack([c.pixel_uv for c in clicks])

    def pose_of(x: F64, T0: F64) -> F64:
        return make_T(rotvec_to_matrix(x[:3]) @ T0[:3, :3], T0[:3, 3] + x[3:])

    def residuals(x: F64, T0: F64) -> F64:
        T = pose_of(x, T0)
        pw = pts_obj @ T[:3, :3].T + T[:3, 3]
        pc = np.einsum("nij,nj->ni", Rs, pw) + ts
        uv, ok = camera.project_valid(pc)
        r = np.where(ok[:, None], uv - target, 1e3)
        return np.asarray(r, dtype=np.float64).ravel()

    best: tuple[float, F64] | None = None
    for T0 in starts:
        sol = least_squares(
            residuals, np.zeros(6), args=(T0,), loss="cauchy", f_scale=CLICK_LOSS_SCALE_PX, x_scale="jac"
        )
        if best is None or sol.cost < best[0]:
            best = (float(sol.cost), pose_of(sol.x, T0))
    assert best is not None
    T = best[1]
    per = []
    for c, cTw in zip(clicks, cam_T_world, strict=True):
        uv, ok = _project_world(camera, cTw, transform_points(T, c.point_obj[None]))
        per.append(float(np.linalg.norm(uv[0] - c.pixel_uv)) if ok[0] else math.nan)
    return ClickFit(T, np.array(per), tuple(clicks))


# ------------------------------------------------------------------------------ tags


def tag_corners_obj(tag_T_obj: F64, size: float) -> F64:
    """A tag's four corners (4, 3) in the frame of an object at ``tag_T_obj`` from it."""
    from vispose.tagslam.tag_model import tag_corners_tag

    return transform_points(invert_T(tag_T_obj), tag_corners_tag(float(size)))


def place_on_tags(
    tag_T_obj: Mapping[int, ArrayLike],
    world_T_tag: Mapping[int, ArrayLike],
    sizes: Mapping[int, float],
) -> tuple[F64, float]:
    """``(world_T_obj, residual_m)`` of an object mounted at ``tag_T_obj[t]`` from tags ``t``.

    With one tag this is ``world_T_tag @ tag_T_obj``; with several it is the rigid fit of all
    their corners (object-frame corners to world-frame corners), whose RMS corner distance is
    the residual. Only tags present in both mappings count."""
    from vispose.tagslam.tag_model import tag_corners_tag

    ids = [t for t in tag_T_obj if t in world_T_tag]
    if not ids:
        raise VisposeError(
            f"none of the tags {sorted(tag_T_obj)} is in the tag map", hint="check the tag id and the tag-SLAM map"
        )
    if len(ids) == 1:
        t = ids[0]
        return np.asarray(world_T_tag[t], dtype=np.float64) @ np.asarray(tag_T_obj[t], dtype=np.float64), 0.0
    src = np.concatenate([tag_corners_obj(np.asarray(tag_T_obj[t], dtype=np.float64), sizes[t]) for t in ids])
    dst = np.concatenate([transform_points(world_T_tag[t], tag_corners_tag(float(sizes[t]))) for t in ids])
    T = rigid_fit(src, dst)
    residual = float(np.sqrt(np.mean(np.sum((transform_points(T, src) - dst) ** 2, axis=1))))
    return T, residual


def parse_offset(text: str, what: str = "--offset") -> F64:
    """``tag_T_obj`` (4, 4) from ``x,y,z,qw,qx,qy,qz`` (metres, a unit quaternion)."""
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        vals = []
    if len(vals) != 7 or not all(math.isfinite(v) for v in vals):
        raise VisposeError(f"{what} must be 7 numbers x,y,z,qw,qx,qy,qz, got {text!r}", key=what)
    return pose7_to_T(np.array(vals))


@dataclass(frozen=True)
class TagMap:
    """Mapped tags: ``world_T_tag`` (4, 4) and black-border size (m) per tag id; the tags of
    moving bodies the map lists with their place on the body: ``body_tags[tag] = (body,
    body_T_tag)`` (sized in ``sizes`` too)."""

    world_T_tag: dict[int, F64]
    sizes: dict[int, float]
    body_tags: dict[int, tuple[str, F64]] = field(default_factory=dict)

    def on_body(self, body: str, world_T_body: F64) -> TagMap:
        """The map as seen in one frame where moving body ``body`` is at ``world_T_body``: its
        tags join the static ones at ``world_T_body @ body_T_tag``."""
        posed = {t: world_T_body @ T for t, (b, T) in self.body_tags.items() if b == body}
        return TagMap({**self.world_T_tag, **posed}, self.sizes, self.body_tags)

    def corners_world(self, tag_id: int) -> F64:
        from vispose.tagslam.tag_model import tag_corners_tag

        return transform_points(self.world_T_tag[tag_id], tag_corners_tag(self.sizes[tag_id]))


def load_tag_map(poses_path: str | Path) -> TagMap | None:
    """The tag map ``poses.yaml`` that ``vispose tagslam`` writes beside ``camera_poses.csv``
    (``poses_path``); None when there is none."""
    from vispose.tagslam.config import load_tags_config

    map_file = Path(poses_path).parent / "poses.yaml"
    if not map_file.is_file():
        return None
    cfg = load_tags_config(map_file)
    poses: dict[int, F64] = {}
    sizes: dict[int, float] = {}
    for tag, known in cfg.known.items():
        size = cfg.sizes.get(tag, cfg.default_size)
        if size is not None:
            poses[int(tag)] = np.asarray(known.world_T_tag, dtype=np.float64)
            sizes[int(tag)] = float(size)
    body_tags: dict[int, tuple[str, F64]] = {}
    for tag, (body, prior) in cfg.moving.items():  # a moving body's tags, placed on it
        size = cfg.sizes.get(tag, cfg.default_size)
        if prior is not None and size is not None:
            body_tags[int(tag)] = (body, np.asarray(prior.T, dtype=np.float64))
            sizes[int(tag)] = float(size)
    return TagMap(poses, sizes, body_tags)


# ------------------------------------------------------------------------------ at a pixel


def upright_rotation(world_up: F64, up_obj: F64, facing_world: F64) -> F64:
    """``world_R_obj`` turning the model axis ``up_obj`` onto ``world_up``, with the model's
    first axis orthogonal to it as close as possible to ``facing_world`` (e.g. toward the camera)."""
    up = np.asarray(world_up, dtype=np.float64) / np.linalg.norm(world_up)
    u_obj = np.asarray(up_obj, dtype=np.float64) / np.linalg.norm(up_obj)
    # an object-frame basis (a, b, u_obj) and a world basis (f, g, up): R maps one onto the other
    a = np.cross(u_obj, [0.0, 0.0, 1.0]) if abs(u_obj[2]) < 0.9 else np.cross(u_obj, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u_obj, a)
    f = np.asarray(facing_world, dtype=np.float64) - up * float(np.dot(facing_world, up))
    if np.linalg.norm(f) < 1e-9:
        f = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    f /= np.linalg.norm(f)
    g = np.cross(up, f)
    obj_basis = np.stack([a, b, u_obj], axis=1)
    world_basis = np.stack([f, g, up], axis=1)
    return np.asarray(world_basis @ obj_basis.T, dtype=np.float64)


def place_at_pixel(
    camera: Any,
    world_T_cam: ArrayLike,
    pixel_uv: ArrayLike,
    tags: TagMap | None,
    *,
    up_obj: ArrayLike = (0.0, 1.0, 0.0),
    base_obj: float = 0.0,
    fallback_depth: float = 0.5,
) -> tuple[F64, int | None]:
    """``(world_T_obj, tag_id)`` for an object dropped at ``pixel_uv``.

    The point is where the ray under the pixel meets the plane of the nearest mapped tag (the
    one whose projected centre is closest to the pixel, among those in front of the camera);
    the model stands on that plane (``up_obj`` along the side of the plane facing the camera,
    ``base_obj``: the lowest model coordinate along ``up_obj``, so the base touches the plane),
    facing the camera. Without a usable tag: ``fallback_depth`` metres along the ray, upright
    against the image's up direction; ``tag_id`` is then None."""
    world_T_cam = np.asarray(world_T_cam, dtype=np.float64)
    ray_cam, ok = camera.unproject_valid(np.asarray(pixel_uv, dtype=np.float64).reshape(1, 2))
    if not ok[0]:
        raise VisposeError("that pixel is outside the camera's field of view", hint="click inside the image circle")
    ray = world_T_cam[:3, :3] @ (ray_cam[0] / np.linalg.norm(ray_cam[0]))
    eye = world_T_cam[:3, 3]
    best: tuple[float, int, F64, F64] | None = None
    if tags is not None:
        cam_T_world = invert_T(world_T_cam)
        for tag, T_tag in tags.world_T_tag.items():
            centre = T_tag[:3, 3]
            uv, vis = _project_world(camera, cam_T_world, centre[None])
            if not vis[0]:
                continue
            normal = T_tag[:3, 2]
            denom = float(np.dot(normal, ray))
            if abs(denom) < 1e-3:
                continue
            s = float(np.dot(normal, centre - eye)) / denom
            if s <= 0:
                continue
            d = float(np.linalg.norm(uv[0] - np.asarray(pixel_uv, dtype=np.float64).reshape(2)))
            if best is None or d < best[0]:
                best = (d, tag, eye + s * ray, normal)
    toward_cam = -ray
    if best is None:
        world_up = -world_T_cam[:3, 1]  # image up (OpenCV y points down)
        point = eye + fallback_depth * ray
        tag_id = None
    else:
        _, tag_id, point, normal = best
        world_up = normal if float(np.dot(normal, toward_cam)) > 0 else -normal
    R = upright_rotation(world_up, np.asarray(up_obj, dtype=np.float64), toward_cam)
    origin = point - float(base_obj) * world_up  # the base (lowest point along up) on the plane
    return make_T(R, origin), tag_id


def pose_change(T_before: ArrayLike, T_after: ArrayLike) -> tuple[float, float]:
    """``(translation m, rotation rad)`` between two ``world_T_obj``."""
    a, b = np.asarray(T_before, dtype=np.float64), np.asarray(T_after, dtype=np.float64)
    dR = a[:3, :3].T @ b[:3, :3]
    return float(np.linalg.norm(b[:3, 3] - a[:3, 3])), float(np.linalg.norm(matrix_to_rotvec(dR)))


__all__ = [
    "CLICK_LOSS_SCALE_PX",
    "MAX_CLICKS",
    "Click",
    "ClickFit",
    "TagMap",
    "load_clicks_csv",
    "load_tag_map",
    "parse_offset",
    "place_at_pixel",
    "place_on_tags",
    "pose_change",
    "solve_from_clicks",
    "tag_corners_obj",
    "upright_rotation",
]
