"""Table of every text loader with a valid seed file, shared by the fuzz test and bench/fuzz.py.

Each entry: name -> (file name to write, valid seed text, loader(path)). A loader may succeed or
raise VisposeError on any input; anything else escaping is a bug.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hypothesis import strategies as st


def _pose_csv(p: Path) -> Any:
    from vispose.poses import load_pose_csv

    return load_pose_csv(p)


def _registry(p: Path) -> Any:
    from vispose.models import load_registry

    reg = load_registry(p)
    for name in reg.names():  # also exercise the per-model loading path
        info = reg.get(name)
        _ = (info.units, info.symmetry, info.diameter)
    return reg


def _camera(p: Path) -> Any:
    """Every entry of a calibration file, each camera also exercised (centre ray, round trip)."""
    import numpy as np

    from vispose.calib import load_camera_file
    from vispose.camera import camera_from_dict

    first = load_camera_file(p)
    for entry in first.entries:
        cam = load_camera_file(p, entry).camera
        cam.unproject_valid(np.array([[cam.cx, cam.cy]]))
        cam.project_valid(np.array([[0.1, -0.2, 1.0], [0.0, 0.0, 1.0]]))
        if cam.model in ("kannala_brandt", "pinhole"):
            camera_from_dict(cam.to_dict())
    return first


KALIBR_SEED = """cam0:
  camera_model: pinhole
  intrinsics: [458.6, 457.3, 367.2, 248.4]
  distortion_model: radtan
  distortion_coeffs: [-0.28, 0.07, 0.0002, 1.8e-05]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1: [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
  camera_model: ds
  intrinsics: [-0.21, 0.59, 349.7, 349.8, 375.9, 239.5]
  distortion_model: none
  distortion_coeffs: []
  resolution: [752, 480]
  max_angle_deg: 95.0
"""

TAGSLAM_SEED = """cam0:
  rostopic: /camera/image_raw
  tagtopic: /camera/tags
  camera_model: pinhole
  distortion_model: equi
  distortion_coeffs: [0.0227, -0.0134, 0.0130, -0.0042]
  intrinsics: [774.66, 774.12, 1267.7, 1022.3]
  resolution: [2448, 2048]
"""

VISPOSE_CALIB_SEED = """cam0:
  cam_overlaps: []
  camera_model: pinhole
  distortion_coeffs: [0, 0, 0, 0]
  distortion_model: equidistant
  intrinsics: [1000.0, 1000.0, 1224, 1024]
  resolution: [2448, 2048]
fisheye:
  distortion_coeffs: [0.0227, -0.0134, 0.0130, -0.0042]
  intrinsics: [774.66, 774.12, 1267.7, 1022.3]
  resolution: [2448, 2048]
"""

OPENCV_ORBSLAM_SEED = """%YAML:1.0
---
File.version: "1.0"
Camera.type: "KannalaBrandt8"
Camera1.fx: 190.97847715128717
Camera1.fy: 190.9733070521226
Camera1.cx: 254.93170605935475
Camera1.cy: 256.8974428996504
Camera1.k1: 0.0034823894022493434
Camera1.k2: 0.0007150348452162257
Camera1.k3: -0.0020532361418706202
Camera1.k4: 0.00020293673591811182
Camera.width: 512
Camera.height: 512
"""

OPENCV_CLASSIC_SEED = """%YAML:1.0
---
image_width: 640
image_height: 480
fisheye_model: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 319.5, 0., 505., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.2, 0.05, 0.001, -0.002, 0.01 ]
"""

ROS_SEED = """image_width: 640
image_height: 480
camera_name: head_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [0.1, 0.01, 0.001, 0.0001]
"""

BASALT_SEED = """{"value0": {"T_imu_cam": [], "intrinsics": [
  {"camera_type": "kb4", "intrinsics": {"fx": 190.97, "fy": 190.97, "cx": 254.93, "cy": 256.89,
    "k1": 0.0034, "k2": 0.0007, "k3": -0.0020, "k4": 0.0002}},
  {"camera_type": "eucm", "intrinsics": {"fx": 460.7, "fy": 459.8, "cx": 365.8, "cy": 249.6,
    "alpha": 0.5356, "beta": 1.1149}}],
  "resolution": [[512, 512], [752, 480]], "vignette": []}}
