"""End to end on a generated sequence: ``uwhandles.synth`` -> ``vispose.export`` -> toolkit.

* stats agree with the generator's ``ground_truth/visibility.csv`` (same objects per image,
  off-axis angle, distance, visible fraction, box);
* crops of each rendered object are centred on it, and the mapped box matches the box of the
  object rendered directly with the virtual Pinhole camera (IoU >= 0.95).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from uwhandles.cli import main
from uwhandles.dataset.crops import CropOptions, make_crops, rle_decode
from uwhandles.dataset.stats import annotation_table, dataset_stats
from vispose.export.coco_read import load_coco

pytestmark = pytest.mark.gl


def _iou(a: Sequence[float], b: Sequence[float]) -> float:
    iw = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, headless_gl) -> Path:
    from uwhandles.synth import generate
    from vispose.export import export_coco
    from vispose.project.builder import new_project

    root = tmp_path_factory.mktemp("synth")
    # no occluders: the export renders the handles only, and these tests compare it with the
    # generator's counts and with direct renders of the handles (occlusion by the generator's
    # panels, bars and boulders: tests/uwhandles/synth/test_synth_occluders.py)
    generate(root, preset="tiny", frames=4, quiet=True, occluders=0)
    project = new_project(
        root / "images",
        root / "camchain.yaml",
        root / "ground_truth" / "camera_poses.csv",
        models=root / "models.yaml",
        objects=root / "ground_truth" / "objects.yaml",
        name="synth",
    )
    export_coco(project, root / "coco.json", min_visibility=0.1)
    return root


def _visibility(root: Path) -> dict[tuple[str, int], dict[str, str]]:
    with (root / "ground_truth" / "visibility.csv").open(newline="") as f:
        return {(r["image"], int(r["object_id"])): r for r in csv.DictReader(f)}


def test_stats_agree_with_generator_visibility(exported: Path) -> None:
    ds = load_coco(exported / "coco.json")
    tab = annotation_table(ds)
    vis = _visibility(exported)
    names = {iid: img["file_name"] for iid, img in ds.images.items()}
    seen = {(names[int(i)], int(o)) for i, o in zip(tab.image_id, tab.instance_id)}
    assert seen == {k for k, r in vis.items() if int(r["px_count_visib"]) > 0}
    for k in range(len(tab.row)):
        r = vis[(names[int(tab.image_id[k])], int(tab.instance_id[k]))]
        assert np.degrees(tab.off_axis[k]) == pytest.approx(float(r["off_axis_deg"]), abs=1e-3)
        assert tab.distance[k] == pytest.approx(float(r["distance_m"]), abs=1e-5)
        assert tab.visib_fract[k] == pytest.approx(float(r["visib_fract"]), abs=0.05)
        box = [float(r[c]) for c in ("bbox_x", "bbox_y", "bbox_w", "bbox_h")]
        assert _iou(ds.annotations[tab.row[k]]["bbox"], box) > 0.8  # same scene, rendered twice
    st = dataset_stats(ds, tab)
    rows = [r for r in vis.values() if int(r["px_count_visib"]) > 0]
    assert st["total"]["annotations"] == len(rows) and st["total"]["images"] == 4
    kept = [r for r in rows if float(r["visib_fract"]) >= 0.1]
    assert st["total"]["off_axis_deg"]["max"] == pytest.approx(max(float(r["off_axis_deg"]) for r in kept), abs=1e-3)
    assert st["total"]["visib_fract"]["mean"] == pytest.approx(
        np.mean([float(r["visib_fract"]) for r in kept]), abs=0.02
    )


def test_crops_match_direct_virtual_render(exported: Path, tmp_path: Path) -> None:
    from vispose.camera.files import load_camera
    from vispose.models import load_registry
    from vispose.render import Renderer, RenderObject, create_headless_context
    from vispose.spherical import make_virtual_camera
    from vispose.transforms import pose7_to_T

    ds = load_coco(exported / "coco.json")
    out = make_crops(ds, exported / "images", tmp_path, CropOptions(400, 350.0))
    assert len(out["annotations"]) == len(ds.annotations) and not out["info"]["skipped_images"]
    fisheye = load_camera(exported / "camchain.yaml")
    reg = load_registry(exported / "models.yaml")
    ctx = create_headless_context()
    renderer = Renderer(fisheye, ctx=ctx)
    try:
        handles = {c.id: renderer.upload(reg.get(c.name).load_mesh()) for c in ds.categories.values()}
        src = {int(a["id"]): a for a in ds.annotations}
        c = (400 - 1) / 2
        for img, ann in zip(out["images"], out["annotations"]):
            a = src[ann["id"]]
            frame = ds.images[a["image_id"]]
            world_T_cam = pose7_to_T(frame["world_T_cam"])
            # every annotated object of that frame, so occlusion between handles is the export's
            objs = [
                RenderObject(
                    handles[o["category_id"]], world_T_cam @ pose7_to_T(o["pose"]), object_id=int(o["instance_id"])
                )
                for o in ds.annotations
                if o["image_id"] == a["image_id"]
            ]
            vcam = make_virtual_camera(img["viewpoint"]["theta0"], img["viewpoint"]["phi0"], (400, 400), 350.0)
            renderer.set_camera(vcam.camera)
            ids, _ = renderer.render_ids(world_T_cam @ vcam.cam_T_virt, objs)
            renderer.set_camera(fisheye)
            direct = ids == int(a["instance_id"])
            rows, cols = np.nonzero(direct)
            assert rows.size > 0
            box_direct = [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]
            assert _iou(ann["bbox"], box_direct) >= 0.95, (ann["id"], ann["bbox"], box_direct)
            crop_mask = rle_decode(ann["segmentation"])
            # masks agree too; thin handle bars only 1-2 fisheye pixels wide at the tiny preset's
            # scale make the boundary a large share of the mask, hence the looser bound
            assert (crop_mask & direct).sum() / (crop_mask | direct).sum() > 0.7
            # centred: the object's origin is at the crop centre, and the object is around it
            np.testing.assert_allclose(ann["center_uv"], [c, c], atol=1e-6)
            cy, cx = rows.mean(), cols.mean()
            assert abs(cx - c) < 0.6 * 400 * 0.5 and abs(cy - c) < 0.6 * 400 * 0.5
    finally:
        renderer.release()


def test_toolkit_commands_on_the_export(exported: Path, tmp_path: Path, capsys) -> None:
    import json

    from uwhandles.metrics import ALL

    coco = exported / "coco.json"
    preds = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "pose": a["pose"]}
        for a in json.loads(coco.read_text())["annotations"]
    ]
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(preds))
    assert (
        main(
            [
                "eval",
                "--gt",
                str(coco),
                "--pred",
                str(pred),
                "--models",
                str(exported / "models.yaml"),
                "-o",
                str(tmp_path / "ev"),
                "-q",
            ]
        )
        == 0
    )
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert res["methods"]["pred"]["categories"][ALL]["adds_auc"] == pytest.approx(100.0)
    assert main(["stats", str(coco), "--plots", str(tmp_path / "plots"), "-q"]) == 0
    assert "| synth | 4 |" in capsys.readouterr().out
