"""Image-free references: box-only translation, box-kNN orientation, and their CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from toolkit_fixtures import SMALL_CAMERA, make_coco, write_json

from uwhandles.cli import main as uw_main
from uwhandles.metrics import ALL, evaluate, predictions_from_list, summarize
from uwhandles.metrics.baselines import box_predictions, box_translation, fit_distance, knn_apparent
from uwhandles.metrics.constant import constant_predictions
from vispose import spherical
from vispose.export.coco_read import dataset_from_dict


def _sphere_boxes(coco: dict[str, Any], radius: float = 0.03) -> dict[str, Any]:
    """Every box replaced by the image of a sphere of ``radius`` about the object's centre: its
    angular size is 2 asin(radius / distance), so distance is inversely proportional to it."""
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for ann in coco["annotations"]:
        t = np.asarray(ann["cam_t_m2c"])
        d = np.linalg.norm(t)
        z = t / d
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        half = np.arcsin(radius / d)
        rays = np.cos(half) * z + np.sin(half) * (np.cos(a)[:, None] * x + np.sin(a)[:, None] * y)
        uv = SMALL_CAMERA.project(rays)
        (x0, y0), (x1, y1) = uv.min(axis=0) + 0.5, uv.max(axis=0) + 0.5
        ann["bbox"] = ann["bbox_amodal"] = [float(x0), float(y0), float(x1 - x0), float(y1 - y0)]
    return coco


def test_distance_fit_recovers_a_power_law() -> None:
    s = np.array([0.05, 0.1, 0.2, 0.4])
    a, b = fit_distance(s, 0.06 / s)
    assert abs(b + 1.0) < 1e-9 and abs(np.exp(a) - 0.06) < 1e-9
    a1, b1 = fit_distance(s[:1], np.array([1.2]))  # one sample: inverse size, pinned by it
    assert b1 == -1.0 and abs(np.exp(a1) / s[0] - 1.2) < 1e-9


def test_box_translation_is_near_exact_when_distance_is_inverse_box_size() -> None:
    train = dataset_from_dict(_sphere_boxes(make_coco(n_images=10, objects_per_image=3, seed=1)))
    test = dataset_from_dict(_sphere_boxes(make_coco(n_images=6, objects_per_image=3, seed=2)))
    t = box_translation(train, test)
    rel = np.linalg.norm(t - test.t, axis=1) / np.linalg.norm(test.t, axis=1)
    assert np.all(np.isfinite(rel)) and np.max(rel) < 0.02, rel
    # the constant predictor is far off on the same set: the test measures something
    const = predictions_from_list(constant_predictions(train, test), test)
    assert np.median(np.linalg.norm(const.t - test.t, axis=1) / np.linalg.norm(test.t, axis=1)) > 0.2


def test_box_translation_on_real_shaped_boxes_beats_the_constant() -> None:
    train = dataset_from_dict(make_coco(n_images=30, objects_per_image=3, seed=3))
    test = dataset_from_dict(make_coco(n_images=10, objects_per_image=3, seed=4))
    box = np.linalg.norm(box_translation(train, test) - test.t, axis=1)
    const = predictions_from_list(constant_predictions(train, test), test)
    assert np.median(box) < 0.5 * np.median(np.linalg.norm(const.t - test.t, axis=1))


def test_knn_returns_the_training_neighbours_orientation() -> None:
    train = dataset_from_dict(make_coco(n_images=8, objects_per_image=3, seed=5))
    R_p = knn_apparent(train, train, k=1)  # each box's nearest training box is itself
    np.testing.assert_allclose(R_p, spherical.apparent_rotation(train.R, train.t), atol=1e-12)
    # in the predictions, the apparent orientation is the neighbour's exactly
    pred = predictions_from_list(box_predictions(train, train, k=1), train)
    np.testing.assert_allclose(spherical.apparent_rotation(pred.R, pred.t), R_p, atol=1e-9)
    # with k=3 the answer is one of the three nearest training R_p (the medoid), never an average
    R3 = knn_apparent(train, train, k=3)
    Rp_train = spherical.apparent_rotation(train.R, train.t)
    for r in R3:
        assert np.min(np.abs(Rp_train - r).reshape(len(Rp_train), -1).max(axis=1)) < 1e-12


def test_baseline_cli_predictions_load_in_eval(tmp_path: Path, capsys: Any) -> None:
    train = write_json(tmp_path / "train.json", make_coco(n_images=8, objects_per_image=3, seed=6))
    test_coco = make_coco(n_images=4, objects_per_image=3, seed=7, id_offset=100)
    test = write_json(tmp_path / "test.json", test_coco)
    for kind in ("box", "constant"):
        out = tmp_path / f"{kind}.json"
        args = ["baseline", "--kind", kind, "--train", str(train), "--gt", str(test), "-o", str(out)]
        assert uw_main(args) == 0
        preds = json.loads(out.read_text())
        assert len(preds) == len(test_coco["annotations"])
        ds = dataset_from_dict(test_coco)
        s = summarize(evaluate(ds, predictions_from_list(preds, ds)), ds)["categories"][ALL]
        assert s["matched"] == s["n"]
    capsys.readouterr()
    res = tmp_path / "res"
    args = ["eval", "--gt", str(test), "--pred", f"Box={tmp_path / 'box.json'}"]
    assert uw_main([*args, "--pred", f"Constant={tmp_path / 'constant.json'}", "-o", str(res)]) == 0
    assert "Box" in capsys.readouterr().out and (res / "results.json").is_file()
    assert (
        uw_main(["baseline", "--train", str(train), "--gt", str(test), "--k", "0", "-o", str(tmp_path / "x.json")]) == 2
    )


def test_a_box_edge_past_the_field_of_view_takes_the_other_halfs_angle() -> None:
    from uwhandles.metrics.baselines import _span

    c = np.array([0.0, 0.0, 1.0])
    left, right = np.array([-np.sin(0.1), 0, np.cos(0.1)]), np.array([np.sin(0.3), 0, np.cos(0.3)])
    rays = np.stack([c, left, right])
    assert abs(_span(rays, np.array([True, True, True]), 1, 2) - 0.4) < 1e-12
    assert abs(_span(rays, np.array([True, False, True]), 1, 2) - 0.6) < 1e-12  # twice the valid half
    assert np.isnan(_span(rays, np.array([True, False, False]), 1, 2))
