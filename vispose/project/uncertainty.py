"""How well a label's pose is held: the 1-sigma uncertainty of ``world_T_obj`` from the
Jacobian of the fit that gave it, and the tag-SLAM camera-pose sigmas where known.

A pose fit minimises pixel residuals ``r(x)`` over a small change ``x = (w, t)`` of the pose (a
world-frame rotation vector ``w`` about the object's centre, the centre's world translation
``t``, metres). To first order its covariance is the sandwich

    Cov(x) = (J^T J)^-1 J^T (s^2 I + sum_f Jc_f C_f Jc_f^T) J (J^T J)^-1,

``J`` the residuals' Jacobian, ``s`` the pixel noise, ``C_f`` frame ``f``'s camera-pose
covariance and ``Jc_f`` the residuals' Jacobian with respect to that camera's pose. Moving the
camera by ``(w_c, t_c)`` (about its centre ``c``) moves what it sees as moving each point ``p``
by ``-(t_c + w_c x (p - c))``, so ``Jc_f = -[(p - c) x g, g]`` where ``g = dr/dp`` (world).

* :func:`click_uncertainty`: the click solve (:func:`vispose.project.placing.solve_from_clicks`);
  ``s`` is the clicks' residual RMS (over ``2N - 6`` degrees of freedom), never below
  :data:`CLICK_SIGMA_PX` (what a careful click is worth: four clicks leave two degrees of
  freedom, too few to trust a smaller RMS);
* :func:`fit_uncertainty`: any Jacobian and residual scale, e.g. the outline fit of refine
  (:func:`edge_uncertainty`).

Camera sigmas come from tag SLAM's ``quality.csv`` (``position_sigma_m``, ``rotation_sigma_deg``:
the square roots of the traces of each frame's marginal position and rotation covariances). The
file keeps no full covariance, so each is spread evenly over the three axes and the
position-rotation correlation is left out; frames without them (no quality file, or the
columns empty) count as exact camera poses, and :attr:`PoseUncertainty.camera_sigmas` says so.

What counts as good: :data:`DEPTH_WARN_M` along the viewing ray (a handle's depth error that
still shows in other frames, see the consistency figure).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vispose.transforms import invert_T
from vispose.typing import F64

#: The pixel accuracy of a click (1 sigma): a smaller residual RMS is not trusted.
CLICK_SIGMA_PX = 1.0
#: Outline points closer than this (pixels) share their edge errors (the blur, the rendered
#: boundary's pixel grid, shading along a limb): each counts as spacing / this of an independent
#: point. Calibrated on refines of synthetic sequences (docs/annotating.md): with 3 px the true
#: errors were 1.1-2x the sigma.
EDGE_CORRELATION_PX = 10.0
#: The outline fit's residual sigma is never taken below this (pixels).
EDGE_SIGMA_PX = 0.3
#: The outline fit's uncertainty matches outline points within this many pixels.
EDGE_RADIUS_PX = 3.0
#: Depth is weakly held when the 1-sigma error along the viewing ray exceeds this (metres).
DEPTH_WARN_M = 0.005
#: The translation (metres, 1 sigma, 3-D) and rotation (radians) of a well-held label.
GOOD_TRANSLATION_M = 0.005
GOOD_ROTATION_RAD = math.radians(2.0)


@dataclass(frozen=True)
class PoseUncertainty:
    """The covariance (6, 6) of a small change ``(w, t)`` of ``world_T_obj`` (rotation vector
    about ``centre_world`` in the world frame, radians; the centre's translation, metres), and
    the viewing ray (world, unit) from the camera of the reference frame ``frame``. Of an
    object mounted on a moving body it is of ``body_T_obj``: the centre, the ray and the
    covariance are then in the body's frame (:func:`vispose.project.bodies.on_body` gives one frame's world one)."""

    cov: F64
    centre_world: F64
    ray_world: F64
    frame: str
    pixel_sigma: float
    source: str  # "clicks" or "edges"
    camera_sigmas: bool  # camera-pose sigmas were included

    @property
    def sigma_t_m(self) -> float:
        """The centre's 3-D position error (metres, RMS: the root of the trace)."""
        return float(math.sqrt(max(np.trace(self.cov[3:, 3:]), 0.0)))

    @property
    def sigma_ray_m(self) -> float:
        """The centre's error along the reference frame's viewing ray (metres)."""
        return self.sigma_along(self.ray_world)

    def sigma_along(self, direction: F64) -> float:
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        return float(math.sqrt(max(float(d @ self.cov[3:, 3:] @ d), 0.0)))

    @property
    def sigma_rot_rad(self) -> float:
        """The rotation error (radians, RMS angle: the root of the trace)."""
        return float(math.sqrt(max(np.trace(self.cov[:3, :3]), 0.0)))

    @property
    def depth_weak(self) -> bool:
        return not self.sigma_ray_m <= DEPTH_WARN_M

    @property
    def good(self) -> bool:
        return self.sigma_t_m <= GOOD_TRANSLATION_M and self.sigma_rot_rad <= GOOD_ROTATION_RAD

    def in_camera(self, cam_T_world: F64) -> tuple[F64, float]:
        """The centre's per-axis sigma (3,) in a camera's frame (metres) and the sigma along
        that camera's viewing ray to the centre."""
        R = np.asarray(cam_T_world, dtype=np.float64)[:3, :3]
        C = R @ self.cov[3:, 3:] @ R.T
        centre_cam = R @ self.centre_world + np.asarray(cam_T_world)[:3, 3]
        ray = centre_cam / max(float(np.linalg.norm(centre_cam)), 1e-12)
        return np.sqrt(np.maximum(np.diag(C), 0.0)), float(math.sqrt(max(float(ray @ C @ ray), 0.0)))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form kept with the object in the project (``objects[].uncertainty``)."""
        return {
            "source": self.source,
            "frame": self.frame,
            "pixel_sigma": self.pixel_sigma,
            "camera_sigmas": self.camera_sigmas,
            "centre_world": [float(v) for v in self.centre_world],
            "ray_world": [float(v) for v in self.ray_world],
            "cov": [[float(v) for v in row] for row in self.cov],
        }

    @staticmethod
    def from_keyed(k: Any) -> PoseUncertainty:
        """Read :meth:`to_dict`'s form from a :class:`vispose.keyed.Keyed` view (errors name the key)."""
        cov = k["cov"].floats(36, flatten=True).reshape(6, 6)
        if not (np.allclose(cov, cov.T, atol=1e-12 * max(1.0, float(np.abs(cov).max()))) and np.all(np.diag(cov) >= 0)):
            raise k["cov"].fail("is not a covariance (symmetric, non-negative diagonal)")
        ray = k["ray_world"].floats(3)
        if not np.linalg.norm(ray) > 0:
            raise k["ray_world"].fail("is a zero vector")
        return PoseUncertainty(
            cov,
            k["centre_world"].floats(3),
            ray / np.linalg.norm(ray),
            k["frame"].str(),
            k["pixel_sigma"].float(),
            k["source"].str(),
            k["camera_sigmas"].bool(),
        )

    def key(self) -> tuple[Any, ...]:
        """What two equal uncertainties share (for comparing objects)."""
        return (self.source, self.frame, self.camera_sigmas, tuple(self.cov.ravel()), tuple(self.centre_world))

    def annotation_fields(self, cam_T_world: F64, camera_cov: F64 | None = None) -> dict[str, Any]:
        """The export's ``pose_sigma`` of one annotation (docs/format.md): the centre's 1-sigma
        along this camera's axes and viewing ray and in 3-D (mm), the rotation's (degrees), with
        this frame's own camera-pose covariance (6, 6) added as an independent error when given."""
        cTw = np.asarray(cam_T_world, dtype=np.float64)
        R = cTw[:3, :3]
        C_t = self.cov[3:, 3:].copy()
        C_r = self.cov[:3, :3].copy()
        if camera_cov is not None:  # the camera's own error moves what it sees: -(t_c + w_c x (p - c))
            d = self.centre_world - invert_T(cTw)[:3, 3]
            X = cross_matrix(d)
            C_t = C_t + X @ camera_cov[:3, :3] @ X.T + camera_cov[3:, 3:]
            C_r = C_r + camera_cov[:3, :3]
        C = R @ C_t @ R.T
        centre_cam = R @ self.centre_world + cTw[:3, 3]
        ray = centre_cam / max(float(np.linalg.norm(centre_cam)), 1e-12)
        return {
            "source": self.source,
            "t_cam_mm": [round(1000 * float(math.sqrt(max(v, 0.0))), 3) for v in np.diag(C)],
            "along_ray_mm": round(1000 * math.sqrt(max(float(ray @ C @ ray), 0.0)), 3),
            "t_mm": round(1000 * math.sqrt(max(float(np.trace(C)), 0.0)), 3),
            "rot_deg": round(math.degrees(math.sqrt(max(float(np.trace(C_r)), 0.0))), 4),
            "camera_sigmas": bool(self.camera_sigmas or camera_cov is not None),
        }

    def text(self) -> str:
        """One line: the sigmas in mm and degrees, and what counts as good."""
        verdict = "depth weakly held" if self.depth_weak else ("good" if self.good else "loose")
        cams = "" if self.camera_sigmas else ", camera poses taken as exact"
        return (
            f"1-sigma {1000 * self.sigma_t_m:.1f} mm ({1000 * self.sigma_ray_m:.1f} mm along the ray of "
            f"{self.frame}), {math.degrees(self.sigma_rot_rad):.2f} deg: {verdict} (good: <= "
            f"{1000 * GOOD_TRANSLATION_M:g} mm, <= {math.degrees(GOOD_ROTATION_RAD):g} deg, <= "
            f"{1000 * DEPTH_WARN_M:g} mm along the ray{cams})"
        )


