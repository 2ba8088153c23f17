"""Camera calibration files: one loader for every format the project meets, one writer.

Formats read by :func:`load_camera_file` (detected from the content, not the file name):

* ``kalibr``  -- Kalibr camchain YAML: ``camN: {camera_model, intrinsics, distortion_model,
  distortion_coeffs, resolution}``; ``camera_model`` pinhole (with ``equidistant`` / ``radtan`` /
  ``none``), ``ds`` (intrinsics ``[xi, alpha, fx, fy, cx, cy]``) or ``eucm`` (``[alpha, beta, fx, fy,
  cx, cy]``). Our own optional key ``max_angle_deg`` sets the field of view.
* ``tagslam`` -- TagSLAM ``cameras.yaml``: the same layout, distortion models
  ``equidistant|equi|fisheye`` (Kannala-Brandt) and ``radtan|plumb_bob`` (radial-tangential).
* ``vispose`` -- the original VisPose calibration: a virtual rectified ``cam0`` beside the real
  lens in a top-level ``fisheye:`` block (intrinsics, distortion_coeffs, resolution; equidistant).
  ``name="fisheye"`` loads the lens; the default loads ``cam0``.
* ``opencv``  -- OpenCV FileStorage (``%YAML:1.0``), read through ``cv2.FileStorage``: the
  ORB-SLAM3 layout (``Camera.type: KannalaBrandt8|PinHole|Rectified``, ``Camera1.fx`` ... or
  ``Camera.fx`` ...) and the classic ``camera_matrix`` / ``distortion_coefficients`` layout.
* ``ros``     -- ROS ``camera_info`` YAML (``camera_matrix: {data}``, ``distortion_model``).
* ``basalt``  -- Basalt calibration JSON (``value0.intrinsics[i].camera_type``: ``kb4``, ``ds``,
  ``eucm``, ``pinhole``; ``value0.resolution``).
* ``json``    -- our own ``camera.to_dict()`` as a JSON object (the form in projects and COCO files).

Entries are named ``cam0``, ``cam1``, ... (Kalibr keys; list index for Basalt; ``Camera1`` ->
``cam0`` for ORB-SLAM3). Bad or unknown content raises :class:`VisposeError` naming file and key.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vispose.camera import KannalaBrandt, Pinhole, camera_from_dict
from vispose.camera_unified import EUCM, DoubleSphere
from vispose.errors import VisposeError
from vispose.io_utils import atomic_write, load_json, parse_yaml, read_text

Camera = KannalaBrandt | Pinhole | DoubleSphere | EUCM
PathLike = str | os.PathLike[str]

KB_NAMES = ("equidistant", "equi", "fisheye", "kannala_brandt", "kb4")
RADTAN_NAMES = ("radtan", "plumb_bob", "radial-tangential")
_CAMERA_KEYS = {"intrinsics", "camera_model", "distortion_model", "distortion_coeffs", "resolution"}


@dataclass(frozen=True)
class CameraFile:
    """A camera read from a calibration file.

    ``name`` is the entry that was loaded (e.g. ``cam0`` or ``fisheye``), ``format`` one of
    ``kalibr|tagslam|vispose|opencv|ros|basalt``, ``entries`` every camera entry in the file.
    """

    camera: Camera
    name: str
    format: str
    path: Path
    entries: tuple[str, ...] = ()


def load_camera(path: PathLike, name: str | None = None) -> Camera:
    """The camera of entry ``name`` (default ``cam0``, or the only entry) in a calibration file."""
    return load_camera_file(path, name).camera


def load_camera_file(path: PathLike, name: str | None = None) -> CameraFile:
    """Read a calibration file of any supported format (see the module docstring)."""
    p = Path(path)
    text = read_text(p, "calibration file")
    head = text.lstrip()
    if head.startswith("%YAML"):
        return _load_opencv(p, name)
    if p.suffix.lower() == ".json" or head.startswith("{"):
        return _load_basalt(p, load_json(p, "calibration file"), name)
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = parse_yaml(text)
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise VisposeError(f"malformed YAML: {exc.problem}", path=p, line=line) from None
    except (yaml.YAMLError, RecursionError, ValueError) as exc:
        raise VisposeError(f"malformed YAML: {exc}", path=p) from None
    if not isinstance(data, dict):
        raise VisposeError("calibration file is not a YAML mapping", path=p, hint="expected cam0: {...}")
    ctx = _Ctx(p, _key_lines(root))
    if "camera_matrix" in data:
        return _load_ros(ctx, data, name)
    return _load_kalibr_like(ctx, data, name)


# ---------------------------------------------------------------------------------------------
# Error context: file + key path + YAML line
# ---------------------------------------------------------------------------------------------


def _key_lines(node: Any, prefix: str = "", out: dict[str, int] | None = None) -> dict[str, int]:
    """Map dotted key paths of a composed YAML tree to 1-based line numbers."""
    out = {} if out is None else out
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = f"{prefix}{k.value}"
            out[key] = k.start_mark.line + 1
            _key_lines(v, key + ".", out)
    return out


@dataclass(frozen=True)
class _Ctx:
    path: Path
    lines: dict[str, int]

    def error(self, message: str, key: str, hint: str | None = None) -> VisposeError:
        """An error at ``key`` (dotted path), with the line of the nearest key found in the file."""
        probe = key
        line = self.lines.get(probe)
        while line is None and "." in probe:
            probe = probe.rsplit(".", 1)[0]
            line = self.lines.get(probe)
        return VisposeError(message, path=self.path, line=line, key=key, hint=hint)


def _floats(ctx: _Ctx, value: Any, key: str, n: Sequence[int] | None = None) -> list[float]:
    """A list of finite floats (``n``: the allowed lengths)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple)):
        raise ctx.error(f"expected a list of numbers, got {type(value).__name__}", key)
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError):
        raise ctx.error(f"expected numbers, got {value!r}", key) from None
    if not all(math.isfinite(v) for v in vals):
        raise ctx.error("contains NaN or infinite values", key)
    if n is not None and len(vals) not in n:
        want = " or ".join(str(k) for k in n)
        raise ctx.error(f"needs {want} values, got {len(vals)}", key)
    return vals


