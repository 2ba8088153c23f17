"""The camera package's contracts: the raising shape check, the kind registry and
``camera_from_dict`` for every kind, and every kind handled by each per-model adapter
(GLSL uniforms, GTSAM factor, BOP camera, IPPE undistortion, Kalibr writer, torch sampling)."""

from __future__ import annotations

import math
import typing

import numpy as np
import pytest

from vispose.camera import (
    CAMERA_CLASSES,
    EUCM,
    CameraKind,
    CameraModel,
    DoubleSphere,
    KannalaBrandt,
    Pinhole,
    camera_class,
    camera_from_dict,
    camera_kind,
)
from vispose.camera.files import load_camera_file, save_camera_kalibr
from vispose.errors import VisposeError


def example(kind: CameraKind) -> CameraModel:
    """A realistic camera of each kind (the test fails for a kind added without one)."""
    examples: dict[CameraKind, CameraModel] = {
        CameraKind.KANNALA_BRANDT: KannalaBrandt.create(
            1224, 1024, 387.3, 387.1, 633.6, 510.9, k=(0.0227, -0.0134, 0.0130, -0.0042), max_angle=math.radians(92.5)
        ),
        CameraKind.PINHOLE: Pinhole.create(640, 480, 500.0, 505.0, 319.5, 239.5, d=(-0.2, 0.05, 0.001, -0.002, 0.0)),
        CameraKind.DOUBLE_SPHERE: DoubleSphere.create(752, 480, 349.7, 349.8, 375.9, 239.5, -0.21, 0.59),
        CameraKind.EUCM: EUCM.create(752, 480, 460.7, 459.8, 365.8, 249.6, 0.5356, 1.1149),
    }
    return examples[kind]


KINDS = list(CameraKind)


