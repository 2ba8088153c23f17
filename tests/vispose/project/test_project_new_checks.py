"""``vispose project new`` writes only projects that ``project info``, ``export`` and
``annotate`` accept: inputs outside the project's folder are refused (``--allow-outside`` as
elsewhere), and whatever export would refuse later (pose rows, quaternions, images, models) is
refused now with export's own one-line message, exit status 2."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from export_fixtures import write_scene

from vispose.cli import main
from vispose.errors import VisposeError

pytestmark = [pytest.mark.gl]


def _new_args(scene, out):
    return ["project", "new", "--images", str(scene.images), "--camera", str(scene.camera), "--poses",
            str(scene.poses), "--models", str(scene.models), "--objects", str(scene.objects), "-o", str(out)]  # fmt: skip


def test_inputs_outside_the_project_folder_are_refused_as_elsewhere(tmp_path, capsys):
    scene = write_scene(tmp_path / "data", frames=2)
    out = tmp_path / "projects" / "p.vispose.json"
    assert main(_new_args(scene, out)) == 2
    err = capsys.readouterr().err
    assert "outside its dataset root" in err and "--allow-outside" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert main([*_new_args(scene, out), "--allow-outside", "-q"]) == 0
    assert main(["project", "info", str(out)]) == 2
    assert main(["project", "info", str(out), "--allow-outside"]) == 0
    inside = scene.root / "p.vispose.json"
    assert main([*_new_args(scene, inside), "-q"]) == 0
    assert main(["project", "info", str(inside)]) == 0


def _replace_pose_row(scene, name, cells):
    lines = scene.poses.read_text().splitlines()
    lines = [",".join([name, *cells]) if ln.startswith(name + ",") else ln for ln in lines]
    scene.poses.write_text("\n".join(lines) + "\n")


def _break(kind, scene):
    if kind == "pose row":
        _replace_pose_row(scene, "000001.png", ["0.1", "abc", "0", "1", "0", "0", "0"])
    elif kind == "zero quaternion":
        _replace_pose_row(scene, "000001.png", ["0.1", "0", "0", "0", "0", "0", "0"])
    elif kind == "NaN quaternion":
        _replace_pose_row(scene, "000001.png", ["0.1", "0", "0", "nan", "0", "0", "0"])
    elif kind == "non-unit quaternion":
        _replace_pose_row(scene, "000001.png", ["0.1", "0", "0", "2", "0", "0", "0"])
    elif kind == "undecodable image":
        (scene.images / "000002.png").write_bytes(b"this is not a PNG file")
    elif kind == "wrong-sized image":
        cv2.imwrite(str(scene.images / "000002.png"), np.zeros((64, 80, 3), np.uint8))
    elif kind == "unresolvable model":
        data = yaml.safe_load(scene.objects.read_text())
        data["objects"][0]["model"] = "no_such_model"
        scene.objects.write_text(yaml.safe_dump(data))
    elif kind == "no posed frame":
        scene.poses.write_text("image,x,y,z,qw,qx,qy,qz\nother.png,0,0,0,1,0,0,0\n")


KINDS = ["pose row", "zero quaternion", "NaN quaternion", "non-unit quaternion", "undecodable image",
         "wrong-sized image", "unresolvable model", "no posed frame"]  # fmt: skip


@pytest.mark.parametrize("kind", KINDS)
def test_refuses_what_export_would_refuse_with_the_same_message(tmp_path, capsys, kind):
    from vispose.export import export_coco
    from vispose.project import new_project

    scene = write_scene(tmp_path / "s", frames=3)
    _break(kind, scene)
    out = scene.root / "p.vispose.json"
    assert main(_new_args(scene, out)) == 2, kind
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("vispose: error: ") and "Traceback" not in err
    assert not out.exists()
    # export (of a project built without the checks) refuses with the same line
    with pytest.raises(VisposeError) as exc:
        project = new_project(scene.images, scene.camera, scene.poses, models=scene.models, objects=scene.objects)
        export_coco(project, tmp_path / "a.json")
    assert err == f"vispose: error: {exc.value}"


def test_project_new_reads_the_camera_once(tmp_path, monkeypatch, capsys):
    """``project new`` loads the calibration once (opening the new project, as export would), not
    once more only to check that it loads; a calibration that does not load still writes nothing."""
    import vispose.camera.files as camera_files

    scene = write_scene(tmp_path / "s", frames=2)
    loads = []
    real = camera_files.load_camera_file
    monkeypatch.setattr(camera_files, "load_camera_file", lambda *a, **k: loads.append(a) or real(*a, **k))
    out = scene.root / "p.vispose.json"
    assert main([*_new_args(scene, out), "-q"]) == 0
    assert len(loads) == 1
    scene.camera.write_text("cam0: {camera_model: pinhole}\n")
    out.unlink()
    capsys.readouterr()
    assert main([*_new_args(scene, out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(scene.camera) in err and not out.exists()
