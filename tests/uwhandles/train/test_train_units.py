"""Config validation, symmetry-aware losses, ROI frames and targets of uwhandles.train."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import train_fixtures as tf  # noqa: E402

from uwhandles.metrics.symmetry import symmetric_rotation_error  # noqa: E402
from uwhandles.synth.presets import UWHANDLES_CAMERA  # noqa: E402
from uwhandles.train import config as C  # noqa: E402
from uwhandles.train.losses import quat_mul, rotation_loss, symmetric_angle, symmetry_tables  # noqa: E402
from uwhandles.train.roi import offsets_from_translation, rays_from_offsets, roi_frames  # noqa: E402
from vispose import spherical  # noqa: E402
from vispose.errors import VisposeError  # noqa: E402
from vispose.models import Symmetry  # noqa: E402
from vispose.transforms import matrix_to_quat, quat_multiply, quat_to_matrix, rotvec_to_matrix  # noqa: E402

torch.set_num_threads(1)
CAM = UWHANDLES_CAMERA.scaled(1.0 / 3.0)


# --- config ---------------------------------------------------------------------------------


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, prefix + k + "."))
        else:
            out[prefix + k] = list(v) if isinstance(v, tuple) else v
    return out


def test_documented_defaults_equal_dataclass_defaults():
    assert _flatten(C.default_config_dict()) == _flatten(C.TrainConfig().to_dict())
    assert C.config_from_dict(C.default_config_dict()) == C.TrainConfig()


def test_paper_defaults_per_variant():
    base = C.config_from_dict({"variant": "projective_direct"})
    assert (base.effective_downsample, base.effective_batch_size, base.direct, base.base_variant) == (
        3.0,
        2,
        True,
        "projective",
    )
    persp = C.config_from_dict({"variant": "perspective"})
    assert (persp.effective_downsample, persp.effective_batch_size) == (2.0, 3)
    assert (persp.perspective.size, persp.perspective.focal, persp.model.silhouette_size, persp.iterations) == (
        400,
        350.0,
        128,
        400000,
    )
    assert C.config_from_dict({"downsample": 4, "batch_size": 5}).effective_downsample == 4.0


@pytest.mark.parametrize(
    ("data", "key", "match"),
    [
        ({"lr": "fast"}, "lr", "expected a number, got 'fast'"),
        ({"lr": 0}, "lr", "expected a positive number, got 0"),
        ({"iterations": 1.5}, "iterations", "expected an integer, got 1.5"),
        ({"variant": "resnet"}, "variant", "expected one of baseline, .*, got 'resnet'"),
        ({"model": {"widht": 3}}, "model.widht", "unknown key"),
        ({"bogus": 1}, "bogus", "unknown key"),
        ({"model": 3}, "model", "expected a mapping, got 3"),
        ({"silhouettes": {"distance": 1.0}}, "silhouettes.distance", "expected a number > 1, got 1.0"),
        ({"model": {"norm": "batch"}}, "model.norm", "expected one of group, none, got 'batch'"),
        ({"stage2": {"arch": "vgg"}}, "stage2.arch", "expected one of small, resnet18, got 'vgg'"),
        (
            {"best_metric": "auc"},
            "best_metric",
            "expected one of adds_auc, translation_5cm, rotation_10deg, loss, got 'auc'",
        ),
        ({"cache_images": "yes"}, "cache_images", "expected true or false"),
        ({"device": "tpu"}, "device", "unknown device"),
        ({"iterations": None}, "iterations", "expected an integer, got null"),
    ],
)
def test_bad_config_names_the_key(data, key, match, tmp_path):
    path = tmp_path / "cfg.yaml"
    import yaml

    path.write_text(yaml.safe_dump(data))
    with pytest.raises(VisposeError, match=match) as err:
        C.load_config(path)
    assert err.value.key == key and err.value.path == str(path)


def test_config_file_and_overrides(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("variant: perspective\nmodel:\n  width: 8\n")
    cfg = C.load_config(path, {"variant": "baseline", "iterations": 7})
    assert (cfg.variant, cfg.model.width, cfg.iterations, cfg.model.roi_size) == ("baseline", 8, 7, 32)
    assert C.load_config(None) == C.TrainConfig()
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(VisposeError, match="mapping"):
        C.load_config(tmp_path / "list.yaml")
    assert dataclasses.is_dataclass(cfg.model)


# --- losses ---------------------------------------------------------------------------------


def _rand_q(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_symmetric_loss_matches_metric_and_brute_force():
    rng = np.random.default_rng(0)
    y = np.array([0.0, 1.0, 0.0])
    syms = [
        Symmetry(),
        Symmetry((np.eye(3), rotvec_to_matrix(y * math.pi))),
        Symmetry((np.eye(3),), (y,)),
        Symmetry((np.eye(3), rotvec_to_matrix(np.array([1.0, 0, 0]) * math.pi)), (y,)),
        Symmetry((np.eye(3),), (y, np.array([1.0, 0, 0]))),
    ]
    tables = symmetry_tables(syms)
    n = 40
    q, qg = _rand_q(rng, n), _rand_q(rng, n)
    for k, sym in enumerate(syms):
        cls = torch.full((n,), k, dtype=torch.long)
        ang = symmetric_angle(torch.from_numpy(q), torch.from_numpy(qg), cls, tables).numpy()
        ref = symmetric_rotation_error(quat_to_matrix(q), quat_to_matrix(qg), sym)
        np.testing.assert_allclose(ang, ref, atol=1e-5)
        if sym.continuous and len(sym.continuous) == 1:  # closed form == dense sampling about the axis
            alphas = np.linspace(0, 2 * np.pi, 3601)
            best = np.full(n, np.inf)
            for D in sym.discrete:
                for a in alphas:
                    Rs = D @ rotvec_to_matrix(sym.continuous[0] * a)
                    e = np.degrees(
                        np.arccos(np.clip(np.abs(np.sum(q * quat_multiply(qg, matrix_to_quat(Rs)), 1)), -1, 1)) * 2
                    )
                    best = np.minimum(best, e)
            np.testing.assert_allclose(np.degrees(ang), best, atol=0.1)


def test_rotation_loss_zero_at_symmetric_equivalents_and_has_gradient():
    rng = np.random.default_rng(1)
    y = np.array([0.0, 1.0, 0.0])
    tables = symmetry_tables([Symmetry((np.eye(3), rotvec_to_matrix(y * math.pi)))])
    qg = torch.from_numpy(_rand_q(rng, 8))
    flip = torch.from_numpy(matrix_to_quat(rotvec_to_matrix(y * math.pi)))[None].expand(8, 4)
    cls = torch.zeros(8, dtype=torch.long)
    eps = 1e-4
    for q in (qg, -qg, quat_mul(qg, flip)):
        np.testing.assert_allclose(rotation_loss(q, qg, cls, tables, eps).numpy(), math.log(eps), atol=1e-3)
    q = torch.from_numpy(_rand_q(rng, 8)).requires_grad_(True)
    rotation_loss(q, qg, cls, tables, eps).sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0


# --- ROI frames and targets -----------------------------------------------------------------


@pytest.mark.parametrize("kind", ["image", "tangent"])
def test_offsets_round_trip_through_the_fisheye_model(kind):
    rng = np.random.default_rng(2)
    n = 30
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.2
    t = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 3.0, (n, 1))
    uv = CAM.project(t)
    boxes = np.concatenate([uv - rng.uniform(5, 40, (n, 2)), uv + rng.uniform(5, 40, (n, 2))], axis=1)
    fr = roi_frames(boxes, CAM)
    off = offsets_from_translation(kind, t, fr, CAM)
    assert np.all(np.abs(off) < 1.0 + 1e-9), off  # the centre lies in its ROI
    rays = rays_from_offsets(kind, off, fr, CAM)
    np.testing.assert_allclose(rays * np.linalg.norm(t, axis=1, keepdims=True), t, atol=1e-6)
    # the tangent box holds the whole box outline, and is centred on the box centre's ray
    centre = spherical.sphere_to_rays(fr.theta0, fr.phi0)
    np.testing.assert_allclose(CAM.project(centre), 0.5 * (boxes[:, :2] + boxes[:, 2:]), atol=1e-6)
    for i in range(n):
        corners = np.array([[boxes[i, 0], boxes[i, 1]], [boxes[i, 2], boxes[i, 3]], [boxes[i, 0], boxes[i, 3]]])
        th, ph = spherical.pixels_to_sphere(corners, CAM)
        x, y = spherical.gnomonic(th, ph, fr.theta0[i], fr.phi0[i])
        assert np.all(np.abs(x) <= fr.half_tan[i, 0] + 1e-12) and np.all(np.abs(y) <= fr.half_tan[i, 1] + 1e-12)


def test_roi_set_targets_follow_the_paper():
    """Apparent orientation R_p = R_adj R (Eq. 17), distance along the ray, boxes at network scale."""
    from uwhandles.train.data import load_roi_set

    ann = tf.tiny_dataset()
    data = json.loads(ann.read_text())
    rs = load_roi_set(ann, tf.tiny_images(), downsample=2.0, base_variant="projective", min_visib_fract=0.0)
    assert len(rs) == len([a for a in data["annotations"] if not a.get("ignore")]) and rs.kind == "tangent"
    a0 = next(a for a in data["annotations"] if a["id"] == int(rs.ann_ids[0]))
    x, y, w, h = a0["bbox"]
    np.testing.assert_allclose(rs.boxes[0], [x / 2 - 0.5, y / 2 - 0.5, (x + w) / 2 - 0.5, (y + h) / 2 - 0.5])
    R = np.array(a0["cam_R_m2c"]).reshape(3, 3)
    t = np.array(a0["cam_t_m2c"])
    np.testing.assert_allclose(quat_to_matrix(rs.q_apparent[0]), spherical.apparent_rotation(R, t), atol=1e-9)
    assert rs.distance[0] == pytest.approx(np.linalg.norm(t))
    assert rs.net_cameras[0].width == round(data["cameras"][0]["width"] / 2)
    if "apparent_q" in a0:  # the exporter's R_p (vispose export) agrees
        assert abs(float(np.dot(a0["apparent_q"], rs.q_apparent[0]))) == pytest.approx(1.0, abs=1e-6)


def test_roi_set_select_takes_every_per_roi_field():
    """``RoiSet.select`` subsets exactly the fields declared per ROI: every array over the ROIs,
    and none over the images (a new per-ROI field without ``metadata=PER_ROI`` fails here)."""
    from uwhandles.train.data import RoiSet, load_roi_set

    rs = load_roi_set(tf.tiny_dataset(), tf.tiny_images(), downsample=2.0, base_variant="projective")
    n, m = len(rs), len(rs.image_ids)
    assert n > m > 1  # several ROIs per image: lengths tell the two kinds apart
    over_rois = {
        f.name
        for f in dataclasses.fields(rs)
        if isinstance(getattr(rs, f.name), np.ndarray) and len(getattr(rs, f.name)) == n
    }
    assert set(RoiSet.per_roi_fields()) == over_rois
    idx = np.array([n - 1, 0], dtype=np.int64)
    sub = rs.select(idx)
    assert len(sub) == 2 and sub.image_files == rs.image_files and sub.cameras == rs.cameras
    for name in RoiSet.per_roi_fields():
        np.testing.assert_array_equal(getattr(sub, name), getattr(rs, name)[idx])
