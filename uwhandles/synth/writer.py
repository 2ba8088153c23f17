"""Files of a synthetic sequence: the layout a real recording plus its calibration gives.

::

    OUT/images/000000.png ...            the frames (BGR PNG)
    OUT/timestamps.csv                   image,time_s (3 Hz)
    OUT/camchain.yaml                    Kalibr camchain (vispose.camera.files.save_camera_kalibr)
    OUT/tags.yaml                        tag SLAM input: sizes, family, the anchor tag's pose
    OUT/models.yaml, OUT/models/*.ply    the handle models used (a vispose.models registry)
    OUT/ground_truth/camera_poses.csv    world_T_cam per image (pose CSV)
    OUT/ground_truth/objects.yaml        objects: [{id, model, world_T_obj: pose7}]
    OUT/ground_truth/tags.yaml           tags: {id: {size, world_T_tag: pose7, plate}}
    OUT/ground_truth/visibility.csv      per image and object: visible fraction, pixels, angle, boxes
    OUT/ground_truth/masks/000000.png    per image: each handle's visible pixels hold its object id
    OUT/ground_truth/tag_visibility.csv  per image and tag in view: visible fraction, side, angles
    OUT/synth.json                       the generator settings (and whether the run completed)

``synth.json`` lets a second run with the same settings finish or skip the sequence, and makes a
run with other settings refuse the folder instead of mixing two sequences. Every file is
written atomically; nothing is ever deleted.
"""

from __future__ import annotations

import csv
import io
import shutil
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uwhandles.synth.scene import TAG_FAMILY, Scene
from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.io_utils import atomic_write, load_json, save_bytes, save_json, save_yaml
from vispose.models import ModelInfo, ModelRegistry, save_registry
from vispose.poses import save_pose_csv
from vispose.sequence import encode_image
from vispose.transforms import T_to_pose7

MANIFEST = "synth.json"
GENERATOR = "uwhandles.synth/1"
try:  # zlib-ng codes Huffman-only streams about twice as fast as the standard library's zlib
    from zlib_ng import zlib_ng as _zlib
except ImportError:  # pragma: no cover - zlib-ng is a dependency; the files stay valid PNGs
    import zlib as _zlib  # type: ignore[no-redef]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_UP = 2
VISIBILITY_HEADER = (
    "image",
    "object_id",
    "visib_fract",
    "px_count_visib",
    "px_count_all",
    "off_axis_deg",
    "distance_m",
    "bbox_x",
    "bbox_y",
    "bbox_w",
    "bbox_h",
    "bbox_amodal_x",
    "bbox_amodal_y",
    "bbox_amodal_w",
    "bbox_amodal_h",
)


TAG_VISIBILITY_HEADER = (
    "image",
    "tag_id",
    "size",
    "visib_fract",
    "px_count_visib",
    "px_count_all",
    "min_side_px",
    "view_angle_deg",
    "off_axis_deg",
    "in_image",
)


def image_name(index: int) -> str:
    return f"{index:06d}.png"


def pose7_row(T: NDArray[np.float64]) -> list[float]:
    """A pose as the ground-truth files write it: ``[x, y, z, qw, qx, qy, qz]``, 12 decimals."""
    return [round(float(v), 12) for v in T_to_pose7(T)]


