"""Kalibr aprilgrids as tag maps: the board file, its geometry, and a detector made for it.

A Kalibr aprilgrid (``kalibr_create_target_pdf --type apriltag``, the board many fisheye users
calibrated with) is a grid of tag36h11 tags printed with a **2-cell** black border (AprilTag's
own tags and pupil-apriltags have 1) and a black square of side ``tagSpacing * tagSize`` at every
tag corner, touching it: each tag corner is an X-junction, as on a checkerboard. pupil-apriltags
decodes none of them (it samples the data bits one cell off); the ``aprilgrid`` package, made for
these boards, finds them, and its corners are :func:`cv2.cornerSubPix` saddle points, which a
fisheye does not bias (a smooth distortion moves an X-junction, it does not bend it away): they
need none of :mod:`vispose.tagslam.refine`'s straight-edge refinement.

``aprilgrid.yaml`` (Kalibr)::

    target_type: 'aprilgrid'
    tagCols: 6          # tags along x
    tagRows: 6          # tags along y
    tagSize: 0.088      # m, the black square's edge
    tagSpacing: 0.3     # the gap between tags over tagSize
    codeOffset: 0       # optional: the first tag's id (default 0)

Board frame (Kalibr's ``GridCalibrationTargetAprilgrid`` and ``kalibr_create_target_pdf``):
origin at the outer corner of the first tag's black square, ``x`` along the columns, ``y`` along
the rows, ``z`` out of the printed face. Tag ``(r, c)`` has id ``codeOffset + r * tagCols + c``
and the corner of its black square nearest the origin at ``((1+s) size c, (1+s) size r)``. Each
tag is printed with its top towards ``+y``, so in our tag frame (x right, y down, z into the
face: :mod:`vispose.tagslam.tag_model`) ``board_T_tag`` is a 180° turn about ``x`` and the
tag's centre. Checked on real TUM VI frames: the package's corners against this layout through
the TUM VI calibration reproject to 0.145 and 0.113 px RMS from one pose per frame.

The board is the tag map's anchor: every tag's pose is known (:meth:`AprilGrid.tag_config`), at
the anchor's prior sigmas, since the printed geometry is the truth tag SLAM is measured against
(as Kalibr takes it).

Each detection is decoded a second time here, independently of the package: its 6 x 6 data
cells are sampled through the homography of its corners (in our corner order) and compared with
the tag's code (:func:`vispose.tagslam.tag_model.tag_image`), threshold halfway between the
2-cell black border and the white gap around the tag. That gives the Hamming distance (for
``--max-hamming``) and a decision margin (the weakest data cell's distance to the threshold,
grey levels), and it catches a wrong id, rotation or corner order.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.keyed import Keyed, load_yaml
from vispose.tagslam.config import (
    ANCHOR_POSITION_NOISE,
    ANCHOR_ROTATION_NOISE,
    FAMILY_IDS,
    KnownTag,
    TagConfig,
    read_tag_size,
)
from vispose.tagslam.tag_model import TAGSLAM_R_APRILTAG, black_cells, tag_corners_tag, tag_image
from vispose.transforms import make_T
from vispose.typing import F64

#: Kalibr's aprilgrids are tag36h11 (its detector is built with ``tagCodes36h11``).
GRID_FAMILY = "tag36h11"
#: Black border cells of an aprilgrid tag (``kalibr_create_target_pdf``'s ``borderBits``).
GRID_BORDER_CELLS = 2
#: Tags a frame needs to count as showing an aprilgrid (Kalibr's ``minTagsForValidObs``).
MIN_GRID_TAGS = 4
#: Half-width of the saddle-point window per pixel of tag edge (:func:`saddle_corners`): a third
#: of the corner square's side at Kalibr's usual spacing of 0.3, half of it at 0.2.
SADDLE_WINDOW_PER_EDGE = 0.1
#: The ``aprilgrid`` package finds quads in the image shrunk to this long side (its ``large_image_threshold``).
PACKAGE_QUAD_SIDE_PX = 1000.0
#: Tags of a smaller median edge (px, at the scale the package looked for quads) call for a
#: second pass at twice the scale (:func:`detect_grid_tags`).
SMALL_GRID_TAG_PX = 32.0
#: Images of at most this many pixels get the finer pass in :func:`grid_tag_count` too.
HINT_FINER_MAX_PX = 500_000
#: The keys of Kalibr's aprilgrid.yaml.
_KEYS = ("target_type", "tagCols", "tagRows", "tagSize", "tagSpacing", "codeOffset")


@dataclass(frozen=True)
class AprilGrid:
    """A Kalibr aprilgrid: ``cols`` x ``rows`` tags of edge ``size`` (m), gaps of ``spacing * size``."""

    cols: int
    rows: int
    size: float
    spacing: float
    code_offset: int = 0
    source: str = "<aprilgrid>"

    @property
    def pitch(self) -> float:
        """Distance between neighbouring tags' origins (m)."""
        return (1.0 + self.spacing) * self.size

    @property
    def ids(self) -> range:
        return range(self.code_offset, self.code_offset + self.cols * self.rows)

    def cell(self, tag_id: int) -> tuple[int, int]:
        """``(row, column)`` of ``tag_id`` on the board."""
        if tag_id not in self.ids:
            raise VisposeError(
                f"tag {tag_id} is not on the board (ids {self.ids[0]}..{self.ids[-1]})", path=self.source
            )
        r, c = divmod(tag_id - self.code_offset, self.cols)
        return r, c

    def board_T_tag(self, tag_id: int) -> F64:
        """The pose of ``tag_id`` (our tag frame) in the board frame."""
        r, c = self.cell(tag_id)
        centre = np.array([self.pitch * c + 0.5 * self.size, self.pitch * r + 0.5 * self.size, 0.0])
        return make_T(TAGSLAM_R_APRILTAG, centre)

    def corners_board(self, tag_id: int) -> F64:
        """The black square's corners ``(4, 3)`` of ``tag_id`` in the board frame, in our corner order."""
        T = self.board_T_tag(tag_id)
        return tag_corners_tag(self.size) @ T[:3, :3].T + T[:3, 3]

    def tag_config(self) -> TagConfig:
        """The board as a tag map: every tag known (the board is the anchor), other ids ignored."""
        pn, rn = np.full(3, ANCHOR_POSITION_NOISE), np.full(3, ANCHOR_ROTATION_NOISE)
        known = {t: KnownTag(t, self.board_T_tag(t), pn, rn) for t in self.ids}
        sizes = dict.fromkeys(self.ids, self.size)
        return TagConfig(GRID_FAMILY, self.size, sizes, known, self.code_offset, "ignore", self.source, aprilgrid=True)


