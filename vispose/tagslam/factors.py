"""The GTSAM factors and conversions of the tag-SLAM graph (:mod:`vispose.tagslam.rig_graph`),
public so that every module builds the same ones.

* :func:`pose3`: a 4x4 ``T_a_b`` as a ``gtsam.Pose3``;
* :func:`projection_factory`: a tag-corner projection factor for any camera model: native
  ``GenericProjectionFactorCal3Fisheye`` (Kannala-Brandt, exactly ``cv2.fisheye``) or
  ``GenericProjectionFactorCal3DS2`` (radtan pinhole without k3), else a ``CustomFactor`` through
  ``camera.project`` (:func:`custom_projection`, numerical Jacobians);
* :func:`prior_noise`: the noise of a prior on ``tag_T_world`` from sigmas of ``world_T_tag``;
  :func:`inverse_prior_factor`: that prior as a factor;
* :func:`rig_tie`, :func:`body_tie`: a camera on its rig, a tag on its body (``CustomFactor``);
* :func:`sqrt_info_noise`: a Gaussian noise model from a square-root information matrix;
* :func:`measurement_factor`: a surveyed distance or coordinate on tag corners.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vispose.camera import EUCM, CameraModel, DoubleSphere, KannalaBrandt, Pinhole
from vispose.tagslam.tagslam_config import Measurement, PosePrior
from vispose.transforms import invert_T
from vispose.typing import F64, assert_never


def pose3(T: F64) -> Any:
    """``T`` (4x4) as a ``gtsam.Pose3``."""
    import gtsam

    return gtsam.Pose3(gtsam.Rot3(np.asarray(T[:3, :3])), np.asarray(T[:3, 3], dtype=np.float64))


def projection_factory(camera: CameraModel, noise: Any, body_P_sensor: Any = None) -> Any:
    """A function ``(uv (2,), x_key, w_key) -> factor`` for this camera model; with
    ``body_P_sensor`` (a ``gtsam.Pose3`` ``body_T_cam``) the pose key is the body's pose."""
    import gtsam

    bps = () if body_P_sensor is None else (body_P_sensor,)
    match camera:
        case KannalaBrandt():
            k = camera.k
            cal = gtsam.Cal3Fisheye(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, k[0], k[1], k[2], k[3])
            return lambda uv, xk, wk: gtsam.GenericProjectionFactorCal3Fisheye(
                uv, noise, xk, wk, cal, False, False, *bps
            )
        case Pinhole() if abs(camera.d[4]) == 0.0:  # Cal3DS2 has no k3
            d = camera.d
            cal2 = gtsam.Cal3DS2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, d[0], d[1], d[2], d[3])
            return lambda uv, xk, wk: gtsam.GenericProjectionFactorCal3DS2(uv, noise, xk, wk, cal2, False, False, *bps)
        case Pinhole() | DoubleSphere() | EUCM():
            return lambda uv, xk, wk: custom_projection(camera, uv, noise, xk, wk, body_P_sensor)
        case _:
            assert_never(camera)


def custom_projection(camera: CameraModel, uv: F64, noise: Any, xk: int, wk: int, body_P_sensor: Any = None) -> Any:
    """Projection through ``camera.project`` for models GTSAM lacks (numerical Jacobians)."""
    import gtsam

    h = 1e-7
    eye = np.eye(6) * h

    def error(this: Any, values: Any, H: Any) -> F64:
        pose = values.atPose3(xk)
        if body_P_sensor is not None:
            pose = pose.compose(body_P_sensor)
        pw = values.atPoint3(wk)
        if H is not None and body_P_sensor is not None:
            base = values.atPose3(xk)
            poses = [pose] + [base.retract(e).compose(body_P_sensor) for e in eye]
        else:
            poses = [pose] + [pose.retract(e) for e in eye] if H is not None else [pose]
        pts = [p.transformTo(pw) for p in poses]
        if H is not None:
            pts += [pose.transformTo(pw + e) for e in np.eye(3) * h]
        proj = camera.project(np.asarray(pts))
        r = proj[0] - uv
        if H is not None:
            H[0] = ((proj[1:7] - proj[0]) / h).T
            H[1] = ((proj[7:10] - proj[0]) / h).T
        return r

    return gtsam.CustomFactor(noise, [xk, wk], error)