def check_output_dir(out: Path, manifest: Mapping[str, Any]) -> bool:
    """Decide whether ``out`` may receive the sequence described by ``manifest``.

    Returns True when ``out`` already holds exactly this sequence, complete (nothing to do).
    Raises :class:`VisposeError` (touching nothing) when ``out`` is a file, a non-empty folder
    without a synthetic sequence, or holds a sequence made with other settings.
    """
    if out.exists() and not out.is_dir():
        raise VisposeError("output path is a file, not a folder", path=out, hint="give a new or empty folder")
    if not out.exists() or not any(out.iterdir()):
        return False
    mpath = out / MANIFEST
    if not mpath.is_file():
        raise VisposeError(
            "output folder is not empty and holds no synthetic sequence",
            path=out,
            hint="give a new or empty folder; nothing was changed",
        )
    old = load_json(mpath, "synthetic sequence manifest")
    if not isinstance(old, dict) or old.get("generator") != manifest["generator"]:
        raise VisposeError(
            "output folder holds a sequence from another generator version",
            path=mpath,
            hint="give a new or empty folder; nothing was changed",
        )
    if old.get("settings") != manifest["settings"] or old.get("camera") != manifest["camera"]:
        differ = sorted(
            k for k in manifest["settings"] if (old.get("settings") or {}).get(k) != manifest["settings"][k]
        )
        if old.get("camera") != manifest["camera"]:
            differ.append("camera")
        raise VisposeError(
            "output folder already holds a different synthetic sequence (differs in " + ", ".join(differ) + ")",
            path=out,
            hint="give another folder, or delete this one yourself; nothing was changed",
        )
    n = int(manifest["settings"]["frames"])
    complete = bool(old.get("complete")) and all((out / "images" / image_name(i)).is_file() for i in range(n))
    return complete


def write_manifest(out: Path, manifest: Mapping[str, Any], complete: bool) -> None:
    save_json(out / MANIFEST, {**manifest, "complete": bool(complete)})


def write_static(
    out: Path,
    scene: Scene,
    camera: CameraModel,
    models: Sequence[ModelInfo],
    image_names: Sequence[str],
    times: NDArray[np.float64],
    world_T_cam: NDArray[np.float64],
) -> None:
    """Everything but the images and the visibility table."""
    from vispose.camera.files import save_camera_kalibr

    (out / "images").mkdir(parents=True, exist_ok=True)
    gt = out / "ground_truth"
    gt.mkdir(parents=True, exist_ok=True)
    save_camera_kalibr(out / "camchain.yaml", camera, name="cam0")

    anchor = next(t for t in scene.tags if t.tag_id == scene.anchor_tag)
    sizes = sorted({t.size for t in scene.tags})
    default = max(sizes)
    tags_cfg = {
        "default_tag_size": default,
        "tag_family": TAG_FAMILY,
        # every tag of the scene is listed, so ``unknown_tags: ignore`` only drops foreign ids
        "tag_sizes": {int(t.tag_id): float(t.size) for t in sorted(scene.tags, key=lambda t: t.tag_id)},
        "anchor": {"id": int(anchor.tag_id), "pose": pose7_row(anchor.world_T_tag)},
        "unknown_tags": "ignore",
    }
    save_yaml(
        out / "tags.yaml",
        tags_cfg,
        header="# Tag SLAM input for this synthetic sequence (sizes in metres; anchor pose = world_T_tag).\n",
        flow=None,
    )

    model_dir = out / "models"
    model_dir.mkdir(exist_ok=True)
    copied: dict[str, ModelInfo] = {}
    for info in models:
        target = model_dir / info.path.name
        if not target.is_file() or target.read_bytes() != info.path.read_bytes():
            save_bytes(target, info.path.read_bytes())
        copied[info.name] = ModelInfo(info.name, target.resolve(), info.units, info.symmetry, info.diameter)
    save_registry(out / "models.yaml", ModelRegistry(copied))

    save_yaml(
        gt / "objects.yaml",
        {
            "objects": [
                {"id": o.object_id, "model": o.model, "world_T_obj": pose7_row(o.world_T_obj)} for o in scene.objects
            ]
        },
        header="# Ground-truth object poses (world_T_obj: x, y, z, qw, qx, qy, qz; metres).\n",
        flow=None,
    )
    save_yaml(
        gt / "tags.yaml",
        {
            "tag_family": TAG_FAMILY,
            "tags": {
                int(t.tag_id): {"size": float(t.size), "world_T_tag": pose7_row(t.world_T_tag), "plate": t.plate}
                for t in scene.tags
            },
        },
        header="# Ground-truth tag poses (vispose.tagslam.tag_model frame; size = black-border edge, m).\n",
        flow=None,
    )
    save_pose_csv(gt / "camera_poses.csv", dict(zip(image_names, world_T_cam)))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("image", "time_s"))
    for name, t in zip(image_names, times):
        w.writerow((name, f"{float(t):.6f}"))
    with atomic_write(out / "timestamps.csv") as f:
        f.write(buf.getvalue())


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", _zlib.crc32(data, _zlib.crc32(kind)))