def load_aprilgrid(path: str | Path) -> AprilGrid:
    """Read Kalibr's ``aprilgrid.yaml`` (errors name the file, the key and the fix)."""
    doc = load_yaml(
        path, "aprilgrid file", missing_hint="Kalibr's aprilgrid.yaml has tagCols, tagRows, tagSize, tagSpacing"
    )
    if not doc.is_map:
        raise doc.fail("aprilgrid file must be a mapping", hint="see Kalibr's aprilgrid.yaml (docs/tagslam.md)")
    doc.only(_KEYS)
    kind = doc["target_type"].str("aprilgrid")
    if kind != "aprilgrid":
        raise doc["target_type"].fail(
            f"target_type {kind!r} is not an aprilgrid", "tag SLAM needs AprilTags: give Kalibr's aprilgrid.yaml"
        )
    cols = doc["tagCols"].int(min=1, max=100, what="a number of tags between 1 and 100")
    rows = doc["tagRows"].int(min=1, max=100, what="a number of tags between 1 and 100")
    size = read_tag_size(doc["tagSize"])
    spacing = _spacing(doc["tagSpacing"])
    offset = doc["codeOffset"].int(0, min=0, what="a tag id (an integer >= 0)")
    n_ids = FAMILY_IDS[GRID_FAMILY]
    if offset + cols * rows > n_ids:
        raise doc["tagCols"].fail(
            f"{cols} x {rows} tags from id {offset} need ids up to {offset + cols * rows - 1}; "
            f"{GRID_FAMILY} has {n_ids}",
            "check tagCols, tagRows and codeOffset",
        )
    return AprilGrid(cols, rows, size, spacing, offset, str(path))