def _require(ctx: _Ctx, entry: dict[str, Any], key: str, prefix: str, hint: str | None = None) -> Any:
    if key not in entry or entry[key] is None:
        raise ctx.error("missing key", f"{prefix}.{key}" if prefix else key, hint)
    return entry[key]


def _resolution(ctx: _Ctx, value: Any, key: str) -> tuple[int, int]:
    w, h = _floats(ctx, value, key, (2,))
    if w != int(w) or h != int(h) or w <= 0 or h <= 0:
        raise ctx.error(f"resolution must be two positive integers [width, height], got {value!r}", key)
    return int(w), int(h)


def _max_angle(ctx: _Ctx, entry: dict[str, Any], prefix: str) -> float | None:
    if entry.get("max_angle_deg") is None:
        return None
    (deg,) = _floats(ctx, entry["max_angle_deg"], f"{prefix}.max_angle_deg", (1,))
    if not 0 < deg <= 180:
        raise ctx.error(f"max_angle_deg must be in (0, 180], got {deg}", f"{prefix}.max_angle_deg")
    return math.radians(deg)


def _build(ctx: _Ctx, key: str, make: Callable[[], Camera]) -> Camera:
    """Run a camera constructor, adding file and key to its error."""
    try:
        return make()
    except VisposeError as exc:
        raise ctx.error(exc.message, key, exc.hint) from None


def _pick(ctx: _Ctx, entries: Sequence[str], name: str | None) -> str:
    if not entries:
        raise VisposeError("no camera entry found", path=ctx.path, hint="expected cam0: {intrinsics: ...}")
    if name is None:
        return "cam0" if "cam0" in entries else entries[0] if len(entries) == 1 else _ambiguous(ctx, entries)
    if name not in entries:
        raise VisposeError(
            f"no camera entry {name!r}", path=ctx.path, key=name, hint=f"entries in this file: {', '.join(entries)}"
        )
    return name


