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
(:data:`~vispose.tagslam.tag_model.TAGSLAM_R_APRILTAG`) here and nowhere else.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.io_utils import load_yaml
from vispose.tagslam.tag_model import TAGSLAM_R_APRILTAG, supported_families
from vispose.transforms import make_T, pose7_to_T, rotvec_to_matrix

F64 = NDArray[np.float64]

#: Prior sigmas of the anchor tag (metres, radians): it defines the world frame.
ANCHOR_POSITION_NOISE = 1e-6
ANCHOR_ROTATION_NOISE = 1e-6

#: 180° about x as a 4x4 transform: ``T_tagslam_ours`` (its own inverse).
_FLIP = make_T(TAGSLAM_R_APRILTAG, np.zeros(3))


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
        return TagConfig(self.family, self.default_size, merged, known, self.anchor_id, self.unknown_tags, self.source)


#: Plausible tag edge lengths (metres): a 1 mm sticker to a 5 m board.
TAG_SIZE_LIMITS_M = (0.001, 5.0)
#: Number of ids of each AprilTag family.
FAMILY_IDS = {"tag36h11": 587, "tag25h9": 35, "tag16h5": 30, "tagStandard41h12": 2115, "tagCircle21h7": 38}


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.family: str | None = None  # set once known: ids are checked against it

    def fail(self, message: str, key: str | None = None, hint: str | None = None) -> VisposeError:
        return VisposeError(message, path=self.path, key=key, hint=hint)

    def number(self, value: Any, key: str, positive: bool = False) -> float:
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise self.fail(f"expected a number, got {value!r}", key) from None
        if not math.isfinite(x) or (positive and x <= 0):
            raise self.fail(f"expected a {'positive ' if positive else ''}finite number, got {value!r}", key)
        return x

    def size(self, value: Any, key: str) -> float:
        """A tag edge length in metres, within :data:`TAG_SIZE_LIMITS_M`."""
        x = self.number(value, key, positive=True)
        lo, hi = TAG_SIZE_LIMITS_M
        if not lo <= x <= hi:
            raise self.fail(f"tag size {x} m is outside {lo}..{hi} m", key, "sizes are the black-border edge in metres")
        return x

    def tag_id(self, value: Any, key: str) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise self.fail(f"tag id must be an integer, got {value!r}", key)
        try:
            i = int(value)
        except ValueError:
            raise self.fail(f"tag id must be an integer, got {value!r}", key) from None
        if i < 0:
            raise self.fail(f"tag id must be >= 0, got {i}", key)
        n_ids = FAMILY_IDS.get(self.family or "")
        if n_ids is not None and i >= n_ids:
            raise self.fail(f"tag id {i} does not exist in {self.family} (ids 0..{n_ids - 1})", key)
        return i

    def mapping(self, value: Any, key: str) -> dict[Any, Any]:
        if not isinstance(value, dict):
            raise self.fail(f"expected a mapping, got {type(value).__name__}", key)
        return value

    def pose7(self, value: Any, key: str) -> F64:
        if not isinstance(value, (list, tuple)) or len(value) != 7:
            raise self.fail("pose must be 7 numbers x, y, z, qw, qx, qy, qz", key)
        vals = [self.number(v, key) for v in value]
        try:
            return pose7_to_T(np.array(vals))
        except VisposeError as exc:
            raise self.fail(exc.message, key, exc.hint) from None

    def noise3(self, value: Any, key: str, default: float) -> F64:
        if value is None:
            return np.full(3, default)
        if isinstance(value, dict):
            return np.array([self.number(value.get(a), f"{key}.{a}", positive=True) for a in "xyz"])
        if isinstance(value, (list, tuple)):
            if len(value) != 3:
                raise self.fail("noise needs 1 or 3 values", key)
            return np.array([self.number(v, key, positive=True) for v in value])
        return np.full(3, self.number(value, key, positive=True))

    def xyz(self, value: Any, key: str) -> F64:
        m = self.mapping(value, key)
        return np.array([self.number(m.get(a, 0.0), f"{key}.{a}") for a in "xyz"])

    def tagslam_pose(self, value: Any, key: str) -> tuple[F64, F64, F64]:
        """``T`` (TagSLAM frames), position and rotation noise of a TagSLAM ``pose`` block."""
        m = self.mapping(value, key)
        if "position" not in m or "rotation" not in m:
            raise self.fail("a pose needs position and rotation", key, "see TagSLAM's tagslam.yaml")
        t = self.xyz(m["position"], f"{key}.position")
        rv = self.xyz(m["rotation"], f"{key}.rotation")
        if float(np.max(np.abs(rv))) > 1e3:  # an angle of more than 1000 rad is not a rotation vector
            raise self.fail("rotation must be a rotation vector (axis times angle in radians)", f"{key}.rotation")
        pn = self.noise3(m.get("position_noise"), f"{key}.position_noise", 1e-4)
        rn = self.noise3(m.get("rotation_noise"), f"{key}.rotation_noise", 1e-4)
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
    data = load_yaml(p, "tags file")
    r = _Reader(p)
    if not isinstance(data, dict):
        raise r.fail("tags file must be a mapping", hint="see docs/tagslam.md for the format")
    r.family = _family(data, r)
    if "bodies" in data:
        cfg = _from_tagslam(data, r)
    else:
        cfg = _from_ours(data, r)
    maps = []
    if "tag_map" in data and not isinstance(data["tag_map"], (str, type(None))):
        raise r.fail("tag_map must be a file name", "tag_map")
    if data.get("tag_map"):
        maps.append((p.parent / str(data["tag_map"])).resolve())
    if tag_map is not None:
        maps.append(Path(tag_map))
    for m in maps:
        saved = load_tags_config(m, _seen=_seen)
        cfg = cfg.with_known(saved.known, saved.sizes)
    if not cfg.known:
        raise r.fail(
            "no tag fixes the world frame", "anchor", "give anchor: {id: N} or known_tags with poses (or a tag map)"
        )
    if cfg.default_size is None and cfg.unknown_tags == "default_size":
        raise r.fail("default_tag_size is missing", "default_tag_size", "give the black-border edge in metres")
    return cfg


