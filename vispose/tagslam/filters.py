"""Which decoded tags tag SLAM uses, and why each of the others is dropped.

The filters run on the cached detections (:mod:`vispose.tagslam.detect`), so changing them never
detects again. Pixel thresholds (``min_tag_area_px``, ``image_border_px``) scale with the image
when not given: their defaults are meant for a 2448 x 2048 frame (:data:`REFERENCE_IMAGE_PX`)
and shrink with the image's area (an area) or its side (a distance), so that the same scene at a
quarter of the resolution keeps the same tags.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.tagslam.detect import FrameDetections, RawDetection

F64 = NDArray[np.float64]

#: The image size the pixel defaults are meant for (the UWHandles camera, 2448 x 2048).
REFERENCE_IMAGE_PX = 2448 * 2048
#: Default smallest tag area (px²) on a :data:`REFERENCE_IMAGE_PX` image.
MIN_TAG_AREA_PX = 300.0
#: ... and never less than this (a 4 px tag does not decode reliably).
MIN_TAG_AREA_FLOOR_PX = 16.0
#: Default margin (px) between corners and the image edge on a reference image (at least 1 px).
IMAGE_BORDER_PX = 2.0

#: Why a detection is dropped: the report field, the words, and the flag that changes it.
DROP_REASONS: dict[str, tuple[str, str]] = {
    "duplicate": ("its id is seen more than once in the frame", "remove the second copy of the tag"),
    "ignored_id": (
        "its id is not in the tag map",
        "give its size in the tags file (tag_sizes); with --aprilgrid, another board's: check codeOffset",
    ),
    "hamming": ("above --max-hamming bit errors", "--max-hamming"),
    "margin": ("with a weak decision margin", "--min-margin"),
    "area": ("smaller than --min-tag-area", "--min-tag-area"),
    "border": ("cut by the image border", "--image-border"),
    "off_axis": ("beyond --max-off-axis", "--max-off-axis"),
    # not a filter of detections: tag SLAM skips a whole frame of another size (vispose detect reports it)
    "image_size": ("in images of another size than the calibration", "use this camera's calibration"),
}


@dataclass(frozen=True)
class FilterSettings:
    """Which detections :func:`filter_detections` keeps (declared here only:
    :class:`~vispose.tagslam.api.TagSlamOptions` extends it). ``None``: scaled with the image."""

    max_hamming: int = 2  # bit errors corrected at most (tag36h11 codes are 11 bits apart)
    min_tag_area_px: float | None = None  # smaller quads (px²) are dropped: their corners are too noisy
    max_off_axis_deg: float = 85.0  # a corner further off the optical axis drops the tag
    min_margin: float = 0.0  # the detector's decision margin
    image_border_px: float | None = None  # corners closer than this to the image edge: the tag is cut off

    def area_for(self, width: int, height: int) -> float:
        """``min_tag_area_px``, or its default scaled to a ``width`` x ``height`` image."""
        if self.min_tag_area_px is not None:
            return float(self.min_tag_area_px)
        return max(MIN_TAG_AREA_FLOOR_PX, MIN_TAG_AREA_PX * width * height / REFERENCE_IMAGE_PX)

    def border_for(self, width: int, height: int) -> float:
        """``image_border_px``, or its default scaled to a ``width`` x ``height`` image."""
        if self.image_border_px is not None:
            return float(self.image_border_px)
        return max(1.0, IMAGE_BORDER_PX * math.sqrt(width * height / REFERENCE_IMAGE_PX))


@dataclass
class FilterReport:
    kept: int = 0
    hamming: int = 0
    area: int = 0
    off_axis: int = 0
    border: int = 0
    margin: int = 0
    duplicate: int = 0
    ignored_id: int = 0
    image_size: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def add(self, reason: str | None) -> None:
        name = "kept" if reason is None else reason
        setattr(self, name, getattr(self, name) + 1)

    def dropped_text(self, *, with_fix: bool = False) -> str:
        """``"7 smaller than --min-tag-area, 1 above --max-hamming bit errors"`` (empty: none)."""
        parts = []
        for name, (words, fix) in DROP_REASONS.items():
            n = getattr(self, name)
            if n:
                parts.append(f"{n} {words}" + (f" ({fix})" if with_fix else ""))
        return ", ".join(parts)


def quad_area(corners_uv: F64) -> float:
    """Shoelace area (px²) of a quadrilateral ``(4, 2)``."""
    x, y = corners_uv[:, 0], corners_uv[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def drop_reasons(
    detections: Sequence[RawDetection],
    settings: FilterSettings,
    keep_id: Callable[[int], bool],
    *,
    camera: CameraModel | None = None,
    size: tuple[int, int] | None = None,
) -> list[str | None]:
    """For each detection the :data:`DROP_REASONS` key of the first filter that drops it, or
    ``None`` when tag SLAM uses it.

    Drops: ids seen twice in one frame (both copies: one of them is a false decode and we cannot
    tell which), ids ``keep_id`` rejects, Hamming distance above the limit, decision margin below
    ``min_margin``, quads smaller than the minimum area, corners within the border margin of the
    image edge (a tag cut by the border gets invented corners), and any corner more than
    ``max_off_axis_deg`` off the optical axis (beyond the calibrated field undistortion fails).
    Without ``camera`` (then ``size``, the image's width and height, is needed) the off-axis test
    is not made.
    """
    if camera is not None:
        size = (camera.width, camera.height)
    if size is None:
        raise ValueError("drop_reasons needs a camera or the image size")
    width, height = size
    counts: dict[int, int] = {}
    for d in detections:
        counts[d.tag_id] = counts.get(d.tag_id, 0) + 1
    cos_limit = math.cos(math.radians(settings.max_off_axis_deg))
    min_area = settings.area_for(width, height)
    border = settings.border_for(width, height)
    lo, hi = np.array([-0.5 + border] * 2), np.array([width - 0.5 - border, height - 0.5 - border])
    out: list[str | None] = []
    for d in detections:
        if counts[d.tag_id] > 1:
            out.append("duplicate")
        elif not keep_id(d.tag_id):
            out.append("ignored_id")
        elif d.hamming > settings.max_hamming:
            out.append("hamming")
        elif d.margin < settings.min_margin:
            out.append("margin")
        elif quad_area(d.corners_uv) < min_area:
            out.append("area")
        elif not bool(np.all((d.corners_uv >= lo) & (d.corners_uv < hi))):
            out.append("border")
        elif camera is None:
            out.append(None)
        else:
            rays, ok = camera.unproject_valid(d.corners_uv)
            out.append("off_axis" if not np.all(ok) or np.any(rays[:, 2] < cos_limit) else None)
    return out


def filter_detections(
    frame: FrameDetections,
    camera: CameraModel,
    settings: FilterSettings,
    keep_id: Callable[[int], bool],
    report: FilterReport,
) -> list[RawDetection]:
    """The usable detections of one frame (:func:`drop_reasons`); counts the others in ``report``."""
    out = []
    for d, reason in zip(frame.detections, drop_reasons(frame.detections, settings, keep_id, camera=camera)):
        report.add(reason)
        if reason is None:
            out.append(d)
    return out


__all__ = [
    "DROP_REASONS",
    "IMAGE_BORDER_PX",
    "MIN_TAG_AREA_PX",
    "REFERENCE_IMAGE_PX",
    "FilterReport",
    "FilterSettings",
    "drop_reasons",
    "filter_detections",
    "quad_area",
]
