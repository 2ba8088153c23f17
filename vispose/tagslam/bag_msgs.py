"""The AprilTag detection messages a bag may carry, and how each becomes corner observations.

=================================================  ==========================================
message type                                       what it carries
=================================================  ==========================================
``apriltag_msgs/ApriltagArrayStamped`` (ROS1)      ``apriltags[]``: id, family, hamming,
                                                   ``corners[4]`` (TagSLAM's own input)
``apriltag_msgs/AprilTagDetectionArray`` (ROS2)    ``detections[]``: id, family, hamming,
                                                   ``corners[4]`` (christianrauch/apriltag_ros)
``apriltag_ros/AprilTagDetectionArray`` (ROS1/2)   ``detections[]``: ``id[]``, ``size[]`` and
                                                   the pose ``cam_T_tag`` only (AprilRobotics)
=================================================  ==========================================

apriltag_ros publishes no corners: the four corners of each single-tag detection are its pose's
corners of a tag of ``size`` (TagSLAM's tag frame and corner order, :func:`tag_corners_tagslam`)
projected through the camera's calibration from cameras.yaml. A bundle (several ids in one
detection: one pose for a whole layout the message does not carry) cannot be split into tags
and is dropped, counted. How close such corners come to the detected ones is measured in
``tests/vispose/tagslam/test_tagslam_bag_types.py`` (:data:`POSE_CORNERS_NOTE`).

Tag ids are checked against the message's family (:data:`~vispose.tagslam.tag_model.FAMILY_SIZES`;
any family's range where the message names none).
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from vispose.camera import CameraModel
from vispose.tagslam.tag_model import FAMILY_SIZES, MAX_TAG_ID, TAGSLAM_R_APRILTAG, tag_corners_tag
from vispose.transforms import make_T, quat_to_matrix
from vispose.typing import F64

_POINT = "geometry_msgs/Point"
#: the definitions (ROS msg text) of every supported type, for ROS2 bags that do not store them
DEFINITIONS = {
    "apriltag_msgs/msg/Apriltag": (
        f"int32 id\nstring family\nint32 hamming\nint32 border\nint32 bits\n{_POINT} center\n{_POINT}[4] corners\n"
    ),
    "apriltag_msgs/msg/ApriltagArrayStamped": "std_msgs/Header header\napriltag_msgs/Apriltag[] apriltags\n",
    "apriltag_msgs/msg/Point": "float64 x\nfloat64 y\n",
    "apriltag_msgs/msg/AprilTagDetection": (
        "string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
        "apriltag_msgs/Point centre\napriltag_msgs/Point[4] corners\nfloat64[9] homography\n"
    ),
    "apriltag_msgs/msg/AprilTagDetectionArray": "std_msgs/Header header\napriltag_msgs/AprilTagDetection[] detections\n",
    "apriltag_ros/msg/AprilTagDetection": "int32[] id\nfloat64[] size\ngeometry_msgs/PoseWithCovarianceStamped pose\n",
    "apriltag_ros/msg/AprilTagDetectionArray": "std_msgs/Header header\napriltag_ros/AprilTagDetection[] detections\n",
}
#: supported array types -> (the list field, whether it carries corners or poses)
SUPPORTED = {
    "apriltag_msgs/msg/ApriltagArrayStamped": ("apriltags", "corners"),
    "apriltag_msgs/msg/AprilTagDetectionArray": ("detections", "corners"),
    "apriltag_ros/msg/AprilTagDetectionArray": ("detections", "poses"),
}
#: what the summary says of corners made from apriltag_ros poses (measured in the test named above)
POSE_CORNERS_NOTE = (
    "corners projected from apriltag_ros poses through cameras.yaml (synthetic case, 0.5 px corner noise:"
    " 0.35 px RMS from the detected corners, a pose's 6 numbers fitting their 8; exact without noise,"
    " if the driver used this calibration)"
)
#: a tag larger than this (m) is not a tag
MAX_TAG_SIZE_M = 100.0

# the reasons a detection is dropped, as the summary words them
NON_FINITE = "with non-finite corners"
NON_FINITE_POSE = "apriltag_ros poses not finite"
BUNDLE = "apriltag_ros bundles (several ids, one pose: not split into tags)"
NOT_PROJECTED = "apriltag_ros poses whose corners do not project (behind the camera)"


class BadMessage(Exception):
    """A message that is not what its type says (the caller names the message and topic)."""


def pose_T(translation: Any, rotation: Any) -> F64:
    """The (4, 4) transform of a ROS ``geometry_msgs`` position and quaternion (normalised);
    ``ValueError`` for a non-finite position or a zero or non-finite quaternion."""
    q = np.array([rotation.w, rotation.x, rotation.y, rotation.z], dtype=np.float64)
    t = np.array([translation.x, translation.y, translation.z], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not (np.all(np.isfinite(t)) and math.isfinite(norm) and norm > 0.0):
        raise ValueError(f"not a pose: position {t.tolist()}, quaternion {q.tolist()}")
    return make_T(quat_to_matrix(q / norm), t)


def extra_types() -> dict[str, Any]:
    """The supported types for a ROS2 typestore (``rosbags`` field definitions)."""
    from rosbags.typesys import get_types_from_msg

    out: dict[str, Any] = {}
    for name, text in DEFINITIONS.items():
        out.update(get_types_from_msg(text, name))
    return out


def supported_text() -> str:
    return ", ".join(n.replace("/msg/", "/") for n in SUPPORTED)


def tag_corners_tagslam(size: float) -> F64:
    """The corners ``(4, 3)`` in TagSLAM's tag frame and order (``(-s,-s), (s,-s), (s,s), (-s,s)``),
    which apriltag_ros uses for its pose and apriltag_msgs for its corners."""
    return tag_corners_tag(size) @ TAGSLAM_R_APRILTAG.T


def _tag_id(value: Any, family: str) -> int:
    if not isinstance(value, int | np.integer):
        raise BadMessage(f"tag id {value!r} is not an integer")
    n = FAMILY_SIZES.get(family, MAX_TAG_ID + 1)
    if not 0 <= int(value) < n:
        raise BadMessage(f"tag id {int(value)} is outside {family or 'every AprilTag family'} (0..{n - 1})")
    return int(value)


def _corner_tags(tags: Any, drops: Counter[str]) -> list[tuple[int, int, F64]]:
    out = []
    for tag in tags:
        family = str(getattr(tag, "family", "") or "")
        tid = _tag_id(tag.id, family)
        hamming = int(getattr(tag, "hamming", 0))
        if hamming < 0:
            raise BadMessage(f"tag {tid}: hamming distance {hamming} is negative")
        pts = tag.corners
        if len(pts) != 4:
            raise BadMessage(f"tag {tid} has {len(pts)} corners, expected 4")
        uv = np.array([[float(q.x), float(q.y)] for q in pts], dtype=np.float64)
        if not np.all(np.isfinite(uv)):
            drops[NON_FINITE] += 1
            continue
        out.append((tid, hamming, uv))
    return out


def _pose_tags(tags: Any, drops: Counter[str], camera: CameraModel | None) -> list[tuple[int, int, F64]]:
    out = []
    for tag in tags:
        ids, sizes = list(tag.id), list(tag.size)
        if not ids or len(sizes) != len(ids):
            raise BadMessage(f"a detection with {len(ids)} id(s) and {len(sizes)} size(s)")
        if len(ids) > 1:
            drops[BUNDLE] += 1
            continue
        tid, size = _tag_id(ids[0], ""), float(sizes[0])
        if not (math.isfinite(size) and 0.0 < size <= MAX_TAG_SIZE_M):
            raise BadMessage(f"tag {tid}: size {size} m is not within (0, {MAX_TAG_SIZE_M:g}]")
        try:
            cam_T_tag = pose_T(tag.pose.pose.pose.position, tag.pose.pose.pose.orientation)
        except ValueError:
            drops[NON_FINITE_POSE] += 1
            continue
        if camera is None:
            raise BadMessage("apriltag_ros poses need the camera's calibration to give corners")
        pts = tag_corners_tagslam(size) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
        uv, ok = camera.project_valid(pts)
        if not (np.all(ok) and np.all(np.isfinite(uv))):
            drops[NOT_PROJECTED] += 1
            continue
        out.append((tid, 0, uv))
    return out


def detections_of(
    msg: Any, msgtype: str, drops: Counter[str], camera: CameraModel | None
) -> list[tuple[int, int, F64]]:
    """``(tag id, hamming, corners (4, 2))`` of each usable detection in one message of a
    :data:`SUPPORTED` type; what is dropped is counted in ``drops`` by reason; a message that is
    not what its type says raises :class:`BadMessage`."""
    field, carries = SUPPORTED[msgtype]
    try:
        tags = getattr(msg, field)
        if carries == "corners":
            return _corner_tags(tags, drops)
        return _pose_tags(tags, drops, camera)
    except (AttributeError, TypeError, ValueError) as exc:  # a bag's own definition under a known name
        raise BadMessage(f"not the layout of {msgtype}: {type(exc).__name__}: {exc}") from None


__all__ = [
    "BUNDLE",
    "DEFINITIONS",
    "NON_FINITE",
    "NON_FINITE_POSE",
    "NOT_PROJECTED",
    "POSE_CORNERS_NOTE",
    "SUPPORTED",
    "BadMessage",
    "detections_of",
    "extra_types",
    "pose_T",
    "supported_text",
    "tag_corners_tagslam",
]