def _ambiguous(ctx: _Ctx, entries: Sequence[str]) -> str:
    raise VisposeError("several cameras and no cam0", path=ctx.path, hint=f"choose one of {', '.join(entries)}")


# ---------------------------------------------------------------------------------------------
# Kalibr / TagSLAM / VisPose
# ---------------------------------------------------------------------------------------------


def _camera_from_kalibr_entry(ctx: _Ctx, entry: Any, prefix: str, *, lens_block: bool = False) -> Camera:
    """One Kalibr-style entry; ``lens_block``: the VisPose ``fisheye:`` block (equidistant)."""
    if not isinstance(entry, dict):
        raise ctx.error("camera entry must be a mapping", prefix)
    model = str(entry.get("camera_model", "pinhole")).lower()
    w, h = _resolution(ctx, _require(ctx, entry, "resolution", prefix, "[width, height]"), f"{prefix}.resolution")
    max_angle = _max_angle(ctx, entry, prefix)
    ikey = f"{prefix}.intrinsics"
    intr = _require(ctx, entry, "intrinsics", prefix)
    if model in ("ds", "eucm"):
        a, b, fx, fy, cx, cy = _floats(ctx, intr, ikey, (6,))
        cls = DoubleSphere if model == "ds" else EUCM
        return _build(ctx, ikey, lambda: cls.create(w, h, fx, fy, cx, cy, a, b, max_angle=max_angle))
    if model != "pinhole":
        raise ctx.error(f"unknown camera_model {model!r}", f"{prefix}.camera_model", "use pinhole, ds or eucm")
    fx, fy, cx, cy = _floats(ctx, intr, ikey, (4,))
    dkey = f"{prefix}.distortion_model"
    if "distortion_model" in entry:
        dist_model = str(entry["distortion_model"]).lower()
    elif lens_block:
        dist_model = "equidistant"
    elif entry.get("distortion_coeffs"):
        raise ctx.error("missing key", dkey, "equidistant or radtan")
    else:
        dist_model = "none"
    ckey = f"{prefix}.distortion_coeffs"
    coeffs = entry.get("distortion_coeffs") or []
    if dist_model in KB_NAMES:
        if "distortion_coeffs" not in entry:
            raise ctx.error("missing key", ckey, "four values k1..k4")
        k = _floats(ctx, coeffs, ckey, (4,))
        return _build(ctx, ikey, lambda: KannalaBrandt.create(w, h, fx, fy, cx, cy, k=k, max_angle=max_angle))
    if dist_model in RADTAN_NAMES:
        if "distortion_coeffs" not in entry:
            raise ctx.error("missing key", ckey, "k1, k2, p1, p2[, k3]")
        d = _floats(ctx, coeffs, ckey, (4, 5))
        return _build(ctx, ikey, lambda: Pinhole.create(w, h, fx, fy, cx, cy, d=d, max_angle=max_angle))
    if dist_model == "none":
        if any(_floats(ctx, coeffs, ckey)):
            raise ctx.error("distortion_model none with nonzero distortion_coeffs", ckey)
        return _build(ctx, ikey, lambda: Pinhole.create(w, h, fx, fy, cx, cy, max_angle=max_angle))
    raise ctx.error(
        f"unknown distortion_model {dist_model!r}", dkey, "use equidistant, equi, fisheye, radtan, plumb_bob or none"
    )


def _load_kalibr_like(ctx: _Ctx, data: dict[str, Any], name: str | None) -> CameraFile:
    blocks = {str(k): v for k, v in data.items() if isinstance(v, dict) and _CAMERA_KEYS & set(v)}
    entries = list(blocks)
    has_lens = "fisheye" in entries and any(e != "fisheye" for e in entries)
    if not entries:
        raise VisposeError(
            "no camera entry (intrinsics, resolution, ...) found",
            path=ctx.path,
            hint="expected Kalibr/TagSLAM 'cam0: {intrinsics, resolution, ...}', OpenCV %YAML:1.0 or Basalt JSON",
        )
    chosen = _pick(ctx, entries, name)
    camera = _camera_from_kalibr_entry(ctx, blocks[chosen], chosen, lens_block=(chosen == "fisheye"))
    if has_lens:
        fmt = "vispose"
    elif any("tagtopic" in b or _tagslam_model(b) for b in blocks.values()):
        fmt = "tagslam"
    else:
        fmt = "kalibr"
    return CameraFile(camera, chosen, fmt, ctx.path, tuple(entries))


