"""The undistorted pinhole path (shaders/mesh_linear.vert.glsl): no subdivision, perspective-
correct interpolation; the same pixels as the subdivided path and as an independent ray cast."""

from __future__ import annotations

import numpy as np
import pytest
from render_fixtures import handle_meshes, iou, max_boundary_offset_ok, pose, raycast

pytestmark = pytest.mark.gl

MIRROR = np.diag([1.0, 1.0, -1.0, 1.0])
POSES = {
    "front": pose((0.08, 0.04, 0.3), (0.5, 0.3, 0.1)),
    "close_turned": pose((0.0, 0.0, 0.2), (2.5, 0.3, 1.1)),
    "off_centre": pose((-0.12, 0.09, 0.35), (0.2, -1.0, 0.4)),
    "mirrored": MIRROR @ pose((0.0, 0.0, -0.25), (0.5, 0.3, 0.1)),  # det -1: culling flips
}


def _cameras():
    from vispose.camera import Pinhole

    linear = Pinhole.create(640, 512, 500.0, 502.0, 318.0, 260.0)
    # the same lens with a distortion too small to move a pixel: drawn by the subdivided path
    subdivided = Pinhole.create(640, 512, 500.0, 502.0, 318.0, 260.0, d=(1e-12, 0.0, 0.0, 0.0, 0.0))
    return linear, subdivided


@pytest.fixture(scope="module")
def renderers(renderer):
    from vispose.render import Renderer

    linear, subdivided = _cameras()
    r_lin, r_sub = Renderer(linear, ctx=renderer.ctx), Renderer(subdivided, ctx=renderer.ctx)
    meshes = handle_meshes()
    handles = {name: (mesh, r_lin.upload(mesh), r_sub.upload(mesh)) for name, mesh in meshes.items()}
    yield r_lin, r_sub, handles
    r_lin.release()
    r_sub.release()


def test_only_undistorted_pinholes_are_linear():
    from vispose.camera import KannalaBrandt
    from vispose.render.gl_camera import is_linear

    linear, subdivided = _cameras()
    assert is_linear(linear) and not is_linear(subdivided)
    assert not is_linear(KannalaBrandt.create(640, 512, 300.0, 300.0, 320.0, 256.0, (0.0, 0.0, 0.0, 0.0)))


def test_linear_program_has_no_tessellation(renderer):
    from vispose.render.passes import mesh_program

    linear, subdivided = _cameras()
    for color_pass in (False, True):
        lin = mesh_program(renderer.ctx, linear, color_pass)
        sub = mesh_program(renderer.ctx, subdivided, color_pass)
        assert "u_tess_step" not in lin and "u_tess_step" in sub
        assert "in_opposite" not in lin  # the neighbour data only the subdivision uses


def test_linear_path_matches_ray_cast_and_subdivided_path(renderers):
    from vispose.render import RenderObject

    r_lin, r_sub, handles = renderers
    for name, (mesh, h_lin, h_sub) in handles.items():
        for pose_name, cam_T_obj in POSES.items():
            ids, dist = r_lin.render_ids(np.eye(4), [RenderObject(h_lin, cam_T_obj, 3)])
            ids_sub, _ = r_sub.render_ids(np.eye(4), [RenderObject(h_sub, cam_T_obj, 3)])
            ref, ref_dist = raycast(r_lin.camera, [(mesh, cam_T_obj, 3)])
            assert ref.sum() > 300, (name, pose_name)
            assert iou(ids == 3, ref == 3) >= 0.99, (name, pose_name)
            assert max_boundary_offset_ok(ids == 3, ref == 3), (name, pose_name)
            assert iou(ids == 3, ids_sub == 3) >= 0.995, (name, pose_name)
            both = (ids == 3) & (ref == 3)
            # perspective-correct interpolation: the distance is the exact one, to float precision
            assert np.median(np.abs(dist[both] - ref_dist[both])) < 1e-5, (name, pose_name)
            assert np.all(np.isinf(dist[ids == 0]))


def test_linear_path_occlusion_and_near_plane(renderers):
    from vispose.render import RenderObject

    r_lin, _, handles = renderers
    values = list(handles.values())
    (m1, h1, _), (m2, h2, _) = values[0], values[2]
    front = pose((0.01, 0.0, 0.30), (0.2, 0.1, 0.9))
    back = pose((-0.02, 0.03, 0.38), (0.1, 0.3, 0.2))
    ids, _ = r_lin.render_ids(np.eye(4), [RenderObject(h2, back, 2), RenderObject(h1, front, 1)])
    ref, _ = raycast(r_lin.camera, [(m1, front, 1), (m2, back, 2)])
    for oid in (1, 2):
        assert (ref == oid).sum() > 300
        assert iou(ids == oid, ref == oid) >= 0.99
    # a floor passing under and behind the camera (clipped at the near plane), and an object
    # behind it: only what lies ahead shows
    import trimesh

    floor = trimesh.Trimesh(
        vertices=[[-6, 0.3, -6], [6, 0.3, -6], [6, 0.3, 6], [-6, 0.3, 6]], faces=[[0, 1, 2], [0, 2, 3]], process=False
    )
    ids, dist = r_lin.render_ids(np.eye(4), [RenderObject(r_lin.upload(floor), np.eye(4), 5)])
    ref, ref_dist = raycast(r_lin.camera, [(floor, np.eye(4), 5)], box=(0, 0, 639, 511))
    assert (ref == 5).sum() > 1000
    assert iou(ids == 5, ref == 5) >= 0.99
    both = (ids == 5) & (ref == 5)
    assert np.median(np.abs(dist[both] - ref_dist[both]) / ref_dist[both]) < 1e-5
    ids, _ = r_lin.render_ids(np.eye(4), [RenderObject(h1, pose((0.0, 0.0, -0.4)), 6)])
    assert not ids.any()


@pytest.mark.parametrize("mode", ["solid", "wireframe", "outline"])
def test_linear_path_colour_modes_match_subdivided_path(renderers, mode):
    from vispose.render import RenderObject

    r_lin, r_sub, handles = renderers
    _, h_lin, h_sub = handles["soihandle"] if "soihandle" in handles else next(iter(handles.values()))
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 255, (512, 640, 3), dtype=np.uint8)
    cam_T_obj = POSES["front"]
    a = r_lin.render(np.eye(4), [RenderObject(h_lin, cam_T_obj, 2, (0.1, 0.9, 0.2), 0.8, mode)], bg)
    b = r_sub.render(np.eye(4), [RenderObject(h_sub, cam_T_obj, 2, (0.1, 0.9, 0.2), 0.8, mode)], bg)
    drawn = np.any(a.color != bg, axis=2)
    assert drawn.sum() > 200
    differ = np.any(np.abs(a.color.astype(int) - b.color.astype(int)) > 12, axis=2)
    assert differ.sum() <= 0.03 * max(drawn.sum(), np.any(b.color != bg, axis=2).sum()), mode
