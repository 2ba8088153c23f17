"""Which tags exist, how big they are, and which poses are known: ``tags.yaml`` and TagSLAM layouts.

Three inputs give a :class:`TagConfig`:

* our ``tags.yaml`` (docs/tagslam.md)::

    default_tag_size: 0.1016          # metres, black-border edge
    tag_family: tag36h11
    tag_sizes: {10: 0.0508}
    anchor: {id: 0, pose: [0, 0, 0, 1, 0, 0, 0]}   # world_T_tag pose7; fixes the world frame
    known_tags: {3: {pose: [...], position_noise: 0.001, rotation_noise: 0.01}}
    unknown_tags: default_size        # or: ignore
    tag_map: previous/poses.yaml      # optional: a saved tag map, its tags become known

* TagSLAM's ``tagslam.yaml`` ``bodies:`` layout (static bodies of ``type: simple``): a body's
  ``pose`` and each tag's ``pose`` (``position`` {x, y, z}, ``rotation`` as a rotation vector,
  ``position_noise``, ``rotation_noise``); tags without ``pose`` are unknown but used;
* a ``poses.yaml`` written by :mod:`vispose.tagslam.outputs` (the same ``bodies:`` layout), read as
  known poses with the noise it stores.

Poses in TagSLAM files use TagSLAM's tag frame; they are converted to ours
(:data:`~vispose.tagslam.tag_model.TAGSLAM_T_APRILTAG`) here and nowhere else.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vispose.errors import VisposeError
from vispose.keyed import Keyed, load_yaml
from vispose.tagslam.tag_model import FAMILY_SIZES, TAGSLAM_T_APRILTAG, supported_families
from vispose.transforms import make_T, rotvec_to_matrix
from vispose.typing import F64

#: Prior sigmas of the anchor tag (metres, radians): it defines the world frame.
ANCHOR_POSITION_NOISE = 1e-6
ANCHOR_ROTATION_NOISE = 1e-6


@dataclass(frozen=True)
class KnownTag:
    """A tag whose pose is given: ``world_T_tag`` (our tag frame) and prior sigmas (m, rad) per axis."""

    tag_id: int
    world_T_tag: F64
    position_noise: F64
    rotation_noise: F64


@dataclass(frozen=True)
class TagConfig:
    """Tag sizes and known poses. ``known`` includes the anchor (with :data:`ANCHOR_POSITION_NOISE`)."""

    family: str = "tag36h11"
    default_size: float | None = None
    sizes: Mapping[int, float] = field(default_factory=dict)
    known: Mapping[int, KnownTag] = field(default_factory=dict)
    anchor_id: int | None = None
    unknown_tags: str = "default_size"
    source: str = "<tags>"
    aprilgrid: bool = False  # a Kalibr aprilgrid (vispose.tagslam.aprilgrid): detected with its own detector

    def size_of(self, tag_id: int) -> float | None:
        """The edge length of ``tag_id`` (m), or ``None`` when the tag is to be ignored."""
        if tag_id in self.sizes:
            return self.sizes[tag_id]
        if self.unknown_tags == "ignore" and tag_id not in self.known:
            return None
        return self.default_size

    def with_known(self, extra: Mapping[int, KnownTag], sizes: Mapping[int, float] | None = None) -> TagConfig:
        """A copy with more known tags (those already known keep their pose)."""
        known = dict(extra)
        known.update(self.known)
        merged = dict(sizes or {})
        merged.update(self.sizes)
        return replace(self, sizes=merged, known=known)


#: Plausible tag edge lengths (metres): a 1 mm sticker to a 5 m board.
TAG_SIZE_LIMITS_M = (0.001, 5.0)
#: Number of ids of each AprilTag family.
#: Ids per family (ids run 0..n-1): the tag model's one table.
FAMILY_IDS = FAMILY_SIZES


def read_tag_size(node: Keyed) -> float:
    """A tag edge length in metres, within :data:`TAG_SIZE_LIMITS_M`."""
    x = node.float(positive=True)
    lo, hi = TAG_SIZE_LIMITS_M
    if not lo <= x <= hi:
        raise node.fail(f"tag size {x} m is outside {lo}..{hi} m", "sizes are the black-border edge in metres")
    return x


def _tag_id(node: Keyed, family: str) -> int:
    """A tag id (also written as a mapping key, ``"3"`` in JSON-like files) of ``family``."""
    i = node.int(min=0, strings=True, what="a tag id (an integer >= 0)")
    n_ids = FAMILY_IDS.get(family)
    if n_ids is not None and i >= n_ids:
        raise node.fail(f"tag id {i} does not exist in {family} (ids 0..{n_ids - 1})")
    return i


def read_sigmas(node: Keyed, default: float) -> F64:
    """Prior sigmas per axis: one number, 3 numbers or ``{x, y, z}`` (absent: ``default``)."""
    if node.optional() is None:
        return np.full(3, default)
    if node.is_map:
        return np.array([node[a].float(positive=True) for a in "xyz"])
    if node.is_list:
        sigmas = node.floats(3, what="noise of 1 or 3 numbers")
        if np.any(sigmas <= 0):
            raise node.fail(f"expected positive numbers, got {node.value!r}")
        return sigmas
    return np.full(3, node.float(positive=True))


def read_xyz(node: Keyed) -> F64:
    """A vector written as ``{x, y, z}`` (absent components 0)."""
    node.expect_map()
    return np.array([node[a].float(0.0) for a in "xyz"])


def _tagslam_pose(node: Keyed) -> tuple[F64, F64, F64]:
    """``T`` (TagSLAM frames), position and rotation noise of a TagSLAM ``pose`` block."""
    node.expect_map()
    if "position" not in node or "rotation" not in node:
        raise node.fail("a pose needs position and rotation", "see TagSLAM's tagslam.yaml")
    t = read_xyz(node["position"])
    rv = read_xyz(node["rotation"])
    if float(np.max(np.abs(rv))) > 1e3:  # an angle of more than 1000 rad is not a rotation vector
        raise node["rotation"].fail("rotation must be a rotation vector (axis times angle in radians)")
    pn = read_sigmas(node["position_noise"], 1e-4)
    rn = read_sigmas(node["rotation_noise"], 1e-4)
    return make_T(rotvec_to_matrix(rv), t), pn, rn


def load_tags_config(
    path: str | Path, tag_map: str | Path | None = None, *, _seen: frozenset[Path] = frozenset()
) -> TagConfig:
    """Read ``tags.yaml`` (ours), a TagSLAM ``tagslam.yaml`` or a saved ``poses.yaml``.

    ``tag_map`` (a saved ``poses.yaml``) adds known tags, like the file's own ``tag_map`` key.
    """
    p = Path(path)
    if p.resolve() in _seen:
        raise VisposeError("tag_map refers back to a file already being read", path=p, key="tag_map")
    _seen = _seen | {p.resolve()}
    doc = load_yaml(p, "tags file")
    if not doc.is_map:
        raise doc.fail("tags file must be a mapping", hint="see docs/tagslam.md for the format")
    if "target_type" in doc.value:  # Kalibr's target file: aprilgrid.yaml, checkerboard.yaml
        raise doc["target_type"].fail(
            "this is a Kalibr calibration target file, not a tags file",
            "give an aprilgrid.yaml with --aprilgrid in place of --tags",
        )
    family = _family(doc)
    cfg = _from_tagslam(doc, family) if "bodies" in doc.value else _from_ours(doc, family)
    maps = []
    own_map = doc["tag_map"].str(None, what="a file name")
    if own_map:
        maps.append((p.parent / own_map).resolve())
    if tag_map is not None:
        maps.append(Path(tag_map))
    for m in maps:
        saved = load_tags_config(m, _seen=_seen)
        cfg = cfg.with_known(saved.known, saved.sizes)
    if not cfg.known:
        raise doc["anchor"].fail(
            "no tag fixes the world frame", "give anchor: {id: N} or known_tags with poses (or a tag map)"
        )
    if cfg.default_size is None and cfg.unknown_tags == "default_size":
        raise doc["default_tag_size"].fail("default_tag_size is missing", "give the black-border edge in metres")
    return cfg


_FAMILY_ALIASES = {"36h11": "tag36h11", "25h9": "tag25h9", "16h5": "tag16h5", "36_11": "tag36h11"}


def _family(doc: Keyed) -> str:
    node = doc["tag_family"]
    fam = node.str("tag36h11")
    fam = _FAMILY_ALIASES.get(fam, fam)
    if fam not in supported_families():
        raise node.fail(f"unsupported tag family {fam!r}", "use " + ", ".join(supported_families()))
    return fam


def _from_ours(doc: Keyed, family: str) -> TagConfig:
    doc.only({"default_tag_size", "tag_family", "tag_sizes", "anchor", "known_tags", "unknown_tags", "tag_map"})
    default = doc["default_tag_size"]
    default_size = None if default.optional() is None else read_tag_size(default)
    sizes = {_tag_id(k.name_view(), family): read_tag_size(k) for k in doc["tag_sizes"].map({}).values()}
    unknown = doc["unknown_tags"].str("default_size", choices=("default_size", "ignore"))
    known: dict[int, KnownTag] = {}
    anchor_id = None
    anchor = doc["anchor"].optional()
    if anchor is not None:
        anchor.expect_map()
        if "id" not in anchor:
            raise anchor["id"].fail("anchor needs an id")
        anchor_id = _tag_id(anchor["id"], family)
        T = anchor["pose"].pose7(np.eye(4))
        known[anchor_id] = KnownTag(anchor_id, T, np.full(3, ANCHOR_POSITION_NOISE), np.full(3, ANCHOR_ROTATION_NOISE))
    for entry in doc["known_tags"].map({}).values():
        tid = _tag_id(entry.name_view(), family)
        entry.expect_map()
        if "pose" not in entry:
            raise entry["pose"].fail("a known tag needs a pose")
        if tid == anchor_id:
            raise entry.fail(f"tag {tid} is both the anchor and a known tag")
        known[tid] = KnownTag(
            tid,
            entry["pose"].pose7(),
            read_sigmas(entry["position_noise"], 1e-3),
            read_sigmas(entry["rotation_noise"], 1e-2),
        )
    return TagConfig(family, default_size, sizes, known, anchor_id, unknown, str(doc.path))


def _from_tagslam(doc: Keyed, family: str) -> TagConfig:
    bodies = doc["bodies"].list(what="a list of bodies")
    defaults = doc["body_defaults"]
    if defaults.optional() is not None:
        defaults.expect_map()
    sizes: dict[int, float] = {}
    known: dict[int, KnownTag] = {}
    default_size = None
    for item in bodies:
        if len(item.map()) != 1:
            raise item.fail("each body is a one-key mapping name: {...}")
        ((name, body),) = item.map().items()
        body = body.renamed(f"bodies.{name}")
        body.expect_map()
        if not body["is_static"].bool(False):
            continue  # the camera rig or a moving body: not part of the static tag map
        kind = body["type"].str("simple")
        if kind != "simple":
            raise body["type"].fail(f"body type {kind!r} is not supported", "list the board's tags as simple tags")
        body_size = body["default_tag_size"]
        if body_size.optional() is not None:
            default_size = read_tag_size(body_size)
        world_T_body = np.eye(4)
        body_pn = read_sigmas(defaults["position_noise"], 1e-4)
        body_rn = read_sigmas(defaults["rotation_noise"], 1e-4)
        has_body_pose = "pose" in body
        if has_body_pose:
            world_T_body, body_pn, body_rn = _tagslam_pose(body["pose"])
        for tag in body["tags"]:
            tag.expect_map()
            if "id" not in tag:
                raise tag["id"].fail("a tag needs an id")
            tid = _tag_id(tag["id"], family)
            size = tag["size"] if "size" in tag else body_size
            if size.optional() is None:
                raise tag["size"].fail("tag has no size and its body no default_tag_size")
            sizes[tid] = read_tag_size(size)
            if "pose" in tag:
                if not has_body_pose:
                    raise body["pose"].fail("a tag pose in a body without pose", "give the body a pose")
                body_T_tag, pn, rn = _tagslam_pose(tag["pose"])
                world_T_tag = world_T_body @ body_T_tag @ TAGSLAM_T_APRILTAG  # TagSLAM tag frame -> ours
                known[tid] = KnownTag(tid, world_T_tag, np.hypot(pn, body_pn), np.hypot(rn, body_rn))
    if not sizes and default_size is None:
        raise doc["bodies"].fail("no static body with tags", "mark the tag body is_static: true")
    unknown = "default_size" if default_size is not None else "ignore"
    return TagConfig(family, default_size, sizes, known, None, unknown, str(doc.path))


__all__ = [
    "ANCHOR_POSITION_NOISE",
    "ANCHOR_ROTATION_NOISE",
    "KnownTag",
    "TagConfig",
    "load_tags_config",
    "read_sigmas",
    "read_tag_size",
    "read_xyz",
]