def _family(data: dict[str, Any], r: _Reader) -> str:
    fam = data.get("tag_family", "tag36h11")
    if not isinstance(fam, str):
        raise r.fail("tag_family must be a string", "tag_family")
    fam = {"36h11": "tag36h11", "25h9": "tag25h9", "16h5": "tag16h5", "36_11": "tag36h11"}.get(fam, fam)
    if fam not in supported_families():
        raise r.fail(f"unsupported tag family {fam!r}", "tag_family", "use " + ", ".join(supported_families()))
    return fam


def _from_ours(data: dict[str, Any], r: _Reader) -> TagConfig:
    allowed = {"default_tag_size", "tag_family", "tag_sizes", "anchor", "known_tags", "unknown_tags", "tag_map"}
    extra = sorted(set(map(str, data)) - allowed)
    if extra:
        raise r.fail(f"unknown key {extra[0]!r}", extra[0], "allowed: " + ", ".join(sorted(allowed)))
    default = data.get("default_tag_size")
    default_size = None if default is None else r.size(default, "default_tag_size")
    sizes = {
        r.tag_id(k, "tag_sizes"): r.size(v, f"tag_sizes.{k}")
        for k, v in r.mapping(data.get("tag_sizes") or {}, "tag_sizes").items()
    }
    unknown = data.get("unknown_tags", "default_size")
    if unknown not in ("default_size", "ignore"):
        raise r.fail(f"unknown_tags must be default_size or ignore, got {unknown!r}", "unknown_tags")
    known: dict[int, KnownTag] = {}
    anchor_id = None
    if data.get("anchor") is not None:
        a = r.mapping(data["anchor"], "anchor")
        if "id" not in a:
            raise r.fail("anchor needs an id", "anchor.id")
        anchor_id = r.tag_id(a["id"], "anchor.id")
        T = r.pose7(a["pose"], "anchor.pose") if a.get("pose") is not None else np.eye(4)
        known[anchor_id] = KnownTag(anchor_id, T, np.full(3, ANCHOR_POSITION_NOISE), np.full(3, ANCHOR_ROTATION_NOISE))
    for k, v in r.mapping(data.get("known_tags") or {}, "known_tags").items():
        tid = r.tag_id(k, "known_tags")
        entry = r.mapping(v, f"known_tags.{k}")
        if "pose" not in entry:
            raise r.fail("a known tag needs a pose", f"known_tags.{k}.pose")
        if tid == anchor_id:
            raise r.fail(f"tag {tid} is both the anchor and a known tag", f"known_tags.{k}")
        known[tid] = KnownTag(
            tid,
            r.pose7(entry["pose"], f"known_tags.{k}.pose"),
            r.noise3(entry.get("position_noise"), f"known_tags.{k}.position_noise", 1e-3),
            r.noise3(entry.get("rotation_noise"), f"known_tags.{k}.rotation_noise", 1e-2),
        )
    return TagConfig(_family(data, r), default_size, sizes, known, anchor_id, str(unknown), str(r.path))


