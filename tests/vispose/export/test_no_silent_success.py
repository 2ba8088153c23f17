"""Commands that did nothing must say so: ``cull --frames`` past the file's frames and
``contact-sheet`` over missing images exit 2 with the reason (``--allow-missing`` draws grey tiles)."""

from __future__ import annotations

import json

import pytest
from export_fixtures import make_project, write_scene

from vispose.cli import main
from vispose.export import export_coco

pytestmark = [pytest.mark.gl]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("quiet")
    scene = write_scene(root / "s", frames=4)
    ann = root / "annotations.json"  # above the frames: its image_root and model files stay below it
    export_coco(make_project(scene), ann)
    return scene, ann


def test_cull_past_the_end_names_the_range(exported, tmp_path, capsys):
    _scene, ann = exported
    out = tmp_path / "c.json"
    assert main(["cull", str(ann), "--frames", "200", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--frames names 200, outside the file's frames 0-3" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert main(["cull", str(ann), "--frames", "2-9", "-o", str(out)]) == 2
    assert "4-9" in capsys.readouterr().err
    assert main(["cull", str(ann), "--frames", "3", "-o", str(out), "-q"]) == 0
    assert [im["frame_index"] for im in json.loads(out.read_text())["images"]] == [0, 1, 2]


def test_cull_of_frames_only_in_gaps_is_an_error(exported, tmp_path, capsys):
    _scene, ann = exported
    gappy = tmp_path / "gappy.json"
    data = json.loads(ann.read_text())
    data["images"] = [im for im in data["images"] if im["frame_index"] != 1]
    data["annotations"] = [a for a in data["annotations"] if a["image_id"] != 2]
    data["info"]["image_root"] = str((ann.parent / data["info"]["image_root"]).resolve())
    gappy.write_text(json.dumps(data))
    assert main(["cull", str(gappy), "--frames", "1", "-o", str(tmp_path / "c.json")]) == 2
    assert "none of the frames 1 is in the file" in capsys.readouterr().err


def test_contact_sheet_with_missing_images_stops_unless_allowed(exported, tmp_path, capsys):
    _scene, ann = exported
    sheet = tmp_path / "sheet.png"
    empty = tmp_path / "elsewhere"
    empty.mkdir()
    assert main(["contact-sheet", str(ann), "--images", str(empty), "-o", str(sheet)]) == 2
    err = capsys.readouterr().err
    assert "4 of the 4 images to draw are not under" in err and "--allow-missing" in err and not sheet.exists()
    assert main(["contact-sheet", str(ann), "--images", str(empty), "-o", str(sheet), "--allow-missing"]) == 0
    assert "grey tiles" in capsys.readouterr().err and sheet.is_file()
    # without --images the folder the export recorded is used, and every image is there
    sheet.unlink()
    assert main(["contact-sheet", str(ann), "-o", str(sheet), "-q"]) == 0 and sheet.is_file()


def test_cull_into_another_folder_keeps_the_images_resolvable(exported, tmp_path):
    from vispose.export.coco import recorded_image_root

    scene, ann = exported
    out = tmp_path / "elsewhere" / "deeper" / "culled.json"
    assert main(["cull", str(ann), "--frames", "0", "-o", str(out), "-q"]) == 0
    data = json.loads(out.read_text())
    root = recorded_image_root(out, data["info"], allow_outside=True)  # another folder: '../..'
    assert root.resolve() == scene.images.resolve()
    assert all((root / im["file_name"]).is_file() for im in data["images"])
