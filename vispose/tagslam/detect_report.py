"""What the detector sees, and what tag SLAM would do with each detection (``vispose detect``).

:func:`detection_records` gives one :class:`DetectionRecord` per decoded tag: its image, id,
Hamming distance, decision margin, corners (OpenCV pixels, the detector's corner order) and the
tag-SLAM filter that would drop it (:func:`vispose.tagslam.filters.drop_reasons`), so that a
surprising tag SLAM run can be traced to the detections it was given.
:func:`save_detections_json` and :func:`draw_detections` write them out.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.io_utils import save_json
from vispose.tagslam.detect import FrameDetections, aprilgrid_hint, looks_like_aprilgrid
from vispose.tagslam.detector import DetectorSettings
from vispose.tagslam.filters import DROP_REASONS, FilterReport, FilterSettings, drop_reasons

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class DetectionRecord:
    image: str
    tag_id: int
    hamming: int
    margin: float
    corners_uv: F64  # (4, 2), OpenCV pixels
    dropped_by: str | None  # a DROP_REASONS key; None: tag SLAM uses it

    @property
    def why(self) -> str | None:
        """Why tag SLAM drops it and what changes that (``None``: it is used)."""
        if self.dropped_by is None:
            return None
        words, fix = DROP_REASONS[self.dropped_by]
        return f"{words} ({fix})"

    def to_dict(self) -> dict[str, Any]:
        return {
            "image": self.image,
            "tag_id": self.tag_id,
            "hamming": self.hamming,
            "decision_margin": round(self.margin, 3),
            "corners_uv": [[round(float(u), 4), round(float(v), 4)] for u, v in self.corners_uv],
            "used": self.dropped_by is None,
            "dropped_by": self.dropped_by,
            "why": self.why,
        }


def detection_records(
    frames: Sequence[FrameDetections],
    settings: FilterSettings,
    keep_id: Callable[[int], bool],
    camera: CameraModel | None,
    report: FilterReport | None = None,
) -> list[DetectionRecord]:
    """One record per detection of ``frames``. Without ``camera`` images are judged on their own
    size; with it, tag SLAM skips images of another size (``image_size``)."""
    out = []
    for fd in frames:
        if not fd.detections or fd.size is None:
            continue
        reasons: list[str | None]
        if camera is not None and (camera.width, camera.height) != fd.size:
            reasons = ["image_size"] * len(fd.detections)
        else:
            reasons = drop_reasons(fd.detections, settings, keep_id, camera=camera, size=fd.size)
        for d, why in zip(fd.detections, reasons):
            if report is not None:
                report.add(why)
            out.append(DetectionRecord(fd.name, d.tag_id, d.hamming, d.margin, d.corners_uv, why))
    return out


#: ``format`` of the file :func:`save_detections_json` writes (how ``vispose detect -o`` tells
#: its own file from any other JSON object)
DETECTIONS_FORMAT = "vispose detections"


def save_detections_json(
    path: str | Path,
    records: Sequence[DetectionRecord],
    frames: Sequence[FrameDetections],
    detector: DetectorSettings,
    filters: FilterSettings,
) -> None:
    """``{"format", "settings", "images", "detections"}``: the settings used (``null`` pixel thresholds scale
    with the image), each image (size, read error, the thresholds applied to it, small-tag
    candidates the budget left unsearched) and one record per detection."""
    images = []
    for fd in frames:
        entry: dict[str, Any] = {"image": fd.name, "size": list(fd.size) if fd.size else None, "error": fd.error}
        if fd.size:
            entry["min_tag_area_px"] = round(filters.area_for(*fd.size), 2)
            entry["image_border_px"] = round(filters.border_for(*fd.size), 3)
        entry["unsearched_small_tag_candidates"] = fd.unsearched
        images.append(entry)
    data = {
        "format": DETECTIONS_FORMAT,
        "settings": {"detector": asdict(detector), "filters": asdict(filters)},
        "images": images,
        "detections": [r.to_dict() for r in records],
    }
    save_json(path, data)


_GREEN, _RED = (60, 200, 60), (40, 40, 230)


def overlay_names(images: Sequence[Path], folder: Path) -> dict[Path, Path]:
    """Where ``vispose detect --overlay`` draws each image: ``folder/STEM.png``, or
    ``folder/NAME.png`` for images that share a stem (``x.png`` and ``x.jpg`` give ``x.png.png``
    and ``x.jpg.png``, not one overlay for both). Two images still meeting on one name, or a
    name longer than the file system takes, is a :class:`VisposeError` before anything is drawn."""
    from vispose.errors import VisposeError
    from vispose.temp_files import check_name_length

    stems: dict[str, int] = {}
    for p in images:
        stems[p.stem] = stems.get(p.stem, 0) + 1
    out: dict[Path, Path] = {}
    taken: dict[Path, Path] = {}
    for p in images:
        target = folder / ((p.stem if stems[p.stem] == 1 else p.name) + ".png")
        if target in taken:
            raise VisposeError(
                f"{taken[target].name} and {p.name} would both be drawn to {target.name}",
                path=p.parent,
                hint="rename one of them, or run vispose detect on each",
            )
        check_name_length(target, "overlay")
        out[p] = taken[target] = target
    return out


def draw_detections(image_bgr: NDArray[np.uint8], records: Sequence[DetectionRecord]) -> NDArray[np.uint8]:
    """A copy of the image with each detection's quad (green: used, red: dropped), its first
    corner marked, and ``id`` (plus the filter that drops it) written beside it."""
    out = image_bgr.copy()
    scale = max(0.4, min(out.shape[:2]) / 1200.0)
    thick = max(1, round(2 * scale))
    for r in records:
        colour = _GREEN if r.dropped_by is None else _RED
        pts = np.round(r.corners_uv).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], True, colour, thick, cv2.LINE_AA)
        cv2.circle(out, tuple(int(v) for v in pts[0, 0]), 2 * thick, colour, -1, cv2.LINE_AA)
        label = f"{r.tag_id}" + (f" h{r.hamming}" if r.hamming else "") + (f" {r.dropped_by}" if r.dropped_by else "")
        x, y = (int(v) for v in r.corners_uv.min(axis=0))
        cv2.putText(out, label, (x, max(10, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, colour, thick, cv2.LINE_AA)
    return out


def _grouped(items: Iterable[object]) -> list[str]:
    """``["3", "5 x2"]``: each item once, with its count when repeated (first-seen order)."""
    counts: dict[str, int] = {}
    for item in items:
        counts[str(item)] = counts.get(str(item), 0) + 1
    return [k if n == 1 else f"{k} x{n}" for k, n in counts.items()]


def summary_lines(records: Sequence[DetectionRecord], frames: Sequence[FrameDetections]) -> list[str]:
    """Per image: the ids used and those dropped (with the filter), then the totals."""
    by_image: dict[str, list[DetectionRecord]] = {}
    for r in records:
        by_image.setdefault(r.image, []).append(r)
    lines = []
    report = FilterReport()
    for fd in frames:
        if fd.error:
            lines.append(f"{fd.name}: unreadable ({fd.error})")
            continue
        recs = by_image.get(fd.name, [])
        for r in recs:
            report.add(r.dropped_by)
        used = _grouped(r.tag_id for r in recs if r.dropped_by is None)
        dropped = _grouped(f"{r.tag_id} ({r.dropped_by})" for r in recs if r.dropped_by is not None)
        text = f"{fd.name}: {len(recs)} tags" + (f"; used: {', '.join(used)}" if used else "")
        text += f"; dropped: {', '.join(dropped)}" if dropped else ""
        if looks_like_aprilgrid(fd):  # its black squares are the small-tag candidates: no budget hint
            text += f"; looks like a Kalibr aprilgrid ({fd.grid_tags} tags with --aprilgrid)"
        elif fd.unsearched:
            text += f"; {fd.unsearched} small-tag candidates beyond --small-tag-budget"
        lines.append(text)
    total = len(records)
    lines.append(f"detections: {total} in {len(frames)} images, {report.kept} usable for tag SLAM")
    if report.kept < total:
        lines.append("dropped: " + report.dropped_text(with_fix=True))
    hint = aprilgrid_hint(frames)
    return [*lines, hint] if hint else lines


__all__ = ["DetectionRecord", "detection_records", "draw_detections", "save_detections_json", "summary_lines"]