def cross_matrix(v: F64) -> F64:
    """``[v]x`` (3, 3): ``cross_matrix(v) @ p == np.cross(v, p)``."""
    x, y, z = np.asarray(v, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def camera_covariance(position_sigma_m: float, rotation_sigma_deg: float) -> F64 | None:
    """A camera pose's covariance (6, 6: rotation, position) from tag SLAM's two sigmas (roots
    of the traces), spread evenly over the axes; None when either is unknown."""
    if not (math.isfinite(position_sigma_m) and math.isfinite(rotation_sigma_deg)):
        return None
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * math.radians(rotation_sigma_deg) ** 2 / 3.0
    cov[3:, 3:] = np.eye(3) * position_sigma_m**2 / 3.0
    return cov


def camera_covariances(quality: Mapping[str, Any] | None) -> dict[str, F64]:
    """``{image: camera covariance}`` from the project's ``quality.csv`` rows (their
    ``position_sigma_m`` and ``rotation_sigma_deg``), for the frames that have both."""
    out: dict[str, F64] = {}
    for name, q in (quality or {}).items():
        cov = camera_covariance(
            float(getattr(q, "position_sigma_m", math.nan)), float(getattr(q, "rotation_sigma_deg", math.nan))
        )
        if cov is not None:
            out[name] = cov
    return out


def projection_jacobian(camera: Any, points_cam: F64) -> F64:
    """``d uv / d p_cam`` (N, 2, 3) of ``camera.project`` at camera-frame points (N, 3), by
    central differences through the camera model (one projection of the 6 displaced copies)."""
    pc = np.asarray(points_cam, dtype=np.float64)
    n = len(pc)
    eps = 1e-6 * np.maximum(np.linalg.norm(pc, axis=1), 1e-3)
    d = np.zeros((6, n, 3))
    for j in range(3):
        d[2 * j, :, j], d[2 * j + 1, :, j] = eps, -eps
    uv = np.asarray(camera.project((pc[None] + d).reshape(-1, 3)), dtype=np.float64).reshape(6, n, 2)
    return np.stack([(uv[2 * j] - uv[2 * j + 1]) / (2 * eps[:, None]) for j in range(3)], axis=2)


def point_jacobians(camera: Any, cam_T_world: F64, points_world: F64, centre: F64) -> tuple[F64, F64, F64]:
    """Residual rows (2N, 6) of the projections of ``points_world`` with respect to the
    object's ``(w, t)`` about ``centre``, the same with respect to the camera's pose, and
    ``uv`` (N, 2) (:func:`projection_jacobian`)."""
    pc = points_world @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    g = projection_jacobian(camera, pc) @ cam_T_world[:3, :3]  # d uv / d p_world (N, 2, 3)
    eye = invert_T(cam_T_world)[:3, 3]
    J_obj = np.concatenate([np.cross((points_world - centre)[:, None, :], g), g], axis=2).reshape(-1, 6)
    J_cam = -np.concatenate([np.cross((points_world - eye)[:, None, :], g), g], axis=2).reshape(-1, 6)
    return J_obj, J_cam, np.asarray(camera.project(pc), dtype=np.float64)


def fit_uncertainty(
    J: F64,
    pixel_sigma: float,
    camera_rows: Sequence[tuple[Any, F64]] = (),
) -> F64:
    """The sandwich covariance (6, 6) of the module docstring: ``J`` (M, 6) the residuals'
    Jacobian, ``pixel_sigma`` their noise, ``camera_rows`` per frame ``(rows, Jc @ sqrtm(C))``:
    the row indices into ``J`` of that frame and its camera term (len(rows), 6)."""
    J = np.asarray(J, dtype=np.float64)
    # scale the six parameters alike (radians about the centre vs metres) before inverting
    scale = np.maximum(np.linalg.norm(J, axis=0), 1e-12)
    Js = J / scale
    H_inv = np.linalg.pinv(Js.T @ Js, rcond=1e-12)
    meat = pixel_sigma**2 * (Js.T @ Js)
    for rows, L in camera_rows:
        A = Js[rows].T @ L  # (6, 6)
        meat += A @ A.T
    cov_s = H_inv @ meat @ H_inv
    return np.asarray(cov_s / np.outer(scale, scale), dtype=np.float64)


def click_uncertainty(
    camera: Any,
    fit: Any,
    world_T_cam: Mapping[str, F64],
    *,
    centre_obj: F64 | None = None,
    camera_cov: Mapping[str, F64] | None = None,
    pixel_sigma: float | None = None,
) -> PoseUncertainty:
    """The uncertainty of a :class:`~vispose.project.placing.ClickFit`'s pose, about
    ``centre_obj`` (object frame; default the clicked points' mean). ``pixel_sigma``: the
    clicks' noise (default their residual RMS, at least :data:`CLICK_SIGMA_PX`);
    ``camera_cov``: per image the camera pose's covariance (:func:`camera_covariances`)."""
    T = np.asarray(fit.world_T_obj, dtype=np.float64)
    clicks = list(fit.clicks)
    pts_obj = np.array([c.point_obj for c in clicks])
    c_obj = pts_obj.mean(axis=0) if centre_obj is None else np.asarray(centre_obj, dtype=np.float64)
    centre = T[:3, :3] @ c_obj + T[:3, 3]
    res = np.asarray(fit.residuals_px, dtype=np.float64)
    ok = np.isfinite(res)
    if pixel_sigma is None:
        dof = 2 * int(ok.sum()) - 6
        rms = math.sqrt(float(np.sum(res[ok] ** 2)) / dof) if dof > 0 else 0.0
        pixel_sigma = max(rms, CLICK_SIGMA_PX)
    Js, cams = [], []
    row = 0
    images = list(dict.fromkeys(c.image for c in clicks))
    for image in images:
        idx = [k for k, c in enumerate(clicks) if c.image == image and ok[k]]
        if not idx:
            continue
        cam_T_world = invert_T(np.asarray(world_T_cam[image], dtype=np.float64))
        pw = pts_obj[idx] @ T[:3, :3].T + T[:3, 3]
        J_obj, J_cam, _ = point_jacobians(camera, cam_T_world, pw, centre)
        Js.append(J_obj)
        C = (camera_cov or {}).get(image)
        if C is not None:
            cams.append((np.arange(row, row + len(J_obj)), J_cam @ _sqrt_psd(C)))
        row += len(J_obj)
    cov = fit_uncertainty(np.concatenate(Js), float(pixel_sigma), cams)
    counts = {im: sum(1 for c in clicks if c.image == im) for im in images}
    frame = max(images, key=lambda im: counts[im])
    ray = centre - np.asarray(world_T_cam[frame], dtype=np.float64)[:3, 3]
    return PoseUncertainty(cov, centre, ray / np.linalg.norm(ray), frame, float(pixel_sigma), "clicks", bool(cams))


def edge_uncertainty(
    problem: Any, world_T_obj: F64, camera_cov: Mapping[str, F64] | None = None, radius_px: float = EDGE_RADIUS_PX
) -> PoseUncertainty | None:
    """The uncertainty of an outline fit at ``world_T_obj`` over ``problem``'s frames (a
    :class:`vispose.project.refine.problem.Problem`): its residuals' Jacobian at full
    resolution, ``s`` the matched residuals' robust spread (1.4826 MAD, at least
    :data:`EDGE_SIGMA_PX`), each outline point counted as 1 / f of an independent one, f the
    correlation length :data:`EDGE_CORRELATION_PX` over the points' spacing. None when the
    object matches no edge. Systematic errors (a wrong model, the camera calibration, edges
    that are not the object's) are not in it."""
    T = np.asarray(world_T_obj, dtype=np.float64)
    obs = problem.observations(T, 1.0)
    if not obs:
        return None
    r, w = problem.residuals(T, obs, radius_px, problem.options.regions)
    J = problem.jacobian(T, obs)
    centre = T[:3, :3] @ problem.centre_obj + T[:3, 3]
    Js, cams, r_all, counts = [], [], [], []
    row = start = 0
    for f, pts_obj, _normals, cam, _s, _runs in obs:
        n = len(pts_obj)
        ok = w[start : start + n] > 0
        J_f = J[start : start + n][ok]
        pw = (pts_obj @ T[:3, :3].T + T[:3, 3])[ok]
        start += n
        counts.append((f.name, int(ok.sum()), f.world_T_cam))
        if len(J_f) == 0:
            continue
        cam_T_world = invert_T(f.world_T_cam)
        uv = np.asarray(cam.project(pw @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]), dtype=np.float64)
        factor = max(1.0, EDGE_CORRELATION_PX / max(_spacing(uv), 1e-6))
        J_f = J_f / math.sqrt(factor)
        r_all.append(r[start - n : start][ok])
        Js.append(J_f)
        C = (camera_cov or {}).get(f.name)
        if C is not None:
            g = J_f[:, 3:]
            J_cam = -np.concatenate([np.cross(pw - f.world_T_cam[:3, 3], g), g], axis=1)
            cams.append((np.arange(row, row + len(J_f)), J_cam @ _sqrt_psd(C)))
        row += len(J_f)
    if not Js:
        return None
    res = np.concatenate(r_all)
    sigma = max(1.4826 * float(np.median(np.abs(res - np.median(res)))), EDGE_SIGMA_PX)
    cov = fit_uncertainty(np.concatenate(Js), sigma, cams)
    name, _, W = max(counts, key=lambda c: c[1])
    ray = centre - np.asarray(W, dtype=np.float64)[:3, 3]
    return PoseUncertainty(cov, centre, ray / np.linalg.norm(ray), name, sigma, "edges", bool(cams))


