"""The main viewport's zoom/pan transform, display resampling and the display-only image
enhancement (no GL).

Screen coordinates are pixels of the viewport's content region, origin at its top-left corner;
image coordinates are OpenCV pixels of the raw frame (pixel centres at integers, the image
spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``). ``zoom`` is screen pixels per image pixel.

The enhancement (contrast stretch, CLAHE, gamma) only changes what is shown: it is applied to a
copy of the frame before upload, and nothing exported or saved ever reads that copy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike

from vispose.gui.state import Enhancement
from vispose.typing import F64, U8

MIN_ZOOM = 0.02
MAX_ZOOM = 32.0


@dataclass(frozen=True)
class ViewTransform:
    """Maps between viewport (screen) pixels and image pixels for one zoom and centre."""

    image_size: tuple[int, int]  # (W, H)
    view_size: tuple[float, float]  # (w, h) of the content region
    zoom: float
    center_uv: tuple[float, float]

    def image_to_screen(self, uv: ArrayLike) -> F64:
        """Screen positions ``(N, 2)`` of image pixels ``(N, 2)``."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        half = np.array(self.view_size) / 2.0
        return (p - np.array(self.center_uv)) * self.zoom + half

    def screen_to_image(self, xy: ArrayLike) -> F64:
        """Image pixels ``(N, 2)`` under screen positions ``(N, 2)``."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        half = np.array(self.view_size) / 2.0
        return (p - half) / self.zoom + np.array(self.center_uv)

    def image_rect_on_screen(self) -> tuple[float, float, float, float]:
        """Screen rectangle ``(x0, y0, x1, y1)`` covered by the whole image (may exceed the view)."""
        W, H = self.image_size
        a = self.image_to_screen([[-0.5, -0.5], [W - 0.5, H - 0.5]])
        return float(a[0, 0]), float(a[0, 1]), float(a[1, 0]), float(a[1, 1])

    def visible_image_rect(self) -> tuple[float, float, float, float]:
        """Image rectangle ``(u0, v0, u1, v1)`` (pixel edges) that is on screen, clipped to the image."""
        W, H = self.image_size
        a = self.screen_to_image([[0.0, 0.0], list(self.view_size)])
        u0 = float(np.clip(a[0, 0], -0.5, W - 0.5))
        v0 = float(np.clip(a[0, 1], -0.5, H - 0.5))
        u1 = float(np.clip(a[1, 0], -0.5, W - 0.5))
        v1 = float(np.clip(a[1, 1], -0.5, H - 0.5))
        return u0, v0, u1, v1

    def texture_uv(self, rect_uv: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """Normalized texture coordinates of an image rectangle (pixel edges)."""
        W, H = self.image_size
        u0, v0, u1, v1 = rect_uv
        return ((u0 + 0.5) / W, (v0 + 0.5) / H, (u1 + 0.5) / W, (v1 + 0.5) / H)


def fit_zoom(image_size: tuple[int, int], view_size: tuple[float, float]) -> tuple[float, tuple[float, float]]:
    """Zoom and centre showing the whole image inside the view."""
    W, H = image_size
    w, h = view_size
    zoom = float(np.clip(min(w / max(W, 1), h / max(H, 1)), MIN_ZOOM, MAX_ZOOM))
    return zoom, ((W - 1) / 2.0, (H - 1) / 2.0)


def zoom_about(view: ViewTransform, screen_xy: tuple[float, float], factor: float) -> tuple[float, tuple[float, float]]:
    """New (zoom, centre) after zooming by ``factor`` keeping the image point under ``screen_xy`` fixed."""
    anchor = view.screen_to_image([screen_xy])[0]
    zoom = float(np.clip(view.zoom * factor, MIN_ZOOM, MAX_ZOOM))
    half = np.array(view.view_size) / 2.0
    center = anchor - (np.asarray(screen_xy, dtype=np.float64) - half) / zoom
    return zoom, (float(center[0]), float(center[1]))


def pan_by(view: ViewTransform, screen_delta: tuple[float, float]) -> tuple[float, float]:
    """New centre after dragging the image by ``screen_delta`` screen pixels."""
    c = np.array(view.center_uv) - np.asarray(screen_delta, dtype=np.float64) / view.zoom
    W, H = view.image_size
    return float(np.clip(c[0], -0.5, W - 0.5)), float(np.clip(c[1], -0.5, H - 0.5))


# ---------------------------------------------------------------------------------------------
# Display-only enhancement
# ---------------------------------------------------------------------------------------------


#: Outputs up to this many pixels finish with area averaging (cheap at their size); larger
#: ones with bilinear (area averaging by a factor under 2 costs about 9 ms per megapixel here).
AREA_FINISH_PX = 1 << 18


def place_labels(anchors_xy: ArrayLike, sizes_wh: ArrayLike, gap: float = 1.0) -> F64:
    """Top-left corners ``(N, 2)`` for text labels that do not overlap one another.

    Label ``i`` (``sizes_wh[i]`` pixels) goes at ``anchors_xy[i]`` when that spot is free; else it
    moves down, then up, one label height at a time, to the nearest spot clear of every label
    placed before it (labels are placed in the order given). Screen pixels, y down.
    """
    anchors = np.asarray(anchors_xy, dtype=np.float64).reshape(-1, 2)
    sizes = np.asarray(sizes_wh, dtype=np.float64).reshape(-1, 2)
    placed: list[tuple[float, float, float, float]] = []
    out = np.empty_like(anchors)

    def free(x: float, y: float, w: float, h: float) -> bool:
        return all(
            x + w + gap <= a or a + c + gap <= x or y + h + gap <= b or b + d + gap <= y for a, b, c, d in placed
        )

    for i, ((x, y), (w, h)) in enumerate(zip(anchors, sizes)):
        step = h + gap
        for k in range(2 * len(placed) + 2):  # at most one shift per earlier label each way
            dy = step * ((k + 1) // 2) * (1 if k % 2 else -1) if k else 0.0
            if free(x, y + dy, w, h):
                break
        out[i] = (x, y + dy)
        placed.append((x, y + dy, w, h))
    return out


def shrink(image: U8, size: tuple[int, int]) -> U8:
    """``image`` resized to ``size`` (width, height) for display: area averaging by the largest
    power of two that stays at or above ``size``, then a factor under 2: area averaging for
    small outputs (thumbnails), bilinear for screen-sized ones, where bilinear still reads
    every source pixel. A 5 MP frame to a screen's width: 2.5 ms against 23 ms for one area
    resize by the odd factor, within half a grey level of it on average. Display only: what is
    exported or measured never reads it. A larger ``size`` is a bilinear enlargement."""
    w, h = image.shape[1], image.shape[0]
    out: np.ndarray = image
    k = 1
    while w // (2 * k) >= size[0] and h // (2 * k) >= size[1]:
        k *= 2
    if k > 1:
        out = cv2.resize(out, (w // k, h // k), interpolation=cv2.INTER_AREA)
    if (out.shape[1], out.shape[0]) != tuple(size):
        small = size[0] * size[1] <= AREA_FINISH_PX and out.shape[1] > size[0]
        out = cv2.resize(out, (int(size[0]), int(size[1])), interpolation=cv2.INTER_AREA if small else cv2.INTER_LINEAR)
    return np.asarray(out, dtype=np.uint8)


def _gamma_lut(gamma: float) -> U8:
    x = np.arange(256, dtype=np.float64) / 255.0
    return np.clip(np.round(255.0 * x ** (1.0 / max(gamma, 1e-3))), 0, 255).astype(np.uint8)


def enhance(image_bgr: U8, settings: Enhancement) -> U8:
    """A display copy of ``image_bgr`` (BGR uint8) with contrast stretch or CLAHE, then gamma.

    The input is never modified. ``stretch`` maps the 1st-99th percentile of the luminance to
    the full range; ``clahe`` equalizes the L channel of Lab locally; gamma > 1 brightens.
    """
    img = np.asarray(image_bgr)
    if settings.mode == "none" and abs(settings.gamma - 1.0) < 1e-6:
        return img
    out: np.ndarray = img
    if settings.mode == "stretch":
        step = max(1, img.shape[0] // 256)
        sample = cv2.cvtColor(np.ascontiguousarray(img[::step, ::step]), cv2.COLOR_BGR2GRAY)
        lo, hi = np.percentile(sample, (1.0, 99.0))
        if hi - lo >= 1.0:
            scale = 255.0 / (hi - lo)
            lut = np.clip(np.round((np.arange(256) - lo) * scale), 0, 255).astype(np.uint8)
            out = cv2.LUT(img, lut)
    elif settings.mode == "clahe":
        lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
        clahe = cv2.createCLAHE(clipLimit=float(settings.clahe_clip), tileGridSize=(8, 8))
        lab[:, :, 0] = clahe.apply(np.ascontiguousarray(lab[:, :, 0]))
        out = cv2.cvtColor(lab, cv2.COLOR_LAB2BGR)
    if abs(settings.gamma - 1.0) >= 1e-6:
        out = cv2.LUT(out, _gamma_lut(settings.gamma))
    return np.asarray(out, dtype=np.uint8)


__all__ = ["MAX_ZOOM", "MIN_ZOOM", "ViewTransform", "enhance", "fit_zoom", "pan_by", "zoom_about"]
