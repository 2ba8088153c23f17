"""Image sequences: a folder of frames in natural order, read lazily."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.io_utils import not_a_file_error, read_bytes

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
#: Largest frame read (pixels; 12000 x 12000 decodes to 432 MB as BGR) and its largest file.
#: (PIL refuses more than 2 x 89 megapixels as a decompression bomb.)
MAX_IMAGE_PIXELS = 12000 * 12000
MAX_IMAGE_BYTES = 1 << 30


def natural_key(name: str) -> tuple[object, ...]:
    """Sort key splitting digits from text, so ``2.png < 10.png``."""
    parts = re.split(r"(\d+)", name)
    return tuple((0, int(p)) if p.isdigit() else (1, p.lower()) for p in parts if p != "")


def load_image(
    path: str | Path, *, expect_size: tuple[int, int] | None = None, color: bool = True
) -> NDArray[np.uint8]:
    """Read an image as BGR ``(H, W, 3)`` uint8 (or grayscale ``(H, W)`` when ``color=False``).

    ``expect_size`` is ``(width, height)``: a mismatch is an error naming both sizes.
    """
    p = Path(path)
    if not p.exists():
        raise VisposeError("image not found", path=p, hint="check the image folder")
    data = np.frombuffer(read_bytes(p, "image", limit=MAX_IMAGE_BYTES), dtype=np.uint8)
    _check_image_header(p, data, expect_size)
    log = cv2.utils.logging
    level = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)  # a broken file is our one line below, not OpenCV's too
    try:
        img = cv2.imdecode(data, cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE) if data.size else None
    except cv2.error:  # OpenCV's own size limit (a format PIL does not read)
        img = None
    finally:
        log.setLogLevel(level)
    if img is None:
        raise VisposeError("image is corrupt or not an image", path=p, hint="re-export or remove the frame")
    if expect_size is not None and (img.shape[1], img.shape[0]) != tuple(expect_size):
        raise VisposeError(
            f"image is {img.shape[1]}x{img.shape[0]} but the calibration is {expect_size[0]}x{expect_size[1]}",
            path=p,
            hint="use the calibration of this camera, or scale it to the image size",
        )
    return np.asarray(img, dtype=np.uint8)


def _check_image_header(path: Path, data: NDArray[np.uint8], expect_size: tuple[int, int] | None) -> None:
    """The size written in the image's header, before anything is decoded: over
    :data:`MAX_IMAGE_PIXELS`, or other than ``expect_size``, is an error (a 40000 x 40000 PNG of
    a few KB would decode to 4.8 GB)."""
    import io
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data.tobytes())) as im:
                width, height = im.size
    except Image.DecompressionBombError as exc:  # PIL's own limit, below ours
        raise VisposeError(f"image is too large to read ({exc})", path=path, hint="scale the frames down") from None
    except (OSError, ValueError):
        return  # not an image PIL knows: cv2 decides
    if expect_size is not None and (width, height) != tuple(expect_size):
        raise VisposeError(
            f"image is {width}x{height} but the calibration is {expect_size[0]}x{expect_size[1]}",
            path=path,
            hint="use the calibration of this camera, or scale it to the image size",
        )
    if width * height > MAX_IMAGE_PIXELS:
        raise VisposeError(
            f"image is {width}x{height}, more than the limit of {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels",
            path=path,
            hint="scale the frames down",
        )


def check_image_output(path: str | Path) -> str:
    """The image type of an output path (its suffix, ``.png`` when none): one of
    :data:`IMAGE_SUFFIXES`, checked before any work is done; returns it."""
    ext = Path(path).suffix.lower() or ".png"
    if ext not in IMAGE_SUFFIXES:
        raise VisposeError(
            f"cannot write an image as {ext!r}", path=path, hint=f"name the output {', '.join(IMAGE_SUFFIXES)}"
        )
    return ext


def encode_image(path: str | Path, image: NDArray[np.uint8]) -> bytes:
    """``image`` encoded in the type :func:`check_image_output` gives ``path``."""
    ext = check_image_output(path)
    try:
        ok, buf = cv2.imencode(ext, image)
    except cv2.error:
        ok = False
    if not ok:
        raise VisposeError(f"cannot encode the image as {ext!r}", path=path, hint="use a .png or .jpg name")
    return bytes(buf.tobytes())


@dataclass(frozen=True)
class ImageSequence:
    """The frames of one folder, ordered by natural sort of the file stem.

    ``frames[i]`` is the file name (relative to ``folder``); images are read on demand.
    """

    folder: Path
    frames: tuple[str, ...]

    @classmethod
    def from_folder(cls, folder: str | Path) -> ImageSequence:
        root = Path(folder)
        if not root.is_dir():
            raise not_a_file_error(root, "image folder", "give the folder holding the frames", folder=True)
        names = [p.name for p in root.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
        if not names:
            raise VisposeError(
                "image folder holds no images", path=root, hint=f"expected files ending in {', '.join(IMAGE_SUFFIXES)}"
            )
        names.sort(key=lambda n: natural_key(Path(n).stem) + natural_key(Path(n).suffix))
        return cls(root, tuple(names))

    def __len__(self) -> int:
        return len(self.frames)

    def path(self, index: int) -> Path:
        return self.folder / self.frames[index]

    def index_of(self, name: str) -> int | None:
        """Frame index of a file name or stem (``None`` when absent)."""
        lookup = self._lookup()
        return lookup.get(name, lookup.get(Path(name).stem))

    def _lookup(self) -> dict[str, int]:
        cache = self.__dict__.get("_lookup_cache")
        if cache is None:
            cache = {}
            for i, n in enumerate(self.frames):
                cache[n] = i
                cache.setdefault(Path(n).stem, i)
            object.__setattr__(self, "_lookup_cache", cache)
        return cache

    def read(self, index: int, *, expect_size: tuple[int, int] | None = None, color: bool = True) -> NDArray[np.uint8]:
        """Decode frame ``index`` (BGR uint8)."""
        return load_image(self.path(index), expect_size=expect_size, color=color)
