"""TagSLAM's fake odometry (a moving body's ``fake_odom_translation_noise`` /
``fake_odom_rotation_noise``, both > 0): a weak motion prior between consecutive stamps.

TagSLAM (``TagSLAM::fakeOdom``) adds, for every moving body, a relative pose factor with the
identity as its value between the previous processed stamp and the current one, noise
``PoseNoise::make(rotation, translation)`` (diagonal, in the body's frame), wherever the bag has
no odometry message for it. Here:

* where the moving body is the problem's rig (the cameras' body moves), that is an odometry link
  ``(a, b, identity, sigmas)`` per consecutive stamp pair (:func:`fake_odom_links`);
* every other moving body gets the same links between its own poses (:func:`moving_fake_links`),
  so once seen at one stamp it is posed at every stamp, as TagSLAM poses it. TagSLAM's
  switch is global: once one moving body has a fake odometry noise, every moving body gets the
  links, a body without one at sigma 1 m / 1 rad (:data:`UNSET_NOISE`, :func:`fake_noise`);
* where static cameras watch the moving body W (:mod:`vispose.tagslam.watched`), the problem's rig
  is the camera body C seen from W: ``x(s) = W_T_C(s) = map_T_W(s)^-1 map_T_C``, so W's identity
  motion ``map_T_W(b) = map_T_W(a) exp(e)`` is ``x(b) = exp(-e) x(a)``, in x's own tangent
  ``x(a) exp(-Ad(x(a)^-1) e)``: the covariance ``Ad Sigma Ad^T`` (:func:`motion_covariance`). A
  link's sigmas are diagonal, so links keep the rotation sigmas and take the translation sigma
  ``sqrt(sigma_t^2 + |p|^2 sigma_r^2)``, p = C's origin in W at the earlier stamp, else the later (the bound of
  that covariance's translation block); amnesia's prior (:mod:`vispose.tagslam.amnesia`) uses
  the full covariance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vispose.tagslam.tagslam_config import TagslamConfig
from vispose.transforms import invert_T
from vispose.typing import F64

#: TagSLAM's fake odometry noise (rotation rad, translation m) of a moving body that gives none
#: while another moving body does: its switch (``useFakeOdom_``) is global, and the body's
#: default noise -1 enters squared (``PoseNoise::make``): sigma 1
UNSET_NOISE = (1.0, 1.0)


def adjoint(T: F64) -> F64:
    """GTSAM's ``Pose3.AdjointMap`` (tangent rotation first): ``[[R, 0], [[t]x R, R]]``."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[3:, 3:] = R
    out[3:, :3] = tx @ R
    return out


def body_sigmas(noise: tuple[float, float]) -> F64:
    """``(rotation rad, translation m)`` -> the 6 sigmas, rotation first."""
    return np.array([noise[0]] * 3 + [noise[1]] * 3, dtype=np.float64)


def motion_covariance(noise: tuple[float, float], watched: bool, rig_T: F64) -> F64:
    """Covariance (6x6, rotation first, in the tangent of the rig pose ``rig_T``) of one stamp's
    fake-odometry motion (module docstring); ``watched``: the noise is the watched body's."""
    cov = np.diag(body_sigmas(noise) ** 2)
    if not watched:
        return cov
    A = adjoint(invert_T(rig_T))
    out: F64 = A @ cov @ A.T
    return out


def link_sigmas(noise: tuple[float, float], watched: bool, rig_T: F64 | None) -> F64:
    """Diagonal sigmas of one fake-odometry link (module docstring)."""
    sig = body_sigmas(noise)
    if watched and rig_T is not None:
        lever = float(np.linalg.norm(rig_T[:3, 3]))
        sig[3:] = np.hypot(noise[1], lever * noise[0])
    return sig


def fake_noise(cfg: TagslamConfig, name: str) -> tuple[float, float] | None:
    """Moving body ``name``'s fake odometry noise ``(rotation rad, translation m)`` as TagSLAM applies
    it: its own (both > 0); else, where another moving body has one, :data:`UNSET_NOISE`; else None."""
    own = cfg.body(name).fake_odom
    if own is not None:
        return own
    return UNSET_NOISE if any(b.fake_odom is not None for b in cfg.bodies if not b.is_static) else None


def moving_fake_links(
    cfg: TagslamConfig, moving: Sequence[str], n_stamps: int
) -> tuple[dict[int, list[tuple[int, int, F64, F64]]], list[str]]:
    """Fake odometry of the moving bodies besides the rig (``moving``, by index): identity links
    between every two consecutive stamps (:func:`fake_odom_links`) of each body with a noise
    (:func:`fake_noise`), and the summary's lines."""
    links, lines = {}, []
    for k, name in enumerate(moving):
        noise = fake_noise(cfg, name)
        if noise is None:
            continue
        links[k] = fake_odom_links(n_stamps, noise)
        own = (
            "" if cfg.body(name).fake_odom is not None else ", TagSLAM's for a body that gives none while another does"
        )
        lines.append(
            f"fake odometry of moving body {name}: {len(links[k])} identity links between consecutive stamps"
            f" (noise {noise[1]:g} m, {noise[0]:g} rad{own})"
        )
    return links, lines


def fake_odom_links(
    n_stamps: int, noise: tuple[float, float], watched: bool = False, map_T_rig: dict[int, F64] | None = None
) -> list[tuple[int, int, F64, F64]]:
    """One identity link per consecutive stamp pair ``(s, s + 1)`` (TagSLAM links every processed
    message set, empty ones included). ``watched``: only pairs of which a stamp has a pose in
    ``map_T_rig`` (its lever arm sets the translation sigma: the earlier's, else the later's)."""
    known = map_T_rig or {}
    out = []
    for s in range(n_stamps - 1):
        lever = known.get(s, known.get(s + 1))
        if watched and lever is None:
            continue
        out.append((s, s + 1, np.eye(4), link_sigmas(noise, watched, lever)))
    return out


__all__ = [
    "UNSET_NOISE",
    "adjoint",
    "body_sigmas",
    "fake_noise",
    "fake_odom_links",
    "link_sigmas",
    "motion_covariance",
    "moving_fake_links",
]
