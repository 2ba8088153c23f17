"""A contact sheet of an exported COCO file: a grid of frames with each annotated model's
outline drawn through the fisheye camera model and its visible box, for a look without a window.

Each object is drawn in its ``vispose render`` / annotator colour
(:func:`vispose.render.object_colour` of its instance id), outlines 2 px wide at the sheet's
size, and a legend under the grid names every object's category.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.export.coco import annotation_ignored
from vispose.export.coco_read import CocoDataset, load_coco
from vispose.io_utils import save_bytes
from vispose.progress import progress, say

#: Default width of one frame on the sheet (px) and frames per row: a 2448-px fisheye frame
#: shown at 640 px keeps a handle tens of pixels wide; 3 columns make a sheet about 1.9k wide.
TILE_WIDTH = 640
COLUMNS = 3
#: Width of the drawn outlines and boxes at the sheet's size (px).
LINE_PX = 2


def _object_id(a: dict[str, Any]) -> int:
    """The object an annotation is of: its ``instance_id`` (the project object id), else its category."""
    v = a.get("instance_id")
    return int(v) if isinstance(v, int) and not isinstance(v, bool) and v > 0 else int(a["category_id"])


def _colour(a: dict[str, Any]) -> tuple[float, float, float]:
    from vispose.render.objects import object_colour

    return object_colour(_object_id(a))


def _bgr255(c: tuple[float, float, float]) -> tuple[int, int, int]:
    return (int(round(255 * c[0])), int(round(255 * c[1])), int(round(255 * c[2])))


def legend_entries(coco: CocoDataset, images: list[dict[str, Any]]) -> list[tuple[int, str, tuple[int, int, int]]]:
    """``[(object id, "#id category name", BGR colour)]`` of every object annotated in ``images``."""
    ids = {int(im["id"]) for im in images}
    names = {int(c["id"]): str(c.get("name", c["id"])) for c in coco.raw_categories}
    seen: dict[int, str] = {}
    for a in coco.annotations:
        if int(a["image_id"]) in ids:
            seen.setdefault(_object_id(a), names.get(int(a["category_id"]), str(a["category_id"])))
    from vispose.render.objects import object_colour

    return [(k, f"#{k} {seen[k]}", _bgr255(object_colour(k))) for k in sorted(seen)]


def _legend(entries: list[tuple[int, str, tuple[int, int, int]]], width: int, scale: float) -> NDArray[np.uint8]:
    """A strip of colour swatches and labels, wrapped to ``width``."""
    thick = max(1, int(round(scale * 2)))
    (_, text_h), base = cv2.getTextSize("Ag", cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    row_h = text_h + base + 12
    sw = text_h + 4
    items = []
    for _, text, colour in entries:
        (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
        items.append((text, colour, sw + 8 + tw + 24))
    rows: list[list[tuple[str, tuple[int, int, int], int]]] = [[]]
    used = 8
    for it in items:
        if rows[-1] and used + it[2] > width:
            rows.append([])
            used = 8
        rows[-1].append(it)
        used += it[2]
    strip = np.full((row_h * len(rows) + 8, width, 3), 24, np.uint8)
    for r, row in enumerate(rows):
        x, y = 8, 8 + r * row_h
        for text, colour, w in row:
            cv2.rectangle(strip, (x, y), (x + sw, y + sw), colour, -1)
            cv2.putText(strip, text, (x + sw + 8, y + text_h + 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (235, 235, 235),
                        thick, cv2.LINE_AA)  # fmt: skip
            x += w
    return strip


def _category_models(coco: CocoDataset, coco_dir: Path, registry: Any, allow_outside: bool = False) -> dict[int, Any]:
    """``{category_id: ModelInfo}``: by name from ``registry`` if given, else the exported
    ``model_file`` (relative to the COCO file, and below its folder unless ``allow_outside``)
    with its ``model_units``."""
    from vispose.io_utils import resolve_inside
    from vispose.models import ModelInfo

    out: dict[int, Any] = {}
    for c in coco.raw_categories:
        cid = int(c["id"])
        if registry is not None and c.get("name") in registry:
            out[cid] = registry.get(c["name"])
            continue
        mf = c.get("model_file")
        if not mf:
            raise VisposeError(f"category {c.get('name')!r} has no model_file", key="categories", hint="pass --models")
        try:
            path = resolve_inside(
                coco_dir, mf, allow_outside=allow_outside, what=f"category {c.get('name')!r}'s model_file"
            )
        except VisposeError as exc:
            raise VisposeError(
                exc.message, path=coco.path, key="categories", hint=f"{exc.hint}; or pass --models"
            ) from None
        out[cid] = ModelInfo(
            str(c.get("name", cid)), path, float(c.get("model_units", 1.0)), allow_outside=allow_outside
        )
    return out


def _label(img: NDArray[np.uint8], text: str, org: tuple[int, int], colour: tuple[int, int, int], scale: float) -> None:
    thick = max(1, int(round(scale * 2)))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def _font_scale(tile_width: int) -> float:
    """Label size for a tile: about 14 px high text on a 640-px tile, never below 0.4."""
    return max(0.4, 0.55 * tile_width / 640.0)


#: Frames a contact sheet shows when no ``every`` is given.
SHEET_FRAMES = 12


def _draw_tile(
    frame: NDArray[np.uint8] | None,
    im: dict[str, Any],
    anns: list[tuple[int, dict[str, Any]]],
    coco: CocoDataset,
    renderer: Any,
    meshes: Any,
) -> NDArray[np.uint8]:
    """One tile: the frame (grey when missing) at the renderer's camera size, each posed
    annotation's model outline, its visible box (thin when ``ignore``) and instance id."""
    from vispose.render import RenderObject

    cam_s = renderer.camera
    if frame is not None:
        tile: NDArray[np.uint8] = np.asarray(
            cv2.resize(frame, (cam_s.width, cam_s.height), interpolation=cv2.INTER_AREA), dtype=np.uint8
        )
    else:
        tile = np.full((cam_s.height, cam_s.width, 3), 64, np.uint8)
    objects = []
    for k, (row, a) in enumerate(anns):
        if not coco.has_pose[row]:
            continue
        cat = int(a["category_id"])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = coco.R[row], coco.t[row]
        objects.append(RenderObject(meshes(cat), T, k + 1, color=_colour(a), mode="outline"))
    if objects:
        tile = np.array(renderer.render(np.eye(4), objects, background=tile, lighting=False).color, dtype=np.uint8)
    scale = _font_scale(cam_s.width)
    sx = cam_s.width / float(im["width"])
    sy = cam_s.height / float(im["height"])
    for _, a in anns:
        if a.get("bbox") is None:
            continue
        x, y, w, h = (float(v) for v in a["bbox"])
        colour = _bgr255(_colour(a))
        p0 = (int(math.floor(x * sx)), int(math.floor(y * sy)))
        p1 = (int(math.ceil((x + w) * sx)) - 1, int(math.ceil((y + h) * sy)) - 1)
        cv2.rectangle(tile, p0, p1, colour, 1 if annotation_ignored(a) else LINE_PX, cv2.LINE_AA)
        _label(tile, f"#{_object_id(a)}", (p0[0] + 2, max(p0[1] - 4, int(22 * scale))), colour, scale)
    _label(tile, str(im["file_name"]), (6, int(26 * scale)), (255, 255, 255), scale)
    return tile