def encode_png(image: NDArray[np.uint8]) -> bytes:
    """PNG file bytes of a BGR uint8 image ``(H, W, 3)`` (stored as 8-bit RGB).

    Every row is "up"-filtered (the difference to the row above) and the zlib stream is
    Huffman-coded only: sensor noise defeats LZ77 matching, so that is as small as zlib's
    level 1 at half its time (and zlib-ng codes it about twice as fast again).
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or 0 in img.shape:
        raise VisposeError(f"expected a non-empty BGR uint8 image (H, W, 3), got {img.dtype} {img.shape}")
    h, w = img.shape[:2]
    rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)  # contiguous: the subtraction below runs 10x faster
    filtered = np.empty((h, 1 + 3 * w), np.uint8)  # each row: its filter type, then its bytes
    filtered[:, 0] = _FILTER_UP
    pixels = filtered[:, 1:].reshape(h, w, 3)  # a view
    pixels[0] = rgb[0]
    np.subtract(rgb[1:], rgb[:-1], out=pixels[1:])  # modulo 256
    coder = _zlib.compressobj(1, _zlib.DEFLATED, 15, 9, _zlib.Z_HUFFMAN_ONLY)
    idat = coder.compress(filtered.data) + coder.flush()
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8-bit RGB, deflate, no interlace
    return _PNG_SIGNATURE + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b"")


def write_image(path: Path, image: NDArray[np.uint8]) -> None:
    save_bytes(path, encode_png(image))


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    with atomic_write(path) as f:
        f.write(buf.getvalue())


def write_visible_mask(out: Path, image: str, ids: NDArray[np.int32], object_ids: Sequence[int]) -> None:
    """``ground_truth/masks/<image stem>.png``: uint8, a handle's object id on its visible pixels
    (the frame's id buffer ``ids``), 0 elsewhere (seafloor, plates, tags, occluders, water)."""
    if any(not 0 < k < 256 for k in object_ids):
        raise VisposeError(f"object ids must lie in 1..255 for the mask PNGs, got {list(object_ids)}")
    mask = np.where(np.isin(ids, np.asarray(object_ids, np.int32)), ids, 0).astype(np.uint8)
    path = out / "ground_truth" / "masks" / (Path(image).stem + ".png")
    save_bytes(path, encode_image(path, mask))


def write_visibility(out: Path, rows: Sequence[Sequence[object]], tag_rows: Sequence[Sequence[object]]) -> None:
    """``ground_truth/visibility.csv`` (handles) and ``ground_truth/tag_visibility.csv``."""
    _write_csv(out / "ground_truth" / "visibility.csv", VISIBILITY_HEADER, rows)
    _write_csv(out / "ground_truth" / "tag_visibility.csv", TAG_VISIBILITY_HEADER, tag_rows)


def free_space_ok(out: Path, needed_bytes: int) -> None:
    """Raise :class:`VisposeError` when the disk holding ``out`` has less than ``needed_bytes``."""
    probe = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    free = shutil.disk_usage(probe).free
    if free < needed_bytes:
        raise VisposeError(
            f"not enough disk space: about {needed_bytes / 1e9:.1f} GB needed, {free / 1e9:.1f} GB free",
            path=probe,
            hint="use --frames or --scale to make a smaller sequence",
        )


__all__ = [
    "MANIFEST",
    "TAG_VISIBILITY_HEADER",
    "VISIBILITY_HEADER",
    "check_output_dir",
    "encode_png",
    "image_name",
    "pose7_row",
    "write_image",
    "write_manifest",
    "write_static",
    "write_visibility",
    "write_visible_mask",
]
