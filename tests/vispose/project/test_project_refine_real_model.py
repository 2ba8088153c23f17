"""Refinement with the real textured UMich T-handle model of the UWHandles dataset (issue 19,
item 3), rendered into a synthetic fisheye sequence over a textured seafloor-like background.
Skips when the shared real data is absent."""

from __future__ import annotations

import math
import shutil

import cv2
import numpy as np
import pytest
from gui_fixtures import look_at
from paths import REALDATA
from refine_fixtures import perturb

from vispose.camera import KannalaBrandt
from vispose.transforms import make_T, rotvec_to_matrix

MODEL = REALDATA / "vispose" / "models" / "UMich_THandle" / "UMich_THandle_OBJ" / "UMich_THandle.obj"

pytestmark = [pytest.mark.slow, pytest.mark.gl]


@pytest.fixture(scope="module")
def real_sequence(tmp_path_factory, headless_gl):
    if not MODEL.is_file():
        pytest.skip(f"real handle model not found: {MODEL}")
    from vispose.camera.files import save_camera_kalibr
    from vispose.models import load_mesh
    from vispose.poses import save_pose_csv
    from vispose.project import new_project, save_project
    from vispose.render import Renderer, RenderObject

    root = tmp_path_factory.mktemp("realmodel")
    (root / "images").mkdir()
    w, h = 800, 640
    cam = KannalaBrandt.create(
        w, h, 260.0, 260.0, (w - 1) / 2, (h - 1) / 2, (0.0, 0.0, 0.0, 0.0), max_angle=math.radians(100)
    )
    save_camera_kalibr(root / "camchain.yaml", cam)
    shutil.copytree(MODEL.parent, root / "model")  # model files lie below the registry's folder
    (root / "models.yaml").write_text(f"models:\n  umich_real:\n    file: model/{MODEL.name}\n    units: m\n")
    rng = np.random.default_rng(41)
    noise = rng.random((h // 8, w // 8, 3)).astype(np.float32)
    bg = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    bg = (60 + 90 * cv2.GaussianBlur(bg, (0, 0), 2.0)).clip(0, 255).astype(np.uint8)
    world_T_obj = make_T(rotvec_to_matrix([0.3, -0.4, 0.2]), [0.0, 0.0, 0.0])
    mesh = load_mesh(MODEL)
    poses = {}
    renderer = Renderer(cam)
    try:
        handle = renderer.upload(mesh)
        for i in range(16):
            a = 2 * math.pi * i / 16
            eye = np.array([0.45 * math.cos(a), -0.25 - 0.1 * math.sin(2 * a), 0.45 * math.sin(a)])
            T_cam = look_at(eye, np.zeros(3))
            out = renderer.render(T_cam, [RenderObject(handle, world_T_obj, 1, mode="textured")], background=bg)
            img = cv2.GaussianBlur(out.color, (0, 0), 0.7)
            name = f"{i:06d}.png"
            cv2.imwrite(str(root / "images" / name), img)
            poses[name] = T_cam
    finally:
        renderer.release()
    save_pose_csv(root / "camera_poses.csv", poses)
    project = new_project(
        root / "images", root / "camchain.yaml", root / "camera_poses.csv", models=root / "models.yaml"
    )
    project.add_instance("umich_real", world_T_obj, name="real handle")
    save_project(project, root / "real.vispose.json")
    return root, world_T_obj


def test_refine_the_real_textured_handle(real_sequence):
    from vispose.project import load_project, open_inputs
    from vispose.project.placing import pose_change
    from vispose.project.refine import ProjectRefiner

    root, truth = real_sequence
    project = load_project(root / "real.vispose.json", verify="skip")
    inputs = open_inputs(project, verify=False)
    start = perturb(truth, np.random.default_rng(43))
    project.set_world_T_obj(1, start)
    refiner = ProjectRefiner(project, inputs)
    try:
        res = refiner.refine(1)
    finally:
        refiner.close()
    e0, e1 = pose_change(truth, start), pose_change(truth, res.world_T_obj)
    assert e1[0] < e0[0] and e1[1] < e0[1]
    assert e1[0] <= 2e-3 and math.degrees(e1[1]) <= 1.0, (e1[0], math.degrees(e1[1]))
