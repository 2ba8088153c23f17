"""TagSLAM's ``minimum_viewing_angle``, ``ambiguity_angle_threshold`` and ``max_ambiguity_ratio``:
tag observations seen too obliquely, or whose pose could flip, are not used to initialise a pose;
and :func:`apply_tagslam_filters`, the one call of TagSLAM's observation filters for both
front-ends (``minimum_tag_area``'s drop with them, :func:`~vispose.tagslam.frame_filters.prefilter`).

``minimum_viewing_angle`` (``init_pose::pose_from_4``, "dropping tag with low viewing angle"):
a tag seen below it gives no pose, through the same "no valid pose" return as the ambiguity rule
below, so it too initialises nothing but joins the solve once its stamp and tag are posed
(``graph_utils::initialize_from`` adds every factor of a solved subgraph to the optimizer).

TagSLAM (``init_pose::pose_from_4``) measures how well a tag's own four corners pin its pose with
the test of Schweighofer and Pinz ("Robust pose estimation from a planar target", 2006): the
camera is turned to look straight at the tag's centre, the tag's rotation is written
``Rz(gamma) Ry(beta) Rz(alpha)``, and the object-space error of the corners (their distance to
the lines of sight, the translation at its optimum) is a function of ``beta`` alone with one or
two minima, the pose found and its flipped twin. The *ambiguity ratio* is the error at the lower
minimum over that at the higher one (0 with a single minimum): near 0 the flip fits much worse,
near 1 both fit alike. An observation seen below ``ambiguity_angle_threshold`` (the viewing
angle, 90 degrees head-on: :func:`~vispose.tagslam.frame_filters.viewing_angle_deg`) whose ratio
is above ``max_ambiguity_ratio`` gives TagSLAM no pose: it initialises no camera, rig, body or
tag pose, yet its projection factor joins the optimisation once the poses it ties are known from
other observations, priors or odometry. A pose that only such observations could give is not
initialised: TagSLAM drops it with those observations (a new tag waits for a clear view; a stamp
seen only that way gets no pose).

Here the batch does the same: :func:`init_view` hands initialisation a copy of the problem in
which those observations offer no IPPE pose (``ippe_rms`` infinite, as for a missing IPPE
solution; :mod:`vispose.tagslam.init` then poses no frame and places no tag from them, but still
scores candidates on them); the solve uses every observation whose stamp and tag got a pose,
and the summary counts the others with their reason (:mod:`vispose.tagslam.rig_unused`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from vispose.tagslam.frame_filters import FrameDrops, drop_lines, prefilter, viewing_angle_deg
from vispose.tagslam.observations import Observations
from vispose.tagslam.rig_graph import RigProblem
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.tagslam.tagslam_config import TagslamConfig
from vispose.typing import F64

_Z = np.array([0.0, 0.0, 1.0])


def _turn_to_centre(t: F64) -> F64:
    """Per observation ``(M, 3, 3)``: the rotation taking the direction of ``t`` (M, 3) to the
    optical axis (identity where ``t`` is on it)."""
    axis = np.cross(t, _Z)
    s = np.linalg.norm(axis, axis=1)
    c = t[:, 2] / np.linalg.norm(t, axis=1)
    k = axis / np.maximum(s, 1e-300)[:, None]
    ang = np.arctan2(s / np.linalg.norm(t, axis=1), c)
    K = np.zeros((len(t), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K -= np.transpose(K, (0, 2, 1))
    sa, ca = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
    return np.eye(3)[None] + sa * K + (1.0 - ca) * (K @ K)


def _rot_z(a: F64) -> F64:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _zyz(R: F64) -> tuple[F64, F64]:
    """``gamma, alpha`` (M,) of ``R = Rz(gamma) Ry(beta) Rz(alpha)``, beta in [0, pi]."""
    gamma = np.arctan2(R[:, 1, 2], R[:, 0, 2])
    alpha = np.arctan2(R[:, 2, 1], -R[:, 2, 0])
    flat = np.hypot(R[:, 0, 2], R[:, 1, 2]) < 1e-9  # tag square to the line of sight: gamma free
    gamma = np.where(flat, 0.0, gamma)
    alpha = np.where(flat, np.arctan2(R[:, 1, 0], R[:, 1, 1]), alpha)
    return gamma, alpha


def _error_polynomial(rays: F64, obj: F64, R_z: F64) -> F64:
    """Coefficients ``(M, 5)``, lowest first, of ``f(b)`` with the object-space error
    ``E(beta) = f(b) / (1 + b^2)^2``, ``b = tan(beta / 2)``: ``rays`` (M, 4, 3) the lines of sight,
    ``obj`` (M, 4, 3) the corners turned by ``Rz(alpha)``, the translation at its optimum."""
    ImV = np.eye(3) - rays[..., :, None] * rays[..., None, :] / np.sum(rays**2, axis=-1)[..., None, None]
    G = np.linalg.inv(ImV.sum(axis=1))  # (M, 3, 3)
    p0, p1, p2 = obj[..., 0], obj[..., 1], obj[..., 2]
    # Ry(beta) p = K(p) [1, b, b^2] / (1 + b^2)
    Kp = np.stack(
        [np.stack([p0, 2 * p2, -p0], -1), np.stack([p1, 0 * p1, p1], -1), np.stack([p2, -2 * p0, -p2], -1)], -2
    )
    C = ImV @ R_z[:, None] @ Kp  # (M, 4, 3, 3)
    F = C - ImV @ (G @ C.sum(axis=1))[:, None]  # residuals with the optimal translation
    FTF = np.einsum("mkij,mkil->mjl", F, F)
    f = np.zeros((len(obj), 5))
    for i in range(3):
        for j in range(3):
            f[:, i + j] += FTF[:, i, j]
    return f


def _minima_ratio(f: F64) -> F64:
    """Per row of ``f`` (:func:`_error_polynomial`): the error at the lower minimum of ``E`` over
    that at the higher one; 0 with one minimum (or none found)."""
    # E'(b) (1 + b^2)^3 = f'(b) (1 + b^2) - 4 b f(b), a quartic g (its b^5 terms cancel)
    g = np.stack(
        [f[:, 1], 2 * f[:, 2] - 4 * f[:, 0], 3 * f[:, 3] - 3 * f[:, 1], 4 * f[:, 4] - 2 * f[:, 2], -f[:, 3]], 1
    )
    quartic = np.abs(g[:, 4]) > 1e-12 * np.max(np.abs(g), axis=1)
    roots = np.full((len(f), 4), np.nan + 0j)
    if quartic.any():
        c = g[quartic, :4] / g[quartic, 4:5]
        C = np.zeros((len(c), 4, 4))
        C[:, 0] = -c[:, ::-1]
        C[:, 1, 0] = C[:, 2, 1] = C[:, 3, 2] = 1.0
        roots[quartic] = np.linalg.eigvals(C)
    for m in np.flatnonzero(~quartic):  # a lower degree (a minimum at beta = pi): rare
        r = np.polynomial.polynomial.polyroots(np.trim_zeros(g[m], "b")) if np.any(g[m]) else np.zeros(0)
        roots[m, : len(r)] = r
    real = np.abs(roots.imag) <= 1e-8 * np.maximum(1.0, np.abs(roots))
    b = np.where(real, roots.real, 0.0)
    powers = b[..., None] ** np.arange(5)  # (M, 4, 5)
    slope = np.einsum("mrk,mk->mr", powers[..., :4], g[:, 1:] * np.arange(1, 5))  # g'(b): E'' > 0 at a minimum
    minimum = real & (slope > 0)
    E = np.einsum("mrk,mk->mr", powers, f) / (1.0 + b**2) ** 2
    two = minimum.sum(axis=1) == 2
    lo = np.min(np.where(minimum, E, np.inf), axis=1)
    hi = np.max(np.where(minimum, E, -np.inf), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.clip(lo / hi, 0.0, 1.0)
    return np.where(two & (hi > 0), ratio, 0.0)


def ambiguity_ratio(obs: Observations) -> F64:
    """Per observation: TagSLAM's ambiguity ratio of its best IPPE pose (module docstring), from its
    undistorted corners; 0 where its pose is not flipped by a second minimum."""
    if len(obs) == 0:
        return np.zeros(0)
    T = obs.ippe[:, 0]
    ok = np.all(np.isfinite(T), axis=(1, 2)) & np.all(np.isfinite(obs.xy_norm), axis=(1, 2))
    out = np.zeros(len(obs))
    if not ok.any():
        return out
    T, xy, size = T[ok], obs.xy_norm[ok], obs.size[ok]
    R_t = _turn_to_centre(T[:, :3, 3])
    gamma, alpha = _zyz(R_t @ T[:, :3, :3])
    rays = np.einsum("mij,mkj->mki", R_t, np.concatenate([xy, np.ones((*xy.shape[:2], 1))], axis=-1))
    corners = tag_corners_tag(1.0)[None] * size[:, None, None]
    obj = np.einsum("mij,mkj->mki", _rot_z(alpha), corners)
    out[ok] = _minima_ratio(_error_polynomial(rays, obj, _rot_z(gamma)))
    return out


def at_risk(obs: Observations, angle_deg: float, max_ratio: float) -> NDArray[np.bool_]:
    """Per observation: seen below ``angle_deg`` with an ambiguity ratio above ``max_ratio``."""
    low = viewing_angle_deg(obs) < angle_deg
    risky = np.zeros(len(obs), dtype=bool)
    if low.any():
        risky[low] = ambiguity_ratio(obs.subset(low)) > max_ratio
    return risky


def withhold_poses(obs: Observations, mask: NDArray[np.bool_]) -> Observations:
    """``obs`` with the IPPE poses of the observations in ``mask`` withheld from initialisation
    (``ippe_rms`` infinite: :mod:`vispose.tagslam.init` poses no frame and places no tag from them)."""
    return replace(obs, ippe_rms=np.where(mask[:, None], np.inf, obs.ippe_rms))


def withheld(obs: Observations, cfg: TagslamConfig) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per observation, the two reasons TagSLAM's ``pose_from_4`` gives it no pose, in its order:
    seen below ``minimum_viewing_angle``; else at risk of flipping (:func:`at_risk`)."""
    oblique = viewing_angle_deg(obs) < cfg.minimum_viewing_angle_deg
    return oblique, at_risk(obs, *cfg.ambiguity) & ~oblique