def _tagslam_model(entry: dict[str, Any]) -> bool:
    return str(entry.get("distortion_model", "")).lower() in ("equi", "fisheye", "plumb_bob")


def save_camera_kalibr(path: PathLike, camera: Camera, name: str = "cam0") -> None:
    """Write ``camera`` as a Kalibr camchain YAML (atomically), with our ``max_angle_deg`` key.

    Kannala-Brandt -> ``pinhole`` + ``equidistant``; Pinhole -> ``pinhole`` + ``radtan`` (``none``
    without distortion); Double Sphere / EUCM -> ``ds`` / ``eucm`` + ``none``.
    """
    fx, fy, cx, cy = (float(v) for v in (camera.fx, camera.fy, camera.cx, camera.cy))
    entry: dict[str, Any] = {"camera_model": "pinhole", "intrinsics": [fx, fy, cx, cy]}
    if isinstance(camera, KannalaBrandt):
        entry["distortion_model"] = "equidistant"
        entry["distortion_coeffs"] = [float(v) for v in camera.k]
    elif isinstance(camera, Pinhole):
        d = [float(v) for v in camera.d]
        entry["distortion_model"] = "radtan" if any(d) else "none"
        entry["distortion_coeffs"] = (d if d[4] else d[:4]) if any(d) else []
    elif isinstance(camera, (DoubleSphere, EUCM)):
        entry["camera_model"] = "ds" if isinstance(camera, DoubleSphere) else "eucm"
        entry["intrinsics"] = [float(v) for v in camera.distortion] + [fx, fy, cx, cy]
        entry["distortion_model"] = "none"
        entry["distortion_coeffs"] = []
    else:
        raise VisposeError(f"cannot write camera model {getattr(camera, 'model', type(camera).__name__)!r}")
    entry["resolution"] = [int(camera.width), int(camera.height)]
    default = replace(camera, _max_angle=None)
    if camera.max_angle != default.max_angle:  # our own key; only when not the model's default
        entry["max_angle_deg"] = _exact_degrees(camera.max_angle)
    text = yaml.safe_dump({name: entry}, sort_keys=False, default_flow_style=None)
    with atomic_write(path) as f:
        f.write(text)


def _exact_degrees(angle: float) -> float:
    """Degrees that convert back to exactly ``angle`` radians (within a few ULPs of degrees())."""
    deg = math.degrees(angle)
    for _ in range(8):
        back = math.radians(deg)
        if back == angle:
            break
        deg = math.nextafter(deg, math.inf if back < angle else -math.inf)
    return deg


# ---------------------------------------------------------------------------------------------
# ROS camera_info YAML and OpenCV FileStorage
# ---------------------------------------------------------------------------------------------


def _from_matrix(ctx: _Ctx, K: Any, dist: list[float], w: int, h: int, fisheye: bool, kkey: str, dkey: str) -> Camera:
    try:
        flat = np.asarray(K, dtype=float).ravel().tolist()
    except (TypeError, ValueError):
        raise ctx.error(f"expected 9 numbers (3x3 matrix), got {K!r}", kkey) from None
    Km = np.asarray(_floats(ctx, flat, kkey, (9,))).reshape(3, 3)
    if abs(Km[0, 1]) > 1e-9 or np.abs(Km[2] - (0, 0, 1)).max() > 1e-9:
        raise ctx.error("camera_matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew)", kkey)
    fx, fy, cx, cy = Km[0, 0], Km[1, 1], Km[0, 2], Km[1, 2]
    if fisheye:
        if len(dist) != 4:
            raise ctx.error(f"a fisheye (equidistant) model needs 4 coefficients, got {len(dist)}", dkey)
        return _build(ctx, kkey, lambda: KannalaBrandt.create(w, h, fx, fy, cx, cy, k=dist))
    if len(dist) > 5 and any(dist[5:]):
        raise ctx.error(f"only k1, k2, p1, p2, k3 are supported, got {len(dist)} nonzero terms", dkey)
    d = (dist + [0.0] * 5)[:5]
    return _build(ctx, kkey, lambda: Pinhole.create(w, h, fx, fy, cx, cy, d=d))