"""

CAMERA_JSON_SEED = (
    '{"model": "kannala_brandt", "width": 640, "height": 480, "fx": 300.0, "fy": 301.0, "cx": 319.5,'
    ' "cy": 239.5, "distortion": [0.01, -0.002, 0.003, -0.0004], "max_angle": 1.6}\n'
)

LOADERS: dict[str, tuple[str, str, Callable[[Path], Any]]] = {
    "pose_csv": (
        "poses.csv",
        "image,x,y,z,qw,qx,qy,qz\n000000.png,0.1,0.2,0.3,1,0,0,0\n000001.png,0.1,0.2,0.35,0.99498744,0.1,0,0\n",
        _pose_csv,
    ),
    "models_yaml": (
        "models.yaml",
        "models:\n  h: {file: h.ply, units: mm, diameter: 0.2, symmetry: {discrete: [{axis: [0, 1, 0], angle_deg: 180}], continuous: [[0, 1, 0]]}}\n",
        _registry,
    ),
    "models_txt": ("models.txt", "umichhandle /nowhere/UMich_THandle.obj\nsoihandle soi.obj\n", _registry),
    "camera_kalibr": ("camchain.yaml", KALIBR_SEED, _camera),
    "camera_tagslam": ("cameras.yaml", TAGSLAM_SEED, _camera),
    "camera_vispose": ("fisheye_calib.yaml", VISPOSE_CALIB_SEED, _camera),
    "camera_opencv_orbslam": ("TUM-VI.yaml", OPENCV_ORBSLAM_SEED, _camera),
    "camera_opencv_classic": ("out_camera_data.yml", OPENCV_CLASSIC_SEED, _camera),
    "camera_ros": ("head_camera.yaml", ROS_SEED, _camera),
    "camera_basalt": ("calibration.json", BASALT_SEED, _camera),
    "camera_json": ("camera.json", CAMERA_JSON_SEED, _camera),
}


def register(name: str, filename: str, seed: str, loader: Callable[[Path], Any]) -> None:
    """Add a loader to the table (used by area modules that own a format)."""
    LOADERS[name] = (filename, seed, loader)


@st.composite
def mutated(draw: st.DrawFn, seed: str) -> bytes:
    """Realistic corruptions of a valid file: truncation, edits, garbage, encodings."""
    kind = draw(st.sampled_from(["edit", "truncate", "text", "binary", "numbers"]))
    raw = seed.encode()
    if kind == "truncate":
        return raw[: draw(st.integers(0, len(raw)))]
    if kind == "text":
        return draw(st.text(max_size=200)).encode("utf-8", "surrogatepass")
    if kind == "binary":
        return draw(st.binary(max_size=200))
    if kind == "numbers":
        repl = draw(st.sampled_from(["nan", "inf", "-1", "0", "1e308", "-0", "[]", "{}", "null", "''", "x"]))
        tokens = seed.replace(",", " , ").split(" ")
        idx = draw(st.integers(0, max(0, len(tokens) - 1)))
        tokens[idx] = repl
        return " ".join(tokens).replace(" , ", ",").encode()
    data = bytearray(raw)
    for _ in range(draw(st.integers(1, 6))):
        pos = draw(st.integers(0, len(data)))
        op = draw(st.sampled_from(["insert", "delete", "replace"]))
        chunk = (
            draw(st.binary(min_size=1, max_size=4))
            if draw(st.booleans())
            else draw(st.sampled_from([b":", b",", b"\n", b"[", b"{", b"-", b"#", b"\t", b" ", b"'", b'"', b"0"]))
        )
        if op == "insert":
            data[pos:pos] = chunk
        elif op == "delete":
            del data[pos : pos + len(chunk)]
        else:
            data[pos : pos + len(chunk)] = chunk
    return bytes(data)


# ---------------------------------------------------------------------------------------------
# Formats of the other areas: tags, project, COCO, predictions, training, tag-SLAM outputs
# ---------------------------------------------------------------------------------------------

TAGS_SEED = """default_tag_size: 0.1016
tag_family: tag36h11
tag_sizes: {10: 0.0508, 11: 0.0508}
anchor: {id: 0, pose: [0, 0, 0, 1, 0, 0, 0]}
known_tags: {3: {pose: [0.5, 0, 0, 0.7071, 0, 0, 0.7071], position_noise: 0.001, rotation_noise: 0.01}}
unknown_tags: default_size
"""

TAGSLAM_BODIES_SEED = """tagslam_parameters: {pixel_noise: 1.0}
body_defaults: {position_noise: 0.0001, rotation_noise: 0.0001}
bodies:
  - lab:
      is_static: true
      type: simple
      default_tag_size: 0.16
      pose:
        position: {x: 1.0, y: 0.0, z: 0.0}
        rotation: {x: 0.0, y: 0.0, z: 0.5}
        position_noise: {x: 0.0001, y: 0.0001, z: 0.0001}
        rotation_noise: {x: 0.0001, y: 0.0001, z: 0.0001}
      tags:
        - id: 4
          size: 0.12
          pose:
            position: {x: 0.2, y: 0.1, z: 0.0}
            rotation: {x: 0.1, y: 0.0, z: 0.0}
        - id: 5
  - rig: {is_static: false, type: simple}
