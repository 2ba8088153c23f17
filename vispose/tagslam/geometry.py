"""Per-tag geometry: undistortion for IPPE, both IPPE solutions, reprojection in raw pixels.

All projection goes through :mod:`vispose.camera` (``camera.project``); this module only adds
the undistortion OpenCV's IPPE needs and batched scoring helpers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.camera import EUCM, CameraModel, DoubleSphere, KannalaBrandt, Pinhole
from vispose.robust import huber_weight
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import make_T, rotvec_to_matrix
from vispose.typing import F64, assert_never

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def normalized_image_points(camera: CameraModel, pixels_uv: F64) -> tuple[F64, NDArray[np.bool_]]:
    """Undistorted normalized coordinates ``(N, 2)`` (x/z, y/z) of raw pixels ``(N, 2)``, and validity.

    The one dispatch on the camera model: ``cv2.fisheye.undistortPoints`` for Kannala-Brandt,
    ``cv2.undistortPoints`` for a radtan pinhole; any other model through ``camera.unproject``.
    A point is valid when it re-projects to its pixel within 0.01 px and lies in front of the camera.
    """
    uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    K = camera.K
    match camera:
        case KannalaBrandt():
            D = np.asarray(camera.distortion, dtype=np.float64).reshape(4, 1)
            xy = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=_CRITERIA).reshape(-1, 2)
        case Pinhole():
            D = np.asarray(camera.distortion, dtype=np.float64)
            xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=_CRITERIA).reshape(-1, 2)
        case DoubleSphere() | EUCM():
            rays, _ok = camera.unproject_valid(uv)
            z = np.where(rays[:, 2] > 1e-9, rays[:, 2], np.nan)
            xy = rays[:, :2] / z[:, None]
        case _:
            assert_never(camera)
    points = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    back, in_fov = camera.project_valid(points)
    valid = np.all(np.isfinite(xy), axis=1) & in_fov & (np.linalg.norm(back - uv, axis=1) < 1e-2)
    return np.where(np.isfinite(xy), xy, 0.0), valid


_EYE3 = np.eye(3)


def ippe_solutions(xy_norm: F64, size: float) -> list[F64]:
    """Both IPPE_SQUARE solutions ``cam_T_tag`` (4, 4) for normalized corners ``(4, 2)``
    (those with the tag in front of the camera)."""
    obj = tag_corners_tag(size)
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj, xy_norm.reshape(4, 1, 2), _EYE3, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
    except cv2.error:
        return []
    out = []
    for rv, tv in zip(rvecs[:n], tvecs[:n]):
        t = np.asarray(tv, dtype=np.float64).ravel()
        if t[2] > 0:
            T = np.eye(4)
            T[:3, :3] = cv2.Rodrigues(rv)[0]
            T[:3, 3] = t
            out.append(T)
    return out


def project_corners(camera: CameraModel, cam_T_tag: F64, size: Any) -> tuple[F64, NDArray[np.bool_]]:
    """Pixels ``(..., 4, 2)`` of tag corners for poses ``(..., 4, 4)`` and whether all 4 are valid.

    ``size`` is a scalar or an array broadcasting against the poses' batch shape.
    """
    T = np.asarray(cam_T_tag, dtype=np.float64)
    sizes = np.asarray(size, dtype=np.float64)[..., None, None]
    corners = tag_corners_tag(1.0) * sizes  # (..., 4, 3)
    pts = corners @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]
    uv, ok = camera.project_valid(pts.reshape(-1, 3))
    shape = pts.shape[:-1]
    return uv.reshape(*shape, 2), np.all(ok.reshape(shape), axis=-1)


def corner_rms(camera: CameraModel, cam_T_tag: F64, size: Any, corners_uv: F64, invalid: float = 1e6) -> F64:
    """RMS reprojection error (px) of corners ``(..., 4, 2)`` under poses ``(..., 4, 4)``.

    Poses that put a corner outside the model's field of view score ``invalid``.
    """
    uv, ok = project_corners(camera, cam_T_tag, size)
    return _rms(uv, ok, corners_uv, invalid)


def points_rms(camera: CameraModel, points_cam: F64, corners_uv: F64, invalid: float = 1e6) -> F64:
    """:func:`corner_rms` of tag corners given as points ``(..., 4, 3)`` in the camera frame (a
    caller scoring many poses on the same world points forms them once per pose, not per tag)."""
    pts = np.asarray(points_cam, dtype=np.float64)
    uv, ok = camera.project_valid(pts.reshape(-1, 3))
    shape = pts.shape[:-1]
    return _rms(uv.reshape(*shape, 2), np.all(ok.reshape(shape), axis=-1), corners_uv, invalid)


def _rms(uv: F64, ok: NDArray[np.bool_], corners_uv: F64, invalid: float) -> F64:
    err = np.sqrt(np.mean(np.sum((uv - corners_uv) ** 2, axis=-1), axis=-1))
    return np.where(ok & np.isfinite(err), err, invalid)


def _step_T(delta: F64) -> F64:
    """``(K, 4, 4)`` Gauss-Newton steps for twists ``(K, 6)`` (rotation vector first): the rotation
    of :func:`vispose.transforms.rotvec_to_matrix`, the translation added directly. A twist that
    is not finite gives a NaN step, as a diverged solve should (the callers reject that pose)."""
    ok = np.logical_and.reduce(np.isfinite(delta), axis=1)
    if ok.all():
        return make_T(rotvec_to_matrix(delta[:, :3]), delta[:, 3:])
    T = make_T(rotvec_to_matrix(np.where(ok[:, None], delta[:, :3], 0.0)), delta[:, 3:])
    T[~ok, :3] = np.nan
    return T


def refine_pose(
    residual: Any,
    T0: F64,
    *,
    iterations: int = 8,
    huber_px: float = 2.0,
    step: float = 1e-6,
) -> F64:
    """Gauss-Newton with Huber weights on a left perturbation ``T = exp(delta) T0``.

    ``residual(T (K, 4, 4)) -> (K, R)`` evaluates R pixel residuals for a batch of poses (the
    batch holds the current pose and its 6 numerical-derivative perturbations, so every
    iteration is one vectorized call). Returns the refined ``(4, 4)``.
    """
    T = np.asarray(T0, dtype=np.float64).copy()
    perturb = _step_T(np.eye(6) * step)
    for _ in range(iterations):
        batch = np.concatenate([T[None], perturb @ T[None]], axis=0)
        r_all = residual(batch)
        r0 = r_all[0]
        if not np.all(np.isfinite(r_all)):
            break
        J = (r_all[1:] - r0).T / step  # (R, 6)
        w = huber_weight(r0, huber_px)
        H = J.T @ (J * w[:, None]) + 1e-9 * np.eye(6)
        g = J.T @ (w * r0)
        try:
            delta = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        T = _step_T(delta[None])[0] @ T
        if np.linalg.norm(delta) < 1e-10:
            break
    return T


def refine_camera_poses(
    camera: CameraModel,
    world_T_cam: F64,
    points_world: F64,
    pixels_uv: F64,
    weight: F64,
    *,
    iterations: int = 6,
    huber_px: float = 2.0,
    step: float = 1e-6,
) -> F64:
    """Batched Gauss-Newton (Huber) of F camera poses ``(F, 4, 4)`` on their own points.

    ``points_world`` ``(F, N, 3)``, ``pixels_uv`` ``(F, N, 2)``, ``weight`` ``(F, N)`` (0 for
    padding or outliers): :func:`refine_rig_poses` of a rig of one camera, ``rig_T_cam = I``."""
    F = len(world_T_cam)
    eye = np.broadcast_to(np.eye(4), (F, 1, 4, 4))
    pts, uv, w = (np.asarray(a)[:, None] for a in (points_world, pixels_uv, weight))
    return refine_rig_poses([camera], world_T_cam, eye, pts, uv, w, iterations=iterations, huber_px=huber_px, step=step)


def refine_rig_poses(
    cameras: Sequence[CameraModel],
    world_T_rig: F64,
    rig_T_cam: F64,
    points_world: F64,
    pixels_uv: F64,
    weight: F64,
    *,
    iterations: int = 6,
    huber_px: float = 2.0,
    step: float = 1e-6,
) -> F64:
    """Batched Gauss-Newton (Huber) of F rig poses ``(F, 4, 4)`` on the points their C cameras see.

    ``rig_T_cam`` ``(F, C, 4, 4)`` (held), ``points_world`` ``(F, C, N, 3)``, ``pixels_uv``
    ``(F, C, N, 2)``, ``weight`` ``(F, C, N)`` (0 for padding or outliers). Residuals are
    raw-pixel reprojection errors through each camera's ``project``; the left perturbation
    ``world_T_rig = exp(delta) world_T_rig`` with numerical Jacobians, all poses and all 7
    evaluations per iteration in one projection call per camera.
    """
    T = np.array(world_T_rig, dtype=np.float64, copy=True)
    F, C, N = points_world.shape[:3]
    if F == 0:
        return T
    perturb = _step_T(np.concatenate([np.zeros((1, 6)), np.eye(6) * step]))  # (7, 4, 4)
    w_xy = np.repeat(np.asarray(weight, dtype=np.float64).reshape(F, C * N), 2, axis=1)  # (F, 2CN)
    for _ in range(iterations):
        batch = (perturb[None] @ T[:, None])[:, :, None] @ np.asarray(rig_T_cam)[:, None]  # (F, 7, C, 4, 4)
        R = np.swapaxes(batch[..., :3, :3], -1, -2)  # cam_R_world
        t = -np.einsum("fkcij,fkcj->fkci", R, batch[..., :3, 3])
        pts = points_world[:, None] @ np.swapaxes(R, -1, -2) + t[..., None, :]  # (F, 7, C, N, 3)
        proj = np.stack(
            [cam.project(pts[:, :, c].reshape(-1, 3)).reshape(F, 7, N, 2) for c, cam in enumerate(cameras)], 2
        )
        r = (proj - pixels_uv[:, None]).reshape(F, 7, 2 * C * N)
        r0 = r[:, 0]
        J = np.swapaxes(r[:, 1:] - r0[:, None], 1, 2) / step  # (F, 2CN, 6)
        finite = np.isfinite(r0)
        w = np.where(finite, w_xy * huber_weight(r0, huber_px), 0.0)
        r0 = np.where(finite, r0, 0.0)
        J = np.where(np.isfinite(J), J, 0.0)
        Jw = J * w[..., None]
        H = np.swapaxes(Jw, 1, 2) @ J + 1e-9 * np.eye(6)
        g = (np.swapaxes(Jw, 1, 2) @ r0[..., None])[..., 0]
        delta = -np.linalg.solve(H, g[..., None])[..., 0]
        T = _step_T(np.asarray(delta, dtype=np.float64)) @ T
        if np.max(np.abs(delta)) < 1e-10:
            break
    return T


__all__ = [
    "corner_rms",
    "ippe_solutions",
    "normalized_image_points",
    "points_rms",
    "project_corners",
    "refine_camera_poses",
    "refine_pose",
    "refine_rig_poses",
]
