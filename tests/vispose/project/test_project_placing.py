"""Placing objects from clicks, on a tag and at a pixel (vispose.project.placing) and the
``vispose project place`` command (issue 19, item 2)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from gui_fixtures import make_sequence

from vispose.errors import VisposeError
from vispose.project import load_project, open_inputs
from vispose.project.anchoring import MapTag, align_objects_to_tag_map
from vispose.project.placing import (
    Click,
    load_tag_map,
    place_at_pixel,
    place_on_tags,
    pose_change,
    solve_from_clicks,
)
from vispose.transforms import invert_T, make_T, rotvec_to_matrix, transform_points

MODEL_POINTS = np.array(
    [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.08, 0.0], [0.0, 0.0, 0.04], [0.04, 0.06, -0.03], [-0.03, 0.02, 0.05]]
)


@pytest.fixture
def seq(tmp_path):
    return make_sequence(tmp_path, n_frames=4, size=(320, 256), with_tags=True)


def _clicks(seq, world_T_obj, frames, rng, noise_px=0.1):
    out = []
    for i in frames:
        cam_T_obj = invert_T(seq.world_T_cam[i]) @ world_T_obj
        uv = seq.camera.project(transform_points(cam_T_obj, MODEL_POINTS))
        uv = uv + rng.normal(scale=noise_px, size=uv.shape)
        out += [Click(f"{i:06d}.png", uv[k], MODEL_POINTS[k]) for k in range(len(MODEL_POINTS))]
    return out


def test_clicks_in_several_frames_give_the_pose_and_residuals(seq):
    rng = np.random.default_rng(5)
    truth = make_T(rotvec_to_matrix([0.3, -0.5, 0.2]), [0.01, -0.02, 0.03])
    poses = {f"{i:06d}.png": T for i, T in enumerate(seq.world_T_cam)}
    clicks = _clicks(seq, truth, [0, 3], rng)
    fit = solve_from_clicks(seq.camera, clicks, poses)  # no starting pose: PnP on the rays
    moved, turned = pose_change(truth, fit.world_T_obj)
    assert moved < 2e-3 and math.degrees(turned) < 1.0
    assert fit.residuals_px.shape == (len(clicks),) and fit.rms_px < 1.0
    # a mis-click shows in its own residual and barely moves the solution (robust loss)
    bad = list(clicks)
    bad[2] = Click(bad[2].image, bad[2].pixel_uv + 25.0, bad[2].point_obj)
    fit2 = solve_from_clicks(seq.camera, bad, poses)
    assert np.argmax(fit2.residuals_px) == 2 and fit2.residuals_px[2] > 15
    assert pose_change(truth, fit2.world_T_obj)[0] < 5e-3


def test_clicks_need_enough_points_and_posed_frames(seq):
    poses = {f"{i:06d}.png": T for i, T in enumerate(seq.world_T_cam)}
    clicks = _clicks(seq, np.eye(4), [1], np.random.default_rng(0))
    with pytest.raises(VisposeError, match="at least 4"):
        solve_from_clicks(seq.camera, clicks[:3], poses)
    with pytest.raises(VisposeError, match="no camera pose"):
        solve_from_clicks(seq.camera, [Click("nope.png", c.pixel_uv, c.point_obj) for c in clicks], poses)


def test_place_on_one_or_several_tags_and_the_demo_anchoring_agree():
    rng = np.random.default_rng(2)
    world_T_tag = {t: make_T(rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3)) for t in (1, 2)}
    tag_T_obj = make_T(rotvec_to_matrix([0.1, 0.2, -0.3]), [0.02, 0.0, -0.05])
    T, res = place_on_tags({1: tag_T_obj}, world_T_tag, {1: 0.05})
    assert np.allclose(T, world_T_tag[1] @ tag_T_obj) and res == 0.0
    # the demo's mount-plate anchoring is the same placement over the plate's tags
    known_obj = make_T(np.eye(3), [0.3, 0.1, 0.0])
    known = {t: MapTag(make_T(np.eye(3), [0.3 + 0.05 * t, 0.0, 0.0]), 0.05, "mount_plate_0") for t in (1, 2)}
    est_T_known = make_T(rotvec_to_matrix([0.0, 0.0, 0.4]), [1.0, 2.0, 0.0])
    est = {t: est_T_known @ known[t].world_T_tag for t in known}
    (anchored,) = align_objects_to_tag_map([{"id": 1, "world_T_obj": known_obj}], known, est)
    assert np.allclose(anchored.world_T_obj, est_T_known @ known_obj, atol=1e-9) and anchored.residual_m < 1e-9
    with pytest.raises(VisposeError, match="tag map"):
        place_on_tags({9: tag_T_obj}, world_T_tag, {9: 0.05})


def test_place_at_a_pixel_stands_on_the_nearest_tag_plane(seq):
    tags = load_tag_map(seq.poses)
    assert tags is not None and 5 in tags.world_T_tag
    T_tag = tags.world_T_tag[5]
    cam_T_world = invert_T(seq.world_T_cam[1])
    uv = seq.camera.project(transform_points(cam_T_world, T_tag[:3, 3][None]))[0]
    T, tag = place_at_pixel(seq.camera, seq.world_T_cam[1], uv, tags, up_obj=(0, 1, 0), base_obj=-0.01)
    assert tag == 5
    normal = T_tag[:3, 2]
    up_world = T[:3, :3] @ np.array([0.0, 1.0, 0.0])
    assert abs(abs(float(up_world @ normal)) - 1.0) < 1e-9  # upright on the tag plane
    base = T[:3, 3] + up_world * -0.01
    assert abs(float((base - T_tag[:3, 3]) @ normal)) < 1e-9  # its base on the plane
    assert np.linalg.norm(base - T_tag[:3, 3]) < 5e-3  # under the clicked pixel
    # toward the camera: the up axis points to the camera's side of the plane
    assert float(up_world @ (seq.world_T_cam[1][:3, 3] - T_tag[:3, 3])) > 0
    T2, tag2 = place_at_pixel(seq.camera, seq.world_T_cam[1], uv, None, fallback_depth=0.4)
    assert tag2 is None and abs(np.linalg.norm(T2[:3, 3] - seq.world_T_cam[1][:3, 3]) - 0.4) < 1e-9


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "vispose", *args], capture_output=True, text=True)


def test_cli_place_from_points_and_on_a_tag(seq, tmp_path):
    rng = np.random.default_rng(9)
    truth = make_T(rotvec_to_matrix([0.2, 0.1, -0.4]), [0.0, 0.01, -0.02])
    rows = ["image,u,v,x_obj,y_obj,z_obj"]
    for c in _clicks(seq, truth, [0, 2], rng):
        rows.append(f"{c.image},{c.pixel_uv[0]:.4f},{c.pixel_uv[1]:.4f},{','.join(f'{v:g}' for v in c.point_obj)}")
    clicks = tmp_path / "clicks.csv"
    clicks.write_text("\n".join(rows) + "\n")
    r = _cli("project", "place", str(seq.project), "--object", "1", "--points", str(clicks))
    assert r.returncode == 0, r.stderr
    assert "residual" in r.stdout and r.stdout.count("px") >= 12
    placed = load_project(seq.project, verify="skip").instance(1).world_T_obj
    assert pose_change(truth, placed)[0] < 3e-3
    out = tmp_path / "on_tag.vispose.json"
    # the mount pose itself (--no-search; the orientation search after it: test_project_add.py)
    mount = ("project", "place", str(seq.project), "--object", "1", "--on-tag", "5", "--offset", "0,0,-0.01,1,0,0,0")
    r = _cli(*mount, "--no-search")
    assert r.returncode == 0 and "orientation not searched" in r.stdout, r.stderr
    r = _cli("project", "place", str(seq.project), "--object", "1", "--on-tag", "5", "-o", str(out))
    assert r.returncode == 2 and "mount offset" in r.stderr and "Traceback" not in r.stderr
    project = load_project(seq.project, verify="skip")
    tags = load_tag_map(seq.poses)
    assert tags is not None
    expect = tags.world_T_tag[5] @ make_T(np.eye(3), [0, 0, -0.01])
    assert np.allclose(project.instance(1).world_T_obj, expect, atol=1e-9)
    r = _cli("project", "place", str(seq.project), "--object", "1", "--on-tag", "77", "--offset", "0,0,0,1,0,0,0")
    assert r.returncode == 2 and "not in the tag map" in r.stderr
    assert open_inputs(project, verify=False).poses_by_name().keys() >= {"000000.png"}


def test_cli_lock_unlock_and_locked_objects_left_alone(seq):
    """``project lock`` saves the lock; ``place`` refuses a locked object unless ``--force``;
    ``refine`` of every object skips (and names) the locked ones; ``unlock`` undoes it."""
    before = load_project(seq.project, verify="skip").instance(1).world_T_obj
    r = _cli("project", "lock", str(seq.project), "--object", "1")
    assert r.returncode == 0 and "#1" in r.stdout and "locked" in r.stdout, r.stderr
    assert load_project(seq.project, verify="skip").instance(1).locked
    assert "(already)" in _cli("project", "lock", str(seq.project), "--object", "1").stdout
    place = ("project", "place", str(seq.project), "--object", "1", "--on-tag", "5", "--offset", "0,0,-0.01,1,0,0,0")
    r = _cli(*place)
    assert r.returncode == 2 and "is locked" in r.stderr and "--force" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert np.array_equal(load_project(seq.project, verify="skip").instance(1).world_T_obj, before)
    r = _cli("project", "refine", str(seq.project), "--frames", "2")  # every object: the locked one skipped
    assert r.returncode == 0, r.stderr
    assert "skipped 1 locked: #1" in r.stdout
    assert np.array_equal(load_project(seq.project, verify="skip").instance(1).world_T_obj, before)
    r = _cli("project", "refine", str(seq.project), "--object", "1", "--frames", "2")
    assert r.returncode == 2 and "is locked" in r.stderr
    r = _cli(*place, "--force")
    assert r.returncode == 0, r.stderr
    project = load_project(seq.project, verify="skip")
    assert project.instance(1).locked and not np.array_equal(project.instance(1).world_T_obj, before)
    assert _cli("project", "unlock", str(seq.project), "--object", "1").returncode == 0
    assert not load_project(seq.project, verify="skip").instance(1).locked
    r = _cli("project", "lock", str(seq.project), "--object", "99")
    assert r.returncode == 2 and "99" in r.stderr
