"""AprilTag detection on raw (distorted) images: frames in parallel, cached.

The detector itself (a decimated and a full-resolution pass) is
:class:`vispose.tagslam.detector.TagDetector`. Raw detections (every decoded tag up to the
detector's Hamming limit) are cached per image in ``OUTDIR/detections.json``, keyed by the
detector settings and each file's size and mtime, so a re-solve with other filters or solver
options does not detect again. Filters (:func:`vispose.tagslam.filters.filter_detections`) run
on the cached detections.

Corners are stored in the OpenCV pixel convention (pixel centres at integers): pupil-apriltags'
corners minus 0.5 px (see :mod:`vispose.tagslam.tag_model`), in its corner order. A Kalibr
aprilgrid's corners (``DetectorSettings.aprilgrid``) are saddle points already and skip the
fisheye refinement; with the plain detector, each frame records how many aprilgrid tags it shows
where that detector found few (``grid_tags``, for :func:`aprilgrid_hint`).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.io_utils import load_json, save_json
from vispose.progress import progress
from vispose.sequence import load_image
from vispose.tagslam.aprilgrid import MIN_GRID_TAGS
from vispose.tagslam.detector import DetectorSettings, TagDetector
from vispose.tagslam.refine import refine_corners
from vispose.tagslam.tag_model import black_cells
from vispose.typing import F64

CACHE_NAME = "detections.json"
_CACHE_VERSION = 4  # bump when detection or refinement changes


@dataclass(frozen=True)
class RawDetection:
    """One decoded tag: corners ``(4, 2)`` (OpenCV pixels, pupil-apriltags order)."""

    tag_id: int
    hamming: int
    margin: float
    corners_uv: F64


@dataclass(frozen=True)
class FrameDetections:
    name: str
    detections: tuple[RawDetection, ...]
    error: str | None = None  # set when the image could not be read
    size: tuple[int, int] | None = None  # (width, height) of the image read
    unsearched: int = 0  # small-tag candidates the second pass's budget left out
    grid_tags: int = 0  # aprilgrid tags seen where the plain detector found few (TagDetector.last_grid_tags)


# ------------------------------------------------------------------------------------------------
# workers
# ------------------------------------------------------------------------------------------------

_DETECTOR: TagDetector | None = None
_SETTINGS: DetectorSettings | None = None
_CAMERA: Any = None


def _init_worker(settings: DetectorSettings, camera: CameraModel | None = None, *, pooled: bool = False) -> None:
    global _DETECTOR, _SETTINGS, _CAMERA
    if pooled:
        from vispose.pools import guard_worker

        guard_worker()
    _DETECTOR = TagDetector(settings)
    _SETTINGS = settings
    _CAMERA = camera


def detect_gray(
    detector: TagDetector, gray: NDArray[np.uint8], camera: CameraModel | None = None
) -> tuple[RawDetection, ...]:
    """The tags :class:`~vispose.tagslam.detector.TagDetector` finds in one grayscale image; with
    ``camera``, their corners refined in a local perspective view
    (:func:`vispose.tagslam.refine.refine_corners`)."""
    out = []
    gray = np.ascontiguousarray(gray)
    cells = black_cells(detector.settings.family)
    for d in detector.detect(gray):
        corners = d.corners_uv
        if camera is not None and not detector.settings.aprilgrid:  # aprilgrid corners are saddle points
            corners, _ = refine_corners(gray, camera, corners, cells)
        out.append(RawDetection(d.tag_id, d.hamming, d.margin, corners))
    return tuple(out)


def _detect_file(path: str) -> FrameDetections:
    assert _DETECTOR is not None and _SETTINGS is not None
    name = os.path.basename(path)
    try:
        gray = load_image(path, color=False)
    except VisposeError as exc:
        return FrameDetections(name, (), exc.message)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    cam = (
        _CAMERA
        if (_SETTINGS.refine_corners and _CAMERA is not None and size == (_CAMERA.width, _CAMERA.height))
        else None
    )
    try:
        dets = detect_gray(_DETECTOR, gray, cam)
    except VisposeError as exc:  # a setting this frame cannot take: name the frame
        raise VisposeError(exc.message, path=path, key=exc.key, hint=exc.hint) from None
    regions = _DETECTOR.last_regions
    return FrameDetections(name, dets, None, size, regions.skipped if regions else 0, _DETECTOR.last_grid_tags)


def _detect_many(paths: Sequence[str]) -> list[FrameDetections]:
    return [_detect_file(p) for p in paths]


def _run(
    paths: list[str], settings: DetectorSettings, workers: int, camera: CameraModel | None
) -> Iterator[FrameDetections]:
    global _DETECTOR
    if workers <= 1 or len(paths) <= 1:
        _init_worker(settings, camera)
        try:
            for p in paths:
                yield _detect_file(p)
        finally:
            if _DETECTOR is not None:
                _DETECTOR.close()
            _DETECTOR = None  # free the C detector now, not at interpreter shutdown
        return
    chunk = max(1, min(8, len(paths) // (4 * workers)))
    chunks = [paths[i : i + chunk] for i in range(0, len(paths), chunk)]
    # forkserver: forking a process that already runs threads (GTSAM's TBB, BLAS, tqdm) can deadlock
    from vispose.pools import pool_context

    ctx = pool_context("forkserver")
    done = 0
    try:
        with ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=functools.partial(_init_worker, pooled=True),
            initargs=(settings, camera),
        ) as pool:
            for result in pool.map(_detect_many, chunks):
                done += 1
                yield from result
    except BrokenProcessPool:
        raise _crashed(chunks[min(done, len(chunks) - 1)], settings) from None


def _crashed(frames: list[str], settings: DetectorSettings) -> VisposeError:
    """A worker died inside the detector: one line naming its frames and the settings."""
    names = ", ".join(os.path.basename(f) for f in frames[:4]) + (", ..." if len(frames) > 4 else "")
    return VisposeError(
        f"the tag detector crashed on one of the frames {names} "
        f"(--decimate {settings.decimate:g}, blur_sigma {settings.blur_sigma:g}, "
        f"sharpening {settings.sharpening:g}, --max-hamming {settings.max_hamming})",
        path=os.path.dirname(frames[0]),
        hint="try other detector settings, or --workers 1 to find the frame",
    )


# ------------------------------------------------------------------------------------------------
# cache
# ------------------------------------------------------------------------------------------------


def _stat_key(path: Path) -> list[int]:
    st = path.stat()
    return [int(st.st_size), int(st.st_mtime_ns)]


def _encode(fd: FrameDetections, stat: list[int]) -> dict[str, Any]:
    return {
        "stat": stat,
        "error": fd.error,
        "size": list(fd.size) if fd.size else None,
        "unsearched": fd.unsearched,
        "grid_tags": fd.grid_tags,
        "tags": [
            [d.tag_id, d.hamming, round(d.margin, 4), [round(float(v), 5) for v in d.corners_uv.ravel()]]
            for d in fd.detections
        ],
    }


def _decode(name: str, entry: dict[str, Any]) -> FrameDetections:
    dets = tuple(
        RawDetection(int(t[0]), int(t[1]), float(t[2]), np.asarray(t[3], dtype=np.float64).reshape(4, 2))
        for t in entry["tags"]
    )
    size = entry.get("size")
    wh = (int(size[0]), int(size[1])) if size else None
    unsearched, grid = int(entry.get("unsearched", 0)), int(entry.get("grid_tags", 0))
    return FrameDetections(name, dets, entry.get("error"), wh, unsearched, grid)


def _cache_key(settings: DetectorSettings, camera: CameraModel | None) -> dict[str, Any]:
    key = asdict(settings)
    if settings.refine_corners:  # refined corners depend on the calibration
        key["camera"] = None if camera is None else camera.to_dict()
    return key


def _load_cache(path: Path | None, key: dict[str, Any]) -> dict[str, Any]:
    if path is None or not path.is_file():
        return {}
    try:
        data = load_json(path, "detection cache")
    except VisposeError:
        return {}  # a damaged cache is only a cache: detect again
    if not isinstance(data, dict) or data.get("version") != _CACHE_VERSION or data.get("settings") != key:
        return {}
    images = data.get("images")
    return images if isinstance(images, dict) else {}


def detect_images(
    paths: Sequence[Path],
    settings: DetectorSettings,
    *,
    workers: int = 1,
    cache_path: Path | None = None,
    camera: CameraModel | None = None,
) -> list[FrameDetections]:
    """Detections for every image in ``paths`` (same order); cached entries are reused.

    ``camera`` enables the corner refinement (``settings.refine_corners``) on images of its size.
    Images that cannot be read get ``error`` set and no detections (they are reported, not fatal).
    """
    key = _cache_key(settings, camera)
    cached = _load_cache(cache_path, key)
    stats: dict[str, list[int]] = {}
    results: dict[str, FrameDetections] = {}
    todo: list[str] = []
    for p in paths:
        try:
            stats[p.name] = _stat_key(p)
        except OSError as exc:
            results[p.name] = FrameDetections(p.name, (), f"cannot read: {exc.strerror}")
            continue
        entry = cached.get(p.name)
        if isinstance(entry, dict) and entry.get("stat") == stats[p.name]:
            try:
                results[p.name] = _decode(p.name, entry)
                continue
            except (KeyError, TypeError, ValueError, IndexError):
                pass
        todo.append(str(p))
    if todo:
        for fd in progress(_run(todo, settings, workers, camera), desc="detect tags", total=len(todo), unit="img"):
            results[fd.name] = fd
    if cache_path is not None and (todo or len(cached) != len(results)):
        images = {n: _encode(fd, stats[n]) for n, fd in results.items() if n in stats}
        save_json(cache_path, {"version": _CACHE_VERSION, "settings": key, "images": images}, indent=None)
    return [results[p.name] for p in paths]


def check_frames(frames: Sequence[FrameDetections], camera: CameraModel | None, where: Path) -> list[tuple[str, str]]:
    """The images tag SLAM skips for their size, with the reason: those of another size than
    the calibration ``camera`` (none without one). No image read, or none of the calibration's
    size, is a :class:`VisposeError` naming ``where`` (the folder or the image)."""
    unreadable = [fd for fd in frames if fd.error]
    if len(unreadable) == len(frames):
        n = len(frames)
        what = {0: "there is no image to read", 1: "the image could not be read"}.get(
            n, f"none of the {n} images could be read"
        )
        raise VisposeError(what, path=where, hint=unreadable[0].error if unreadable else None)
    if camera is None:
        return []
    want = (camera.width, camera.height)
    bad = [(fd.name, f"image is {fd.size[0]}x{fd.size[1]}") for fd in frames if fd.size and fd.size != want]
    readable = [fd for fd in frames if fd.size]
    if readable and len(bad) == len(readable):
        w, h = readable[0].size  # type: ignore[misc]
        raise VisposeError(
            f"images are {w}x{h} but the calibration is {want[0]}x{want[1]}",
            path=where,
            hint="use this camera's calibration, or scale it to the image size",
        )
    return bad


def looks_like_aprilgrid(fd: FrameDetections) -> bool:
    """The aprilgrid detector found at least :data:`~vispose.tagslam.aprilgrid.MIN_GRID_TAGS`
    tags in this frame, more than the plain detector."""
    return fd.grid_tags >= MIN_GRID_TAGS and fd.grid_tags > len(fd.detections)


def aprilgrid_hint(frames: Sequence[FrameDetections]) -> str | None:
    """One line when frames detected with the plain detector look like a Kalibr aprilgrid
    (its detector finds at least :data:`~vispose.tagslam.aprilgrid.MIN_GRID_TAGS` tags there,
    more than the plain one), else ``None``."""
    looks = [fd for fd in frames if looks_like_aprilgrid(fd)]
    if not looks:
        return None
    best = max(looks, key=lambda fd: fd.grid_tags)
    return (
        f"{len(looks)} of {len(frames)} images look like a Kalibr aprilgrid (in {best.name} the aprilgrid "
        f"detector finds {best.grid_tags} tags, pupil-apriltags {len(best.detections)}): "
        "give the board's aprilgrid.yaml with --aprilgrid"
    )


__all__ = [
    "CACHE_NAME",
    "FrameDetections",
    "RawDetection",
    "aprilgrid_hint",
    "check_frames",
    "detect_gray",
    "detect_images",
    "looks_like_aprilgrid",
]