def _line(what: str, masks: Sequence[NDArray[np.bool_]], names: Sequence[str]) -> list[str]:
    n = [int(m.sum()) for m in masks]
    if not sum(n):
        return []
    cams = ", ".join(f"{c} {k}" for c, k in zip(names, n) if k)
    return [
        f"observations not used to initialise a pose ({what}, as TagSLAM): {sum(n)} ({cams});"
        " they join the solve where other observations pose their stamp and tag"
    ]


def init_observations(
    obs: Sequence[Observations],
    cfg: TagslamConfig,
    names: Sequence[str],
    masks: Sequence[tuple[NDArray[np.bool_], NDArray[np.bool_]]] | None = None,
) -> tuple[list[Observations], list[str]]:
    """Per camera, its observations as initialisation sees them (those :func:`withheld` offer no
    IPPE pose, :func:`withhold_poses`; ``masks`` its result where known), and one summary line
    per reason (none withheld: no line)."""
    masks = [withheld(o, cfg) for o in obs] if masks is None else masks
    a, r = cfg.ambiguity
    lines = _line(
        f"seen below minimum_viewing_angle {cfg.minimum_viewing_angle_deg:g} deg", [m[0] for m in masks], names
    )
    lines += _line(
        f"seen below ambiguity_angle_threshold {a:g} deg with an ambiguity ratio above max_ambiguity_ratio {r:g}",
        [m[1] for m in masks],
        names,
    )
    return [withhold_poses(o, m[0] | m[1]) if (m[0] | m[1]).any() else o for o, m in zip(obs, masks)], lines