def _load_ros(ctx: _Ctx, data: dict[str, Any], name: str | None) -> CameraFile:
    def matrix_data(key: str) -> Any:
        node = _require(ctx, data, key, "")
        return _require(ctx, node, "data", key) if isinstance(node, dict) else node

    w = int(_floats(ctx, _require(ctx, data, "image_width", ""), "image_width", (1,))[0])
    h = int(_floats(ctx, _require(ctx, data, "image_height", ""), "image_height", (1,))[0])
    dist = _floats(ctx, matrix_data("distortion_coefficients"), "distortion_coefficients.data")
    model = str(data.get("distortion_model", "plumb_bob")).lower()
    if model not in KB_NAMES + RADTAN_NAMES:
        raise ctx.error(f"unknown distortion_model {model!r}", "distortion_model", "use plumb_bob or equidistant")
    kkey = "camera_matrix.data"
    cam = _from_matrix(
        ctx, matrix_data("camera_matrix"), dist, w, h, model in KB_NAMES, kkey, "distortion_coefficients"
    )
    cname = str(data.get("camera_name") or "cam0")
    if name not in (None, "cam0", cname):
        raise VisposeError(f"no camera entry {name!r}", path=ctx.path, key=name, hint=f"this file holds {cname}")
    return CameraFile(cam, cname, "ros", ctx.path, (cname,))


_CV_LINE = re.compile(r"\((\d+)\)")


def _load_opencv(path: Path, name: str | None) -> CameraFile:
    import cv2

    def malformed(exc: Exception) -> VisposeError:
        cause = exc.__cause__ or exc
        m = _CV_LINE.search(str(cause))
        msg = str(cause).split("error: ", 1)[-1].strip()
        return VisposeError(f"malformed OpenCV FileStorage: {msg}", path=path, line=int(m.group(1)) if m else None)

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except Exception as exc:  # cv2.error / SystemError from the parser
        raise malformed(exc) from None
    try:
        if not fs.isOpened():
            raise VisposeError("cannot open as OpenCV FileStorage", path=path)
        keys = set(fs.root().keys())
        ctx = _Ctx(path, {})
        if "camera_matrix" in keys:
            return _opencv_classic(ctx, fs, keys, name)
        return _opencv_orbslam(ctx, fs, keys, name)
    except (cv2.error, SystemError) as exc:  # a node read as the wrong type (e.g. a matrix without dt)
        raise malformed(exc) from None
    finally:
        fs.release()


def _cv_number(ctx: _Ctx, fs: Any, keys: set[str], candidates: Sequence[str], default: float | None = None) -> float:
    for key in candidates:
        if key in keys:
            node = fs.getNode(key)
            if not (node.isReal() or node.isInt()):
                raise ctx.error("expected a number", key)
            value = float(node.real())
            if not math.isfinite(value):
                raise ctx.error("NaN or infinite value", key)
            return value
    if default is not None:
        return default
    raise ctx.error("missing key", candidates[0])


