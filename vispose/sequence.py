"""Image sequences: a folder of frames in natural order, read lazily."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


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
    if not p.is_file():
        raise VisposeError("image not found", path=p, hint="check the image folder")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE) if data.size else None
    if img is None:
        raise VisposeError("image is corrupt or not an image", path=p, hint="re-export or remove the frame")
    if expect_size is not None and (img.shape[1], img.shape[0]) != tuple(expect_size):
        raise VisposeError(
            f"image is {img.shape[1]}x{img.shape[0]} but the calibration is {expect_size[0]}x{expect_size[1]}",
            path=p,
            hint="use the calibration of this camera, or scale it to the image size",
        )
    return np.asarray(img, dtype=np.uint8)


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
            raise VisposeError("image folder not found", path=root, hint="give the folder holding the frames")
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