def _from_tagslam(data: dict[str, Any], r: _Reader) -> TagConfig:
    bodies = data["bodies"]
    if not isinstance(bodies, list):
        raise r.fail("bodies must be a list", "bodies")
    defaults = data.get("body_defaults") or {}
    sizes: dict[int, float] = {}
    known: dict[int, KnownTag] = {}
    default_size = None
    for i, item in enumerate(bodies):
        entry = r.mapping(item, f"bodies[{i}]")
        if len(entry) != 1:
            raise r.fail("each body is a one-key mapping name: {...}", f"bodies[{i}]")
        name, body = next(iter(entry.items()))
        key = f"bodies.{name}"
        body = r.mapping(body, key)
        if not body.get("is_static", False):
            continue  # the camera rig or a moving body: not part of the static tag map
        kind = body.get("type", "simple")
        if kind != "simple":
            raise r.fail(f"body type {kind!r} is not supported", f"{key}.type", "list the board's tags as simple tags")
        if "default_tag_size" in body:
            default_size = r.size(body["default_tag_size"], f"{key}.default_tag_size")
        world_T_body = np.eye(4)
        body_pn = r.noise3(defaults.get("position_noise"), "body_defaults.position_noise", 1e-4)
        body_rn = r.noise3(defaults.get("rotation_noise"), "body_defaults.rotation_noise", 1e-4)
        has_body_pose = body.get("pose") is not None
        if has_body_pose:
            world_T_body, body_pn, body_rn = r.tagslam_pose(body["pose"], f"{key}.pose")
        for j, tag in enumerate(body.get("tags") or []):
            tkey = f"{key}.tags[{j}]"
            tag = r.mapping(tag, tkey)
            if "id" not in tag:
                raise r.fail("a tag needs an id", f"{tkey}.id")
            tid = r.tag_id(tag["id"], f"{tkey}.id")
            size = tag.get("size", body.get("default_tag_size"))
            if size is None:
                raise r.fail("tag has no size and its body no default_tag_size", f"{tkey}.size")
            sizes[tid] = r.size(size, f"{tkey}.size")
            if tag.get("pose") is not None:
                if not has_body_pose:
                    raise r.fail("a tag pose in a body without pose", f"{key}.pose", "give the body a pose")
                body_T_tag, pn, rn = r.tagslam_pose(tag["pose"], f"{tkey}.pose")
                world_T_tag = world_T_body @ body_T_tag @ _FLIP  # TagSLAM tag frame -> ours
                known[tid] = KnownTag(tid, world_T_tag, np.hypot(pn, body_pn), np.hypot(rn, body_rn))
    if not sizes and default_size is None:
        raise r.fail("no static body with tags", "bodies", "mark the tag body is_static: true")
    unknown = "default_size" if default_size is not None else "ignore"
    return TagConfig(_family(data, r), default_size, sizes, known, None, unknown, str(r.path))


__all__ = ["ANCHOR_POSITION_NOISE", "ANCHOR_ROTATION_NOISE", "KnownTag", "TagConfig", "load_tags_config"]
