"""A moving body's odometry from the bag (TagSLAM's ``odom_topic``): relative pose factors between
consecutive stamps, as TagSLAM's OdometryProcessor makes them.

Each nav_msgs/Odometry message is matched to a stamp of the solve: the same header stamp (TagSLAM's
exact sync), or with ``use_approximate_sync`` the nearest stamp within half the stamps' median
interval (one message per stamp, the nearest; the others are not used, as TagSLAM drops them).
Between consecutive matched messages the body's motion is ``T_body_odom odom_prev^-1 odom_curr
T_body_odom^-1``; its noise (diagonal sigmas, rotation first, as TagSLAM's ``PoseNoise::make``;
the message's own covariance is not read, as TagSLAM does not) is fixed where the config gives
both ``odom_*_noise``, else adaptive (TagSLAM's ``makeAdaptiveNoise``): the deviation of the
motion from the previous link's constant velocity (position) and angular velocity (rotation
vector), clamped to ``[min, max] * dt^2`` of the configured accelerations, ``dt`` the interval
between the two stamps of the solve (TagSLAM's frame time ``t``; with approximate sync not the
messages' own stamps). A later message matched to a stamp already linked is not used (TagSLAM
drops a frame whose stamp is not newer), counted in the summary. Stamps without a tag are posed
through these factors from a neighbour that has one.

Every moving body with an ``odom_topic`` is linked so (TagSLAM runs one OdometryProcessor per
body): the rig's links join its poses ``x``, another moving body's (:func:`moving_odometry`,
``RigProblem.moving_odometry``) its own poses ``d``, which then exist at every stamp its links
carry from one where it is seen (:func:`linked_stamps`, :func:`chain_moving`), as TagSLAM poses
it there.

The messages are read with the detections, in the same pass over the bag
(:func:`vispose.tagslam.bag.load_bag_detections` with ``odometry_topics``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vispose.errors import VisposeError
from vispose.tagslam.problem import RigProblem
from vispose.tagslam.sync import half_median_interval, match_nearest
from vispose.tagslam.tagslam_config import OdomSpec, TagslamConfig
from vispose.transforms import invert_T, matrix_to_rotvec
from vispose.typing import F64, I64


@dataclass(frozen=True)
class OdometryLinks:
    """``links``: ``(stamp index a, stamp index b, body_a_T_body_b, sigmas (6,) rotation first)``."""

    topic: str
    read: int
    matched: int
    links: list[tuple[int, int, F64, F64]]
    repeated: int = 0  # matched messages at a stamp an earlier one was matched to: not used

    def line(self, body: str | None = None) -> str:
        """The summary's line: ``odometry: ...`` (the rig's), ``odometry of moving body NAME: ...``."""
        head = "odometry" if body is None else f"odometry of moving body {body}"
        again = f", {self.repeated} at a stamp an earlier message is at: not used" if self.repeated else ""
        return (
            f"{head}: {self.read} messages on {self.topic}, {self.matched} at a stamp of the solve"
            f" ({self.read - self.matched} at none: not used{again}), {len(self.links)} relative pose factors"
        )


def _noise(spec: OdomSpec, delta: F64, dt: float, last: tuple[F64, F64]) -> tuple[F64, tuple[F64, F64]]:
    dx, da = delta[:3, 3], matrix_to_rotvec(delta[:3, :3])
    dpos = float(np.linalg.norm(dx - last[0] * dt))
    dang = float(np.linalg.norm(da - last[1] * dt))
    if spec.fixed_noise is not None:
        rot, pos = spec.fixed_noise
    else:
        dt2 = dt * dt
        pos = min(max(dpos, spec.acceleration[0] * dt2), spec.acceleration[1] * dt2)
        rot = min(max(dang, spec.angular_acceleration[0] * dt2), spec.angular_acceleration[1] * dt2)
    return np.array([rot] * 3 + [pos] * 3), (dx / dt, da / dt)


def odometry_links(
    odometry: Mapping[str, tuple[I64, F64]], spec: OdomSpec, stamps_ns: I64, approximate: bool, bag: str | Path
) -> OdometryLinks:
    """The relative pose factors of ``spec``'s topic over the solve's stamps (module docstring).
    ``odometry``: the messages read from ``bag`` per topic (``BagDetections.odometry``, read with
    ``odometry_topics=[spec.topic]``); none on the topic is an error naming the bag."""
    if spec.topic not in odometry or len(odometry[spec.topic][0]) == 0:
        raise VisposeError(f"no nav_msgs/Odometry messages on {spec.topic}", path=bag, hint="check odom_topic")
    ns, poses = odometry[spec.topic]
    order = np.argsort(ns, kind="stable")
    ns, poses = ns[order], poses[order]
    if approximate:
        to_stamp = match_nearest(stamps_ns, ns, half_median_interval(stamps_ns))
    else:
        have = set(stamps_ns.tolist())
        to_stamp = {int(s): int(s) for s in ns if int(s) in have}
    index = {int(s): k for k, s in enumerate(stamps_ns)}
    kept = [(index[to_stamp[int(s)]], P) for s, P in zip(ns, poses) if int(s) in to_stamp]
    T, Ti = spec.body_T_odom, invert_T(spec.body_T_odom)
    links: list[tuple[int, int, F64, F64]] = []
    last = (np.zeros(3), np.zeros(3))
    k0, P0 = kept[0] if kept else (-1, np.eye(4))
    repeated = 0
    for k1, P1 in kept[1:]:
        if k1 <= k0:  # a second message at a stamp already linked: TagSLAM drops the frame
            repeated += 1
            continue
        delta = T @ invert_T(P0) @ P1 @ Ti
        dt = max(float(stamps_ns[k1] - stamps_ns[k0]) * 1e-9, 1e-3)  # the frames' interval, as TagSLAM's t
        sigmas, last = _noise(spec, delta, dt, last)
        links.append((k0, k1, delta, sigmas))
        k0, P0 = k1, P1
    return OdometryLinks(spec.topic, len(ns), len(kept), links, repeated)


def chain_poses(map_T_rig: dict[int, F64], links: list[tuple[int, int, F64, F64]]) -> dict[int, F64]:
    """``map_T_rig`` extended along the links to stamps without a pose (forward, then backward)."""
    out = dict(map_T_rig)
    for a, b, d, _ in sorted(links, key=lambda x: x[0]):
        if a in out and b not in out:
            out[b] = out[a] @ d
    for a, b, d, _ in sorted(links, key=lambda x: -x[1]):
        if b in out and a not in out:
            out[a] = out[b] @ invert_T(d)
    return out


def odometry_topics(cfg: TagslamConfig) -> list[str]:
    """The ``odom_topic`` of every moving body (the rig's and the others'), each once, in the
    config's order: the topics to read in the same pass as the detections."""
    return list(dict.fromkeys(b.odometry.topic for b in cfg.bodies if b.odometry is not None and not b.is_static))


