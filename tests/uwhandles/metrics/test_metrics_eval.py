"""Evaluation end to end on small COCO files: matching, tables, bad input, the eval command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from toolkit_fixtures import make_coco, perfect_predictions, perturbed, write_json

from uwhandles.cli import main
from uwhandles.metrics import (
    ALL,
    evaluate,
    evaluate_methods,
    match_predictions,
    model_points,
    predictions_from_list,
    summarize,
    to_latex,
    to_markdown,
)
from vispose.errors import VisposeError
from vispose.export.coco_read import dataset_from_dict, load_coco


@pytest.fixture(scope="module")
def coco() -> dict:
    return make_coco(n_images=8, objects_per_image=3, seed=1)


@pytest.fixture(scope="module")
def points(coco) -> dict:
    return model_points(dataset_from_dict(coco), n_points=300)


@pytest.mark.parametrize("with_ids", [False, True])
def test_perfect_predictions_give_100_everywhere(coco, points, with_ids: bool) -> None:
    gt = dataset_from_dict(coco)
    pred = predictions_from_list(perfect_predictions(coco, with_ids)[::-1], gt)
    s = summarize(evaluate(gt, pred, points), gt)
    assert set(s["categories"]) == {"umichhandle", "soihandle", "whoihandle", ALL}
    for c in s["categories"].values():
        assert all(v == 100.0 for v in c["translation_pct"].values())
        assert all(v == 100.0 for v in c["rotation_pct"].values())
        assert c["adds_auc"] == pytest.approx(100.0) and c["add_auc"] == pytest.approx(100.0)
        assert c["matched"] == c["n"]
    assert s["categories"][ALL]["n"] == len(coco["annotations"])
    assert s["false_positives"] == 0


def test_known_errors_land_in_the_right_columns(coco, points) -> None:
    gt = dataset_from_dict(coco)
    preds = perfect_predictions(coco, True)
    shifts = [0.03, 0.07, 0.15, 0.25, 0.5]  # metres, along x
    angles = [3.0, 7.0, 15.0, 25.0, 40.0]  # degrees, about the camera z axis
    for k, p in enumerate(preds):
        p["pose"] = perturbed(p["pose"], np.array([shifts[k % 5], 0, 0]), np.array([0, 0, math.radians(angles[k % 5])]))
    err = evaluate(gt, predictions_from_list(preds, gt), points)
    n = len(preds)
    expect_t = [100 * sum(1 for k in range(n) if shifts[k % 5] < th) / n for th in (0.05, 0.1, 0.2, 0.3)]
    s = summarize(err, gt)["categories"][ALL]
    np.testing.assert_allclose(list(s["translation_pct"].values()), expect_t)
    np.testing.assert_allclose(err.translation, [shifts[k % 5] for k in range(n)], atol=1e-9)
    # a rotation about the camera axis; symmetric objects can only reduce the error
    assert np.all(np.degrees(err.rotation) <= np.array([angles[k % 5] for k in range(n)]) + 1e-6)
    assert np.all(err.adds <= err.add + 1e-12)


def test_missed_and_extra_predictions(coco, points) -> None:
    gt = dataset_from_dict(coco)
    preds = perfect_predictions(coco)
    dropped = preds[:4]
    kept = preds[4:]
    extra = dict(kept[0], pose=[5.0, 5.0, 5.0, 1, 0, 0, 0])  # far away, same image+category: a false positive
    err = evaluate(gt, predictions_from_list([*kept, extra], gt), points)
    s = summarize(err, gt)
    n = len(preds)
    assert s["categories"][ALL]["matched"] == n - len(dropped)
    assert s["false_positives"] == 1
    assert s["categories"][ALL]["translation_pct"]["5cm"] == pytest.approx(100 * (n - 4) / n)
    assert np.count_nonzero(np.isinf(err.adds)) == 4


def test_hungarian_matching_prefers_nearest(coco) -> None:
    data = make_coco(n_images=1, objects_per_image=6, seed=3)  # two objects of each category
    gt = dataset_from_dict(data)
    preds = perfect_predictions(data)
    rng = np.random.default_rng(0)
    for p in preds:
        p["pose"] = perturbed(p["pose"], rng.normal(scale=0.005, size=3), np.zeros(3))
    m = match_predictions(gt, predictions_from_list(preds[::-1], gt))
    assert list(m.pred_of_gt) == list(range(len(preds)))[::-1]


def test_ignored_annotations_are_not_evaluated(points) -> None:
    data = make_coco(n_images=4, objects_per_image=3, seed=2, ignore_every=3)
    gt = dataset_from_dict(data)
    err = evaluate(gt, predictions_from_list(perfect_predictions(data), gt), points)
    assert len(err.gt_row) == sum(not a["ignore"] for a in data["annotations"])
    assert summarize(err, gt)["false_positives"] == 0


def test_tables_layout(coco, points) -> None:
    gt = dataset_from_dict(coco)
    perfect = predictions_from_list(perfect_predictions(coco), gt)
    noisy_list = perfect_predictions(coco)
    for p in noisy_list:
        p["pose"] = perturbed(p["pose"], np.array([0.06, 0, 0]), np.array([0.2, 0, 0]))
    noisy = predictions_from_list(noisy_list, gt)
    summaries, _ = evaluate_methods(gt, [("Perspective", perfect), ("Baseline", noisy)], points)
    md = to_markdown(summaries)
    assert "| Method | < 5cm | < 10cm | < 20cm | < 30cm |" in md
    assert "| Method | < 5° | < 10° | < 20° | < 30° |" in md
    assert "| Handle Type | Perspective | Baseline |" in md
    assert "| Perspective | 100.00 | 100.00 | 100.00 | 100.00 |" in md
    assert "| Baseline | 0.00 | 100.00 | 100.00 | 100.00 |" in md
    lines = md.splitlines()
    hdr = lines.index("| Handle Type | Perspective | Baseline |")
    assert [ln.split("|")[1].strip() for ln in lines[hdr + 2 : hdr + 6]] == [
        "umichhandle",
        "soihandle",
        "whoihandle",
        "**ALL**",
    ]
    tex = to_latex(summaries, per_category=True)
    assert tex.count("\\begin{tabular}") == 4 and "$<$ 5\\degree" in tex and "Perspective (soihandle)" in tex


def test_bad_predictions_are_clear_errors(coco) -> None:
    gt = dataset_from_dict(coco)
    good = perfect_predictions(coco)[0]
    cases = [
        (dict(good, image_id=999), "unknown image_id 999"),
        (dict(good, category_id=42), "unknown category_id 42"),
        (dict(good, pose=[0, 0, float("nan"), 1, 0, 0, 0]), "NaN"),
        (dict(good, pose=[0, 0, 1]), "7 numbers"),
        (dict(good, annotation_id=12345), "unknown annotation_id"),
        (dict(good, annotation_id=coco["annotations"][1]["id"]), "but the prediction says"),
        ({k: v for k, v in good.items() if k != "pose"}, "no 'pose'"),
    ]
    for entry, message in cases:
        with pytest.raises(VisposeError, match=message) as exc:
            predictions_from_list([good, entry], gt, "preds.json")
        assert "preds.json" in str(exc.value) and "[1]" in str(exc.value)
    with pytest.raises(VisposeError, match="found a COCO dataset"):
        predictions_from_list(coco, gt)


def test_coco_without_poses_is_a_clear_error(tmp_path: Path) -> None:
    path = write_json(tmp_path / "plain.json", make_coco(n_images=2, with_poses=False))
    with pytest.raises(VisposeError, match="no 6D pose") as exc:
        load_coco(path)
    assert "plain.json" in str(exc.value) and "annotations[0]" in str(exc.value)
    assert load_coco(path, require_poses=False).has_pose.sum() == 0


def test_nan_pose_in_ground_truth(tmp_path: Path) -> None:
    data = make_coco(n_images=1)
    data["annotations"][1]["cam_t_m2c"] = [0.0, float("nan"), 1.0]
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(data), encoding="utf-8")  # Python writes NaN literally
    with pytest.raises(VisposeError, match=r"annotations\[1\].cam_t_m2c.*NaN"):
        load_coco(path)


def test_eval_command_writes_tables_json_and_plot(tmp_path: Path, coco, capsys) -> None:
    gt = write_json(tmp_path / "gt.json", coco)
    pred = write_json(tmp_path / "persp.json", perfect_predictions(coco))
    out = tmp_path / "res"
    rc = main(
        ["eval", "--gt", str(gt), "--pred", f"Perspective={pred}", "--points", "200", "--latex", "-o", str(out), "-q"]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "Table III" in text and "\\begin{tabular}" in text
    res = json.loads((out / "results.json").read_text())
    assert res["methods"]["Perspective"]["categories"]["ALL"]["adds_auc"] == pytest.approx(100.0)
    assert (out / "tables.md").read_text().startswith("**Table I")
    assert (out / "tables.tex").is_file()
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_command_bad_input_exits_2(tmp_path: Path, coco, capsys) -> None:
    gt = write_json(tmp_path / "gt.json", coco)
    bad = write_json(tmp_path / "bad.json", [dict(perfect_predictions(coco)[0], image_id=777)])
    assert main(["eval", "--gt", str(gt), "--pred", str(bad), "-q"]) == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "unknown image_id 777" in err and len(err.strip().splitlines()) == 1


def test_duplicates_by_annotation_id_keep_highest_score(coco, points) -> None:
    gt = dataset_from_dict(coco)
    preds = perfect_predictions(coco, True)
    worse = dict(preds[0], pose=perturbed(preds[0]["pose"], np.array([0.5, 0, 0]), np.zeros(3)), score=0.1)
    err = evaluate(gt, predictions_from_list([worse, *preds], gt), points)
    s = summarize(err, gt)
    assert s["duplicates"] == 1 and s["false_positives"] == 0
    assert s["categories"][ALL]["translation_pct"]["5cm"] == 100.0


def test_points_given_directly_and_missing_models() -> None:
    data = make_coco(n_images=2, objects_per_image=3, seed=8)
    data["categories"][2]["name"] = "custom"  # no registry model, no model file
    data["categories"][2]["model_file"] = "nowhere.ply"
    gt = dataset_from_dict(data)
    cube = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])
    pts = model_points(gt, n_points=100, points={"umichhandle": cube})
    assert set(pts) == {1, 2} and np.array_equal(pts[1], cube) and pts[2].shape == (100, 3)
    s = summarize(evaluate(gt, predictions_from_list(perfect_predictions(data), gt), pts), gt)
    assert s["categories"]["custom"]["adds_auc"] is None and s["categories"]["custom"]["rotation_pct"]["5deg"] == 100
    assert s["categories"]["umichhandle"]["adds_auc"] == pytest.approx(100.0)
    assert s["categories"][ALL]["adds_auc"] is None  # pooled over a category without points: not defined
    assert "| custom | n/a |" in to_markdown({"m": s})


def test_matching_goes_by_score_not_by_closeness(coco, points) -> None:
    """An exact prediction at score 0.1 beside a 15 cm-off one at 0.9, for every object: the
    confident one is scored (every translation error 15 cm, no table at 100 %), the exact one is a
    false positive."""
    gt = dataset_from_dict(coco)
    exact = perfect_predictions(coco)
    off = [dict(p, pose=perturbed(p["pose"], np.array([0.15, 0, 0]), np.zeros(3)), score=0.9) for p in exact]
    low = [dict(p, score=0.1) for p in exact]
    for preds in ([*low, *off], [*off, *low]):  # file order does not matter
        err = evaluate(gt, predictions_from_list(preds, gt), points)
        np.testing.assert_allclose(err.translation, 0.15, atol=1e-9)
        s = summarize(err, gt)
        assert s["false_positives"] == len(exact)
        assert s["categories"][ALL]["translation_pct"]["5cm"] == 0.0


def test_a_model_file_is_read_in_its_model_units(tmp_path: Path) -> None:
    """A category whose ``model_file`` is in millimetres (``model_units: 0.001``, as the export
    writes it) gives its points in metres, as training reads the mesh; without units the mesh is
    scaled to the category's ``diameter``."""
    import trimesh

    trimesh.creation.box(extents=(100.0, 40.0, 20.0)).export(tmp_path / "box_mm.ply")  # millimetres
    data = make_coco(n_images=1, objects_per_image=3, seed=8)
    data["categories"][2].update(name="custom", model_file="box_mm.ply", model_units=0.001)
    (tmp_path / "gt.json").write_text(json.dumps(data))
    pts = model_points(load_coco(tmp_path / "gt.json"), n_points=200)
    extent = pts[data["categories"][2]["id"]].max(axis=0) - pts[data["categories"][2]["id"]].min(axis=0)
    assert np.allclose(np.sort(extent), [0.02, 0.04, 0.1], atol=2e-3), extent
    del data["categories"][2]["model_units"]
    data["categories"][2]["diameter"] = 0.2
    (tmp_path / "gt.json").write_text(json.dumps(data))
    pts = model_points(load_coco(tmp_path / "gt.json"), n_points=200)[data["categories"][2]["id"]]
    diameter = max(np.linalg.norm(p - q) for p in pts for q in pts)
    assert 0.17 < diameter <= 0.2 + 1e-9, diameter
