"""Static cameras watching a moving body (TagSLAM test_4's wand, test_15's cube): the same problem
as a moving rig among static tags, with the two bodies' roles swapped.

When every camera sits on one static body C and exactly one moving body W carries tags (and no
static body does), the camera at stamp s sees W's tags through
``cam_T_tag = (map_T_C rig_T_cam)^-1 map_T_W(s) W_T_tag``, which is the rig problem with W as the
static world (its pose the identity, tight) and C moving: ``W_T_C(s) = map_T_W(s)^-1 map_T_C``.
So the config is solved with the roles swapped and W's trajectory follows from C's pose prior:
``map_T_W(s) = map_T_C W_T_C(s)^-1`` (C without a pose prior: the identity, said in the summary).
C's poses per stamp are not tied to one another (nothing moves C, as nothing ties W's poses
without odometry), so the answer is that of the unswapped problem, and of the general static-camera
solve (``RigProblem.static_rig``: C one pose, W posed per stamp), which covers the other cases
(several moving bodies, static tags besides); the swap stays for the one-body case because it also
runs TagSLAM's ``amnesia`` (test_15) and the watched body's fake odometry through the rig's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from vispose.tagslam.rig_files import RigCamera
from vispose.tagslam.tagslam_config import PosePrior, TagslamConfig
from vispose.transforms import invert_T
from vispose.typing import F64

_TIGHT = 1e-6


@dataclass(frozen=True)
class Watched:
    """The swapped config, the watched (moving) body, the cameras' static body and its pose."""

    config: TagslamConfig
    body: str
    camera_body: str
    map_T_camera_body: F64
    camera_body_posed: bool  # False: the camera body had no pose prior (map frame = its frame)
    static_default: str | None = None  # a static default body without listed tags: its ids are dropped

    def trajectory(self, body_T_cameras: dict[int, F64]) -> dict[int, F64]:
        """``map_T_W`` per stamp from the swapped problem's ``W_T_C`` per stamp."""
        return {s: self.map_T_camera_body @ invert_T(T) for s, T in body_T_cameras.items()}

    def line(self) -> str:
        where = "its pose prior" if self.camera_body_posed else "the identity (no pose prior: the map is its frame)"
        out = (
            f"watched: {self.body} moving before static cameras on {self.camera_body}; solved in {self.body}'s"
            f" frame, placed through {self.camera_body}'s pose ({where})"
        )
        if self.static_default is not None:
            out += (
                f"; default_body {self.static_default} is static and lists no tags: ids no body lists are"
                " dropped (counted), the swap has no static tags"
            )
        return out


def watched_body(cfg: TagslamConfig, cams: list[RigCamera]) -> Watched | None:
    """The swap (module docstring) where the cameras' body is static and watches exactly one moving
    body and no static tags; None otherwise (a moving rig; static cameras watching several moving
    bodies or static tags too, or a body with odometry, which links its own poses there: the
    general path, ``RigProblem.static_rig``)."""
    names = {c.rig_body for c in cams}
    known = {b.name for b in cfg.bodies}
    if len(names) != 1 or not names <= known or not cfg.body(next(iter(names))).is_static:
        return None
    cam_body = cfg.body(names.pop())
    movers = [b for b in cfg.bodies if not b.is_static and (b.tags or b.name == cfg.default_body)]
    static_tags = [b.name for b in cfg.bodies if b.is_static and b.tags]
    # hook (issue #26 default_body): a static default body that lists no tags only receives ids
    # no body lists; with static cameras those are dropped and counted (TagSLAM test_24's "lab")
    default = cfg.body(cfg.default_body) if cfg.default_body is not None else None
    static_default = default.name if default is not None and default.is_static and not default.tags else None
    if len(movers) != 1 or static_tags or movers[0].odometry is not None:  # its odometry: the general path's
        return None
    mover = movers[0]
    eye = PosePrior(np.eye(4), np.full(3, _TIGHT), np.full(3, _TIGHT))
    swapped = [
        replace(mover, is_static=True, pose=eye)
        if b is mover
        else replace(b, is_static=False, pose=None)
        if b is cam_body
        else b
        for b in cfg.bodies
    ]
    pose = cam_body.pose.T if cam_body.pose is not None else np.eye(4)
    swapped_cfg = replace(cfg, bodies=swapped, default_body=None if static_default else cfg.default_body)
    return Watched(swapped_cfg, mover.name, cam_body.name, pose, cam_body.pose is not None, static_default)


__all__ = ["Watched", "watched_body"]
