"""The AprilTag model shared by tag SLAM and the synthetic-data generator.

Tag frame
---------
Exactly the frame in which pupil-apriltags (the AprilTag 3 C library) expresses ``pose_R`` /
``pose_t``, i.e. the object points of its pose estimator:

* origin at the centre of the tag (the centre of the black-border square);
* the tag lies in the plane ``z = 0``;
* ``x`` points right and ``y`` points *down* along the tag image as it is printed (row 0 of
  :func:`tag_image` is the top, so ``y`` grows with the row index);
* ``z = x × y`` points *into* the tag face, away from a viewer who sees it printed: a camera
  (OpenCV frame) looking at the printed tag head-on, upright, has ``cam_R_tag = I``.

``size`` is the edge length of the black-border square (the AprilTag "tag size"), metres.
The four corners (:func:`tag_corners_tag`) are the outer corners of the black border, in the
order pupil-apriltags reports ``Detection.corners`` (counter-clockwise as seen in the image,
starting bottom-left): ``(-s/2, +s/2), (+s/2, +s/2), (+s/2, -s/2), (-s/2, -s/2)``.

pupil-apriltags reports corners with pixel centres at half-integers (its pixel (0, 0) covers
``[0, 1]²``): its corners are the OpenCV-convention corners plus 0.5 px in u and v;
:mod:`vispose.tagslam.detect` subtracts that offset.

TagSLAM (ROS) uses another tag frame (``y`` up, ``z`` out of the face); it differs from this one
by a rotation of 180° about ``x`` (:data:`TAGSLAM_R_APRILTAG`), applied only where TagSLAM files
are read or written.

Texture coordinates
-------------------
``(u, v)`` in ``[0, 1]²`` over the whole :func:`tag_image` including its white quiet border:
``u`` along the columns (0 = left edge of column 0), ``v`` along the rows (0 = top edge of row 0).
:func:`texture_to_tag` / :func:`tag_to_texture` convert between them and tag-frame points.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vispose.errors import VisposeError
from vispose.transforms import make_T
from vispose.typing import F64

#: Cells across the black square of every supported family: data bits plus a 1-cell black border.
_FAMILY_DATA_BITS = {"tag16h5": 4, "tag25h9": 5, "tag36h10": 6, "tag36h11": 6}

#: Ids in each family of the AprilTag 3 library (ids run 0..n-1); the largest bounds any tag id.
FAMILY_SIZES = {
    "tag16h5": 30,
    "tag25h9": 35,
    "tag36h10": 2320,
    "tag36h11": 587,
    "tagCircle21h7": 38,
    "tagCircle49h12": 65535,
    "tagCustom48h12": 42211,
    "tagStandard41h12": 2115,
    "tagStandard52h13": 48714,
}
#: No AprilTag family has an id above this.
MAX_TAG_ID = max(FAMILY_SIZES.values()) - 1

#: The rotation from this module's tag frame to TagSLAM's tag frame (180° about x).
TAGSLAM_R_APRILTAG: F64 = np.diag([1.0, -1.0, -1.0])
#: The same as a 4x4 transform (its own inverse): ``body_T_tag_tagslam @ TAGSLAM_T_APRILTAG`` is
#: ``body_T_tag`` of our tag frame and back. The one definition of the TagSLAM frame flip.
TAGSLAM_T_APRILTAG: F64 = make_T(TAGSLAM_R_APRILTAG, np.zeros(3))


def supported_families() -> tuple[str, ...]:
    """Tag families :func:`tag_image` can draw (those OpenCV's aruco module also knows)."""
    return tuple(_FAMILY_DATA_BITS)


def black_cells(family: str) -> int:
    """Cells across a tag's black square (data bits plus the 1-cell black border)."""
    return _black_cells(family)


def _black_cells(family: str) -> int:
    try:
        return _FAMILY_DATA_BITS[family] + 2
    except KeyError:
        raise VisposeError(
            f"unsupported tag family {family!r}", key="tag_family", hint="use one of " + ", ".join(_FAMILY_DATA_BITS)
        ) from None


def tag_corners_tag(size: float) -> F64:
    """The four corners ``(4, 3)`` of a tag of black-border edge ``size`` (m) in the tag frame.

    Order as pupil-apriltags' ``Detection.corners``: ``(-s,+s), (+s,+s), (+s,-s), (-s,-s)`` with
    ``s = size / 2`` and ``z = 0`` (see the module docstring for the frame).
    """
    s = 0.5 * float(size)
    return np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]])


