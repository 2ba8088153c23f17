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

* TagSLAM's ``tagslam.yaml`` ``bodies:`` layout, read by TagSLAM's one reader
  (:func:`vispose.tagslam.tagslam_config.load_tagslam_config`; static bodies, simple or boards): a
  body's ``pose`` and each tag's ``pose`` (``position`` {x, y, z}, ``rotation`` as a rotation
  vector, ``position_noise``, ``rotation_noise``; a board places its tags); tags without ``pose``
  are unknown but used;
* a ``poses.yaml`` written by :mod:`vispose.tagslam.outputs` (the same ``bodies:`` layout), read as
  known poses with the noise it stores.

Poses in TagSLAM files use TagSLAM's tag frame; TagSLAM's reader converts them to ours
(:data:`~vispose.tagslam.tag_model.TAGSLAM_T_APRILTAG`), and nothing else does.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.keyed import Keyed, load_yaml
from vispose.tagslam.config_values import read_sigmas, read_tag_size
from vispose.tagslam.tag_model import FAMILY_SIZES, supported_families
from vispose.tagslam.tagslam_config import BODY_KEYS_USED, PosePrior, TagslamConfig, load_tagslam_config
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
    # tags on moving bodies (a TagSLAM layout's is_static: false bodies): tag -> (body, body_T_tag prior or None)
    moving: Mapping[int, tuple[str, PosePrior | None]] = field(default_factory=dict)
    # settings of a TagSLAM tags file the image-folder front-end does not apply (said on its summary)
    not_used: tuple[str, ...] = ()
    # tags placed on a static body that has no pose: tag -> (body, body_T_tag prior); the solve
    # estimates the body's map pose from its other tags' (RigProblem.tag_body, as the bag path does)
    body_tags: Mapping[int, tuple[str, PosePrior]] = field(default_factory=dict)
    # a TagSLAM tags file as TagSLAM's reader has it: its observation filters apply
    # (vispose.tagslam.flip_risk.apply_tagslam_filters, as on the bag path); None for ours
    tagslam: TagslamConfig | None = None

    def size_of(self, tag_id: int) -> float | None:
        """The edge length of ``tag_id`` (m), or ``None`` when the tag is to be ignored: also, with
        a TagSLAM tags file, an id the bag front-end drops (``TagslamConfig.tag_size`` None: in a
        body's ``ignore_tags``, or no body owns it while a ``default_body`` is set; a known tag,
        e.g. of ``--tag-map``, is kept). Without those keys, as before: an id no body lists takes
        the static bodies' ``default_tag_size``."""
        ts = self.tagslam
        if ts is not None and tag_id not in self.known and ts.tag_size(tag_id) is None:
            if ts.default_body is not None or any(tag_id in b.ignore_tags for b in ts.bodies):
                return None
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


#: Number of ids of each AprilTag family.
#: Ids per family (ids run 0..n-1): the tag model's one table.
FAMILY_IDS = FAMILY_SIZES


def _tag_id(node: Keyed, family: str) -> int:
    """A tag id (also written as a mapping key, ``"3"`` in JSON-like files) of ``family``."""
    i = node.int(min=0, strings=True, what="a tag id (an integer >= 0)")
    n_ids = FAMILY_IDS.get(family)
    if n_ids is not None and i >= n_ids:
        raise node.fail(f"tag id {i} does not exist in {family} (ids 0..{n_ids - 1})")
    return i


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
    cfg = _from_tagslam(p, family, doc.value) if "bodies" in doc.value else _from_ours(doc, family)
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


#: body keys of a TagSLAM tags file that the image-folder front-end applies (the others: the bag
#: front-end's odometry); fake odometry through the bag path's solve
#: (vispose.tagslam.graph.FolderConfig), ignore_tags through TagConfig.size_of,
#: max_hamming_distance through vispose.tagslam.api.tagslam_hamming
FOLDER_BODY_KEYS = frozenset(k for k in BODY_KEYS_USED if "odom" not in k or k.startswith("fake_odom_"))
#: tagslam_parameters the image-folder front-end applies (vispose.tagslam.flip_risk.apply_tagslam_filters;
#: max_subgraph_error through the bag path's solve)
FOLDER_FILTERS = frozenset(
    {
        "minimum_viewing_angle",
        "minimum_tag_area",
        "ambiguity_angle_threshold",
        "max_ambiguity_ratio",
        "max_subgraph_error",
        "subgraph_abs_prior_position_noise",
        "subgraph_abs_prior_rotation_noise",
    }
)
#: top-level keys of a TagSLAM tags file that the image-folder front-end applies
FOLDER_TOP_KEYS = frozenset(
    {
        "bodies",
        "body_defaults",
        "default_body",
        "tag_family",
        "tag_map",
        "amnesia",
        "max_hamming_distance",
        *(f"{k}_measurements" for k in ("distance", "coordinate", "plane")),
    }
)


