"""Draw splitting for software rasterizers.

Mesa's software drivers (llvmpipe, softpipe) corrupt tessellated draws that generate more
than about 65 536 vertices in one call (their internal vertex indices wrap), and are slow
with large ones. On those drivers each mesh part is drawn in chunks of faces small enough
that even if every face got the largest level the control shader can choose at this
distance, a chunk stays below :data:`MAX_GENERATED_VERTICES`. Hardware drivers draw each
part in one call.

Meshes are bounded per block of :data:`BLOCK_FACES` consecutive faces (its bounding sphere
and longest edge), so terrain far from the camera is drawn in large chunks and blocks out of
view are skipped. The bound: an edge no longer than ``e`` seen from no nearer than ``d`` spans at
most ``a = 2 asin(e / 2d)`` radians and at most ``f a`` pixels (f: pixels per radian); its
image bends with a curvature below ``4 / f``, so its sagitta is below ``f a^2 / 2``. The
level is then at most ``max(sqrt(sagitta / tolerance), a / step)`` (mesh.tesc.glsl).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

MAX_GENERATED_VERTICES = 40_000
#: Faces per block: large meshes (terrain) are bounded block by block, by each block's sphere.
BLOCK_FACES = 256
MAX_LEVEL = 64
_SOFTWARE = ("llvmpipe", "softpipe", "swrast")


def needs_split(ctx_info: dict[str, Any]) -> bool:
    """Whether the context's renderer is one of Mesa's software rasterizers."""
    name = str(ctx_info.get("GL_RENDERER", "")).lower()
    return any(s in name for s in _SOFTWARE)


def levels_bound(
    max_edge: NDArray[np.float64],
    nearest: NDArray[np.float64],
    pixels_per_radian: float,
    step: float,
    tolerance_px: float,
) -> NDArray[np.int64]:
    """Upper bound of the tessellation level of any edge of each block (see the module text):
    ``max_edge`` (B,) longest edges (m), ``nearest`` (B,) nearest distances of the blocks'
    bounding spheres (m; <= 0: the camera is inside, any level)."""
    ratio = np.clip(max_edge / (2.0 * np.maximum(nearest, 1e-12)), 0.0, 1.0)
    a = 2.0 * np.arcsin(ratio)
    sagitta = 0.5 * pixels_per_radian * a * a
    level = np.ceil(np.maximum(np.sqrt(sagitta / tolerance_px), a / step)) + 1
    level = np.where((nearest <= 0) | (max_edge >= 2 * nearest), MAX_LEVEL, np.minimum(level, MAX_LEVEL))
    return level.astype(np.int64)


def draw_ranges(
    block_faces: NDArray[np.int64], levels: NDArray[np.int64], visible: NDArray[np.bool_]
) -> list[tuple[int, int]]:
    """(first face, face count) draws covering the visible blocks, each under the vertex budget.

    ``block_faces`` (B,) faces per block (consecutive), ``levels`` (B,) level bounds.
    """
    per_face = (levels + 1) * (levels + 2) // 2 + 3 * levels
    starts = np.concatenate([[0], np.cumsum(block_faces)[:-1]])
    ranges: list[tuple[int, int]] = []
    first, count, budget = 0, 0, 0
    for b in np.flatnonzero(visible):
        f0, nf, cost = int(starts[b]), int(block_faces[b]), int(per_face[b])
        if count and (f0 != first + count or budget + nf * cost > MAX_GENERATED_VERTICES):
            ranges.append((first, count))
            count, budget = 0, 0
        if nf * cost > MAX_GENERATED_VERTICES:  # one block over budget: split it
            chunk = max(1, MAX_GENERATED_VERTICES // cost)
            ranges += [(f0 + i, min(chunk, nf - i)) for i in range(0, nf, chunk)]
            continue
        if count == 0:
            first = f0
        count += nf
        budget += nf * cost
    if count:
        ranges.append((first, count))
    return ranges
