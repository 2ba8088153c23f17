"""The per-entry fields of a COCO export that :mod:`vispose.export.coco_read` checks besides
ids, cameras, poses and model files, read once at the boundary through :class:`vispose.keyed.Keyed`.

An image's size, an annotation's ``instance_id`` (an integer), ``bbox``/``bbox_amodal`` (``x, y, w, h``,
``w, h >= 0``), ``visib_fract`` (0..1), ``area``/``px_count_all`` (>= 0), ``center_uv`` and
``segmentation`` (a COCO RLE of exactly the image's size, checked before anything is decoded;
polygons as lists of numbers), ``pose_sigma`` (null or its numbers), and a category's ``model_units``. Commands that
consume these (``uwhandles stats``/``crops``/``split``, ``vispose cull``/``contact-sheet``)
can then use them without checks of their own, and write nothing that this reader refuses.
"""

from __future__ import annotations

from typing import Any

from vispose.keyed import Keyed
from vispose.sequence import MAX_IMAGE_PIXELS  # the largest image an export may describe

_FIX = "re-export the annotations"


def check_image_fields(img: Keyed) -> None:
    """An image entry's size within :data:`MAX_IMAGE_PIXELS` (its ``world_T_cam`` is read by
    the COCO reader itself)."""
    width, height = img["width"].value, img["height"].value
    if isinstance(width, int) and isinstance(height, int) and width * height > MAX_IMAGE_PIXELS:
        raise img["width"].fail(f"image of {width}x{height} is larger than {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels")


def check_annotation_fields(ann: Keyed, image: dict[str, Any]) -> None:
    """An annotation's optional measured fields (see the module docstring)."""
    for name in ("bbox", "bbox_amodal"):
        box = ann[name].floats(4, None, what="a box of 4 numbers x, y, w, h", hint=_FIX)
        if box is not None and (box[2] < 0 or box[3] < 0):
            raise ann[name].fail(f"box width and height must be >= 0, got {box[2]:g} x {box[3]:g}", _FIX)
    ann["visib_fract"].float(None, min=0.0, max=1.0, hint=_FIX)
    ann["instance_id"].int(None, min=-1, max=2**62, hint=_FIX)
    for name in ("area", "px_count_all"):
        ann[name].float(None, min=0.0, hint=_FIX)
    ann["center_uv"].floats(2, None, hint=_FIX)
    sigma = ann["pose_sigma"].optional()  # null: the label's uncertainty is unknown
    if sigma is not None:
        sigma.expect_map("a mapping of 1-sigma figures (docs/format.md)")
        sigma["t_cam_mm"].floats(3, hint=_FIX)
        for name in ("along_ray_mm", "t_mm", "rot_deg"):
            sigma[name].float(min=0.0, hint=_FIX)
    seg = ann["segmentation"]
    if seg.is_map:
        check_rle(seg, int(image["height"]), int(image["width"]))
    elif seg.is_list:
        for poly in seg:
            poly.floats(None, what="a polygon of numbers x0, y0, x1, y1, ...", hint=_FIX)
    elif seg.present and seg.value is not None:
        raise seg.fail(f"expected an RLE mapping or a list of polygons, got {seg._got()}", _FIX)


def check_rle(seg: Keyed, height: int, width: int) -> None:
    """A COCO RLE ``{size: [h, w], counts}`` whose size is its image's, so that decoding it
    allocates no more than the image (a 23 KB file could otherwise ask for 50000 x 50000)."""
    seg.only({"size", "counts"}, hint=_FIX)
    size = seg["size"]
    h, w = (size[i].int(min=0, hint=_FIX) for i in range(2)) if size.is_list and len(size.value) == 2 else (-1, -1)
    if h < 0:
        raise size.fail(f"expected [height, width], got {size._got()}", _FIX)
    if (h, w) != (height, width):
        raise size.fail(f"segmentation is {w}x{h} but its image is {width}x{height}", _FIX)
    counts = seg["counts"]
    if isinstance(counts.value, str):
        runs = rle_string_runs(counts.str())
        if runs is None or any(r < 0 for r in runs):
            raise counts.fail("is not a COCO compressed RLE string", _FIX)
    elif counts.is_list:
        runs = [run.int(min=0, hint=_FIX) for run in counts]
    else:
        raise counts.fail(f"expected an RLE string or a list of run lengths, got {counts._got()}", _FIX)
    if sum(runs) != h * w:
        raise counts.fail(f"run lengths add up to {sum(runs)}, not {h} x {w} = {h * w} pixels", _FIX)


def rle_string_runs(text: str) -> list[int] | None:
    """The run lengths of a COCO compressed RLE string (pycocotools' ``rleFrString``), or
    ``None`` when it is not one: read without decoding the mask."""
    runs: list[int] = []
    p = 0
    while p < len(text):
        x = k = 0
        more = True
        while more:
            if p >= len(text):
                return None  # cut inside a number
            c = ord(text[p]) - 48
            if not 0 <= c < 64:
                return None
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(runs) > 2:
            x += runs[-2]
        runs.append(x)
    return runs


def check_category_fields(cat: Keyed) -> None:
    """A category's optional ``model_units`` (metres per unit; its ``model_file`` is read by the
    COCO reader itself)."""
    cat["model_units"].float(None, positive=True)


__all__ = ["rle_string_runs", "check_annotation_fields", "check_category_fields", "check_image_fields", "check_rle"]