def _not_used_by_folder(raw: Mapping[str, Any]) -> tuple[str, ...]:
    """The settings given in a TagSLAM tags file that the image-folder front-end does not apply
    (``tagslam_parameters.K``, top-level keys, ``bodies.NAME.K``: odometry, amnesia, filters ...)."""
    params = raw.get("tagslam_parameters")
    out = [
        f"tagslam_parameters.{k}" for k in (params if isinstance(params, Mapping) else {}) if k not in FOLDER_FILTERS
    ]
    out += [str(k) for k in raw if k not in FOLDER_TOP_KEYS and k != "tagslam_parameters"]
    for entry in raw.get("bodies") or []:
        for name, body in entry.items() if isinstance(entry, Mapping) else ():
            out += [
                f"bodies.{name}.{k}" for k in (body if isinstance(body, Mapping) else {}) if k not in FOLDER_BODY_KEYS
            ]
    return tuple(out)


def _from_tagslam(path: Path, family: str, raw: Mapping[str, Any]) -> TagConfig:
    """The static map of a TagSLAM ``bodies:`` layout, read by TagSLAM's one reader
    (:func:`~vispose.tagslam.tagslam_config.load_tagslam_config`: simple bodies and boards): every
    tag of a static body is sized; one placed on a body with a pose is known at
    ``world_T_body @ body_T_tag`` (sigmas of both combined per axis), one placed on a body without
    a pose is listed in ``body_tags``: the solve estimates that body's pose. The tags of moving bodies
    (``is_static: false``) are sized and listed in ``moving``: the solve poses their body per frame."""
    ts = load_tagslam_config(path)
    n_ids = FAMILY_IDS.get(family)
    sizes: dict[int, float] = {}
    known: dict[int, KnownTag] = {}
    default_size = None
    moving: dict[int, tuple[str, PosePrior | None]] = {}
    body_tags: dict[int, tuple[str, PosePrior]] = {}
    for body in ts.bodies:
        if not body.is_static:  # a moving body: its tags sized, posed per frame by the solve
            for tid, tag in sorted(body.tags.items()):
                sizes[tid] = tag.size
                moving[tid] = (body.name, tag.body_T_tag)
            continue
        if body.default_tag_size is not None:
            default_size = body.default_tag_size
        for tid, tag in sorted(body.tags.items()):
            if n_ids is not None and tid >= n_ids:
                raise VisposeError(
                    f"tag id {tid} does not exist in {family} (ids 0..{n_ids - 1})",
                    path=path,
                    key=f"bodies.{body.name}",
                )
            sizes[tid] = tag.size
            if tag.body_T_tag is None:
                continue
            prior = tag.body_T_tag  # our tag frame already
            if body.pose is None:  # the body's map pose is estimated (from the other tags), as on the bag path
                body_tags[tid] = (body.name, prior)
                continue
            known[tid] = KnownTag(
                tid,
                body.pose.T @ prior.T,
                np.hypot(prior.position_noise, body.pose.position_noise),
                np.hypot(prior.rotation_noise, body.pose.rotation_noise),
            )
    if not set(sizes) - set(moving) and default_size is None:
        raise VisposeError(
            "no static body with tags", path=path, key="bodies", hint="mark the tag body is_static: true"
        )
    unknown = "default_size" if default_size is not None else "ignore"
    return TagConfig(
        family,
        default_size,
        sizes,
        known,
        None,
        unknown,
        str(path),
        moving=moving,
        not_used=_not_used_by_folder(raw),
        body_tags=body_tags,
        tagslam=ts,
    )


__all__ = [
    "ANCHOR_POSITION_NOISE",
    "ANCHOR_ROTATION_NOISE",
    "KnownTag",
    "TagConfig",
    "load_tags_config",
]