def _spacing(uv: F64) -> float:
    """The median distance (pixels) from each point to its nearest neighbour."""
    if len(uv) < 2:
        return 1.0
    d = np.linalg.norm(uv[:, None, :] - uv[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


def _sqrt_psd(C: F64) -> F64:
    """``L`` with ``L @ L.T == C`` for a symmetric positive semi-definite ``C``."""
    w, V = np.linalg.eigh(np.asarray(C, dtype=np.float64))
    return np.asarray(V * np.sqrt(np.maximum(w, 0.0)), dtype=np.float64)


def depth_warning(
    unc: PoseUncertainty,
    camera: Any,
    world_T_cam: Mapping[str, F64],
    world_T_obj: F64,
    points_obj: F64,
    used: Sequence[str],
) -> str | None:
    """The warning to show when ``unc`` leaves the depth weakly held (None when it does not),
    naming a frame that would pin it (:func:`pinning_frame`)."""
    if not unc.depth_weak:
        return None
    pin = pinning_frame(camera, world_T_cam, world_T_obj, points_obj, used)
    where = (
        f"click the same points in {pin} too (of the posed frames that see the whole object, it views it "
        "from the direction most different from the clicked frames')"
        if pin is not None
        else "no other posed frame sees the whole object: click in one that views it from another side"
    )
    return (
        f"depth is weakly held: {1000 * unc.sigma_ray_m:.0f} mm (1 sigma) along the viewing ray of {unc.frame} "
        f"(good: <= {1000 * DEPTH_WARN_M:g} mm); {where}"
    )


def click_label_uncertainty(
    inputs: Any, fit: Any, world_T_cam: Mapping[str, F64], bounds_obj: Any, camera_cov: Any = None
) -> tuple[PoseUncertainty, str | None]:
    """The click solve's label uncertainty (about the centre of the model's box ``bounds_obj``,
    its ``(lo, hi)`` corners in the object frame, with ``camera_cov``, default the tag-SLAM
    camera sigmas of ``inputs``) and its depth warning (None: depth is held), what ``vispose
    project place`` prints and the annotator shows after a place from points."""
    lo, hi = np.asarray(bounds_obj, dtype=np.float64)
    cov = camera_covariances(inputs.quality) if camera_cov is None else camera_cov
    unc = click_uncertainty(inputs.camera, fit, world_T_cam, centre_obj=(lo + hi) / 2, camera_cov=cov)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    used = sorted({c.image for c in fit.clicks})
    return unc, depth_warning(unc, inputs.camera, world_T_cam, fit.world_T_obj, corners, used)


def pinning_frame(
    camera: Any,
    world_T_cam: Mapping[str, F64],
    world_T_obj: F64,
    points_obj: F64,
    used: Sequence[str],
) -> str | None:
    """A posed frame that would pin the depth the ``used`` frames leave loose: the one whose
    viewing direction to the object differs most from theirs (the largest smallest angle), among
    the frames that see every point of ``points_obj`` inside the image; None when there is none."""
    T = np.asarray(world_T_obj, dtype=np.float64)
    pw = np.asarray(points_obj, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    centre = pw.mean(axis=0)

    def direction(name: str) -> F64:
        v = centre - np.asarray(world_T_cam[name], dtype=np.float64)[:3, 3]
        return v / np.linalg.norm(v)

    ref = [direction(n) for n in used if n in world_T_cam]
    if not ref:
        return None
    best: tuple[float, str] | None = None
    for name, W in world_T_cam.items():
        if name in used:
            continue
        cTw = invert_T(np.asarray(W, dtype=np.float64))
        uv, vis = camera.project_valid(pw @ cTw[:3, :3].T + cTw[:3, 3])
        if not (np.all(vis) and np.all(camera.in_image(np.asarray(uv)))):
            continue
        d = direction(name)
        angle = min(math.acos(float(np.clip(d @ r, -1.0, 1.0))) for r in ref)
        if best is None or angle > best[0]:
            best = (angle, name)
    return None if best is None else best[1]


__all__ = [
    "CLICK_SIGMA_PX",
    "DEPTH_WARN_M",
    "GOOD_ROTATION_RAD",
    "GOOD_TRANSLATION_M",
    "PoseUncertainty",
    "camera_covariance",
    "camera_covariances",
    "click_label_uncertainty",
    "click_uncertainty",
    "cross_matrix",
    "depth_warning",
    "edge_uncertainty",
    "fit_uncertainty",
    "pinning_frame",
    "point_jacobians",
    "projection_jacobian",
]
