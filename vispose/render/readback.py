"""Reading the scene buffers back: reused full-size output arrays and per-object statistics.

Every frame returns full-size ``(H, W)`` id and distance arrays (and a colour image), 20 MB
each at 2448x2048. Freshly allocated arrays of that size are new memory mappings whose pages
the kernel faults in and zeroes on first touch, which on a loaded machine costs more than the
whole GPU pass; :class:`OutputPool` hands out arrays the caller has dropped instead (no one
else holds a reference), refilled completely, so the result is the same as a fresh array.

:func:`stats_in_rects` computes visible pixel counts and boxes scanning only each object's
own rectangle (where the renderer's bound says its pixels can be), instead of the union.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from vispose.render.bounds import Rect
from vispose.render.stats import ObjectStats

#: Arrays kept per (shape, dtype): enough for a caller holding the previous frame's results.
POOL_DEPTH = 3
# references to a pooled array that is free: the pool's list, the loop variable, the argument
_FREE_REFS = 3


class OutputPool:
    """Full-size output arrays, reused once the caller has dropped every reference to them."""

    def __init__(self) -> None:
        self._arrays: dict[tuple[tuple[int, ...], str], list[NDArray]] = {}

    def take(self, shape: tuple[int, ...], dtype: type, fill: float | None) -> NDArray:
        """An array of ``shape`` / ``dtype`` filled with ``fill`` (None: contents undefined,
        the caller overwrites all of it)."""
        key = (tuple(shape), np.dtype(dtype).str)
        arrays = self._arrays.setdefault(key, [])
        out = None
        for a in arrays:
            if sys.getrefcount(a) <= _FREE_REFS:
                out = a
                break
        if out is None:
            out = np.empty(shape, dtype=dtype)
            if len(arrays) >= POOL_DEPTH:
                arrays.pop(0)  # still held by the caller: it keeps it, the pool forgets it
            arrays.append(out)
        if fill is not None:
            out.fill(fill)
        return out

    def clear(self) -> None:
        self._arrays.clear()


def stats_in_rects(ids: NDArray[np.integer], rects: Sequence[Rect], rect_ids: Sequence[int]) -> dict[int, ObjectStats]:
    """Pixel count and inclusive box of each object id, scanning only its rectangles.

    ``rects[i]`` (x0, y0, x1, y1), exclusive ends, bounds every pixel object ``rect_ids[i]``
    can cover (several objects may share an id: their rectangles are joined). Ids absent
    from the image are left out, like :func:`vispose.render.stats.object_stats`.
    """
    by_id: dict[int, list[int]] = {}
    for r, oid in zip(rects, rect_ids):
        cur = by_id.get(int(oid))
        if cur is None:
            by_id[int(oid)] = list(r)
        else:
            cur[0], cur[1] = min(cur[0], r[0]), min(cur[1], r[1])
            cur[2], cur[3] = max(cur[2], r[2]), max(cur[3], r[3])
    out: dict[int, ObjectStats] = {}
    for oid in sorted(by_id):
        x0, y0, x1, y1 = by_id[oid]
        mask = ids[y0:y1, x0:x1] == oid
        rows = np.flatnonzero(mask.any(axis=1))
        if rows.size == 0:
            continue
        cols = np.flatnonzero(mask[rows[0] : rows[-1] + 1].any(axis=0))
        out[oid] = ObjectStats(
            oid,
            int(np.count_nonzero(mask[rows[0] : rows[-1] + 1])),
            (x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]), y0 + int(rows[-1])),
        )
    return out
