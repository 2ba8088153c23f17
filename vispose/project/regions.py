"""Region-based contour matching for the multi-frame refinement (:mod:`vispose.project.refine`).

The nearest colour-gradient peak along an outline normal (:func:`vispose.project.outline.match_edges`)
is biased where the object's shading falls off towards its limb (a lit cylinder is darker at its
sides, and a soft edge then peaks inside the silhouette) or where a shadow rings it. The region
match instead asks, along the same correspondence lines, where the *colours* change from the
object's to the background's:

* colour histograms of the object (samples inside the rendered silhouette, up to the first pixel
  that is not the object) and of its surroundings (samples outside, up to the next object pixel)
  give each sample on a line its probability of being the object;
* the contour on each line is where a smoothed step (object inside, background outside) explains
  those probabilities best (maximum likelihood over offsets, sub-pixel by a parabola), after
  "sparse region-based tracking" (Stoiber et al., SRT3D) with the offset instead of a full
  distribution.

A line whose colours do not tell object from background (a dark part over a dark plate) gives no
match; the edge match answers there.
"""

from __future__ import annotations

import cv2
import numpy as np

from vispose.typing import F32, F64, Mask

#: Colour histogram bins per channel (joint BGR histogram of BINS^3 cells).
BINS = 16
#: Pixels sampled inside and outside the outline along each line for the histograms and the fit.
LINE_PX = 8
#: The colour models leave out this many pixels either side of the predicted contour.
HIST_GAP_PX = 2
#: Colour contours are looked for within this many pixels (the edge match reaches further).
REGION_MAX_PX = 4.0
#: Width (pixels) of the smoothed step that models the blurred contour.
STEP_SIGMA_PX = 0.8
#: A line is used only where its samples tell the object from the background by this much: the
#: mean object probability inside its contour less the mean outside (0..1).
MIN_CONTRAST = 0.5


def mask_runs(mask: Mask, uv_local: F64, normals: F64, length: int = LINE_PX) -> F64:
    """For each outline point (pixel coordinates ``uv_local`` in ``mask``), how many whole pixels
    (0..``length``) the line runs inside the object (``mask`` True) inward and outside it outward
    before it meets the other side: (N, 2) ``(inside, outside)``."""
    h, w = mask.shape
    out = np.zeros((len(uv_local), 2))
    steps = np.arange(1, length + 1, dtype=np.float64)
    for col, sign, want in ((0, -1.0, True), (1, 1.0, False)):
        px = np.rint(uv_local[:, 0:1] + sign * steps[None, :] * normals[:, 0:1]).astype(int)
        py = np.rint(uv_local[:, 1:2] + sign * steps[None, :] * normals[:, 1:2]).astype(int)
        inb = (px >= 0) & (px < w) & (py >= 0) & (py < h)
        m = mask[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)]
        same = (m == want) & (inb | (not want))  # off the crop counts as background
        out[:, col] = np.cumprod(same, axis=1).sum(axis=1)
    return out


def _bins(col: F32) -> np.ndarray:
    q = np.clip(col, 0, 255).astype(np.int32) * BINS // 256
    return (q[..., 0] * BINS + q[..., 1]) * BINS + q[..., 2]


def _line_samples(image: F32, origin: tuple[float, float], uv: F64, normals: F64, reach: int) -> tuple[F32, Mask]:
    ts = np.arange(-reach, reach + 1, dtype=np.float32)
    nx, ny = normals[:, 0:1].astype(np.float32), normals[:, 1:2].astype(np.float32)
    px = (uv[:, 0] - origin[0])[:, None].astype(np.float32) + ts[None, :] * nx
    py = (uv[:, 1] - origin[1])[:, None].astype(np.float32) + ts[None, :] * ny
    col = np.asarray(
        cv2.remap(image, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(-1.0,) * 3),
        dtype=np.float32,
    )
    return col, np.all(col >= 0, axis=2)


def colour_posterior(image: F32, origin: tuple[float, float], uv: F64, normals: F64, runs: F64) -> F32 | None:
    """Per colour cell (``BINS``^3 cells), the probability that a pixel of that colour is the
    object: from the samples inside (object) and outside (surroundings) the outline along its
    normals, as far as ``runs`` allow (:func:`mask_runs`). None with too few samples."""
    col, on_image = _line_samples(image, origin, uv, normals, LINE_PX)
    t = np.arange(-LINE_PX, LINE_PX + 1)[None, :]
    # not the pixels next to the predicted contour: they are mixed, or on the wrong side while
    # the pose is off, and would teach the model that whatever lies there is what it predicts
    fg = (t <= -HIST_GAP_PX) & (-t <= runs[:, 0:1]) & on_image
    bg = (t >= HIST_GAP_PX) & (t <= runs[:, 1:2]) & on_image
    b = _bins(col)
    hist_f = np.bincount(b[fg], minlength=BINS**3).astype(np.float64)
    hist_b = np.bincount(b[bg], minlength=BINS**3).astype(np.float64)
    if hist_f.sum() < 20 or hist_b.sum() < 20:
        return None
    # a little spread over neighbouring cells: a colour seen once is not certain
    hist_f = _smooth(hist_f / hist_f.sum())
    hist_b = _smooth(hist_b / hist_b.sum())
    return np.clip(hist_f / (hist_f + hist_b), 0.02, 0.98).astype(np.float32)


