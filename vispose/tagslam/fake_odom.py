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
* where the cameras are static (``RigProblem.static_rig``) every moving body they watch is one of
  those others; amnesia's prior (:mod:`vispose.tagslam.amnesia`) is the same identity motion.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vispose.tagslam.tagslam_config import TagslamConfig
from vispose.typing import F64

#: TagSLAM's fake odometry noise (rotation rad, translation m) of a moving body that gives none
#: while another moving body does: its switch (``useFakeOdom_``) is global, and the body's
#: default noise -1 enters squared (``PoseNoise::make``): sigma 1
UNSET_NOISE = (1.0, 1.0)


def body_sigmas(noise: tuple[float, float]) -> F64:
    """``(rotation rad, translation m)`` -> the 6 sigmas, rotation first."""
    return np.array([noise[0]] * 3 + [noise[1]] * 3, dtype=np.float64)


def motion_covariance(noise: tuple[float, float]) -> F64:
    """Covariance (6x6, rotation first, in the body's tangent) of one stamp's fake-odometry motion."""
    return np.diag(body_sigmas(noise) ** 2)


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


def fake_odom_links(n_stamps: int, noise: tuple[float, float]) -> list[tuple[int, int, F64, F64]]:
    """One identity link per consecutive stamp pair ``(s, s + 1)`` (TagSLAM links every processed
    message set, empty ones included)."""
    return [(s, s + 1, np.eye(4), body_sigmas(noise)) for s in range(n_stamps - 1)]


__all__ = [
    "UNSET_NOISE",
    "body_sigmas",
    "fake_noise",
    "fake_odom_links",
    "motion_covariance",
    "moving_fake_links",
]