def points_in_view(camera: CameraModel, n: int = 50) -> np.ndarray:
    """Camera-frame points spread over the field of view (up to 80 deg), 0.5-3 m away."""
    rng = np.random.default_rng(7)
    theta = rng.uniform(0.0, min(camera.max_angle, math.radians(80.0)) - 1e-3, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    rays = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    return rays * rng.uniform(0.5, 3.0, (n, 1))


# -- shape check ------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_project_refuses_wrong_shapes(kind):
    cam = example(kind)
    with pytest.raises(ValueError, match=r"\(N, 3\).*\(3, 2\)"):
        cam.project(np.zeros((3, 2)))  # used to be reshaped silently into 2 wrong points
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        cam.valid(np.ones(6))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        cam.project_valid(np.ones((2, 4)))
    with pytest.raises(ValueError, match=r"\(N, 2\).*\(2, 3\)"):
        cam.unproject(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        cam.in_image(np.zeros((4, 1)))


@pytest.mark.parametrize("kind", KINDS)
def test_accepted_shapes(kind):
    cam = example(kind)
    p = points_in_view(cam, 6)
    assert cam.project(p).shape == (6, 2)
    np.testing.assert_array_equal(cam.project(p[0]), cam.project(p[:1]))  # one (3,) point
    np.testing.assert_array_equal(cam.project(p.reshape(2, 3, 3)), cam.project(p))  # (..., 3) flattened
    assert cam.project(np.zeros((0, 3))).shape == (0, 2)
    assert cam.project([]).shape == (0, 2)
    rays, ok = cam.unproject_valid(np.zeros((0, 2)))
    assert rays.shape == (0, 3) and ok.shape == (0,)
    assert cam.unproject([cam.cx, cam.cy]).shape == (1, 3)


# -- registry ---------------------------------------------------------------------------------


def test_registry_covers_every_kind_once():
    assert set(CAMERA_CLASSES) == set(CameraKind)
    assert set(CAMERA_CLASSES.values()) == set(typing.get_args(CameraModel))
    for kind, cls in CAMERA_CLASSES.items():
        assert camera_class(kind) is cls and cls.kind is kind
        assert camera_kind(kind.value) is kind


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("fov", ["default", "given"])
def test_camera_from_dict_round_trip(kind, fov):
    cam = example(kind).with_default_max_angle()
    if fov == "given":
        cam = cam.with_max_angle(cam.max_angle * 0.9)
    d = cam.to_dict()
    assert d["model"] == kind.value and type(d["model"]) is str  # plain str: JSON and YAML writers
    back = camera_from_dict(d)
    assert type(back) is type(cam) and back == cam
    assert back.kind is kind and back.max_angle == cam.max_angle
    assert len(cam.distortion_names) == len(cam.distortion)
    # without the optional keys: the model's own field of view and no distortion where neutral
    bare = {k: v for k, v in d.items() if k not in ("max_angle",)}
    assert camera_from_dict(bare) == cam.with_default_max_angle()


def test_camera_from_dict_errors():
    base = {"width": 10, "height": 10, "fx": 5, "fy": 5, "cx": 4.5, "cy": 4.5}
    with pytest.raises(VisposeError, match="unknown camera model 'weird'") as exc:
        camera_from_dict({**base, "model": "weird"})
    assert exc.value.hint == "use kannala_brandt, pinhole, double_sphere or eucm"
    with pytest.raises(VisposeError, match="unknown camera model"):
        camera_from_dict({**base, "model": ["pinhole"]})  # unhashable
    with pytest.raises(VisposeError, match="lacks key 'fx'"):
        camera_from_dict({"model": "pinhole", "width": 10, "height": 10})
    with pytest.raises(VisposeError, match="bad value"):
        camera_from_dict({**base, "model": "pinhole", "fx": "five"})
    for kind in (CameraKind.DOUBLE_SPHERE, CameraKind.EUCM):
        with pytest.raises(VisposeError, match="needs 2 distortion values, got 0"):
            camera_from_dict({**base, "model": kind.value})


# -- every kind in every adapter --------------------------------------------------------------


def test_glsl_adapter_gives_each_kind_its_own_code():
    from vispose.render.gl_camera import camera_define, camera_uniforms

    defines = {kind: camera_define(example(kind)) for kind in KINDS}
    assert len(set(defines.values())) == len(KINDS)
    for kind in KINDS:
        cam = example(kind)
        u = camera_uniforms(cam)
        assert u["u_cam_fc"] == (cam.fx, cam.fy, cam.cx, cam.cy)
        assert u["u_cam_max_angle"] == cam.max_angle
        packed = [*u["u_cam_k"], u["u_cam_k5"]]
        assert packed[: len(cam.distortion)] == list(cam.distortion)


@pytest.mark.parametrize("kind", KINDS)
def test_gtsam_adapter_projects_through_the_model(kind):
    gtsam = pytest.importorskip("gtsam")
    from vispose.tagslam.factors import projection_factory

    cam = example(kind)
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    make = projection_factory(cam, noise)
    for p_cam in points_in_view(cam, 5):
        uv = cam.project(p_cam)[0]
        values = gtsam.Values()
        values.insert(0, gtsam.Pose3())  # world_T_cam = identity: world point = camera point
        values.insert(1, np.asarray(p_cam, dtype=np.float64))
        assert make(uv, 0, 1).error(values) < 1e-10
        shifted = make(uv + np.array([1.0, 0.0]), 0, 1).error(values)
        assert shifted == pytest.approx(0.5, rel=1e-4)  # 1 px off at sigma 1 px


@pytest.mark.parametrize("kind", KINDS)
def test_ippe_undistortion_adapter(kind):
    from vispose.tagslam.geometry import normalized_image_points

    cam = example(kind)
    p = points_in_view(cam)
    xy, ok = normalized_image_points(cam, cam.project(p))
    assert ok.all()
    np.testing.assert_allclose(xy, p[:, :2] / p[:, 2:], atol=1e-7)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("fov", ["default", "given"])
def test_kalibr_writer_round_trip(tmp_path, kind, fov):
    cam = example(kind).with_default_max_angle()
    if fov == "given":
        cam = cam.with_max_angle(cam.max_angle * 0.9)
    path = tmp_path / "camchain.yaml"
    save_camera_kalibr(path, cam, name="cam3")
    cf = load_camera_file(path)
    assert cf.name == "cam3" and cf.format == "kalibr"
    assert cf.camera == cam


@pytest.mark.parametrize("kind", KINDS)
def test_torch_sampling_adapter(kind):
    torch = pytest.importorskip("torch")
    from uwhandles.train.sampling import camera_params, project_rays

    cam = example(kind)
    if kind in (CameraKind.DOUBLE_SPHERE, CameraKind.EUCM):  # no torch copy: refused by name
        with pytest.raises(VisposeError, match=f"training does not support camera model '{kind.value}'"):
            camera_params(cam)
        return
    p = points_in_view(cam)
    uv = project_rays(torch.from_numpy(p)[None], camera_params(cam)[None])[0].numpy()
    np.testing.assert_allclose(uv, cam.project(p), atol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_bop_adapter(kind):
    from vispose.export.bop import HTT_KANNALA_BRANDT, HTT_OPENCV, bop_camera

    cam = example(kind)
    if kind in (CameraKind.DOUBLE_SPHERE, CameraKind.EUCM):  # BOP has no such model: refused by name
        with pytest.raises(VisposeError, match=f"no BOP camera model for '{kind.value}'"):
            bop_camera(cam)
        return
    out = bop_camera(cam)["cam_model"]
    assert out["projection_model_type"] == (HTT_KANNALA_BRANDT if kind is CameraKind.KANNALA_BRANDT else HTT_OPENCV)
    assert out["projection_params"][:4] == [cam.fx, cam.fy, cam.cx, cam.cy]
    assert (out["image_width"], out["image_height"]) == (cam.width, cam.height)