"""


def _tags(p: Path) -> Any:
    from vispose.tagslam.config import load_tags_config

    cfg = load_tags_config(p)
    for tid in (0, 3, 4, 5, 10, 99):
        cfg.size_of(tid)
    return cfg


PROJECT_SEED = """{
 "format": "vispose-project",
 "schema_version": 1,
 "name": "reef_03",
 "provenance": {"tool_version": "0.1.0", "created": "2026-12-13T08:30:00Z",
                "modified": "2026-12-13T09:10:42Z", "annotator": "gb"},
 "inputs": {
  "images": {"path": "images", "sha256": "aa"},
  "camera": {"path": "camchain.yaml", "sha256": "bb", "name": "cam0"},
  "poses": {"path": "slam/camera_poses.csv", "sha256": "cc"},
  "quality": {"path": "slam/quality.csv", "sha256": "dd"},
  "models": null
 },
 "categories": [{"id": 1, "name": "umichhandle"}, {"id": 2, "name": "soihandle"}],
 "objects": [
  {"id": 1, "model": "umichhandle", "name": "umichhandle_1",
   "world_T_obj": [[1, 0, 0, 0.1], [0, 1, 0, 0.2], [0, 0, 1, 0], [0, 0, 0, 1]]},
  {"id": 2, "model": "soihandle", "name": "second", "world_T_obj": [0.3, 0.1, 1.0, 1, 0, 0, 0]}
 ],
 "excluded_frames": [{"frame": "000012.png", "reason": "tagslam_quality"}],
 "excluded_objects": [{"frame": "000040.png", "object_id": 2}]
}
"""


def _project(p: Path) -> Any:
    from vispose.project import check_inputs, load_project

    project = load_project(p, verify="skip")
    check_inputs(project)
    project.to_dict(base_dir=p.parent)
    return project


COCO_SEED = """{"info": {"description": "fuzz"},
 "images": [{"id": 1, "file_name": "000000.png", "width": 64, "height": 48, "frame_index": 0,
   "camera_id": 1, "sequence": "s", "world_T_cam": [0, 0, 0, 1, 0, 0, 0]},
  {"id": 2, "file_name": "000001.png", "width": 64, "height": 48, "frame_index": 1,
   "camera_id": 1, "sequence": "s", "world_T_cam": [0, 0, 0.1, 1, 0, 0, 0]}],
 "cameras": [{"id": 1, "model": "kannala_brandt", "width": 64, "height": 48, "fx": 20.0, "fy": 20.0,
   "cx": 31.5, "cy": 23.5, "distortion": [0.01, 0.0, 0.0, 0.0], "max_angle": 1.5}],
 "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "instance_id": 1, "bbox": [10, 10, 8, 6],
   "bbox_amodal": [10, 10, 8, 6], "area": 40, "segmentation": {"size": [48, 64], "counts": "PPYo1"},
   "visib_fract": 0.9, "iscrowd": 0, "pose": [0.1, 0.0, 1.0, 1, 0, 0, 0],
   "cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0.1, 0.0, 1.0], "ignore": false},
  {"id": 2, "image_id": 2, "category_id": 1, "instance_id": 1, "bbox": [12, 10, 8, 6], "area": 40,
   "iscrowd": 0, "pose": [0.1, 0.0, 0.9, 0.9239, 0, 0.3827, 0], "ignore": false}],
 "categories": [{"id": 1, "name": "umichhandle", "model_file": "models/h.obj",
   "symmetry": {"discrete": [[1, 0, 0, 0, 1, 0, 0, 0, 1]], "continuous": [[0, 1, 0]]}, "diameter": 0.2}]}