@lru_cache(maxsize=512)
def _tag_bits(tag_id: int, family: str) -> NDArray[np.uint8]:
    import cv2

    cells = _black_cells(family)
    name = {"tag16h5": "DICT_APRILTAG_16h5", "tag25h9": "DICT_APRILTAG_25h9"}.get(family, "DICT_APRILTAG_" + family[3:])
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    n_ids = int(dictionary.bytesList.shape[0])
    if not 0 <= tag_id < n_ids:
        raise VisposeError(f"tag id {tag_id} is outside {family} (0..{n_ids - 1})", key="tag_id")
    marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), cells, borderBits=1)
    # OpenCV's aruco draws AprilTag codes rotated by 180° relative to the AprilTag library.
    out: NDArray[np.uint8] = np.ascontiguousarray(np.rot90(marker, 2))
    out.setflags(write=False)
    return out


def tag_image(
    tag_id: int, family: str = "tag36h11", border_bits: int = 1, pixels_per_bit: int = 1
) -> NDArray[np.uint8]:
    """The printed tag as a grayscale uint8 image (0 black, 255 white), upright.

    ``border_bits`` white cells of quiet zone surround the black square (the AprilTag standard is
    1); each cell is ``pixels_per_bit`` pixels. Mapped onto the tag frame with
    :func:`texture_to_tag` (columns along +x, rows along +y), it is detected by pupil-apriltags
    with id ``tag_id`` and corners :func:`tag_corners_tag` (checked in tests/vispose/tagslam/test_tagslam_model.py).
    """
    if border_bits < 0 or pixels_per_bit < 1:
        raise VisposeError(f"border_bits must be >= 0 and pixels_per_bit >= 1, got {border_bits}, {pixels_per_bit}")
    bits = _tag_bits(int(tag_id), family)
    padded = np.pad(bits, int(border_bits), constant_values=255)
    if pixels_per_bit > 1:
        padded = np.repeat(np.repeat(padded, pixels_per_bit, axis=0), pixels_per_bit, axis=1)
    return np.ascontiguousarray(padded)


def texture_extent(size: float, family: str = "tag36h11", border_bits: int = 1) -> float:
    """Edge length (m) of the whole :func:`tag_image` (black square plus quiet border) for ``size``."""
    cells = _black_cells(family)
    return float(size) * (cells + 2 * border_bits) / cells


def texture_to_tag(uv: ArrayLike, size: float, family: str = "tag36h11", border_bits: int = 1) -> F64:
    """Tag-frame points ``(N, 3)`` (z = 0) of texture coordinates ``(N, 2)`` in ``[0, 1]²``."""
    t = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    extent = texture_extent(size, family, border_bits)
    xy = (t - 0.5) * extent
    return np.concatenate([xy, np.zeros((xy.shape[0], 1))], axis=1)


def tag_to_texture(points_tag: ArrayLike, size: float, family: str = "tag36h11", border_bits: int = 1) -> F64:
    """Texture coordinates ``(N, 2)`` of tag-frame points ``(N, 3)`` (their z is ignored)."""
    p = np.asarray(points_tag, dtype=np.float64).reshape(-1, 3)
    extent = texture_extent(size, family, border_bits)
    return p[:, :2] / extent + 0.5


__all__ = [
    "FAMILY_SIZES",
    "MAX_TAG_ID",
    "TAGSLAM_R_APRILTAG",
    "TAGSLAM_T_APRILTAG",
    "black_cells",
    "supported_families",
    "tag_corners_tag",
    "tag_image",
    "tag_to_texture",
    "texture_extent",
    "texture_to_tag",
]