def _opencv_orbslam(ctx: _Ctx, fs: Any, keys: set[str], name: str | None) -> CameraFile:
    if any(k.startswith("Camera1.") for k in keys):  # ORB-SLAM3 layout; Camera2.* only for stereo
        index = {"cam0": 1, "cam1": 2} if any(k.startswith("Camera2.") for k in keys) else {"cam0": 1}
    else:
        index = {"cam0": 0}
    entries = list(index)
    chosen = _pick(ctx, entries, name)
    pre = f"Camera{index[chosen]}." if index[chosen] else "Camera."
    tkey = "Camera.type" if "Camera.type" in keys else f"{pre[:-1]}.type"
    if tkey not in keys:
        raise ctx.error("missing key", "Camera.type", "KannalaBrandt8, PinHole or Rectified")
    ctype = fs.getNode(tkey).string() or ""

    def num(field: str, default: float | None = None) -> float:
        return _cv_number(ctx, fs, keys, [pre + field, "Camera." + field], default)

    fx, fy, cx, cy = num("fx"), num("fy"), num("cx"), num("cy")
    w, h = int(num("width")), int(num("height"))
    if ctype == "KannalaBrandt8":
        k = [num(f"k{i}") for i in range(1, 5)]
        cam: Camera = _build(ctx, pre + "k1", lambda: KannalaBrandt.create(w, h, fx, fy, cx, cy, k=k))
    elif ctype == "PinHole":
        d = [num("k1"), num("k2"), num("p1"), num("p2"), num("k3", 0.0)]
        cam = _build(ctx, pre + "k1", lambda: Pinhole.create(w, h, fx, fy, cx, cy, d=d))
    elif ctype == "Rectified":
        cam = _build(ctx, pre + "fx", lambda: Pinhole.create(w, h, fx, fy, cx, cy))
    else:
        raise ctx.error(f"unknown camera type {ctype!r}", tkey, "KannalaBrandt8, PinHole or Rectified")
    return CameraFile(cam, chosen, "opencv", ctx.path, tuple(entries))


def _cv_matrix(ctx: _Ctx, fs: Any, key: str) -> list[float]:
    """The numbers of an ``!!opencv-matrix`` node, read element by element.

    ``FileNode.mat()`` can abort the whole process on a malformed matrix node (OpenCV asserts in
    C++), so the structure is checked here first and the data read as plain numbers.
    """
    node = fs.getNode(key)
    if not node.isMap():
        raise ctx.error("must be an !!opencv-matrix (rows, cols, dt, data)", key)
    rows, cols, data = node.getNode("rows"), node.getNode("cols"), node.getNode("data")
    if not (rows.isInt() and cols.isInt()):
        raise ctx.error("matrix rows and cols must be integers", key)
    if not data.isSeq():
        raise ctx.error("matrix data must be a list of numbers", f"{key}.data")
    n = int(rows.real()) * int(cols.real())
    if n <= 0 or n > 64 or data.size() != n:
        raise ctx.error(f"matrix is {int(rows.real())}x{int(cols.real())} but holds {data.size()} values", key)
    values = []
    for i in range(n):
        item = data.at(i)
        if not (item.isReal() or item.isInt()):
            raise ctx.error(f"matrix value {i} is not a number", f"{key}.data")
        values.append(float(item.real()))
    return values


def _opencv_classic(ctx: _Ctx, fs: Any, keys: set[str], name: str | None) -> CameraFile:
    chosen = _pick(ctx, ["cam0"], name)
    K = _cv_matrix(ctx, fs, "camera_matrix")
    if len(K) != 9:
        raise ctx.error("must be a 3x3 !!opencv-matrix", "camera_matrix")
    dkey = "distortion_coefficients"
    if dkey not in keys:
        raise ctx.error("missing key", dkey)
    D = _cv_matrix(ctx, fs, dkey)
    w = int(_cv_number(ctx, fs, keys, ["image_width"]))
    h = int(_cv_number(ctx, fs, keys, ["image_height"]))
    fisheye = "fisheye_model" in keys and _cv_number(ctx, fs, keys, ["fisheye_model"]) != 0
    if "distortion_model" in keys:
        fisheye = fisheye or (fs.getNode("distortion_model").string() or "").lower() in KB_NAMES
    cam = _from_matrix(ctx, K, D, w, h, fisheye, "camera_matrix", dkey)
    return CameraFile(cam, chosen, "opencv", ctx.path, (chosen,))


# ---------------------------------------------------------------------------------------------
# Basalt JSON
# ---------------------------------------------------------------------------------------------

