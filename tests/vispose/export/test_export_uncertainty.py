"""The label uncertainty travels into the exports (#27 item 3): each COCO annotation carries
``pose_sigma`` (null where unknown), pycocotools and our reader load the file, BOP's scene_gt
carries it as an extra field that bop_toolkit's loader rules accept; tag SLAM's camera sigmas add."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from export_fixtures import make_project, write_scene
from test_export_bop import bop_load_scene_gt

from vispose.errors import VisposeError
from vispose.export import export_coco
from vispose.export.coco_read import load_coco
from vispose.project.uncertainty import PoseUncertainty, camera_covariance

pytestmark = [pytest.mark.gl, pytest.mark.filterwarnings("ignore::DeprecationWarning:pycocotools")]


def _uncertainty(project, oid: int, frame: str) -> PoseUncertainty:
    T = np.asarray(project.instance(oid).world_T_obj)
    cov = np.diag([1e-4, 2e-4, 3e-4, 4e-6, 1e-6, 9e-6])  # rad^2, m^2
    return PoseUncertainty(cov, T[:3, 3].copy(), np.array([0.0, 0.0, 1.0]), frame, 1.0, "clicks", False)


def test_pose_sigma_in_coco_and_bop(tmp_path, headless_gl):
    from pycocotools.coco import COCO

    scene = write_scene(tmp_path / "scene", frames=3)
    project = make_project(scene, name="seq")
    oid = project.sorted_instances()[0].id
    unc = _uncertainty(project, oid, "000000.png")
    project.set_world_T_obj(oid, project.instance(oid).world_T_obj, unc)
    assert project.instance(oid).uncertainty is unc
    out = tmp_path / "out" / "annotations.json"
    export_coco(project, out, bop_dir=tmp_path / "out" / "bop")
    COCO(str(out))  # pycocotools still loads it
    load_coco(out)  # and our reader
    data = json.loads(out.read_text())
    images = {im["id"]: im for im in data["images"]}
    mine = [a for a in data["annotations"] if a["instance_id"] == oid]
    assert mine and all(a["pose_sigma"] is None for a in data["annotations"] if a["instance_id"] != oid)
    from vispose.transforms import invert_T, pose7_to_T

    for a in mine:
        s = a["pose_sigma"]
        assert s["source"] == "clicks" and s["camera_sigmas"] is False
        assert s["t_mm"] == pytest.approx(1000 * math.sqrt(4e-6 + 1e-6 + 9e-6), abs=1e-3)
        assert s["rot_deg"] == pytest.approx(math.degrees(math.sqrt(6e-4)), abs=1e-3)
        cam_T_world = invert_T(pose7_to_T(np.array(images[a["image_id"]]["world_T_cam"])))
        per_axis, ray = unc.in_camera(cam_T_world)
        assert s["t_cam_mm"] == pytest.approx(list(1000 * per_axis), abs=1e-3)
        assert s["along_ray_mm"] == pytest.approx(1000 * ray, abs=1e-3)
    gt = bop_load_scene_gt(tmp_path / "out" / "bop" / "train" / "000000" / "scene_gt.json")
    sigmas = [g.get("pose_sigma") for im in gt.values() for g in im if g["instance_id"] == oid]
    assert sigmas and all(s is not None and s["t_mm"] > 0 for s in sigmas)
    # the project keeps it through a save and load (what vispose export reads)
    from vispose.project import load_project, save_project

    save_project(project, tmp_path / "p.vispose.json")
    assert load_project(tmp_path / "p.vispose.json", verify="skip").instance(oid) == project.instance(oid)
    # a damaged pose_sigma is refused by the one reader, in one line
    data["annotations"][0]["pose_sigma"] = {"t_cam_mm": [1, 2], "along_ray_mm": 1, "t_mm": 1, "rot_deg": 1}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(VisposeError, match="t_cam_mm"):
        load_coco(bad)


def test_the_frame_camera_sigma_adds_to_the_annotation():
    unc = PoseUncertainty(
        np.eye(6) * 1e-8, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), "a", 1.0, "edges", False
    )
    alone = unc.annotation_fields(np.eye(4))
    with_cam = unc.annotation_fields(np.eye(4), camera_covariance(0.003, 0.2))
    assert with_cam["camera_sigmas"] and not alone["camera_sigmas"]
    # 3 mm of camera position (3-D) and 0.2 deg at 1 m (3.5 mm across the ray) on top of 0.17 mm
    assert with_cam["t_mm"] == pytest.approx(math.sqrt(0.03 + 9 + (1000 * math.radians(0.2)) ** 2 * 2 / 3), rel=0.02)
    assert with_cam["along_ray_mm"] == pytest.approx(
        math.sqrt(0.01 + 3), rel=0.02
    )  # a turn does not move it along the ray