"""


def _coco(p: Path) -> Any:
    from uwhandles.dataset.coco import dataset_to_dict, load_coco

    ds = load_coco(p)
    dataset_to_dict(ds)
    return ds


PREDICTIONS_SEED = (
    '[{"image_id": 1, "category_id": 1, "pose": [0.1, 0.0, 1.0, 1, 0, 0, 0], "score": 0.9, "annotation_id": 1},\n'
    ' {"image_id": 2, "category_id": 1, "pose": [0.1, 0.01, 0.9, 0.9165151, 0, 0.4, 0], "score": 0.5}]\n'
)

_GT: list[Any] = []


def _predictions(p: Path) -> Any:
    import json

    from uwhandles.dataset.coco import dataset_from_dict
    from uwhandles.metrics.predictions import load_predictions, match_predictions

    if not _GT:
        _GT.append(dataset_from_dict(json.loads(COCO_SEED), "gt.json"))
    pred = load_predictions(p, _GT[0])
    match_predictions(_GT[0], pred)
    return pred


TRAIN_CONFIG_SEED = """variant: perspective
downsample: 2
batch_size: null
iterations: 1000
lr: 1.0e-4
lr_decay_every: 500
num_workers: 0
roi_box: bbox_amodal
device: cpu
model: {width: 8, fuse_channels: 32, roi_size: 16, silhouette_size: 32, dropout: 0.1}
perspective: {size: 128, focal: 100.0}
silhouettes: {bank_size: 20, distance_range: [3.0, 12.0]}
loss: {offset: 1.0, rotation: 2.0, rotation_eps: 1.0e-4}
"""


def _train_config(p: Path) -> Any:
    from uwhandles.train.config import load_config

    return load_config(p)


OBJECTS_SEED = """objects:
  - {id: 1, model: umichhandle, world_T_obj: [0.1, 0.2, 0.0, 1, 0, 0, 0]}
  - {id: 2, model: soihandle, name: second, world_T_obj: [0.5, 0.2, 0.0, 0.7071, 0, 0.7071, 0]}
