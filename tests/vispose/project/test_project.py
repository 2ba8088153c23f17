"""Annotation project: data model edits, schema round trip, atomic save, input checks, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from export_fixtures import make_project, write_scene

from vispose.cli import main
from vispose.errors import VisposeError
from vispose.project import (
    SCHEMA_VERSION,
    ExcludeReason,
    backup_path,
    check_inputs,
    load_project,
    new_project,
    rehash_inputs,
    save_project,
)
from vispose.project.schema import project_from_dict, project_to_dict
from vispose.transforms import make_T, rotvec_to_matrix


@pytest.fixture()
def scene(tmp_path):
    return write_scene(tmp_path / "scene", frames=4)


def test_new_project_places_objects_and_shares_categories(scene):
    project = make_project(scene, annotator="ann")
    assert sorted(project.instances) == [1, 2, 3]
    # two instances of boxa share one category (the original tool made one per instance)
    assert [(c.id, c.name) for c in project.categories()] == [(1, "boxa"), (2, "boxb")]
    assert project.category_of(2).id == project.category_of(1).id == 1
    np.testing.assert_allclose(project.instance(2).world_T_obj, scene.world_T_obj[2], atol=1e-12)
    assert project.provenance.annotator == "ann" and project.provenance.created
    assert len(project.inputs.images.sha256) == 64 and project.revision == 0


def test_edits_are_plain_methods_and_copy_is_independent(scene):
    project = make_project(scene)
    snapshot = project.copy()
    rev = project.revision
    dup = project.duplicate_instance(1, offset_world=[0.1, 0, 0])
    assert dup.id == 4 and dup.model == "boxa"
    np.testing.assert_allclose(dup.world_T_obj[:3, 3], project.instance(1).world_T_obj[:3, 3] + [0.1, 0, 0])
    project.rename_instance(4, "spare")
    project.set_world_T_obj(4, make_T(rotvec_to_matrix([0, 0, 1.0]), [1, 2, 3]))
    project.set_category(4, "newmodel")
    assert project.category_ids["newmodel"] == 3
    project.exclude_frame("000001.png", "blur")
    project.exclude_object_in_frame("000002.png", 4)
    assert project.is_frame_excluded("000001.png") and project.frame_exclusion("000001.png") == "blur"
    assert project.is_object_excluded("000002.png", 4)
    removed = project.delete_instance(4)
    assert not project.is_object_excluded("000002.png", 4)  # pairs go with the instance
    project.insert_instance(removed)  # undo
    assert project.instance(4) == removed
    assert project.include_frame("000001.png") == "blur"
    assert project.revision > rev
    # the snapshot did not change
    assert sorted(snapshot.instances) == [1, 2, 3] and not snapshot.excluded_frames
    # dict round trip
    again = project_from_dict(project_to_dict(project))
    assert project_to_dict(again) == project_to_dict(project)
    with pytest.raises(VisposeError, match="not a rigid"):
        project.set_world_T_obj(1, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(VisposeError, match="already used"):
        project.add_instance("boxa", instance_id=1)
    with pytest.raises(VisposeError, match="unknown exclusion reason"):
        project.exclude_frame("000000.png", "because")
    with pytest.raises(VisposeError, match="no object instance"):
        project.rename_instance(99, "x")


def test_save_load_round_trip_relative_paths_and_backup(scene, tmp_path):
    project = make_project(scene, name="p")
    project.exclude_frame("000003.png", ExcludeReason.MANUAL)
    path = scene.root / "p.vispose.json"
    save_project(project, path)
    data = json.loads(path.read_text())
    assert data["schema_version"] == SCHEMA_VERSION and data["format"] == "vispose-project"
    assert data["inputs"]["images"]["path"] == "images" and data["inputs"]["camera"]["path"] == "camchain.yaml"
    loaded = load_project(path)
    assert project_to_dict(loaded, scene.root) == project_to_dict(project, scene.root)
    assert loaded.name == "p"
    # second save keeps the first as the one backup
    loaded.rename_instance(1, "renamed")
    save_project(loaded, path)
    assert json.loads(backup_path(path).read_text())["objects"][0]["name"] != "renamed"
    assert json.loads(path.read_text())["objects"][0]["name"] == "renamed"
    # a lock is saved; a file without the key (0.1.0) reads as unlocked
    loaded.set_locked(1, True)
    save_project(loaded, path)
    assert json.loads(path.read_text())["objects"][0]["locked"] is True
    assert load_project(path).instance(1).locked and not load_project(path).instance(2).locked
    data = json.loads(path.read_text())
    del data["objects"][0]["locked"]
    path.write_text(json.dumps(data))
    assert not load_project(path).instance(1).locked
    # moving the whole folder keeps the project valid (paths are relative)
    moved = tmp_path / "moved"
    scene.root.rename(moved)
    assert load_project(moved / "p.vispose.json").instance(1).name == "renamed"


def test_save_is_atomic(scene, monkeypatch):
    project = make_project(scene)
    path = scene.root / "p.vispose.json"
    save_project(project, path)
    before = path.read_bytes()
    project.rename_instance(1, "changed")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(json, "dump", boom)
    with pytest.raises(OSError):
        save_project(project, path)
    assert path.read_bytes() == before
    assert not [p for p in scene.root.iterdir() if p.name.endswith(".tmp")]


def test_load_refuses_newer_schema_missing_and_changed_inputs(scene):
    project = make_project(scene)
    path = scene.root / "p.vispose.json"
    save_project(project, path)
    data = json.loads(path.read_text())
    newer = dict(data, schema_version=SCHEMA_VERSION + 1)
    (scene.root / "new.vispose.json").write_text(json.dumps(newer))
    with pytest.raises(VisposeError, match="newer than this vispose reads") as e:
        load_project(scene.root / "new.vispose.json")
    assert e.value.key == "schema_version" and "upgrade" in (e.value.hint or "")
    bad = json.loads(json.dumps(data))
    bad["objects"][1]["world_T_obj"] = [0, 0, 0, 0, 0, 0, 0]  # pose7 form is accepted too
    (scene.root / "bad.vispose.json").write_text(json.dumps(bad))
    with pytest.raises(VisposeError, match="zero norm") as e:
        load_project(scene.root / "bad.vispose.json")
    assert e.value.key == "objects[1].world_T_obj"
    # changed input: the pose file is edited
    scene.poses.write_text(scene.poses.read_text() + "\n")
    with pytest.raises(VisposeError, match="changed since") as e:
        load_project(path)
    assert "rehash" in (e.value.hint or "") and e.value.key == "inputs.poses"
    loaded = load_project(path, verify="skip")
    assert [(p.key, p.kind) for p in check_inputs(loaded)] == [("poses", "changed")]
    assert rehash_inputs(loaded) == ["poses"] and check_inputs(loaded) == []
    # missing input
    (scene.images / "000002.png").unlink()
    assert [(p.key, p.kind) for p in check_inputs(loaded)] == [("images", "changed")]
    scene.camera.unlink()
    with pytest.raises(VisposeError, match="input camera is missing"):
        load_project(path)
    with pytest.raises(VisposeError, match="not a VisPose project"):
        (scene.root / "x.json").write_text("{}")
        load_project(scene.root / "x.json")


def test_quality_flags_exclude_frames(scene):
    q = scene.root / "quality.csv"
    q.write_text(
        "image,n_tags,rms_px,max_px,single_tag,ambiguous,interpolated,position_sigma_m,rotation_sigma_deg,flag\n"
        "000000.png,4,0.5,1.0,0,0,0,0.001,0.1,ok\n"
        "000001,1,0.7,1.2,1,1,0,0.01,1.0,ambiguous\n"
        "000002.png,3,3.5,6.0,0,0,0,0.002,0.2,\n"
    )
    project = new_project(scene.images, scene.camera, scene.poses, quality=q, max_rms=2.0)
    assert project.excluded_frames == {"000001.png": "tagslam_quality", "000002.png": "tagslam_quality"}
    kept = new_project(scene.images, scene.camera, scene.poses, quality=q, exclude_bad_quality=False)
    assert kept.excluded_frames == {}
    with pytest.raises(VisposeError, match="not found"):
        new_project(scene.images, scene.root / "nope.yaml", scene.poses)


def test_cli_project_new_info_rehash(scene, capsys):
    out = scene.root / "cli.vispose.json"
    args = ["project", "new", "--images", str(scene.images), "--camera", str(scene.camera), "--poses", str(scene.poses)]
    args += ["--models", str(scene.models), "--objects", str(scene.objects), "-o", str(out), "-q"]
    assert main(args) == 0
    assert main(args) == 2  # exists, no --force
    assert "project file exists" in capsys.readouterr().err
    assert main(["project", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "objects: 3" in text and "model boxa (category 1)" in text
    assert main(["project", "rehash", str(out)]) == 0
    assert "unchanged" in capsys.readouterr().out
    assert main(["project", "new", "--images", str(scene.root / "nope"), "--camera", str(scene.camera),
                 "--poses", str(scene.poses), "-o", str(scene.root / "x.vispose.json")]) == 2  # fmt: skip


def test_blurry_frames_are_excluded_with_reason_blur(scene):
    import cv2

    rng = np.random.default_rng(0)
    sharp = (rng.random((128, 160, 3)) * 255).astype(np.uint8)
    for name in ("000000.png", "000001.png", "000002.png"):
        cv2.imwrite(str(scene.images / name), sharp)
    cv2.imwrite(str(scene.images / "000003.png"), cv2.GaussianBlur(sharp, (0, 0), 6))
    project = new_project(scene.images, scene.camera, scene.poses, blur_threshold=50.0)
    assert project.excluded_frames == {"000003.png": "blur"}