def _grid(tiles: list[NDArray[np.uint8]], columns: int, gap: int = 4) -> NDArray[np.uint8]:
    """The tiles in rows of ``columns`` on a dark background, ``gap`` pixels apart."""
    th = max(t.shape[0] for t in tiles)
    tw = max(t.shape[1] for t in tiles)
    cols = min(columns, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    sheet = np.full((rows * th + (rows + 1) * gap, cols * tw + (cols + 1) * gap, 3), 24, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        y0, x0 = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y0 : y0 + t.shape[0], x0 : x0 + t.shape[1]] = t
    return sheet


def _images_to_draw(
    coco: CocoDataset, coco_path: Path, images_dir: Path, every: int | None, allow_missing: bool
) -> list[dict[str, Any]]:
    """Every ``every``-th image entry (default: about :data:`SHEET_FRAMES` spread over the export),
    checked: the file has images and cameras, and (unless ``allow_missing``) the images are there."""
    if every is None:
        every = max(1, math.ceil(len(coco.images) / SHEET_FRAMES))
    images = [coco.images[i] for i in sorted(coco.images)][::every]
    if not images:
        raise VisposeError("COCO file has no images", path=coco_path)
    if not coco.cameras:
        raise VisposeError("COCO file has no cameras", path=coco_path, key="cameras", hint="is it a vispose export?")
    absent = [str(im["file_name"]) for im in images if not (images_dir / str(im["file_name"])).is_file()]
    if absent and not allow_missing:
        raise VisposeError(
            f"{len(absent)} of the {len(images)} images to draw are not under {images_dir} (e.g. {absent[0]})",
            path=coco_path,
            hint="pass --images DIR (the folder file_name is relative to), or --allow-missing for grey tiles",
        )
    return images


def _check_sheet_size(coco: CocoDataset, tiles: int, tile_width: int, columns: int) -> None:
    """The sheet's size before anything is drawn: within :data:`vispose.sequence.MAX_IMAGE_PIXELS`."""
    from vispose.sequence import MAX_IMAGE_PIXELS

    tile_h = max(math.ceil(c.height * tile_width / c.width) for c in coco.cameras.values())
    cols = min(columns, tiles)
    rows = math.ceil(tiles / cols)
    width, height = cols * (tile_width + 4), rows * (tile_h + 4)
    if width * height > MAX_IMAGE_PIXELS:
        raise VisposeError(
            f"a sheet of {tiles} tiles {tile_width} px wide would be {width}x{height} pixels, "
            f"more than {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels",
            key="--tile-width",
            hint="lower --tile-width, or draw fewer frames with a larger --every",
        )


def contact_sheet(
    coco_path: str | Path,
    images_dir: str | Path | None,
    out_path: str | Path,
    *,
    every: int | None = None,
    tile_width: int = TILE_WIDTH,
    columns: int = COLUMNS,
    models: str | Path | None = None,
    allow_missing: bool = False,
    allow_outside: bool = False,
) -> int:
    """Write a PNG grid of every ``every``-th exported image (default: about
    :data:`SHEET_FRAMES` frames spread over the export); returns the number of tiles.

    Outlines are rendered by :class:`vispose.render.Renderer` with the exported camera scaled to
    the tile (so they curve exactly as the lens does); boxes are the exported visible boxes
    (``ignore`` ones thin). A missing image is an error naming it, unless ``allow_missing``
    (then a grey tile with a warning).
    """
    from vispose.models import load_registry
    from vispose.render import Renderer
    from vispose.sequence import load_image

    if (every is not None and every < 1) or tile_width < 32 or columns < 1:
        raise VisposeError("need --every >= 1, tile width >= 32 and columns >= 1")
    coco_path = Path(coco_path)
    coco = load_coco(coco_path, require_poses=False)
    from vispose.export.coco import images_dir_for

    images_dir = images_dir_for(images_dir, coco_path, coco.info, allow_outside=allow_outside)
    images = _images_to_draw(coco, coco_path, Path(images_dir), every, allow_missing)
    _check_sheet_size(coco, len(images), tile_width, columns)
    registry = load_registry(models, allow_outside=allow_outside) if models is not None else None
    infos = _category_models(coco, coco_path.absolute().parent, registry, allow_outside)
    by_image: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    for row, a in enumerate(coco.annotations):
        by_image.setdefault(int(a["image_id"]), []).append((row, a))

    renderer: Any = None
    handles: dict[int, Any] = {}
    scaled: dict[int, Any] = {}

    def mesh(cat: int) -> Any:
        if cat not in handles:
            handles[cat] = renderer.upload(infos[cat].load_mesh())
        return handles[cat]

    tiles: list[NDArray[np.uint8]] = []
    missing = 0
    for im in progress(images, desc="contact sheet", unit="frame"):
        cid = int(im.get("camera_id", next(iter(coco.cameras))))
        if cid not in scaled:
            cam = coco.cameras[cid]
            scaled[cid] = cam.scaled(tile_width / cam.width)
        if renderer is None:
            renderer = Renderer(scaled[cid], outline_px=LINE_PX)
        elif renderer.camera is not scaled[cid]:
            renderer.set_camera(scaled[cid])
        path = Path(images_dir) / str(im["file_name"])
        frame = load_image(path) if path.is_file() else None
        missing += frame is None
        tiles.append(_draw_tile(frame, im, by_image.get(int(im["id"]), []), coco, renderer, mesh))
    grid = _grid(tiles, columns)
    entries = legend_entries(coco, images)
    if entries:
        grid = np.concatenate([grid, _legend(entries, grid.shape[1], _font_scale(tile_width))], axis=0)
    ok, buf = cv2.imencode(".png", grid)
    if not ok:
        raise VisposeError("cannot encode the contact sheet", path=out_path)
    save_bytes(out_path, buf.tobytes())
    if missing:
        say(f"warning: {missing} images not found under {images_dir} (grey tiles)")
    return len(tiles)