def moving_odometry(
    cfg: TagslamConfig,
    prob: RigProblem,
    odometry: Mapping[str, tuple[I64, F64]],
    stamps_ns: I64,
    approximate: bool,
    bag: str | Path,
) -> list[str]:
    """The odometry of every moving body besides the rig that has an ``odom_topic``: its messages
    matched to the stamps and linked as the rig's (:func:`odometry_links`, the body's own
    ``T_body_odom`` and noise), into ``prob.moving_odometry``; returns the summary's lines."""
    lines = []
    for k, name in enumerate(prob.moving):
        spec = cfg.body(name).odometry
        if spec is None:
            continue
        links = odometry_links(odometry, spec, stamps_ns, approximate, bag)
        prob.moving_odometry[k] = links.links
        lines.append(links.line(name))
    return lines


def linked_stamps(seen: set[int], known: set[int], links: list[tuple[int, int, F64, F64]]) -> set[int]:
    """The stamps of ``known`` that ``links`` (both ends in ``known``) connect to a stamp of ``seen``
    (``seen`` included): where a body's odometry carries its pose from a stamp it is seen at."""
    adjacent: dict[int, list[int]] = {}
    for a, b, _, _ in links:
        if a in known and b in known:
            adjacent.setdefault(a, []).append(b)
            adjacent.setdefault(b, []).append(a)
    out, todo = set(seen), list(seen)
    while todo:
        for n in adjacent.get(todo.pop(), []):
            if n not in out:
                out.add(n)
                todo.append(n)
    return out


def chain_moving(
    map_T_moving: dict[tuple[int, int], F64], links: Mapping[int, list[tuple[int, int, F64, F64]]]
) -> dict[tuple[int, int], F64]:
    """``map_T_moving`` extended along each moving body's links (:func:`chain_poses`) to stamps
    where it has no pose yet (never seen bodies stay without)."""
    out = dict(map_T_moving)
    for k, body_links in links.items():
        poses = chain_poses({s: T for (kk, s), T in map_T_moving.items() if kk == k}, body_links)
        out.update({(k, s): T for s, T in poses.items()})
    return out


__all__ = [
    "OdometryLinks",
    "chain_moving",
    "chain_poses",
    "linked_stamps",
    "moving_odometry",
    "odometry_links",
    "odometry_topics",
]
