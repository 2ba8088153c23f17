"""TagSLAM's ``tagslam.yaml``: bodies (simple, board, staggered_board), their tags and priors.

What is read (TagSLAM's meaning, see docs/tagslam.md "Coming from TagSLAM"):

* ``tagslam_parameters``: ``pixel_noise`` (corner sigma, px), ``use_approximate_sync``
  (:mod:`vispose.tagslam.sync`), ``minimum_viewing_angle``, ``minimum_tag_area``,
  ``max_subgraph_error`` and ``subgraph_abs_prior_*_noise`` (:mod:`vispose.tagslam.frame_filters`);
  every other parameter (they steer TagSLAM's incremental optimizer) is accepted and listed in
  :attr:`TagslamConfig.ignored`;
* top level: ``amnesia`` (:mod:`vispose.tagslam.amnesia`), ``max_hamming_distance`` (default 100);
* ``body_defaults``: ``position_noise`` / ``rotation_noise`` for poses given without noise;
* ``default_body``: tags listed nowhere belong to it (size ``default_tag_size``); without one,
  unlisted tags are ignored, as in TagSLAM;
* ``bodies``: ``is_static``, ``type`` (``simple`` with ``tags:``; ``board`` / ``staggered_board``
  with ``tag_start_id``, ``tag_rows``, ``tag_columns``, ``tag_size``, ``tag_spacing``,
  ``tag_position_noise``, ``tag_rotation_noise``, ``tag_bits`` and an optional board ``pose``),
  ``default_tag_size``, ``pose`` (position, rotation as a rotation vector, noises: a prior),
  ``ignore_tags``, ``max_hamming_distance``, ``override_tag_position_noise`` /
  ``override_tag_rotation_noise``, ``fake_odom_*_noise`` (:mod:`vispose.tagslam.fake_odom`),
  the ``odom_*`` keys (:mod:`vispose.tagslam.odometry`);
* ``squash`` (drop tag ids per time, camera and time, or camera) and ``tag_id_remap`` (per
  camera, or every camera, and time range);
* ``distance_measurements``, ``coordinate_measurements`` and ``plane_measurements`` (surveyed
  lengths on tag corners, factors of the graph).

Poses are converted to our tag frame on reading (:data:`~vispose.tagslam.tag_model.TAGSLAM_T_APRILTAG`):
``body_T_tag`` here maps our tag frame into the body frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vispose.keyed import Keyed, load_yaml
from vispose.tagslam.config_values import read_ambiguity, read_sigmas, read_tag_size, read_xyz
from vispose.tagslam.tag_model import MAX_TAG_ID, TAGSLAM_T_APRILTAG
from vispose.transforms import make_T, rotvec_to_matrix
from vispose.typing import F64

#: tagslam_parameters that have a meaning for a batch solve.
USED_PARAMETERS = (
    "pixel_noise",
    "use_approximate_sync",
    "minimum_viewing_angle",
    "ambiguity_angle_threshold",
    "max_ambiguity_ratio",
    "max_subgraph_error",
    "minimum_tag_area",
    "subgraph_abs_prior_position_noise",
    "subgraph_abs_prior_rotation_noise",
)
#: the body keys the reader uses (docs/tagslam.md lists each; any other is an ignored setting)
BODY_KEYS_USED = {
    "is_static",
    "type",
    "default_tag_size",
    "pose",
    "tags",
    "board",
    "staggered_board",
    "ignore_tags",
    "max_hamming_distance",
    "override_tag_position_noise",
    "override_tag_rotation_noise",
    *(f"odom_{k}" for k in ("topic", "translation_noise", "rotation_noise")),
    *(f"odom_{a}acceleration{m}" for a in ("", "angular_") for m in ("", "_noise_min", "_noise_max")),
    "T_body_odom",
    "fake_odom_translation_noise",
    "fake_odom_rotation_noise",
}
#: the top-level keys of tagslam.yaml the reader uses (docs/tagslam.md lists each)
TOP_KEYS_USED = {
    "tagslam_parameters",
    "body_defaults",
    "default_body",
    "bodies",
    "squash",
    "tag_id_remap",
    "distance_measurements",
    "coordinate_measurements",
    "plane_measurements",
    "amnesia",
    "max_hamming_distance",
}
#: TagSLAM's defaults (GraphUpdater::parse) where tagslam_parameters leaves them out (TagSLAM's test_19 does)
DEFAULT_VIEWING_ANGLE = 20.0
DEFAULT_SUBGRAPH_ERROR = 50.0
#: a sigma below this (m or rad) is treated as "fixed" where a prior is needed at all
MIN_SIGMA = 1e-7


@dataclass(frozen=True)
class PosePrior:
    """A pose with its sigmas (3 position m, 3 rotation rad, in the pose's own frame)."""

    T: F64
    position_noise: F64
    rotation_noise: F64


@dataclass(frozen=True)
class TagSpec:
    tag_id: int
    size: float
    body_T_tag: PosePrior | None  # None: the tag's place on its body is estimated


@dataclass(frozen=True)
class OdomSpec:
    """A moving body's odometry (TagSLAM's body keys): ``odom_topic`` (nav_msgs/Odometry in the
    bag), ``T_body_odom`` (maps the odometry's frame into the body's), and its noise: fixed
    (``odom_translation_noise`` and ``odom_rotation_noise`` both > 0) or adaptive: the deviation
    from constant velocity, clamped to ``[min, max] * dt^2`` (``odom_acceleration_noise_min``,
    default ``odom_acceleration`` or 5; ``_max`` default 10 x min; the same for ``angular_``)."""

    topic: str
    body_T_odom: F64
    acceleration: tuple[float, float]  # min, max (m/s^2)
    angular_acceleration: tuple[float, float]  # min, max (rad/s^2)
    fixed_noise: tuple[float, float] | None = None  # rotation (rad), translation (m)


@dataclass
class BodySpec:
    name: str
    is_static: bool
    kind: str  # simple | board | staggered_board
    default_tag_size: float | None
    pose: PosePrior | None  # map_T_body prior
    tags: dict[int, TagSpec] = field(default_factory=dict)
    ignore_tags: frozenset[int] = frozenset()
    max_hamming: int = 2
    odometry: OdomSpec | None = None
    # fake_odom_rotation_noise (rad), fake_odom_translation_noise (m): a weak motion prior between
    # consecutive stamps, used (as in TagSLAM) only where both are > 0
    fake_odom: tuple[float, float] | None = None


@dataclass(frozen=True)
class Remap:
    tag_id: int
    remap_id: int
    camera: str
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class Measurement:
    """A surveyed length on tag corners (``corner`` -1: the tag centre), in the map frame.

    ``distance``: ``|corner1 - corner2| = length``; ``coordinate``: ``direction . corner = length``
    (a plane measurement is one coordinate measurement per tag centre)."""

    name: str
    kind: str  # distance | coordinate
    tags: tuple[int, ...]
    corners: tuple[int, ...]
    length: float
    noise: float
    direction: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class TagslamConfig:
    source: Path
    bodies: list[BodySpec]
    default_body: str | None
    pixel_noise: float = 1.0
    minimum_viewing_angle_deg: float = 0.0
    ambiguity: tuple[float, float] = (0.0, 0.3)  # ambiguity_angle_threshold (deg), max_ambiguity_ratio (flip_risk)
    # tagslam_parameters.max_subgraph_error: a frame whose worst tag-projection factor error
    # (0.5 chi^2) in its own solve reaches it is thrown away (vispose.tagslam.subgraph)
    max_subgraph_error: float = math.inf
    subgraph_prior: tuple[float, float] = (1e-3, 1e-3)  # subgraph_abs_prior_position_noise (m), _rotation_ (rad)
    minimum_tag_area_px: float = 0.0  # tagslam_parameters.minimum_tag_area (px^2; smaller tags dropped)
    amnesia: bool = False  # top-level amnesia: every stamp solved on its own (vispose.tagslam.amnesia)
    max_hamming_global: int = 100  # top-level max_hamming_distance (TagSLAM's default 100)
    approximate_sync: bool = False  # use_approximate_sync: cameras' messages matched to the first camera's
    ignored: list[str] = field(default_factory=list)
    squash: dict[int, frozenset[int]] = field(default_factory=dict)  # stamp ns -> tag ids (every camera)
    squash_camera: dict[tuple[str, int], frozenset[int]] = field(default_factory=dict)  # (camera, ns) -> ids
    camera_squash: dict[str, frozenset[int]] = field(default_factory=dict)  # camera -> ids dropped always
    remaps: list[Remap] = field(default_factory=list)
    measurements: list[Measurement] = field(default_factory=list)

    def body(self, name: str) -> BodySpec:
        return next(b for b in self.bodies if b.name == name)

    def body_of_tag(self, tag_id: int) -> BodySpec | None:
        """The body a detected tag belongs to (listed tags first, then the default body)."""
        for b in self.bodies:
            if tag_id in b.tags:
                return None if tag_id in b.ignore_tags else b
        if self.default_body is None:
            return None
        b = self.body(self.default_body)
        return None if tag_id in b.ignore_tags or b.default_tag_size is None else b

    def tag_size(self, tag_id: int) -> float | None:
        b = self.body_of_tag(tag_id)
        if b is None:
            return None
        spec = b.tags.get(tag_id)
        return spec.size if spec is not None else b.default_tag_size

    def remap(self, tag_id: int, camera: str, stamp_ns: int) -> int:
        """TagSLAM's ``tag_id_remap``: a remap without ``camera`` applies to every camera; where
        several apply, the last listed wins (TagSLAM applies them in turn to the detected id)."""
        out = tag_id
        for r in self.remaps:
            if r.tag_id == tag_id and r.camera in ("", camera) and r.start_ns <= stamp_ns <= r.end_ns:
                out = r.remap_id
        return out

    def squashed(self, tag_id: int, camera: str, stamp_ns: int) -> bool:
        """Whether TagSLAM's ``squash`` drops the detected (not yet remapped) id."""
        return (
            tag_id in self.squash.get(stamp_ns, ())
            or tag_id in self.squash_camera.get((camera, stamp_ns), ())
            or tag_id in self.camera_squash.get(camera, ())
        )


def parse_stamp_ns(text: Any) -> int:
    """``"1533224423.510462496"`` -> integer nanoseconds (exact, no float rounding)."""
    s = str(text).strip()
    sec, _, frac = s.partition(".")
    if not sec.lstrip("-").isdigit() or (frac and not frac.isdigit()):
        raise ValueError(s)
    return int(sec) * 1_000_000_000 + int((frac + "000000000")[:9])


def _pose_prior(node: Keyed, defaults: tuple[float, float]) -> PosePrior:
    """A TagSLAM ``pose`` block (TagSLAM frames): position, rotation vector, noises."""
    node.map()
    if "position" not in node or "rotation" not in node:
        raise node.fail("a pose needs position and rotation", "see TagSLAM's tagslam.yaml")
    t, rv = read_xyz(node["position"]), read_xyz(node["rotation"])
    if float(np.max(np.abs(rv))) > 1e3:  # an angle of more than 1000 rad is not a rotation vector
        raise node["rotation"].fail("rotation must be a rotation vector (axis times angle in radians)")
    pn = read_sigmas(node["position_noise"], defaults[0])
    rn = read_sigmas(node["rotation_noise"], defaults[1])
    return PosePrior(make_T(rotvec_to_matrix(rv), t), pn, rn)


def _tag_prior(prior: PosePrior) -> PosePrior:
    """A TagSLAM-frame tag pose as ``body_T_tag`` of our tag frame (the flip is diagonal: the
    sigmas of the local tangent keep their values)."""
    return PosePrior(prior.T @ TAGSLAM_T_APRILTAG, prior.position_noise, prior.rotation_noise)


def _id(node: Keyed) -> int:
    """A tag id: a whole number within every AprilTag family's ids (0..:data:`MAX_TAG_ID`)."""
    return node.int(min=0, max=MAX_TAG_ID, hint=f"AprilTag ids run 0..{MAX_TAG_ID} in the largest family")


def _override(p: PosePrior, override: tuple[float | None, float | None]) -> PosePrior:
    pn = p.position_noise if override[0] is None else np.full(3, override[0])
    rn = p.rotation_noise if override[1] is None else np.full(3, override[1])
    return PosePrior(p.T, pn, rn)


def _board_tags(node: Keyed, kind: str, override: tuple[float | None, float | None]) -> dict[int, TagSpec]:
    b = node[kind]
    b.map()
    start = _id(b["tag_start_id"])
    size = read_tag_size(b["tag_size"])
    spacing = b["tag_spacing"].float(min=0.0)
    rows, cols = b["tag_rows"].int(min=1), b["tag_columns"].int(min=1)
    if start + rows * cols - 1 > MAX_TAG_ID:
        raise b["tag_rows"].fail(
            f"a board of {rows} x {cols} tags from id {start} runs past id {MAX_TAG_ID}",
            f"AprilTag ids run 0..{MAX_TAG_ID} in the largest family",
        )
    pn = override[0] if override[0] is not None else b["tag_position_noise"].float(0.0, min=0.0)
    rn = override[1] if override[1] is not None else b["tag_rotation_noise"].float(0.0, min=0.0)
    board_T_body = _pose_prior(b["pose"], (1e-3, 1e-3)).T if "pose" in b else np.eye(4)
    body_T_board = np.linalg.inv(board_T_body)
    step = size * (1.0 + spacing)
    tags: dict[int, TagSpec] = {}
    tag_id = start
    for row in range(rows):
        staggered = kind == "staggered_board"
        for col in range(row % 2, cols, 2) if staggered else range(cols):
            centre = np.array([col * step, (-row if staggered else row) * step, 0.0])
            T = body_T_board @ make_T(np.eye(3), centre)  # TagSLAM tag frame
            prior = PosePrior(T, np.full(3, max(pn, MIN_SIGMA)), np.full(3, max(rn, MIN_SIGMA)))
            tags[tag_id] = TagSpec(tag_id, size, _tag_prior(prior))
            tag_id += 1
    return tags


def _simple_tags(
    node: Keyed, default_size: float | None, defaults: tuple[float, float], override: tuple[float | None, float | None]
) -> dict[int, TagSpec]:
    tags: dict[int, TagSpec] = {}
    for e in node["tags"].list(default=[]) or []:
        e.map()
        tid = _id(e["id"])
        size = read_tag_size(e["size"]) if "size" in e else default_size
        if size is None:
            raise e["size"].fail("tag has no size and the body no default_tag_size")
        prior = _tag_prior(_override(_pose_prior(e["pose"], defaults), override)) if "pose" in e else None
        tags[tid] = TagSpec(tid, float(size), prior)
    return tags


def _body(name: str, node: Keyed, defaults: tuple[float, float], ignored: list[str]) -> BodySpec:
    node.map()
    is_static = node["is_static"].bool(hint="every TagSLAM body says is_static: true or false")
    kind = node["type"].str("simple")
    if kind not in ("simple", "board", "staggered_board"):
        raise node["type"].fail(f"body type {kind!r} is not supported", "use simple, board or staggered_board")
    dsize_node = node["default_tag_size"]  # TagSLAM's default 0 (its poses.yaml writes it): none
    dsize = read_tag_size(dsize_node) if dsize_node.value not in (0, None) else None
    pose = _pose_prior(node["pose"], defaults) if "pose" in node else None
    if pose is not None and not is_static:
        raise node["pose"].fail("a moving body cannot have a pose prior", "remove the pose or set is_static: true")
    override = tuple(
        None if v is None or v < 0 else v
        for v in (node[k].float(None) for k in ("override_tag_position_noise", "override_tag_rotation_noise"))
    )
    ov = (override[0], override[1])
    tags = _simple_tags(node, dsize, defaults, ov) if kind == "simple" else _board_tags(node, kind, ov)
    ignore = frozenset(_id(t) for t in node["ignore_tags"].list(default=[]) or [])
    ignored += [f"{node.key}.{k}" for k in node.value if k not in BODY_KEYS_USED]
    hamming = node["max_hamming_distance"].int(2, min=0)
    fake = tuple(node[f"fake_odom_{k}_noise"].float(-1.0) for k in ("rotation", "translation"))
    fake_odom = (fake[0], fake[1]) if min(fake) > 0 else None
    return BodySpec(name, is_static, kind, dsize, pose, tags, ignore, hamming, _odometry(node), fake_odom)


def _odometry(node: Keyed) -> OdomSpec | None:
    if "odom_topic" not in node:
        return None
    T = np.eye(4)
    if "T_body_odom" in node:
        tf = node["T_body_odom"]
        T = make_T(rotvec_to_matrix(read_xyz(tf["rotation"])), read_xyz(tf["position"]))
    limits = []
    for a in ("", "angular_"):
        lo = node[f"odom_{a}acceleration_noise_min"].float(node[f"odom_{a}acceleration"].float(5.0, positive=True))
        limits.append((lo, node[f"odom_{a}acceleration_noise_max"].float(10.0 * lo, positive=True)))
    tn, rn = (node[f"odom_{k}_noise"].float(-1.0) for k in ("translation", "rotation"))
    fixed = (rn, tn) if tn > 0 and rn > 0 else None
    return OdomSpec(node["odom_topic"].str(), T, limits[0], limits[1], fixed)


def _stamp(node: Keyed, default: int | None = None) -> int:
    if node.optional() is None and default is not None:
        return default
    try:
        return parse_stamp_ns(node.value)
    except ValueError:
        raise node.fail(f"expected seconds.nanoseconds, got {node.value!r}") from None


def _squash(
    node: Keyed,
) -> tuple[dict[int, frozenset[int]], dict[tuple[str, int], frozenset[int]], dict[str, frozenset[int]]]:
    """TagSLAM's ``squash`` entries: ``time`` + ``tags`` (every camera), ``time`` + ``camera`` +
    ``tags`` (that camera), ``camera`` + ``tags`` without a time (that camera, always)."""
    every: dict[int, set[int]] = {}
    per_camera: dict[tuple[str, int], set[int]] = {}
    always: dict[str, set[int]] = {}
    for e in node.list(default=[]) or []:
        e.map()
        tags = {_id(t) for t in e["tags"].list(default=[]) or []}
        camera = e["camera"].str("")
        if "time" not in e:
            if not camera:
                raise e.fail("a squash entry needs a time, a camera, or both", "see TagSLAM's squash")
            always.setdefault(camera, set()).update(tags)
        elif camera:
            per_camera.setdefault((camera, _stamp(e["time"])), set()).update(tags)
        else:
            every.setdefault(_stamp(e["time"]), set()).update(tags)
    return (
        {k: frozenset(v) for k, v in every.items()},
        {k: frozenset(v) for k, v in per_camera.items()},
        {k: frozenset(v) for k, v in always.items()},
    )


def _remaps(node: Keyed) -> list[Remap]:
    out = []
    for e in node.list(default=[]) or []:
        tag = _id(e["id"])
        for m in e["remaps"].list(default=[]) or []:
            start, end = _stamp(m["start_time"], 0), _stamp(m["end_time"], 2**62)
            out.append(Remap(tag, _id(m["remap_id"]), m["camera"].str(""), start, end))
    return out


def _named(node: Keyed) -> list[tuple[str, Keyed]]:
    return [(str(name), body) for entry in node.list(default=[]) or [] for name, body in entry.map().items()]


def _direction(node: Keyed) -> tuple[float, float, float]:
    v = node.floats(3, what="a direction of 3 numbers")
    if abs(float(np.linalg.norm(v)) - 1.0) > 1e-5:
        raise node.fail("direction must be a unit vector")
    return (float(v[0]), float(v[1]), float(v[2]))


def _measurements(doc: Keyed) -> list[Measurement]:
    out = []
    for name, m in _named(doc["distance_measurements"]):
        tags = (_id(m["tag1"]), _id(m["tag2"]))
        corners = (m["corner1"].int(0, min=-1, max=3), m["corner2"].int(0, min=-1, max=3))
        out.append(Measurement(name, "distance", tags, corners, m["distance"].float(), m["noise"].float(positive=True)))
    for name, m in _named(doc["coordinate_measurements"]):
        out.append(
            Measurement(
                name,
                "coordinate",
                (_id(m["tag"]),),
                (m["corner"].int(0, min=-1, max=3),),
                m["length"].float(),
                m["noise"].float(positive=True),
                _direction(m["direction"]),
            )
        )
    for name, m in _named(doc["plane_measurements"]):
        dist, noise, d = m["distance"].float(), m["noise"].float(positive=True), _direction(m["direction"])
        for t in m["tags"].list():
            tag = _id(t)
            out.append(Measurement(f"{name}_tag_{tag}", "coordinate", (tag,), (-1,), dist, noise, d))
    return out


def load_tagslam_config(path: str | Path) -> TagslamConfig:
    """Read a TagSLAM ``tagslam.yaml`` (see the module docstring); errors name the file and key."""
    p = Path(path)
    doc = load_yaml(p, "TagSLAM config")
    if not doc.is_map or "bodies" not in doc:
        raise doc["bodies"].fail("no bodies: list", "a TagSLAM tagslam.yaml lists its bodies under bodies:")
    params = doc["tagslam_parameters"]
    params.map(default={})
    bd = doc["body_defaults"]
    defaults = (bd["position_noise"].float(1e-3, positive=True), bd["rotation_noise"].float(1e-3, positive=True))
    ignored = [f"tagslam_parameters.{k}" for k in (params.value or {}) if k not in USED_PARAMETERS]
    ignored += [str(k) for k in doc.value if k not in TOP_KEYS_USED]
    bodies = [_body(name, node, defaults, ignored) for name, node in _named(doc["bodies"])]
    names = [b.name for b in bodies]
    default = doc["default_body"].str(None)
    if default is not None and default not in names:
        raise doc["default_body"].fail(f"{default!r} is not one of the bodies", "bodies: " + ", ".join(names))
    seen: dict[int, str] = {}
    for b in bodies:
        for t in b.tags:
            if t in seen:
                raise doc["bodies"].fail(f"tag {t} is in body {seen[t]} and in body {b.name}")
            seen[t] = b.name
    squash = _squash(doc["squash"])
    return TagslamConfig(
        p,
        bodies,
        default,
        pixel_noise=params["pixel_noise"].float(1.0, positive=True),
        minimum_viewing_angle_deg=params["minimum_viewing_angle"].float(DEFAULT_VIEWING_ANGLE, min=0.0, max=90.0),
        ambiguity=read_ambiguity(params),
        max_subgraph_error=params["max_subgraph_error"].float(DEFAULT_SUBGRAPH_ERROR, positive=True),
        subgraph_prior=(
            params["subgraph_abs_prior_position_noise"].float(1e-3, positive=True),
            params["subgraph_abs_prior_rotation_noise"].float(1e-3, positive=True),
        ),
        minimum_tag_area_px=params["minimum_tag_area"].float(0.0, min=0.0),
        amnesia=doc["amnesia"].bool(False),
        max_hamming_global=doc["max_hamming_distance"].int(100, min=0),
        approximate_sync=params["use_approximate_sync"].bool(False),
        ignored=ignored,
        squash=squash[0],
        squash_camera=squash[1],
        camera_squash=squash[2],
        remaps=_remaps(doc["tag_id_remap"]),
        measurements=_measurements(doc),
    )


__all__ = [
    "BODY_KEYS_USED",
    "TOP_KEYS_USED",
    "USED_PARAMETERS",
    "BodySpec",
    "Measurement",
    "OdomSpec",
    "PosePrior",
    "Remap",
    "TagSpec",
    "TagslamConfig",
    "load_tagslam_config",
    "parse_stamp_ns",
]
