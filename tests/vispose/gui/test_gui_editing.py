"""Pose-editing math of the annotator (no GL): nudges per frame, drags, wheel, fields, focus view."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vispose.camera import KannalaBrandt, Pinhole
from vispose.gui import editing
from vispose.gui.crop_plan import crop_camera, display_scale, plan_crop
from vispose.gui.focus_view import auto_focal, focus_camera, gl_projection, gl_view_matrix
from vispose.gui.viewport import ViewTransform
from vispose.spherical import fisheye_to_virtual
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix

CAM = KannalaBrandt.create(
    2448, 2048, 650.0, 650.0, 1223.5, 1023.5, (0.02, -0.01, 0.0, 0.0), max_angle=math.radians(95)
)
WORLD_T_CAM = make_T(rotvec_to_matrix([0.2, -0.4, 0.1]), [0.3, -0.2, 1.0])
WORLD_T_OBJ = make_T(rotvec_to_matrix([0.5, 0.1, -0.3]), WORLD_T_CAM[:3, :3] @ [0.1, 0.05, 0.6] + WORLD_T_CAM[:3, 3])


def _center_uv(T_obj):
    c = (invert_T(WORLD_T_CAM) @ T_obj)[:3, 3]
    return CAM.project(c[None])[0]


@pytest.mark.parametrize("frame", editing.EDIT_FRAMES)
def test_translation_nudge_moves_along_the_frame_axis(frame):
    T = editing.nudge_translation(WORLD_T_OBJ, [0.01, 0, 0], frame, WORLD_T_CAM)
    axis = editing.world_R_frame(frame, WORLD_T_CAM, WORLD_T_OBJ)[:, 0]
    assert np.allclose(T[:3, 3] - WORLD_T_OBJ[:3, 3], 0.01 * axis)
    assert np.allclose(T[:3, :3], WORLD_T_OBJ[:3, :3])


def test_camera_frame_x_is_image_right_and_world_x_is_the_same_on_every_frame():
    u0 = _center_uv(WORLD_T_OBJ)
    T = editing.nudge_translation(WORLD_T_OBJ, [0.005, 0, 0], "camera", WORLD_T_CAM)
    u1 = _center_uv(T)
    assert u1[0] > u0[0] + 3 and abs(u1[1] - u0[1]) < 2
    other_cam = make_T(rotvec_to_matrix([0.0, 1.2, 0.0]), [2.0, 0.0, 0.0])
    a = editing.nudge_translation(WORLD_T_OBJ, [0.01, 0, 0], "world", WORLD_T_CAM)
    b = editing.nudge_translation(WORLD_T_OBJ, [0.01, 0, 0], "world", other_cam)
    assert np.allclose(a, b)


@pytest.mark.parametrize("frame", editing.EDIT_FRAMES)
def test_rotation_nudge_turns_about_the_centre_by_the_step(frame):
    T = editing.nudge_rotation(WORLD_T_OBJ, [0, 0, 1], math.radians(5), frame, WORLD_T_CAM)
    assert np.allclose(T[:3, 3], WORLD_T_OBJ[:3, 3])
    assert math.isclose(float(rotation_angle(WORLD_T_OBJ[:3, :3], T[:3, :3])), math.radians(5), abs_tol=1e-9)
    axis_world = editing.world_R_frame(frame, WORLD_T_CAM, WORLD_T_OBJ)[:, 2]
    R_delta = T[:3, :3] @ WORLD_T_OBJ[:3, :3].T
    assert np.allclose(R_delta @ axis_world, axis_world)  # the frame's axis is the rotation axis


def test_rotation_nudges_undo_exactly():
    T = editing.nudge_rotation(WORLD_T_OBJ, [1, 0, 0], 0.3, "object", WORLD_T_CAM)
    back = editing.nudge_rotation(T, [1, 0, 0], -0.3, "object", WORLD_T_CAM)
    assert np.allclose(back, WORLD_T_OBJ, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(du=st.floats(-300, 300), dv=st.floats(-300, 300))
def test_drag_translate_keeps_the_centre_under_the_cursor_at_the_same_range(du, dv):
    T = editing.drag_translate(WORLD_T_OBJ, WORLD_T_CAM, CAM, [du, dv])
    c0 = (invert_T(WORLD_T_CAM) @ WORLD_T_OBJ)[:3, 3]
    c1 = (invert_T(WORLD_T_CAM) @ T)[:3, 3]
    assert math.isclose(np.linalg.norm(c0), np.linalg.norm(c1), rel_tol=1e-9)
    assert np.allclose(_center_uv(T), _center_uv(WORLD_T_OBJ) + [du, dv], atol=1e-6)
    assert np.allclose(T[:3, :3], WORLD_T_OBJ[:3, :3])


def test_drag_translate_outside_the_view_keeps_the_start_pose():
    T = editing.drag_translate(WORLD_T_OBJ, WORLD_T_CAM, CAM, [1e5, 0])
    assert np.allclose(T, WORLD_T_OBJ)


def test_drag_rotate_near_side_follows_the_mouse_and_roll_turns_about_the_ray():
    T = editing.drag_rotate(WORLD_T_OBJ, WORLD_T_CAM, [50, 0], radians_per_px=math.radians(0.4))
    assert np.allclose(T[:3, 3], WORLD_T_OBJ[:3, 3])
    assert math.isclose(float(rotation_angle(WORLD_T_OBJ[:3, :3], T[:3, :3])), math.radians(20), abs_tol=1e-9)
    c_cam = (invert_T(WORLD_T_CAM) @ WORLD_T_OBJ)[:3, 3]
    virt_R_cam = editing.view_R_cam(c_cam)
    # a point on the near side of the object (toward the camera) moves to +x of the view
    near_cam = c_cam - 0.05 * c_cam / np.linalg.norm(c_cam)
    near_obj = (invert_T(WORLD_T_OBJ) @ (WORLD_T_CAM @ np.r_[near_cam, 1.0]))[:3]
    moved_cam = (invert_T(WORLD_T_CAM) @ (T @ np.r_[near_obj, 1.0]))[:3]
    assert (virt_R_cam @ (moved_cam - near_cam))[0] > 0.01
    R = editing.drag_rotate(WORLD_T_OBJ, WORLD_T_CAM, [30, 0], roll=True)
    ray_world = WORLD_T_CAM[:3, :3] @ (c_cam / np.linalg.norm(c_cam))
    assert np.allclose((R[:3, :3] @ WORLD_T_OBJ[:3, :3].T) @ ray_world, ray_world)


def test_wheel_moves_along_the_ray_and_never_through_the_camera():
    c0 = (invert_T(WORLD_T_CAM) @ WORLD_T_OBJ)[:3, 3]
    rng = float(np.linalg.norm(c0))
    d = editing.wheel_distance(2, rng)
    T = editing.move_along_ray(WORLD_T_OBJ, WORLD_T_CAM, d)
    c1 = (invert_T(WORLD_T_CAM) @ T)[:3, 3]
    assert math.isclose(np.linalg.norm(c1), rng * 1.04, rel_tol=1e-9)
    assert np.allclose(np.cross(c0, c1), 0, atol=1e-12)
    T = editing.move_along_ray(WORLD_T_OBJ, WORLD_T_CAM, -100.0)
    assert math.isclose(np.linalg.norm((invert_T(WORLD_T_CAM) @ T)[:3, 3]), editing.MIN_RANGE)


@pytest.mark.parametrize("frame", ["world", "camera"])
def test_fields_round_trip_in_degrees(frame):
    f = editing.pose_to_fields(WORLD_T_OBJ, frame, WORLD_T_CAM)
    assert np.allclose(editing.fields_to_pose(f, frame, WORLD_T_CAM), WORLD_T_OBJ, atol=1e-12)
    f2 = f.copy()
    f2[5] += 10.0  # yaw in degrees
    T = editing.fields_to_pose(f2, frame, WORLD_T_CAM)
    assert math.isclose(float(rotation_angle(T[:3, :3], WORLD_T_OBJ[:3, :3])), math.radians(10), abs_tol=1e-9)


def test_bad_frame_and_bad_fields_are_errors():
    from vispose.errors import VisposeError

    with pytest.raises(VisposeError):
        editing.nudge_translation(WORLD_T_OBJ, [1, 0, 0], "sideways", WORLD_T_CAM)
    with pytest.raises(VisposeError):
        editing.fields_to_pose([0, 0, float("nan"), 0, 0, 0], "world")
    with pytest.raises(VisposeError):
        editing.pose_to_fields(WORLD_T_OBJ, "camera", None)


def test_gl_projection_matches_the_pinhole_pixels():
    cam = Pinhole.create(400, 300, 350.0, 340.0, 199.5, 149.5)
    virt_T_world = make_T(rotvec_to_matrix([0.1, 0.2, -0.1]), [0.1, 0.0, 0.3])
    pts_world = np.array([[0.05, 0.02, 1.0], [-0.2, 0.1, 1.5], [0.0, -0.1, 0.8]])
    pts_cam = pts_world @ virt_T_world[:3, :3].T + virt_T_world[:3, 3]
    uv = cam.project(pts_cam)
    clip = (gl_projection(cam) @ gl_view_matrix(virt_T_world) @ np.c_[pts_world, np.ones(3)].T).T
    ndc = clip[:, :2] / clip[:, 3:4]
    u = (ndc[:, 0] + 1) / 2 * cam.width - 0.5
    v = (1 - ndc[:, 1]) / 2 * cam.height - 0.5
    assert np.allclose(np.c_[u, v], uv, atol=1e-9)
    assert np.all(np.abs(clip[:, 2] / clip[:, 3]) < 1)


def test_focus_camera_centres_and_frames_the_object():
    vcam = focus_camera(WORLD_T_OBJ, WORLD_T_CAM, 0.2, 400)
    uv, ok = fisheye_to_virtual(_center_uv(WORLD_T_OBJ)[None], CAM, vcam)
    assert ok[0] and np.allclose(uv[0], [199.5, 199.5], atol=1e-6)
    rng = np.linalg.norm((invert_T(WORLD_T_CAM) @ WORLD_T_OBJ)[:3, 3])
    f = auto_focal(rng, 0.2, 400)
    assert math.isclose(2 * f * math.tan(math.atan2(0.1, rng)), 240.0, rel_tol=1e-9)


def test_crop_camera_renders_exactly_the_visible_window():
    view = ViewTransform((CAM.width, CAM.height), (800.0, 600.0), 2.0, (1500.0, 900.0))
    plan = plan_crop(view, CAM)
    assert (
        plan is not None and plan.sx == 1.0 and (plan.width, plan.height) == (401, 301)
    )  # partial pixels at both edges
    sub = crop_camera(CAM, plan.scaled_size, plan.x0, plan.y0, plan.width, plan.height)
    pts = CAM.unproject(np.array([[1400.0, 850.0], [1600.0, 1000.0]])) * 2.0
    assert np.allclose(sub.project(pts), CAM.project(pts) - [plan.x0, plan.y0], atol=1e-9)
    u0, _, u1, _ = plan.image_rect()
    assert u0 <= 1300 - 0.5 + 1 and u1 >= 1700 - 0.5 - 1
    fit = ViewTransform((CAM.width, CAM.height), (800.0, 700.0), 0.3, (1223.5, 1023.5))
    plan = plan_crop(fit, CAM, scale=0.3)
    assert plan is not None and plan.scaled_size == (734, 614) and (plan.x0, plan.y0) == (0, 0)
    assert np.allclose(plan.image_rect(), (-0.5, -0.5, 2447.5, 2047.5))
    assert plan_crop(ViewTransform((CAM.width, CAM.height), (800.0, 700.0), 1.0, (-5000.0, 0.0)), CAM) is None
    # the display scale rounds the zoom up to an eighth of an octave, never above 1
    for z in (0.05, 0.3, 0.36, 0.5, 0.99):
        s = display_scale(z)
        assert z <= s + 1e-12 and s < z * 2**0.125 + 1e-12 and s <= 1.0
    assert display_scale(3.0) == 1.0