_BASALT_FIELDS = {
    "kb4": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
    "ds": ("fx", "fy", "cx", "cy", "xi", "alpha"),
    "eucm": ("fx", "fy", "cx", "cy", "alpha", "beta"),
    "pinhole": ("fx", "fy", "cx", "cy"),
}


def _load_basalt(path: Path, data: Any, name: str | None) -> CameraFile:
    ctx = _Ctx(path, {})
    if isinstance(data, dict) and "model" in data and "value0" not in data:  # our own camera.to_dict() JSON
        chosen = _pick(ctx, ["cam0"], name)
        try:
            cam = camera_from_dict(data)
        except VisposeError as exc:
            raise VisposeError(exc.message, path=path, key=exc.key, hint=exc.hint) from None
        return CameraFile(cam, chosen, "json", path, (chosen,))
    root = data.get("value0", data) if isinstance(data, dict) else None
    if not isinstance(root, dict) or "intrinsics" not in root:
        raise ctx.error("missing key", "value0.intrinsics", "expected a Basalt calibration JSON")
    intr, res = root["intrinsics"], root.get("resolution")
    if not isinstance(intr, list) or not intr:
        raise ctx.error("must be a non-empty list", "value0.intrinsics")
    if not isinstance(res, list) or len(res) != len(intr):
        raise ctx.error("missing or not one [width, height] per camera", "value0.resolution")
    entries = [f"cam{i}" for i in range(len(intr))]
    chosen = _pick(ctx, entries, name)
    i = entries.index(chosen)
    key = f"value0.intrinsics[{i}]"
    item = intr[i]
    if not isinstance(item, dict):
        raise ctx.error("must be an object", key)
    ctype = str(_require(ctx, item, "camera_type", key))
    if ctype not in _BASALT_FIELDS:
        raise ctx.error(f"unknown camera_type {ctype!r}", f"{key}.camera_type", "use kb4, ds, eucm or pinhole")
    params = _require(ctx, item, "intrinsics", key)
    if not isinstance(params, dict):
        raise ctx.error("must be an object", f"{key}.intrinsics")
    vals = [
        _floats(ctx, _require(ctx, params, f, f"{key}.intrinsics"), f"{key}.intrinsics.{f}", (1,))[0]
        for f in _BASALT_FIELDS[ctype]
    ]
    w, h = _resolution(ctx, res[i], f"value0.resolution[{i}]")
    fx, fy, cx, cy = vals[:4]
    makers: dict[str, Callable[[], Camera]] = {
        "kb4": lambda: KannalaBrandt.create(w, h, fx, fy, cx, cy, k=vals[4:]),
        "ds": lambda: DoubleSphere.create(w, h, fx, fy, cx, cy, vals[4], vals[5]),
        "eucm": lambda: EUCM.create(w, h, fx, fy, cx, cy, vals[4], vals[5]),
        "pinhole": lambda: Pinhole.create(w, h, fx, fy, cx, cy),
    }
    return CameraFile(_build(ctx, f"{key}.intrinsics", makers[ctype]), chosen, "basalt", path, tuple(entries))


__all__ = ["Camera", "CameraFile", "load_camera", "load_camera_file", "save_camera_kalibr"]


def fit_camera_to_image(
    camera: Any, width: int, height: int, *, scale_camera: bool, image: str | Path, label: str = "the camera"
) -> Any:
    """``camera`` for an image of ``width`` x ``height``: itself when the sizes agree, the same
    lens scaled uniformly when ``scale_camera`` (the CLIs' ``--scale-camera``) and the image is a
    uniform resize, else a :class:`VisposeError` naming the image and both sizes."""
    if (width, height) == (camera.width, camera.height):
        return camera
    s = width / camera.width
    uniform = round(camera.width * s) == width and round(camera.height * s) == height
    if not (scale_camera and uniform):
        raise VisposeError(
            f"image is {width}x{height} but {label} is {camera.width}x{camera.height}",
            path=image,
            hint="use the calibration of this image"
            + (", or --scale-camera for a resized image" if uniform else "; the aspect ratios differ"),
        )
    return camera.scaled(s)