@dataclass(frozen=True)
class FilteredObservations:
    """What TagSLAM's observation filters leave, per camera: ``obs`` the solve's (``minimum_tag_area``
    applied), ``init_obs`` the same rows as initialisation sees them, ``withheld`` the mask of
    the rows whose poses it does not see (judged by no ``max_subgraph_error``), the summary lines."""

    obs: list[Observations]
    init_obs: list[Observations]
    withheld: list[NDArray[np.bool_]]
    lines: list[str]


def apply_tagslam_filters(
    obs: Sequence[Observations], cfg: TagslamConfig, names: Sequence[str], drops: FrameDrops
) -> FilteredObservations:
    """TagSLAM's observation filters, the one call of both front-ends: ``minimum_tag_area`` drops
    (:func:`~vispose.tagslam.frame_filters.prefilter`, counted in ``drops``), then
    ``minimum_viewing_angle`` and the ambiguity rule withhold poses from initialisation only."""
    kept = prefilter(obs, cfg, names, drops)
    masks = [withheld(o, cfg) for o in kept]
    init_obs, lines = init_observations(kept, cfg, names, masks)
    return FilteredObservations(kept, init_obs, [a | b for a, b in masks], lines)


def init_view(prob: RigProblem, filtered: FilteredObservations) -> RigProblem:
    """The problem initialisation sees: ``prob`` (whose observations are ``filtered.obs``) with
    the observations' IPPE poses withheld as :func:`apply_tagslam_filters` decided."""
    if len(prob.obs) != len(filtered.obs) or any(a is not b for a, b in zip(prob.obs, filtered.obs)):
        raise ValueError("init_view: the problem's observations are not the filtered ones")
    return replace(prob, obs=list(filtered.init_obs))


def folder_filters(obs: Observations, cfg: TagslamConfig | None, name: str) -> tuple[FilteredObservations, list[str]]:
    """The image-folder front-end's one camera through :func:`apply_tagslam_filters` (``cfg`` None,
    a tags file of ours: nothing filtered), and all its summary lines (drops included)."""
    if cfg is None:
        return FilteredObservations([obs], [obs], [np.zeros(len(obs), dtype=bool)], []), []
    drops = FrameDrops()
    filtered = apply_tagslam_filters([obs], cfg, [name], drops)
    return filtered, drop_lines(cfg, drops) + filtered.lines


__all__ = [
    "FilteredObservations",
    "ambiguity_ratio",
    "apply_tagslam_filters",
    "at_risk",
    "folder_filters",
    "init_observations",
    "init_view",
    "withheld",
    "withhold_poses",
]