"""


def _objects(p: Path) -> Any:
    from vispose.project import load_objects_yaml

    return load_objects_yaml(p)


QUALITY_SEED = (
    "image,n_tags,rms_px,max_px,single_tag,ambiguous,interpolated,position_sigma_m,rotation_sigma_deg,flag\n"
    "000000.png,3,0.41,0.9,0,0,0,0.001,0.05,ok\n"
    "000001.png,1,nan,nan,1,0,1,nan,nan,single_tag\n"
)


def _quality(p: Path) -> Any:
    from vispose.project import bad_frames, load_quality_csv

    q = load_quality_csv(p)
    bad_frames(q, max_rms=1.0)
    return q


register("tags_yaml", "tags.yaml", TAGS_SEED, _tags)
register("tagslam_bodies_yaml", "tagslam.yaml", TAGSLAM_BODIES_SEED, _tags)
register("project", "scene.vispose.json", PROJECT_SEED, _project)
register("coco", "annotations.json", COCO_SEED, _coco)
register("predictions", "predictions.json", PREDICTIONS_SEED, _predictions)
register("train_config", "train.yaml", TRAIN_CONFIG_SEED, _train_config)
register("objects_yaml", "objects.yaml", OBJECTS_SEED, _objects)
register("quality_csv", "quality.csv", QUALITY_SEED, _quality)


VISIBILITY_SEED = (
    "image,object_id,visib_fract,px_count_visib,px_count_all,off_axis_deg,bbox_x,bbox_y,bbox_w,bbox_h\n"
    "000000.png,1,0.9,90,100,12.5,10,12,8,9\n"
    "000000.png,2,0.0,0,40,80.0,,,,\n"
    "000001.png,1,1.0,95,95,13.0,11,12,8,9\n"
)


def _visibility(p: Path) -> Any:
    from vispose.export.groundtruth import load_visibility_csv

    return load_visibility_csv(p)


register("visibility_csv", "visibility.csv", VISIBILITY_SEED, _visibility)


def _coco_cull(p: Path) -> Any:
    """The COCO reader of ``vispose cull`` (its own minimal check, then the cull)."""
    from vispose.export.cull import check_coco, cull_coco
    from vispose.io_utils import load_json

    coco = load_json(p, "COCO file")
    check_coco(coco, p)
    return cull_coco(coco, {0})


register("coco_cull", "annotations.json", COCO_SEED, _coco_cull)

_CACHE_FIXTURE: dict[str, Any] = {}


def _detection_fixture() -> tuple[Path, Any]:
    """A folder holding one tag image with a fixed mtime, and the detector settings."""
    if not _CACHE_FIXTURE:
        import os
        import tempfile

        import cv2
        import numpy as np

        from vispose.tagslam.detect import DetectorSettings
        from vispose.tagslam.tag_model import tag_image

        folder = Path(tempfile.mkdtemp(prefix="fuzz-tags-"))
        tag = tag_image(3, pixels_per_bit=4)
        image = np.full((tag.shape[0] + 40, tag.shape[1] + 40), 255, np.uint8)
        image[20:-20, 20:-20] = tag
        cv2.imwrite(str(folder / "000000.png"), image)
        os.utime(folder / "000000.png", ns=(1_700_000_000_000_000_000, 1_700_000_000_000_000_000))
        _CACHE_FIXTURE.update(folder=folder, settings=DetectorSettings(refine_corners=False))
    return _CACHE_FIXTURE["folder"], _CACHE_FIXTURE["settings"]


def _detection_cache(p: Path) -> Any:
    from vispose.tagslam.detect import detect_images

    folder, settings = _detection_fixture()
    return detect_images([folder / "000000.png"], settings, cache_path=p)


def _detection_cache_seed() -> str:
    """The cache file tag SLAM writes for the fixture image (one detected tag)."""
    import tempfile

    from vispose.tagslam.detect import CACHE_NAME

    cache = Path(tempfile.mkdtemp(prefix="fuzz-cache-")) / CACHE_NAME
    frames = _detection_cache(cache)
    assert frames[0].detections, "the fixture tag must be detected"
    return cache.read_text()


register("detection_cache", "detections.json", _detection_cache_seed(), _detection_cache)


#: Fraction of the examples each loader gets (default 1): the detection cache re-runs the tag
#: detector on every rejected cache, so it gets fewer.
COST: dict[str, float] = {"detection_cache": 0.1}


@dataclass(frozen=True)
class Finding:
    """An escape the fuzzing found: ``example`` (the file's text, for loader ``loader``) made
    ``module`` raise ``exception`` instead of a VisposeError.

    Every finding stays as a regression test (tests/test_hardening_fuzz.py): fixed ones must give a
    VisposeError naming the file; open ones (``fixed=False``, in a module still being written) are
    strict xfails, and while open, fuzzing that loader tolerates exactly that exception raised in
    ``module`` (any other escape still fails).
    """

    loader: str
    exception: type[BaseException] | tuple[type[BaseException], ...]
    module: str
    note: str
    example: str
    fixed: bool = True


def edited_json(text: str, edit: Callable[[Any], None]) -> str:
    """``text`` (a JSON document) after ``edit`` changed its parsed form, as compact JSON."""
    import json

    data = json.loads(text)
    edit(data)
    return json.dumps(data)


FINDINGS: dict[str, Finding] = {
    "opencv-matrix-without-dt": Finding(
        "camera_opencv_classic",
        Exception,  # cv2.error, or the whole process aborted inside OpenCV's FileNode.mat()
        "vispose/calib.py",
        "_opencv_classic: FileNode.mat() on a matrix node cut after cols: (now read element by element)",
        OPENCV_CLASSIC_SEED[: OPENCV_CLASSIC_SEED.index("   cols: 3") + len("   cols:")],
    ),
    "ros-matrix-as-string": Finding(
        "camera_ros",
        ValueError,
        "vispose/calib.py",
        "_from_matrix: np.asarray(K, dtype=float) on a string",
        ROS_SEED.replace("[500, 0, 320, 0, 500, 240, 0, 0, 1]", "nan, 0, 320, 0, 500, 240, 0, 0, 1]"),
    ),
    "coco-list-id": Finding(
        "coco",
        TypeError,
        "uwhandles/dataset/coco.py",
        "dataset_from_dict: `ann.get('category_id') not in categories` with a list id: unhashable type",
        edited_json(COCO_SEED, lambda d: d["annotations"][0].__setitem__("category_id", [])),
    ),
    "coco-list-camera-id": Finding(
        "coco",
        TypeError,
        "uwhandles/dataset/coco.py",
        "dataset_from_dict: `img_cam not in cameras` with a list camera_id: unhashable type",
        edited_json(COCO_SEED, lambda d: d["images"][0].__setitem__("camera_id", [])),
        fixed=True,
    ),
    "predictions-list-id": Finding(
        "predictions",
        TypeError,
        "uwhandles/metrics/predictions.py",
        "predictions_from_list: `p.get('image_id') not in gt.images` with a list id: unhashable type",
        edited_json(PREDICTIONS_SEED, lambda d: d[0].__setitem__("image_id", [])),
    ),
    "quality-long-row": Finding(
        "quality_csv",
        AttributeError,
        "vispose/project/quality.py",
        "load_quality_csv: a row longer than the header puts a list under csv's restkey; .strip() failed",
        "image,rms_px\na.png,1,extra\n",
    ),
    "visibility-long-row": Finding(
        "visibility_csv",
        AttributeError,
        "vispose/export/groundtruth.py",
        "load_visibility_csv: a row longer than the header puts a list under csv's restkey; .strip() failed",
        "image,object_id,bbox_x,bbox_y,bbox_w,bbox_h\na.png,1,1,1,2,2,extra\n",
    ),
    "cull-text-frame-index": Finding(
        "coco_cull",
        (TypeError, ValueError),
        "vispose/export/cull.py",
        "cull_coco: int(frame_index) and ids used as set members without type checks",
        edited_json(COCO_SEED, lambda d: d["images"][0].__setitem__("frame_index", "first")),
    ),
    "train-config-int-key": Finding(
        "train_config",
        TypeError,
        "uwhandles/train/config.py",
        "_build: the unknown-key message concatenated a non-string YAML key (str + int)",
        "silhouettes: {20: 1}\n",
    ),
}

#: The loaders with open findings (fuzzing tolerates exactly those while they are open).
KNOWN_ESCAPES: dict[str, list[Finding]] = {}
for _f in FINDINGS.values():
    if not _f.fixed:
        KNOWN_ESCAPES.setdefault(_f.loader, []).append(_f)


def known_escape(name: str, exc: BaseException) -> bool:
    """Whether ``exc`` (raised by loader ``name``) is one of its open findings."""
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    where = frames[-1].filename.replace("\\", "/") if frames else ""
    return any(isinstance(exc, f.exception) and where.endswith(f.module) for f in KNOWN_ESCAPES.get(name, []))
