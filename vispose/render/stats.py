"""Per-object visible pixel counts and boxes from an id buffer, without Python pixel loops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ObjectStats:
    """Visible extent of one object in an id buffer.

    ``bbox`` is ``(x0, y0, x1, y1)`` in pixels, inclusive (the first and last pixel column /
    row the object covers); ``bbox_xywh`` is the COCO form ``[x0, y0, x1 - x0 + 1, y1 - y0 + 1]``.
    """

    object_id: int
    pixel_count: int
    bbox: tuple[int, int, int, int]

    @property
    def bbox_xywh(self) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = self.bbox
        return (x0, y0, x1 - x0 + 1, y1 - y0 + 1)


def _first_last(hist: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Index of the first and last non-zero entry of each row of ``hist`` (L, N)."""
    nonzero = hist > 0
    first = np.argmax(nonzero, axis=1)
    last = hist.shape[1] - 1 - np.argmax(nonzero[:, ::-1], axis=1)
    return first, last


def object_stats(ids: NDArray[np.integer], region: tuple[int, int, int, int] | None = None) -> dict[int, ObjectStats]:
    """Pixel count and inclusive box of every non-zero id in ``ids`` (H, W).

    ``region`` (x0, y0, x1, y1), exclusive ends, promises that ids outside it are all 0, so
    only it is scanned (renderer results carry it). Runs in O(area) with a handful of
    vectorized passes: a row / column occupancy histogram per object (``np.bincount`` on
    ``label * H + row``) gives the box extremes.
    """
    if region is not None:
        rx0, ry0, rx1, ry1 = (int(v) for v in region)
        sub = object_stats(ids[ry0:ry1, rx0:rx1])
        return {
            k: ObjectStats(k, s.pixel_count, (s.bbox[0] + rx0, s.bbox[1] + ry0, s.bbox[2] + rx0, s.bbox[3] + ry0))
            for k, s in sub.items()
        }
    h, w = ids.shape
    if h == 0 or w == 0:
        return {}
    flat = np.ascontiguousarray(ids).ravel()
    nz = np.flatnonzero(flat)
    if nz.size == 0:
        return {}
    values = flat[nz].astype(np.int64)
    small = values.min() >= 0 and values.max() <= 1_000_000
    uniq = np.flatnonzero(np.bincount(values)) if small else np.unique(values)
    if small:
        lut = np.zeros(int(uniq.max()) + 1, dtype=np.int64)
        lut[uniq] = np.arange(uniq.size)
        labels = lut[values]
    else:
        labels = np.searchsorted(uniq, values)
    n = uniq.size
    rows = nz // w
    cols = nz - rows * w
    counts = np.bincount(labels, minlength=n)
    row_hist = np.bincount(labels * h + rows, minlength=n * h).reshape(n, h)
    col_hist = np.bincount(labels * w + cols, minlength=n * w).reshape(n, w)
    y0, y1 = _first_last(row_hist)
    x0, x1 = _first_last(col_hist)
    return {
        int(oid): ObjectStats(int(oid), int(counts[i]), (int(x0[i]), int(y0[i]), int(x1[i]), int(y1[i])))
        for i, oid in enumerate(uniq)
    }
