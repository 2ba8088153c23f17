"""Bags (``rosbags``, pure Python): AprilTag detections in, TagSLAM's odometry and /tf out.

* :func:`load_bag_detections`: the detection messages on each camera's ``tagtopic`` (the types
  of :mod:`vispose.tagslam.bag_msgs`, checked per connection up front) -> one
  :class:`BagDetections` (stamps in integer nanoseconds of the header stamp, corners as the
  detector wrote them, or projected from apriltag_ros poses), with what was dropped counted, and
  the ``nav_msgs/Odometry`` on the ``odometry_topics`` asked for, read in the same pass (the bag
  is opened and decompressed once per run);
* :func:`load_bag_odometry`: ``nav_msgs/Odometry`` per topic -> stamps and ``world_T_body``;
* :func:`load_bag_tf`: the last ``/tf`` transform of every (parent, child) pair.

Opening (ROS1 ``.bag``/``.bag.bz2`` with the decompression capped, ROS2 folders) and the one error
for a damaged bag are :mod:`vispose.tagslam.bag_open`'s.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.tagslam.bag_msgs import POSE_CORNERS_NOTE, SUPPORTED, BadMessage, detections_of, pose_T, supported_text
from vispose.tagslam.bag_open import DEFAULT_MAX_BYTES, decode, iter_messages, message_error, open_bag, raw_messages
from vispose.typing import F64, I64

#: the odometry message type (TagSLAM's odom_topic, and its own /tagslam/odom/body_* output)
ODOMETRY = "nav_msgs/msg/Odometry"
#: the reason repeated copies of a detection are dropped, as the summary words it
REPEATED = "repeated (same stamp, camera, tag and corners: kept the first)"


@dataclass(frozen=True)
class BagDetections:
    """N tag detections: ``stamp_ns`` (N,), ``camera`` (N,) index into ``cameras``, ``tag`` (N,),
    ``hamming`` (N,), ``corners_uv`` (N, 4, 2); ``frames_ns`` every stamp with a message (sorted).
    ``read``: the detections the messages held; ``dropped``: ``(reason, count)`` of those not
    passed on (``read == len + sum of dropped``); ``notes``: how corners were obtained, where
    not read as such."""

    cameras: tuple[str, ...]
    stamp_ns: I64
    camera: I64
    tag: I64
    hamming: I64
    corners_uv: F64
    frames_ns: I64
    read: int = -1
    dropped: tuple[tuple[str, int], ...] = ()
    notes: tuple[str, ...] = ()
    camera_frames: tuple[I64, ...] = ()  # per camera: the stamps of its messages (empty ones too)
    # per odometry topic asked for and present: (stamps_ns (N,), world_T_body (N, 4, 4)), bag order
    odometry: dict[str, tuple[I64, F64]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    def line(self) -> str:
        """One summary line: read, each reason dropped, passed on."""
        drops = "".join(f", {n} {why}" for why, n in self.dropped if n)
        text = f"bag: {self.read} tag detections read{drops}; {len(self)} passed on"
        return text + "".join(f"; {n}" for n in self.notes)


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _tag_connections(reader: Any, topics: Sequence[str], path: str | Path) -> list[Any]:
    """The connections on ``topics``, each of a supported type (else one error naming it)."""
    have = {c.topic for c in reader.connections}
    missing = [t for t in topics if t not in have]
    if missing:
        raise VisposeError(
            f"no messages on {', '.join(missing)}",
            path=path,
            hint="topics in the bag: " + ", ".join(sorted(have)[:12]) + " (check each camera's tagtopic)",
        )
    conns = [c for c in reader.connections if c.topic in topics]
    for c in conns:
        if c.msgtype not in SUPPORTED:
            raise VisposeError(
                f"topic {c.topic} carries {c.msgtype.replace('/msg/', '/')}, not tag detections",
                path=path,
                hint="supported: " + supported_text(),
            )
    return conns


def _distinct_topics(topics: Sequence[str], cameras: Sequence[str]) -> None:
    seen: dict[str, str] = {}
    for t, c in zip(topics, cameras):
        if t in seen:
            raise VisposeError(
                f"cameras {seen[t]} and {c} share tagtopic {t}: whose detections they are is unknown",
                key=f"{c}.tagtopic",
                hint="give each camera the topic of its own detections",
            )
        seen[t] = c


def _first_copies(stamp: I64, camera: I64, tag: I64, corners: F64) -> I64:
    """Indices (sorted) of the first copy of each detection repeated exactly (merged bags)."""
    if stamp.size == 0:
        return np.zeros(0, dtype=np.int64)
    bits = np.ascontiguousarray(corners.reshape(len(stamp), 8)).view(np.int64)
    rows = np.column_stack([stamp, camera, tag, bits])
    _, first = np.unique(rows, axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


def load_bag_detections(
    path: str | Path,
    topics: Sequence[str],
    cameras: Sequence[str],
    models: Sequence[CameraModel] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
    odometry_topics: Sequence[str] = (),
) -> BagDetections:
    """Detections on ``topics[i]`` (camera ``cameras[i]``, calibration ``models[i]``: needed for
    apriltag_ros poses); a topic missing from the bag, of an unsupported type, or shared by two
    cameras is an error; a message that cannot be read is one error naming it. The odometry on
    ``odometry_topics`` is read in the same pass into ``odometry`` (a topic absent from the bag
    is left out for the caller to name; one of another type is an error)."""
    _distinct_topics(topics, cameras)
    rows: list[tuple[int, int, int, int]] = []
    corners: list[F64] = []
    frames: list[set[int]] = [set() for _ in cameras]
    drops: Counter[str] = Counter()
    posed = set()
    odometry: dict[str, tuple[list[int], list[F64]]] = {}
    with open_bag(path, max_bytes) as reader:
        index = {t: i for i, t in enumerate(topics)}
        conns = _tag_connections(reader, topics, path) + _odometry_connections(reader, odometry_topics, path)
        for k, conn, msg in iter_messages(reader, conns, path):
            if conn.topic not in index:
                stamps, poses = odometry.setdefault(conn.topic, ([], []))
                ns, pose = _odometry_pose(path, k, conn, msg)
                stamps.append(ns)
                poses.append(pose)
                continue
            i = index[conn.topic]
            try:
                ns = _stamp_ns(msg.header)
                found = detections_of(msg, conn.msgtype, drops, None if models is None else models[i])
            except (BadMessage, AttributeError, TypeError, ValueError) as exc:
                raise message_error(path, k, conn, str(exc) if isinstance(exc, BadMessage) else exc) from None
            if SUPPORTED[conn.msgtype][1] == "poses":
                posed.add(cameras[i])
            frames[i].add(ns)
            for tag, hamming, uv in found:
                rows.append((ns, i, tag, hamming))
                corners.append(uv)
    n = len(rows)
    table = np.asarray(rows, dtype=np.int64).reshape(n, 4)
    uv = np.asarray(corners, dtype=np.float64).reshape(n, 4, 2)
    keep = _first_copies(table[:, 0], table[:, 1], table[:, 2], uv)
    drops[REPEATED] += n - len(keep)
    table, uv = table[keep], uv[keep]
    notes = (f"{', '.join(sorted(posed))}: {POSE_CORNERS_NOTE}",) if posed else ()
    return BagDetections(
        tuple(cameras),
        table[:, 0].copy(),
        table[:, 1].copy(),
        table[:, 2].copy(),
        table[:, 3].copy(),
        uv,
        np.asarray(sorted(set().union(*frames)), dtype=np.int64),
        read=len(keep) + sum(drops.values()),
        dropped=tuple((why, c) for why, c in drops.items() if c),
        notes=notes,
        camera_frames=tuple(np.asarray(sorted(f), dtype=np.int64) for f in frames),
        odometry={
            t: (np.asarray(ns, dtype=np.int64), np.asarray(P).reshape(-1, 4, 4)) for t, (ns, P) in odometry.items()
        },
    )


def _odometry_connections(reader: Any, topics: Sequence[str], path: str | Path) -> list[Any]:
    """The connections on the odometry ``topics`` that the bag has, each ``nav_msgs/Odometry``."""
    conns = [c for c in reader.connections if c.topic in set(topics)]
    for c in conns:
        if c.msgtype != ODOMETRY:
            raise VisposeError(
                f"topic {c.topic} carries {c.msgtype.replace('/msg/', '/')}, not nav_msgs/Odometry",
                path=path,
                hint="check the body's odom_topic in tagslam.yaml",
            )
    return conns


def _odometry_pose(path: str | Path, k: int, conn: Any, msg: Any) -> tuple[int, F64]:
    """Header stamp (ns) and ``world_T_body`` of a nav_msgs/Odometry message (a bad one is one
    error naming it)."""
    pose = _pose_of(path, k, conn, lambda: pose_T(msg.pose.pose.position, msg.pose.pose.orientation))
    try:
        return _stamp_ns(msg.header), pose
    except (AttributeError, TypeError, ValueError) as exc:
        raise message_error(path, k, conn, exc) from None


def _pose_of(path: str | Path, k: int, conn: Any, get: Any) -> F64:
    try:
        return get()  # type: ignore[no-any-return]
    except (AttributeError, TypeError, ValueError, ZeroDivisionError) as exc:
        raise message_error(path, k, conn, exc) from None


def load_bag_odometry(
    path: str | Path, topic_prefix: str = "/tagslam/odom/body_", max_bytes: int = DEFAULT_MAX_BYTES
) -> dict[str, tuple[I64, F64]]:
    """``{body: (stamps_ns (N,), world_T_body (N, 4, 4))}`` from every odometry topic with the
    prefix (``max_bytes``: the decompression cap, as for the detections)."""
    out: dict[str, tuple[list[int], list[F64]]] = {}
    with open_bag(path, max_bytes) as reader:
        conns = [c for c in reader.connections if c.topic.startswith(topic_prefix)]
        for k, conn, msg in iter_messages(reader, conns, path):
            stamps, poses = out.setdefault(conn.topic[len(topic_prefix) :], ([], []))
            ns, pose = _odometry_pose(path, k, conn, msg)
            stamps.append(ns)
            poses.append(pose)
    return {k: (np.asarray(s, dtype=np.int64), np.asarray(p)) for k, (s, p) in out.items()}


def load_bag_tf(path: str | Path, topic: str = "/tf", quiet_stop: int | None = 50) -> dict[tuple[str, str], F64]:
    """The last transform ``parent_T_child`` of each (parent, child) pair on ``topic``.

    Messages are decoded from the end backwards; with ``quiet_stop`` the walk stops once that
    many messages in a row added no new pair (TagSLAM republishes every frame at every stamp, so
    the tail has them all but one-off frames such as its ``o_tag_*``); ``None`` reads them all."""
    out: dict[tuple[str, str], F64] = {}
    with open_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        raws = list(raw_messages(reader, conns, path))
        quiet = 0
        for k, conn, raw in reversed(raws):
            msg = decode(reader, k, conn, raw, path)
            before = len(out)
            for tr in msg.transforms:
                key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                if key not in out:
                    out[key] = _pose_of(
                        path, k, conn, lambda t=tr: pose_T(t.transform.translation, t.transform.rotation)
                    )
            quiet = quiet + 1 if len(out) == before else 0
            if quiet_stop is not None and quiet >= quiet_stop:
                break
    return out


__all__ = ["REPEATED", "BagDetections", "load_bag_detections", "load_bag_odometry", "load_bag_tf", "open_bag"]