def _spacing(node: Keyed) -> float:
    """``tagSpacing``: the gap over the tag edge, in (0, 1] as ``kalibr_create_target_pdf`` allows."""
    return node.float(
        positive=True,
        max=1.0,
        what="a ratio in (0, 1]",
        hint="tagSpacing is the gap between tags divided by tagSize (0.3 for a 0.088 m tag and 0.0264 m gap)",
    )


# ------------------------------------------------------------------------------------------------
# detection
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridTag:
    """One aprilgrid tag found: corners ``(4, 2)`` in OpenCV pixels, our corner order."""

    tag_id: int
    hamming: int
    margin: float
    corners_uv: F64


@functools.lru_cache(maxsize=2)
def _package_detector(whole: bool) -> Any:
    """The package's detector: as it comes (``whole=False``: it finds quads in the image shrunk to
    :data:`PACKAGE_QUAD_SIDE_PX`), or on the image it is given, whatever its size."""
    try:
        from aprilgrid import Detector
    except ImportError:
        raise VisposeError(
            "the aprilgrid detector needs the 'aprilgrid' package", hint="python3 -m pip install aprilgrid"
        ) from None
    return Detector("t36h11", large_image_threshold=math.inf) if whole else Detector("t36h11")


def _package_pass(gray: NDArray[np.uint8], scale: float | None) -> dict[int, F64]:
    """``{id: corners}`` the package finds: as it comes (``scale=None``), or in the image resized
    by ``scale`` (corners mapped back, pixel centres at integers)."""
    if scale is None:
        found = _package_detector(False).detect(gray)
        return {int(d.tag_id): np.asarray(d.corners, dtype=np.float64).reshape(4, 2) for d in found}
    interp = cv2.INTER_LINEAR if scale > 1 else cv2.INTER_AREA
    img = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=interp)
    found = _package_detector(True).detect(img)
    return {int(d.tag_id): (np.asarray(d.corners, dtype=np.float64).reshape(4, 2) + 0.5) / scale - 0.5 for d in found}


def _needs_finer_pass(first: dict[int, F64], quad_scale: float) -> bool:
    """Few tags, or small ones where the package looked for quads: it may have missed others."""
    if len(first) < MIN_GRID_TAGS:
        return True
    edges = [np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1).mean() for c in first.values()]
    return float(np.median(edges)) * quad_scale < SMALL_GRID_TAG_PX


def detect_grid_tags(gray: NDArray[np.uint8], *, finer: bool = True) -> list[GridTag]:
    """Every aprilgrid tag in a grayscale image: the ``aprilgrid`` package as it comes, then,
    where it found few or small tags, again at twice its scale (its thresholding merges the white
    gaps of tags under ~25 px: synthetic 16-20 px tags, none found, all of them at 2x), the second
    pass adding the ids the first did not find (``finer=False``: the first pass only). Corners refined as saddle points
    (:func:`saddle_corners`) and each tag re-decoded (:func:`code_check`)."""
    gray = np.ascontiguousarray(gray)
    quad_scale = min(1.0, PACKAGE_QUAD_SIDE_PX / max(gray.shape[:2]))
    found = _package_pass(gray, None)
    if finer and _needs_finer_pass(found, quad_scale):
        for tag_id, corners in _package_pass(gray, 2.0 * quad_scale).items():
            found.setdefault(tag_id, corners)
    out = []
    for tag_id, raw in found.items():
        corners = saddle_corners(gray, raw)  # the package's corner order is ours (module docstring)
        hamming, margin = code_check(gray, corners, tag_id)
        out.append(GridTag(tag_id, hamming, margin, corners))
    return out


def saddle_corners(gray: NDArray[np.uint8], corners_uv: F64) -> F64:
    """The package's corners refined again as saddle points (:func:`cv2.cornerSubPix`) in a window
    scaled to the tag: half-width :data:`SADDLE_WINDOW_PER_EDGE` of its mean edge, 2 to 5 px.

    The package refines in a fixed 11 x 11 px window; for tags under ~30 px that window reaches
    past the corner's black square to the square's other corners, which pull the saddle off
    (synthetic 20-26 px tags: 95 % of the corners within 1.2-1.5 px of the truth, 0.3 px with the
    scaled window; on the real TUM VI frames, 35-50 px tags, they move by at most 0.18 px).
    """
    edge = float(np.mean(np.linalg.norm(corners_uv - np.roll(corners_uv, 1, axis=0), axis=1)))
    w = int(np.clip(SADDLE_WINDOW_PER_EDGE * edge, 2, 5))
    pts = np.asarray(corners_uv, dtype=np.float32).reshape(-1, 1, 2).copy()
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 0.001)
    return cv2.cornerSubPix(gray, pts, (w, w), (-1, -1), criteria).reshape(4, 2).astype(np.float64)


