"""Removing frames from an exported COCO file (``vispose cull``; the file is read with
:func:`vispose.export.coco_read.load_coco`)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError
from vispose.project.quality import FrameQuality

#: Largest frame index ``--frames`` may name (a day of video at 100 fps is 8.6 million frames).
MAX_FRAME_INDEX = 10_000_000


def parse_frame_ranges(text: str) -> set[int]:
    """``"10-20,33"`` -> {10, ..., 20, 33} (inclusive ranges of frame indices, each at most
    :data:`MAX_FRAME_INDEX`: the set is built in memory)."""
    out: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        try:
            if "-" in part[1:]:
                cut = part.index("-", 1)
                a, b = int(part[:cut]), int(part[cut + 1 :])
                if a < 0 or b < a:
                    raise ValueError
                _check_index(b)
                out.update(range(a, b + 1))
            else:
                v = int(part)
                if v < 0:
                    raise ValueError
                _check_index(v)
                out.add(v)
        except ValueError:
            raise VisposeError(
                f"bad frame range {part!r}", key="--frames", hint="write indices and inclusive ranges, e.g. 10-20,33"
            ) from None
    return out


def _check_index(index: int) -> None:
    if index > MAX_FRAME_INDEX:
        raise VisposeError(
            f"frame index {index} is beyond {MAX_FRAME_INDEX:,}",
            key="--frames",
            hint="give the frame indices of the file (0-based)",
        )


def _ranges(values: list[int]) -> str:
    """[3, 4, 5, 9] -> '3-5,9' (sorted input)."""
    parts: list[str] = []
    start = prev = values[0]
    for v in values[1:] + [None]:  # type: ignore[list-item]
        if v is not None and v == prev + 1:
            prev = v
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        if v is not None:
            start = prev = v
    return ",".join(parts)


def cull_coco(
    coco: Mapping[str, Any],
    frames: Iterable[int] = (),
    quality: Mapping[str, FrameQuality] | None = None,
    max_rms: float | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A copy of ``coco`` without the images whose ``frame_index`` is in ``frames`` or that
    ``quality`` marks bad (flagged, or RMS above ``max_rms`` px), and without their
    annotations. Ids are kept (a culled file still matches its masks). Returns the new dict and
    the removed image entries."""
    drop = set(int(f) for f in frames)
    if drop:
        present = sorted({int(im["frame_index"]) for im in coco["images"] if im.get("frame_index") is not None})
        if not present:
            raise VisposeError("the file's images carry no frame_index, so --frames cannot name them", key="--frames")
        outside = sorted(f for f in drop if f < present[0] or f > present[-1])
        if outside:
            raise VisposeError(
                f"--frames names {_ranges(outside)}, outside the file's frames {present[0]}-{present[-1]}",
                key="--frames",
                hint=f"give frame indices between {present[0]} and {present[-1]}",
            )
        if not drop & set(present):
            raise VisposeError(
                f"none of the frames {_ranges(sorted(drop))} is in the file (excluded or pose-less when exported)",
                key="--frames",
            )
    bad_names: set[str] = set()
    if quality is not None:
        for name, q in quality.items():
            if q.is_bad(max_rms):
                bad_names.add(name)
                bad_names.add(Path(name).stem)
    kept, removed = [], []
    for im in coco["images"]:
        name = str(im["file_name"])
        idx = im.get("frame_index")
        if (idx is not None and int(idx) in drop) or name in bad_names or Path(name).stem in bad_names:
            removed.append(im)
        else:
            kept.append(im)
    if removed and not kept:
        raise VisposeError(
            f"this would remove all {len(removed)} images, leaving an empty file",
            key="--frames" if drop else "--from-quality",
            hint="name only the frames to remove; to drop the whole file, delete it",
        )
    kept_ids = {im["id"] for im in kept}
    out = dict(coco)
    out["images"] = kept
    out["annotations"] = [a for a in coco["annotations"] if a["image_id"] in kept_ids]
    return out, removed
