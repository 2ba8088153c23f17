"""``vispose export``, ``cull`` and ``contact-sheet`` end to end, and a real handle OBJ export."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from export_fixtures import CAMERA, look_at, make_project, write_scene
from paths import REALDATA

from vispose.cli import main
from vispose.project import save_project
from vispose.transforms import T_to_pose7, make_T

pytestmark = [pytest.mark.gl, pytest.mark.filterwarnings("ignore::DeprecationWarning:pycocotools")]

REAL_MODELS = REALDATA / "vispose" / "models"


def test_cli_export_cull_contact_sheet(tmp_path, capsys):
    scene = write_scene(tmp_path / "s", frames=6)
    project = make_project(scene)
    pfile = scene.root / "p.vispose.json"
    save_project(project, pfile)
    ann = tmp_path / "annotations.json"  # above the frames: its image_root and model files stay below it
    assert main(["export", str(pfile), "-o", str(ann), "--bop", str(tmp_path / "out" / "bop"), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "frames exported: 6" in err and "annotations: 18" in err
    assert "outside its folder" not in err
    assert main(["export", str(pfile), "-o", str(ann), "--workers", "0"]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err
    # written beside the frames' folder, not above it: its readers will need --images or
    # --allow-outside, and export says so (as merge, split and cull do)
    beside = tmp_path / "exports" / "a.json"
    beside.parent.mkdir()
    assert main(["export", str(pfile), "-o", str(beside), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "outside its folder" in err and "--allow-outside" in err

    quality = tmp_path / "quality.csv"
    quality.write_text("image,rms_px,flag\n000000.png,0.4,\n000002.png,3.0,\n000004.png,0.4,single_tag\n")
    culled = tmp_path / "culled.json"
    args = ["cull", str(ann), "--frames", "1", "--from-quality", str(quality), "--max-rms", "2", "-o", str(culled)]
    assert main(args) == 0
    out = json.loads(culled.read_text())
    assert [im["frame_index"] for im in out["images"]] == [0, 3, 5]
    assert {a["image_id"] for a in out["annotations"]} == {1, 4, 6}
    assert main(["cull", str(ann), "-o", str(culled)]) == 2
    assert "nothing to cull" in capsys.readouterr().err

    sheet = tmp_path / "sheet.png"
    args = ["contact-sheet", str(ann), "--images", str(scene.images), "-o", str(sheet), "--every", "2"]
    assert main(args + ["--tile-width", "200", "--columns", "2"]) == 0
    img = cv2.imread(str(sheet))
    assert img.shape[1] == 2 * 200 + 3 * 4 and img.shape[0] > 2 * 160  # 3 tiles in 2 rows
    # outlines are drawn: the sheet has pixels of the category colours (not just grey frames)
    assert (np.abs(img.astype(int) - img.mean(axis=2, keepdims=True)).max(axis=2) > 60).sum() > 50
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"images": []}))
    assert main(["contact-sheet", str(bad), "--images", str(scene.images), "-o", str(sheet)]) == 2


@pytest.mark.skipif(not (REAL_MODELS / "UMich_THandle").is_dir(), reason="real VisPose models not present")
def test_real_handle_obj_exports(tmp_path):
    from pycocotools.coco import COCO

    from vispose.export import export_coco

    obj = REAL_MODELS / "UMich_THandle" / "UMich_THandle_OBJ" / "UMich_THandle.obj"
    soi = REAL_MODELS / "SOI_Handle" / "SOI_Handle_OBJ" / "SOI_Handle.obj"
    root = tmp_path / "s"
    cam = look_at(np.array([0.0, -0.1, 0.4]), np.array([0.0, -0.1, 0.0]), up=(0.0, 1.0, 0.0))
    placements = [(1, "umich", make_T(np.eye(3), [0.0, 0.0, 0.0])), (2, "soi", make_T(np.eye(3), [0.15, -0.1, 0.0]))]
    models = {"umich": (0.1, 0.1, 0.1), "soi": (0.1, 0.1, 0.1)}
    scene = write_scene(root, models=models, placements=placements, cameras=[cam], camera=CAMERA.scaled(4.0))
    reg = {"models": {"umich": {"file": str(obj), "units": "m"}, "soi": {"file": str(soi), "units": "m"}}}
    scene.models.write_text(yaml.safe_dump(reg))
    objs = {
        "objects": [{"id": i, "model": m, "world_T_obj": [float(v) for v in T_to_pose7(T)]} for i, m, T in placements]
    }
    scene.objects.write_text(yaml.safe_dump(objs))
    project = make_project(scene)
    out = tmp_path / "a.json"
    export_coco(project, out, bop_dir=tmp_path / "bop")
    coco = COCO(str(out))
    assert sorted(a["instance_id"] for a in coco.dataset["annotations"]) == [1, 2]
    for a in coco.dataset["annotations"]:
        assert int(coco.annToMask(a).sum()) == a["area"] > 20
    info = json.loads((tmp_path / "bop" / "models" / "models_info.json").read_text())
    assert 200 < info["1"]["diameter"] < 300  # the T-handle is ~0.27 m across