def grid_tag_count(gray: NDArray[np.uint8], max_hamming: int = 2) -> int:
    """How many aprilgrid tags a frame shows (decoded by both the package and us): the hint that
    a plain-detector run is looking at an aprilgrid. The second, finer pass only on images of at
    most :data:`HINT_FINER_MAX_PX` (on a 5 MP frame without tags it would double the detection time)."""
    tags = detect_grid_tags(gray, finer=gray.size <= HINT_FINER_MAX_PX)
    return sum(1 for t in tags if t.hamming <= max_hamming)


@functools.lru_cache(maxsize=1)
def _sample_grid() -> tuple[F64, F64, F64]:
    """Cell-coordinate sample points (x right, y down over the 2-cell-bordered tag, 0..n): the 36
    data cells (3 x 3 points each), the black border ring and the white gap just outside."""
    n_data = black_cells(GRID_FAMILY) - 2
    n = n_data + 2 * GRID_BORDER_CELLS
    sub = np.array([-0.25, 0.0, 0.25])
    dx, dy = (a.ravel() for a in np.meshgrid(sub, sub))
    rows, cols = np.mgrid[0:n_data, 0:n_data]
    cx = (cols.ravel() + GRID_BORDER_CELLS + 0.5)[:, None] + dx
    cy = (rows.ravel() + GRID_BORDER_CELLS + 0.5)[:, None] + dy
    data = np.stack([cx, cy], axis=-1)  # (36, 9, 2)
    ring = [
        (i + 0.5, j + 0.5) for i in range(n) for j in range(n) if min(i, j, n - 1 - i, n - 1 - j) < GRID_BORDER_CELLS
    ]
    along = np.arange(1, n - 1) + 0.5
    gap = np.concatenate(
        [np.stack([along, np.full_like(along, v)], 1) for v in (-0.5, n + 0.5)]
        + [np.stack([np.full_like(along, v), along], 1) for v in (-0.5, n + 0.5)]
    )
    return data, np.asarray(ring), gap


def code_check(gray: NDArray[np.uint8], corners_uv: F64, tag_id: int) -> tuple[int, float]:
    """``(Hamming distance, margin)`` of the quad ``corners_uv`` (our corner order) read as
    aprilgrid tag ``tag_id``: bit errors against its code, and the weakest data cell's distance
    to the black/white threshold (grey levels; 0 when there is no contrast)."""
    data, ring, gap = _sample_grid()
    n = float(black_cells(GRID_FAMILY) - 2 + 2 * GRID_BORDER_CELLS)
    cell_corners = np.array([[0.0, n], [n, n], [n, 0.0], [0.0, 0.0]], dtype=np.float32)  # tag_corners_tag's order
    H = cv2.getPerspectiveTransform(cell_corners, np.asarray(corners_uv, dtype=np.float32))

    def sample(pts: F64) -> F64:
        uv = cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
        mx, my = uv[:, 0].astype(np.float32).reshape(1, -1), uv[:, 1].astype(np.float32).reshape(1, -1)
        return cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64).ravel()

    cells = sample(data).reshape(data.shape[0], -1).mean(axis=1)
    black, white = float(np.median(sample(ring))), float(np.median(sample(gap)))
    thr = 0.5 * (black + white)
    want_white = tag_image(tag_id, GRID_FAMILY, border_bits=0)[1:-1, 1:-1].ravel() > 127
    if white - black <= 0:
        return int(want_white.size), 0.0
    hamming = int(np.count_nonzero((cells > thr) != want_white))
    return hamming, float(np.min(np.abs(cells - thr)))


__all__ = [
    "GRID_FAMILY",
    "MIN_GRID_TAGS",
    "AprilGrid",
    "GridTag",
    "code_check",
    "detect_grid_tags",
    "grid_tag_count",
    "load_aprilgrid",
]