def match_regions(
    image: F32, origin: tuple[float, float], uv: F64, normals: F64, runs: F64, radius: float, posterior: F32 | None
) -> tuple[F64, Mask]:
    """Signed offset (N,) along each outline normal (outward) of the colour contour between the
    object and its surroundings within ``radius`` pixels, and whether the line decides it.

    ``image``: the crop (float BGR) whose pixel (0, 0) is ``origin`` of the image; ``runs``:
    :func:`mask_runs` at the pose the outline was rendered at (samples past them belong to
    another part of the silhouette and are left out); ``posterior``: :func:`colour_posterior`
    at that pose (None: no line decides)."""
    n = len(uv)
    if n == 0 or posterior is None:
        return np.zeros(n), np.zeros(n, bool)
    reach = int(np.ceil(radius)) + LINE_PX
    col, on_image = _line_samples(image, origin, uv, normals, reach)
    t = np.arange(-reach, reach + 1, dtype=np.float32)[None, :]
    inside_len = np.minimum(runs[:, 0], LINE_PX)[:, None]
    outside_len = np.minimum(runs[:, 1], LINE_PX)[:, None]
    pf = posterior[_bins(col)]
    # candidate contours within ``radius`` and inside the line's window (the samples of this
    # stretch of outline at the rendered pose): a contour past the window's end cannot be told
    ds = np.arange(-radius, radius + 1e-9, 0.5, dtype=np.float32)
    line = on_image & (t >= -inside_len) & (t <= outside_len)
    step = 0.5 * (1.0 - np.tanh((t[None, :, :] - ds[None, :, None]) / (2.0 * STEP_SIGMA_PX)))  # 1 inside
    p = pf[:, None, :]
    like = np.log((1.0 - p) + step * (2.0 * p - 1.0))  # (N, D, T)
    ll = (like * line[:, None, :]).sum(axis=2)
    allowed = (ds[None, :] > -inside_len + 1) & (ds[None, :] < outside_len - 1)
    ll = np.where(allowed, ll, ll.min() - 1.0)
    k = np.argmax(ll, axis=1)
    rows = np.arange(n)
    km, kp = np.clip(k - 1, 0, len(ds) - 1), np.clip(k + 1, 0, len(ds) - 1)
    a, c0, c = ll[rows, km], ll[rows, k], ll[rows, kp]
    interior = allowed[rows, km] & allowed[rows, kp] & (k > 0) & (k < len(ds) - 1)
    den = np.where(interior, a - 2 * c0 + c, 0.0)
    frac = np.where(den < -1e-9, 0.5 * (a - c) / np.where(den < -1e-9, den, -1.0), 0.0)
    offset = ds[k].astype(np.float64) + np.clip(frac, -0.5, 0.5) * 0.5
    # the line decides where its samples inside that contour look like the object and those
    # outside like the surroundings
    inner = line & (t < offset[:, None])
    outer = line & (t > offset[:, None])
    p_in = np.where(inner, pf, 0.0).sum(axis=1) / np.maximum(inner.sum(axis=1), 1)
    p_out = np.where(outer, pf, 0.0).sum(axis=1) / np.maximum(outer.sum(axis=1), 1)
    ok = interior & (p_in - p_out >= MIN_CONTRAST) & (inner.sum(axis=1) >= 2) & (outer.sum(axis=1) >= 2)
    return np.where(ok, offset, 0.0), ok


def _smooth(hist: F64) -> F64:
    cube = hist.reshape(BINS, BINS, BINS)
    out = cube.copy()
    for axis in range(3):  # half of each cell's weight to each of its neighbours along each axis
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        out[tuple(lo)] += 0.5 * cube[tuple(hi)]
        out[tuple(hi)] += 0.5 * cube[tuple(lo)]
    return out.reshape(-1) + 1e-6


__all__ = ["BINS", "LINE_PX", "MIN_CONTRAST", "REGION_MAX_PX", "colour_posterior", "mask_runs", "match_regions"]
