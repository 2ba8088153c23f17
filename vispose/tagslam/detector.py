"""The AprilTag detector of tag SLAM: pupil-apriltags, a decimated pass and a full-resolution one.

:class:`TagDetector` runs what :class:`DetectorSettings` say on one grayscale image:

1. images of at most :data:`FULL_RES_MAX_PX` pixels are detected at full resolution at once
   (decimation buys little there and loses their small tags);
2. larger ones are detected at ``decimate`` (quads found in the decimated image, decoded at full
   resolution), then, with ``small_tags``, searched again at full resolution where a tag too
   small for that decimation may be (:mod:`vispose.tagslam.small_tags`), within a budget of
   ``small_tag_budget`` of the image's pixels.

With ``aprilgrid`` a Kalibr aprilgrid's own detector (:mod:`vispose.tagslam.aprilgrid`) runs
instead. Where the passes above find fewer than :data:`~vispose.tagslam.aprilgrid.MIN_GRID_TAGS`
tags, that detector also looks at the image (``last_grid_tags``): a frame of an aprilgrid, which
pupil-apriltags cannot read, is then told apart from a frame without tags.

Edge refinement (``refine_edges``) is the detector's fit of the quad's edges to the image
gradient; by default it is on for decimated passes (their quads are coarse) and off at full
resolution, where on AprilTag's own test photos it loses tags (44 of 47 found with it, 46
without) and the reference corners are computed without it.

Corners come out in the OpenCV pixel convention (pixel centres at integers): pupil-apriltags'
corners minus :data:`PUPIL_PIXEL_OFFSET`, in its corner order.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.tagslam.aprilgrid import MIN_GRID_TAGS, detect_grid_tags, grid_tag_count
from vispose.tagslam.small_tags import SmallTagRegions, detect_regions, small_tag_regions

F64 = NDArray[np.float64]

#: pupil-apriltags' corner coordinates minus this = OpenCV convention.
PUPIL_PIXEL_OFFSET = 0.5
#: Images of at most this many pixels are detected at full resolution in one pass.
FULL_RES_MAX_PX = 500_000
#: Largest Hamming distance the detector decodes (pupil-apriltags' tables go to 2 bits).
DECODE_MAX_HAMMING = 2


@dataclass(frozen=True)
class DetectorSettings:
    """What the detector is run with (part of the detection cache's key)."""

    family: str = "tag36h11"
    decimate: float = 2.0
    blur_sigma: float = 0.0
    sharpening: float = 0.25
    refine_edges: bool | None = None  # None: on for decimated passes, off at full resolution
    max_hamming: int = DECODE_MAX_HAMMING  # decoded up to this; the tag SLAM filter decides what is used
    refine_corners: bool = True  # fisheye-aware straight-edge refinement (vispose.tagslam.refine)
    small_tags: bool = True  # the full-resolution second pass (vispose.tagslam.small_tags)
    small_tag_budget: float = 0.05  # ... over at most this fraction of the image's pixels
    aprilgrid: bool = False  # a Kalibr aprilgrid: its own detector (vispose.tagslam.aprilgrid) in place of these passes

    def __post_init__(self) -> None:
        """Each setting within what pupil-apriltags handles (outside it, it crashes the process)."""
        for name, flag, lo, hi in _SETTING_BOUNDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (lo <= v <= hi):  # NaN fails too
                raise VisposeError(
                    f"detector setting {name} must be between {lo:g} and {hi:g}, got {v!r}",
                    key=flag,
                    hint="the AprilTag detector crashes or runs out of memory outside this range",
                )

    def edge_refinement(self, decimate: float) -> bool:
        return bool(self.refine_edges) if self.refine_edges is not None else decimate > 1.0


#: ``(field, flag, low, high)``: the detector settings' ranges (a decimated image under a few
#: pixels segfaults inside pupil-apriltags: see :data:`MIN_DECIMATED_PX`).
_SETTING_BOUNDS = (
    ("decimate", "--decimate", 1.0, 32.0),
    ("blur_sigma", "blur_sigma", 0.0, 20.0),
    ("sharpening", "sharpening", 0.0, 10.0),
    ("max_hamming", "--max-hamming", 0, DECODE_MAX_HAMMING),
    ("small_tag_budget", "--small-tag-budget", 0.0, 1.0),
)
#: Smallest side of an image after decimation that the detector is given
#: (``Detector(quad_decimate=32).detect`` of a 64 x 48 image segfaults: below 3 px).
MIN_DECIMATED_PX = 8


@dataclass(frozen=True)
class Decoded:
    """One tag the detector decoded: corners ``(4, 2)`` in OpenCV pixels."""

    tag_id: int
    hamming: int
    margin: float
    corners_uv: F64
    full_resolution: bool  # found by a full-resolution pass


@functools.lru_cache(maxsize=1)
def _safe_detector_class() -> Any:
    """pupil-apriltags' Detector with a destructor in the right order.

    Its own ``__del__`` frees the tag families before ``apriltag_detector_destroy``, which then
    clears those families (``quick_decode_uninit``) in freed memory: a heap corruption that
    crashes the process later (valgrind: invalid write in quick_decode_uninit). Here the
    detector goes first, then the families.
    """
    import pupil_apriltags

    class SafeDetector(pupil_apriltags.Detector):  # type: ignore[misc]
        def __del__(self) -> None:
            ptr = getattr(self, "tag_detector_ptr", None)
            if ptr is None:
                return
            self.tag_detector_ptr = None
            self.libc.apriltag_detector_destroy.restype = None
            self.libc.apriltag_detector_destroy(ptr)
            families: dict[str, Any] = getattr(self, "tag_families", {})
            for family, tf in families.items():
                destroy = getattr(self.libc, f"{family}_destroy")
                destroy.restype = None
                destroy(tf)
            families.clear()

    return SafeDetector


def make_detector(family: str = "tag36h11", **kwargs: Any) -> Any:
    """A pupil-apriltags detector that is safe to delete (see :func:`_safe_detector_class`)."""
    return _safe_detector_class()(families=family, **kwargs)


class TagDetector:
    """The detector of ``settings`` (a decimated pass and, where needed, a full-resolution one)."""

    def __init__(self, settings: DetectorSettings, nthreads: int = 1) -> None:
        self.settings = settings
        self.nthreads = nthreads
        self._pupil: dict[float, Any] = {}
        self.last_regions: SmallTagRegions | None = None  # where the last second pass looked
        self.last_grid_tags = 0  # aprilgrid tags in the last image, where this detector found few (the hint)

    def _pupil_for(self, decimate: float) -> Any:
        if decimate not in self._pupil:
            s = self.settings
            self._pupil[decimate] = make_detector(
                s.family,
                nthreads=self.nthreads,
                quad_decimate=decimate,
                quad_sigma=s.blur_sigma,
                refine_edges=int(s.edge_refinement(decimate)),
                decode_sharpening=s.sharpening,
            )
        return self._pupil[decimate]

    def detect(self, gray: NDArray[np.uint8]) -> list[Decoded]:
        """Every tag decoded with at most ``max_hamming`` bit errors in one grayscale image."""
        s = self.settings
        gray = np.ascontiguousarray(gray)
        self.last_regions, self.last_grid_tags = None, 0
        if s.aprilgrid:
            return [Decoded(t.tag_id, t.hamming, t.margin, t.corners_uv, True) for t in detect_grid_tags(gray)]
        decimate = float(s.decimate)
        if s.small_tags and gray.size <= FULL_RES_MAX_PX:
            decimate = 1.0
        full = decimate <= 1.0
        if min(gray.shape[:2]) / decimate < MIN_DECIMATED_PX:
            raise VisposeError(
                f"image of {gray.shape[1]}x{gray.shape[0]} decimated by {decimate:g} is under {MIN_DECIMATED_PX} px",
                key="--decimate",
                hint=f"use --decimate {max(1, min(gray.shape[:2]) // MIN_DECIMATED_PX)} or less",
            )
        first = [_decoded(d, np.asarray(d.corners), full) for d in self._pupil_for(decimate).detect(gray)]
        if s.small_tags and not full:
            regions = small_tag_regions(gray, decimate, [d.corners_uv for d in first], s.small_tag_budget * gray.size)
            self.last_regions = regions
            second = detect_regions(self._pupil_for(1.0), gray, regions.boxes)
            first += _new_ones(first, [_decoded(d, c, True) for d, c in second])
        found = [d for d in first if d.hamming <= s.max_hamming]
        if len(found) < MIN_GRID_TAGS:  # few tags: is it a Kalibr aprilgrid this detector cannot read?
            self.last_grid_tags = grid_tag_count(gray, s.max_hamming)
        return found

    def close(self) -> None:
        """Free the C detectors now (not at interpreter shutdown)."""
        self._pupil.clear()


def _decoded(d: Any, corners: Any, full: bool) -> Decoded:
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2) - PUPIL_PIXEL_OFFSET
    return Decoded(int(d.tag_id), int(d.hamming), float(d.decision_margin), c, full)


def _new_ones(found: list[Decoded], more: list[Decoded]) -> list[Decoded]:
    """The detections of ``more`` that are not already in ``found`` (a tag is the same when its
    centre lies within half its size of the other's)."""
    out: list[Decoded] = []
    for d in more:
        centre = d.corners_uv.mean(axis=0)
        half = 0.25 * float(np.ptp(d.corners_uv, axis=0).max())
        if not any(np.linalg.norm(o.corners_uv.mean(axis=0) - centre) < max(half, 1.0) for o in (*found, *out)):
            out.append(d)
    return out


__all__ = [
    "DECODE_MAX_HAMMING",
    "FULL_RES_MAX_PX",
    "PUPIL_PIXEL_OFFSET",
    "Decoded",
    "DetectorSettings",
    "TagDetector",
    "make_detector",
]