def prior_noise(world_T_tag: F64, position_noise: F64, rotation_noise: F64) -> Any:
    """Noise of a prior on ``tag_T_world`` given sigmas of ``world_T_tag`` in its own tangent space."""
    import gtsam

    cov = np.diag(np.concatenate([rotation_noise, position_noise]) ** 2)
    ad = pose3(world_T_tag).AdjointMap()  # xi(tag_T_world) = -Ad(world_T_tag) eta(world_T_tag)
    return gtsam.noiseModel.Gaussian.Covariance(ad @ cov @ ad.T)


def inverse_prior_factor(key: int, prior: PosePrior) -> Any:
    """A prior on the pose ``tag_T_world`` at ``key`` from ``prior`` on ``world_T_tag`` (its sigmas
    in its own tangent space, :func:`prior_noise`)."""
    import gtsam

    noise = prior_noise(prior.T, prior.position_noise, prior.rotation_noise)
    return gtsam.PriorFactorPose3(key, pose3(invert_T(prior.T)), noise)


def sqrt_info_noise(R: F64) -> Any:
    """A Gaussian noise model of square-root information ``R`` (6x6, rotation first)."""
    import gtsam

    return gtsam.noiseModel.Gaussian.SqrtInformation(np.asarray(R, dtype=np.float64))


def rig_tie(sigma: float, xk: int, ek: int, yk: int) -> Any:
    """``Logmap((x e)^-1 y)``: camera pose ``y`` = rig pose ``x`` times extrinsic ``e``."""
    import gtsam

    def error(this: Any, values: Any, H: Any) -> F64:
        x, e, y = values.atPose3(xk), values.atPose3(ek), values.atPose3(yk)
        h1, h2, h3, h4, h5 = (np.zeros((6, 6), order="F") for _ in range(5))
        xe = x.compose(e, h1, h2)
        d = xe.between(y, h3, h4)
        r = gtsam.Pose3.Logmap(d, h5)
        if H is not None:
            H[0] = h5 @ h3 @ h1
            H[1] = h5 @ h3 @ h2
            H[2] = h5 @ h4
        return np.asarray(r)

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(6, sigma), [xk, ek, yk], error)


def body_tie(body_T_tag: F64, position_noise: F64, rotation_noise: F64, pk: int, bk: int) -> Any:
    """``Logmap(z^-1 (p b)^-1)``: ``p = tag_T_map``, ``b = map_T_body``, ``z = body_T_tag``."""
    import gtsam

    z = pose3(body_T_tag)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.concatenate([rotation_noise, position_noise]))

    def error(this: Any, values: Any, H: Any) -> F64:
        p, b = values.atPose3(pk), values.atPose3(bk)
        h1, h2, h3, h4, h5 = (np.zeros((6, 6), order="F") for _ in range(5))
        pb = p.compose(b, h1, h2)
        hat = pb.inverse(h3)
        d = z.between(hat, np.zeros((6, 6), order="F"), h4)
        r = gtsam.Pose3.Logmap(d, h5)
        if H is not None:
            H[0] = h5 @ h4 @ h3 @ h1
            H[1] = h5 @ h4 @ h3 @ h2
        return np.asarray(r)

    return gtsam.CustomFactor(noise, [pk, bk], error)


def measurement_factor(m: Measurement, W: Any) -> Any:
    """A surveyed distance / coordinate on corner points ``W(4 tag + corner)`` (corner -1: the mean
    of all four)."""
    import gtsam

    groups = [[W(4 * t + k) for k in (range(4) if c < 0 else [c])] for t, c in zip(m.tags, m.corners)]
    keys = [k for g in groups for k in g]
    direction = np.asarray(m.direction)

    def error(this: Any, values: Any, H: Any) -> F64:
        pts = [np.mean([values.atPoint3(k) for k in g], axis=0) for g in groups]
        if m.kind == "distance":
            d = pts[0] - pts[1]
            n = max(float(np.linalg.norm(d)), 1e-12)
            grads = [d / n, -d / n]
            r = n - m.length
        else:
            grads = [direction]
            r = float(direction @ pts[0]) - m.length
        if H is not None:
            j = 0
            for g, grad in zip(groups, grads):
                for _ in g:
                    H[j] = (grad / len(g)).reshape(1, 3)
                    j += 1
        return np.array([r])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, m.noise), keys, error)


__all__ = [
    "body_tie",
    "custom_projection",
    "inverse_prior_factor",
    "measurement_factor",
    "pose3",
    "prior_noise",
    "projection_factory",
    "rig_tie",
    "sqrt_info_noise",
]
