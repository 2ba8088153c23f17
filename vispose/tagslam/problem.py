"""The one tag-SLAM problem model, whichever front-end builds it (the image folder:
:func:`vispose.tagslam.graph.folder_problem`; TagSLAM's files and a bag:
:func:`vispose.tagslam.bodies.build_rig_problem`), and what the one solver
(:func:`vispose.tagslam.rig_graph.solve_rig`) returns.

* :class:`RigProblem`: cameras (each with a constant ``rig_T_cam`` or an estimated one with an
  optional prior) on one moving body, the rig, posed per stamp; observations per camera keyed by
  stamp (``Observations.frame``); tags on static bodies (``body_T_tag`` priors, body pose priors)
  or free with a ``map_T_tag`` prior; surveyed measurements; odometry links between stamps (the
  rig's, and each other moving body's between its own poses). An
  image folder is one camera that is the rig (``rig_T_cam = I``) over a static map.
* :class:`RigState`: values of every pose (initial or solved); :class:`RigResult`: the solve.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.tagslam.observations import Observations
from vispose.tagslam.tagslam_config import Measurement, PosePrior
from vispose.typing import F64

#: prior sigmas at or below this (m, rad) make an extrinsic a constant
FIXED_SIGMA = 1e-5
#: prior sigmas above this (m, rad) hold a direction loosely: damped when the system is ill-conditioned
LOOSE_SIGMA = 1e-3
#: at most this many loosely held directions are damped (one extra solve each), else none
MAX_DAMPED = 12
#: camera keys per stamp: ``y(NCAM * s + c)``
NCAM = 16
#: moving body keys per stamp (besides the rig): ``d(NMOV * s + k)``
NMOV = 64


def graph_symbols() -> Any:
    """GTSAM's symbol shorthands of the graph's variables ``(B, E, L, P, W, X, Y)`` (see
    :mod:`vispose.tagslam.rig_graph`)."""
    from gtsam.symbol_shorthand import B, E, L, P, W, X, Y

    return B, E, L, P, W, X, Y


def moving_keys(k: int, s: int) -> tuple[int, int]:
    """GTSAM keys ``(map_T_body, body_T_rig)`` of moving body ``k`` at stamp ``s``."""
    import gtsam

    return int(gtsam.Symbol("d", NMOV * s + k).key()), int(gtsam.Symbol("r", NMOV * s + k).key())


def moving_cam_key(k: int, s: int, c: int) -> int:
    """GTSAM key of ``body_T_cam`` of camera ``c`` (estimated extrinsic) seen from moving body ``k`` at stamp ``s``."""
    import gtsam

    return int(gtsam.Symbol("v", NCAM * (NMOV * s + k) + c).key())


@dataclass(frozen=True)
class RigOptions:
    pixel_noise: float = 1.0
    huber_k: float | None = None  # None: plain least squares (TagSLAM's choice)
    drop_rms_px: float | None = None  # reject observations above this RMS and solve again
    drop_single_corners: bool = False  # one displaced corner explains the error: drop only that corner
    corner_sigma_m: float = 1e-5
    pin_ratio: float = 1e-2  # the corners' tag-frame positions pinned at corner_sigma_m * pin_ratio
    tie_sigma: float = 1e-4  # rig/camera tie (m, rad): tighter makes GTSAM call the system indeterminate
    max_iterations: int = 100
    relative_tol: float = 1e-7
    robust_relative_tol: float = 1e-6  # Huber rounds: Gauss-Newton on a Huber loss converges linearly,
    robust_gn_iterations: int = 60  # so more, looser steps rather than GTSAM's slow Levenberg-Marquardt
    gn_iterations: int = 25
    covariances: bool = True


@dataclass
class RigProblem:
    obs: list[Observations]  # per camera; ``frame`` = stamp index
    cameras: list[CameraModel]
    fixed: dict[int, F64]  # camera -> constant rig_T_cam
    free: dict[int, tuple[F64, F64] | None]  # camera -> extrinsic prior (rig_T_cam, sqrt-information) or None
    tag_body: dict[int, tuple[int, PosePrior]]  # tag -> (body, body_T_tag prior)
    body_prior: dict[int, PosePrior]  # body -> map_T_body prior
    tag_prior: dict[int, PosePrior] = field(default_factory=dict)  # tag -> map_T_tag prior (loose tags)
    measurements: list[Measurement] = field(default_factory=list)
    odometry: list[tuple[int, int, F64, F64]] = field(default_factory=list)  # stamp a, b, body_a_T_body_b, sigmas
    # hook (vispose.tagslam.amnesia): stamp -> (map_T_rig, 6x6 sqrt-information, rotation first), a prior
    rig_prior: dict[int, tuple[F64, F64]] = field(default_factory=dict)
    moving: list[str] = field(default_factory=list)  # moving bodies besides the rig (index = body id)
    moving_tag: dict[int, tuple[int, PosePrior | None]] = field(default_factory=dict)  # tag -> (body, prior)
    # moving body -> links between its poses at two stamps (a, b, body_a_T_body_b, sigmas rotation
    # first): the bag's odometry (vispose.tagslam.odometry), else fake odometry (identity links)
    moving_odometry: dict[int, list[tuple[int, int, F64, F64]]] = field(default_factory=dict)
    # hook (vispose.tagslam.amnesia): (moving body, stamp) -> (map_T_body, 6x6 sqrt-information), a prior
    moving_prior: dict[tuple[int, int], tuple[F64, F64]] = field(default_factory=dict)
    # static cameras (the rig body is static: TagSLAM's ``is_static: true`` rig): the per-stamp
    # ``x(s)`` are one pose, tied by tight identity links (:mod:`vispose.tagslam.rig_build`), with
    # ``static_rig_prior`` on the first (its ``pose``, or the identity where nothing else fixes the map)
    static_rig: bool = False
    static_rig_prior: PosePrior | None = None
    # static cameras whose body lists tags at a pose on it (``tag_body``): that body's id, whose
    # ``map_T_body`` is tied to the rig pose (a tag on the camera mount seen by another camera)
    static_rig_body: int | None = None
    # tags on the moving rig body itself (TagSLAM: a rig that carries tags): tag -> body_T_tag prior
    # or None; each posed in the rig frame (``RigState.body_T_tag``), seen from a camera at its rig_T_cam
    rig_tag: dict[int, PosePrior | None] = field(default_factory=dict)

    def moving_of(self, tag: int) -> int | None:
        """The moving body carrying ``tag`` (None: the tag is static in the map)."""
        entry = self.moving_tag.get(tag)
        return None if entry is None else entry[0]

    def frame_of(self, tag: int) -> int | str | None:
        """The frame ``tag``'s pose is kept in: its moving body's id, ``"rig"`` (a tag on the moving
        rig itself, :attr:`rig_tag`) or None (the map)."""
        return "rig" if tag in self.rig_tag else self.moving_of(tag)

    def moving_tags(self, k: int) -> list[int]:
        """The tags on moving body ``k`` (sorted)."""
        return sorted(t for t, (kk, _) in self.moving_tag.items() if kk == k)


@dataclass
class RigState:
    map_T_rig: dict[int, F64]
    map_T_tag: dict[int, F64]
    map_T_body: dict[int, F64]
    rig_T_cam: dict[int, F64]  # every camera (fixed ones included)
    body_T_tag: dict[int, F64] = field(
        default_factory=dict
    )  # tags on moving bodies (the rig too), in their body's frame
    map_T_moving: dict[tuple[int, int], F64] = field(default_factory=dict)  # (moving body, stamp) -> pose

    def moving_poses(self, k: int) -> dict[int, F64]:
        """``{stamp: map_T_body}`` of moving body ``k``, by stamp."""
        return {s: T for (kk, s), T in sorted(self.map_T_moving.items(), key=lambda e: e[0]) if kk == k}

    def tag_at(self, prob: RigProblem, tag: int, stamp: int) -> F64 | None:
        """``map_T_tag`` of ``tag`` at ``stamp`` (a moving body's tag through its pose then, a tag on
        the rig through the rig's), or None."""
        if tag in prob.rig_tag:
            rig = self.map_T_rig.get(stamp)
            return None if rig is None or tag not in self.body_T_tag else rig @ self.body_T_tag[tag]
        k = prob.moving_of(tag)
        if k is None:
            return self.map_T_tag.get(tag)
        body = self.map_T_moving.get((k, stamp))
        return None if body is None or tag not in self.body_T_tag else body @ self.body_T_tag[tag]


@dataclass
class RigResult:
    state: RigState
    used: list[NDArray[np.bool_]]  # per camera (M_c,)
    residuals_px: list[F64]  # per camera (M_c, 4)
    rig_cov: dict[int, F64] = field(default_factory=dict)
    tag_cov: dict[int, F64] = field(default_factory=dict)  # world_T_tag, tag frame (rotation first)
    extrinsic_cov: dict[int, F64] = field(default_factory=dict)
    moving_cov: dict[tuple[int, int], F64] = field(default_factory=dict)  # (body, stamp): map_T_body, body frame
    # (body, stamp): rig_T_body, body frame: the body seen from the rig (what a label on it rests on)
    moving_rig_cov: dict[tuple[int, int], F64] = field(default_factory=dict)
    factor_errors: list[tuple[str, int, int, float]] = field(default_factory=list)  # kind, cam/-1, stamp, err
    unconstrained: list[str] = field(default_factory=list)  # variables removed as indeterminate
    covariance_skipped: list[str] = field(default_factory=list)  # covariances not computed, with the reason
    iterations: int = 0
    final_error: float = 0.0
    damped: list[str] = field(default_factory=list)  # loose prior directions the solver damped (and corrected)
    corner_used: list[NDArray[np.bool_]] = field(default_factory=list)  # per camera (M_c, 4): corners kept
    tag_prior_error: dict[int, float] = field(default_factory=dict)  # GTSAM error of each tag prior
    initial_error: float = 0.0  # graph error at the initial values (first solve)
    graph: Any = None  # the final graph and its optimum (gtsam), for covariance passes
    optimum: Any = None


__all__ = [
    "FIXED_SIGMA",
    "LOOSE_SIGMA",
    "NCAM",
    "NMOV",
    "RigOptions",
    "RigProblem",
    "RigResult",
    "RigState",
    "graph_symbols",
    "moving_cam_key",
    "moving_keys",
]
