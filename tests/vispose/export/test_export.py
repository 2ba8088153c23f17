"""Headless COCO 6D / BOP export: fields checked against ground truth, masks, occlusion, field of
view, determinism, atomicity, bad input. Uses a real EGL context (Mesa llvmpipe)."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from export_fixtures import CAMERA, look_at, make_project, write_scene

from vispose.errors import VisposeError
from vispose.export import export_coco
from vispose.transforms import invert_T, make_T, matrix_to_quat, quat_to_matrix

pytestmark = [pytest.mark.gl, pytest.mark.filterwarnings("ignore::DeprecationWarning:pycocotools")]


def _tree_bytes(root: Path) -> dict[str, bytes]:
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(root))] = str(p.readlink()).encode()
        elif p.is_file():
            out[str(p.relative_to(root))] = p.read_bytes()
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("exp")
    scene = write_scene(root / "scene", frames=6, poseless=(4,))
    project = make_project(scene, name="seq")
    project.exclude_frame("000005.png", "manual")
    project.exclude_object_in_frame("000001.png", 3)
    out = root / "out" / "annotations.json"
    summary = export_coco(
        project, out, masks_dir=root / "out" / "masks", bop_dir=root / "out" / "bop", min_visibility=0.9
    )
    return scene, project, out, summary


def test_coco_loads_rle_area_bbox_and_ground_truth_poses(exported):
    from pycocotools import mask as mask_util
    from pycocotools.coco import COCO

    scene, _project, out, summary = exported
    coco = COCO(str(out))
    data = json.loads(out.read_text())
    assert [im["file_name"] for im in data["images"]] == ["000000.png", "000001.png", "000002.png", "000003.png"]
    assert summary.frames == 4 and summary.poseless_frames == 1 and summary.excluded_frames == 1
    assert any("no camera pose" in w for w in summary.warnings)
    assert len(data["annotations"]) == 4 * 3 - 1  # object 3 is excluded in frame 1
    assert [(c["id"], c["name"]) for c in data["categories"]] == [(1, "boxa"), (2, "boxb")]
    assert data["cameras"][0]["model"] == "kannala_brandt" and data["cameras"][0]["width"] == 160
    for ann in data["annotations"]:
        m = coco.annToMask(ann)
        assert int(m.sum()) == ann["area"] > 0
        assert [int(v) for v in mask_util.toBbox(ann["segmentation"])] == ann["bbox"]
        assert ann["bbox"][2] > 0 and ann["bbox"][3] > 0
        png = cv2.imread(str(out.parent / "masks" / ann["mask_file"]), cv2.IMREAD_GRAYSCALE)
        np.testing.assert_array_equal(png > 0, m > 0)
        assert ann["ignore"] == (ann["visib_fract"] < 0.9) and ann["iscrowd"] == 0
        im = coco.imgs[ann["image_id"]]
        cam_T_obj = invert_T(scene.world_T_cam[im["file_name"]]) @ scene.world_T_obj[ann["instance_id"]]
        np.testing.assert_allclose(ann["cam_t_m2c"], cam_T_obj[:3, 3], atol=1e-6)
        np.testing.assert_allclose(np.reshape(ann["cam_R_m2c"], (3, 3)), cam_T_obj[:3, :3], atol=1e-6)
        np.testing.assert_allclose(quat_to_matrix(ann["pose"][3:]), cam_T_obj[:3, :3], atol=1e-6)
        np.testing.assert_allclose(ann["pose"][:3], ann["cam_t_m2c"], atol=0)
        assert ann["category_id"] == (1 if scene.models_of[ann["instance_id"]] == "boxa" else 2)
        # the paper's viewpoint and apparent rotation (Eqs. 10-16)
        x, y, z = ann["cam_t_m2c"]
        assert ann["viewpoint"]["theta0"] == pytest.approx(np.arcsin(y / np.linalg.norm([x, y, z])))
        assert ann["viewpoint"]["phi0"] == pytest.approx(np.arctan2(x, z))
        from vispose.spherical import apparent_rotation

        R_p = apparent_rotation(cam_T_obj[:3, :3], cam_T_obj[:3, 3])
        np.testing.assert_allclose(ann["apparent_q"], matrix_to_quat(R_p), atol=1e-6)
        from export_fixtures import CAMERA

        np.testing.assert_allclose(ann["center_uv"], CAMERA.project(cam_T_obj[None, :3, 3])[0], atol=1e-9)


def test_bop_layout_matches_coco(exported):
    scene, _project, out, _ = exported
    bop = out.parent / "bop"
    data = json.loads(out.read_text())
    scene_dir = bop / "train" / "000000"
    cams = json.loads((scene_dir / "scene_camera.json").read_text())
    gt = json.loads((scene_dir / "scene_gt.json").read_text())
    info = json.loads((scene_dir / "scene_gt_info.json").read_text())
    assert sorted(cams, key=int) == ["0", "1", "2", "3"]
    assert cams["0"]["cam_model"]["projection_model_type"] == "OculusVisionFishEye" and "cam_K" not in cams["0"]
    cam_T_world = invert_T(scene.world_T_cam["000000.png"])
    np.testing.assert_allclose(cams["0"]["cam_t_w2c"], cam_T_world[:3, 3] * 1000, atol=1e-6)
    by_key = {(a["image_id"] - 1, a["instance_id"]): a for a in data["annotations"]}
    for im_id, entries in gt.items():
        for gt_id, (g, gi) in enumerate(zip(entries, info[im_id])):
            ann = by_key[(int(im_id), g["instance_id"])]
            np.testing.assert_allclose(g["cam_t_m2c"], np.asarray(ann["cam_t_m2c"]) * 1000, atol=1e-9)
            assert g["obj_id"] == ann["category_id"] and gi["bbox_visib"] == ann["bbox"]
            assert gi["px_count_visib"] == ann["area"] and gi["px_count_all"] == ann["px_count_all"]
            vis = cv2.imread(str(scene_dir / "mask_visib" / f"{int(im_id):06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE)
            full = cv2.imread(str(scene_dir / "mask" / f"{int(im_id):06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE)
            assert int((vis > 0).sum()) == gi["px_count_visib"] and int((full > 0).sum()) == gi["px_count_all"]
    assert len(gt["1"]) == 2  # object 3 excluded in frame 1
    models_info = json.loads((bop / "models" / "models_info.json").read_text())
    assert set(models_info) == {"1", "2"}
    assert models_info["1"]["size_x"] == pytest.approx(80.0) and models_info["1"]["diameter"] == pytest.approx(
        1000 * np.linalg.norm([0.08, 0.04, 0.02]), rel=1e-6
    )
    assert len(models_info["1"]["symmetries_discrete"]) == 1
    assert (bop / "models" / "obj_000001.ply").stat().st_size > 0
    link = scene_dir / "rgb" / "000000.png"
    assert link.is_file() and not link.is_symlink() and link.read_bytes() == (scene.images / "000000.png").read_bytes()


def test_occlusion_field_of_view_and_full_occlusion(tmp_path):
    models = {"cube": (0.05, 0.05, 0.05), "bar": (0.12, 0.02, 0.01), "tiny": (0.01, 0.01, 0.01)}
    placements = [
        (1, "cube", make_T(np.eye(3), [0.0, 0.0, 0.1])),  # in front
        (2, "bar", make_T(np.eye(3), [0.06, 0.0, 0.0])),  # one end hidden behind the cube
        (3, "tiny", make_T(np.eye(3), [0.0, 0.0, 0.0])),  # wholly hidden behind the cube
        (4, "cube", make_T(np.eye(3), [0.0, 0.0, 1.2])),  # behind the camera: outside the view
    ]
    cam = look_at(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.0]), up=(0.0, 1.0, 0.0))
    scene = write_scene(tmp_path / "s", models=models, placements=placements, cameras=[cam])
    project = make_project(scene)
    out = tmp_path / "a.json"
    summary = export_coco(project, out, bop_dir=tmp_path / "bop")
    anns = {a["instance_id"]: a for a in json.loads(out.read_text())["annotations"]}
    assert sorted(anns) == [1, 2]  # 3 fully occluded, 4 outside the field of view: no annotation
    assert summary.fully_occluded == 1 and summary.outside_view == 1
    bar = anns[2]
    assert bar["area"] < bar["px_count_all"] and 0 < bar["visib_fract"] < 1
    bx, by, bw, bh = bar["bbox"]
    ax, ay, aw, ah = bar["bbox_amodal"]
    # the visible box is tight around the visible pixels: the hidden end is cut off
    assert (bx, by, bx + bw, by + bh) != (ax, ay, ax + aw, ay + ah)
    assert ax <= bx and ay <= by and bx + bw <= ax + aw and by + bh <= ay + ah
    assert anns[1]["visib_fract"] == 1.0 and anns[1]["bbox"] == anns[1]["bbox_amodal"]
    info = json.loads((tmp_path / "bop" / "train" / "000000" / "scene_gt_info.json").read_text())["0"]
    assert [i["bbox_visib"] for i in info][2] == [-1, -1, -1, -1] and info[2]["px_count_all"] > 0
    assert len(info) == 3  # the object outside the view has no BOP entry either


def test_deterministic_and_workers_agree(tmp_path):
    scene = write_scene(tmp_path / "s", frames=5)
    project = make_project(scene)
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    export_coco(project, out_a / "ann.json", masks_dir=out_a / "masks", bop_dir=out_a / "bop")
    export_coco(project, out_a / "ann2.json")
    export_coco(project, out_b / "ann.json", masks_dir=out_b / "masks", bop_dir=out_b / "bop", workers=2)
    assert (out_a / "ann.json").read_bytes() == (out_b / "ann.json").read_bytes()
    assert _tree_bytes(out_a / "masks") == _tree_bytes(out_b / "masks")
    assert _tree_bytes(out_a / "bop") == _tree_bytes(out_b / "bop")
    a = json.loads((out_a / "ann.json").read_text())
    a2 = json.loads((out_a / "ann2.json").read_text())
    for ann in a["annotations"]:
        ann.pop("mask_file")
    assert a["annotations"] == a2["annotations"]


def test_failed_export_leaves_earlier_output_intact(tmp_path, monkeypatch):
    from vispose.export import workers

    scene = write_scene(tmp_path / "s", frames=4)
    project = make_project(scene)
    out = tmp_path / "out" / "ann.json"
    export_coco(project, out, bop_dir=tmp_path / "out" / "bop", masks_dir=tmp_path / "out" / "masks")
    before = {"ann": out.read_bytes(), "bop": _tree_bytes(tmp_path / "out" / "bop")}
    original = workers.FrameWorker.run

    def flaky(self, i):
        if i == 2:
            raise VisposeError("simulated failure on frame 2")
        return original(self, i)

    monkeypatch.setattr(workers.FrameWorker, "run", flaky)
    with pytest.raises(VisposeError, match="simulated"):
        export_coco(project, out, bop_dir=tmp_path / "out" / "bop", masks_dir=tmp_path / "out" / "masks")
    assert out.read_bytes() == before["ann"] and _tree_bytes(tmp_path / "out" / "bop") == before["bop"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["ann.json", "bop", "masks"]  # no temporaries
    monkeypatch.setattr(workers.FrameWorker, "run", original)
    # a folder of the user's own files is never replaced
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(VisposeError, match="not an earlier vispose export"):
        export_coco(project, out, bop_dir=mine)
    assert (mine / "thesis.tex").read_text() == "precious" and out.read_bytes() == before["ann"]
    with pytest.raises(VisposeError, match="would hold the annotation file"):
        export_coco(project, tmp_path / "out" / "ann.json", masks_dir=tmp_path / "out")


def test_bad_inputs(tmp_path):
    scene = write_scene(tmp_path / "s", frames=3)
    project = make_project(scene)
    out = tmp_path / "ann.json"
    out.write_text("earlier")
    # a model that fails to load
    (scene.root / "boxb.ply").write_bytes(b"ply\nformat garbage\n")
    with pytest.raises(VisposeError, match="boxb"):
        export_coco(project, out)
    scene2 = write_scene(tmp_path / "s2", frames=3)
    project2 = make_project(scene2)
    # a changed input is refused; with verify off, the missing image is named
    (scene2.images / "000001.png").unlink()
    with pytest.raises(VisposeError, match="changed since"):
        export_coco(project2, out)
    (scene2.images / "000001.png").write_bytes(b"")
    with pytest.raises(VisposeError, match=r"000001\.png.*corrupt"):
        export_coco(project2, out, verify=False)
    cv2.imwrite(str(scene2.images / "000001.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(VisposeError, match="image is 10x10 but the camera is 160x128"):
        export_coco(project2, out, verify=False)
    assert out.read_text() == "earlier"
    with pytest.raises(VisposeError, match="min_visibility"):
        export_coco(project2, out, min_visibility=1.5)
    for f in scene2.images.iterdir():
        project2.exclude_frame(f.name)
    with pytest.raises(VisposeError, match="no frame to export"):
        export_coco(project2, out, verify=False)
    assert out.read_text() == "earlier"


def test_amodal_shortcut_equals_rendering_every_object_alone(tmp_path):
    """Amodal masks read off the id buffer (objects proven unoccluded) or rendered in shared
    passes agree exactly with rendering each object alone."""
    from vispose.export.frame import FrameObject, annotate_frame
    from vispose.export.workers import FrameWorker, WorkerSpec
    from vispose.project.schema import project_to_dict
    from vispose.transforms import rotvec_to_matrix

    rng = np.random.default_rng(3)
    placements = [
        (i + 1, "boxa" if i % 2 else "boxb", make_T(rotvec_to_matrix(rng.normal(size=3)), rng.uniform(-0.12, 0.12, 3)))
        for i in range(5)
    ]
    cams = [look_at(rng.uniform(-0.5, 0.5, 3) + [0, 0, 0.4], rng.uniform(-0.05, 0.05, 3)) for _ in range(10)]
    cams.append(look_at(np.array([0.0, 0.0, 0.03]), np.array([0.0, 0.0, -1.0])))  # inside the cloud
    scene = write_scene(tmp_path / "s", placements=placements, cameras=cams, camera=CAMERA.scaled(2))
    project = make_project(scene)
    worker = FrameWorker(WorkerSpec(project_to_dict(project)))
    fast_renders, slow, stats = [0], worker.renderer.render_ids, worker.renderer.render_stats

    def counting(*a, **k):
        fast_renders[0] += 1
        return stats(*a, **k)

    worker.renderer.render_stats = counting
    objs = [(fo, ro) for fo, ro in worker.objects]
    for i in range(len(cams)):
        res = worker.run(i)
        T = scene.world_T_cam[f"{i:06d}.png"]
        posed = [  # each object at its pose in this frame (the worker's are set per frame)
            (replace(fo, world_T_obj=W), replace(ro, world_T_obj=W))
            for fo, ro in objs
            for W in [project.world_T_obj(fo.instance_id, f"{i:06d}.png")]
        ]
        ids, _ = slow(T, [ro for _, ro in posed])
        full = {}
        for fo, ro in posed:
            alone, _ = slow(T, [ro])
            full[fo.instance_id] = alone != 0
        ref, _ = annotate_frame(
            ids,
            full,
            worker.camera,
            invert_T(T),
            [FrameObject(fo.instance_id, fo.category_id, fo.world_T_obj) for fo, _ in posed],
        )
        got = [(r.instance_id, r.bbox_obj, r.bbox_visib, r.px_count_all, r.px_count_visib, r.rle) for r in res.records]
        want = [(r.instance_id, r.bbox_obj, r.bbox_visib, r.px_count_all, r.px_count_visib, r.rle) for r in ref]
        assert got == want, f"frame {i}"
    # both paths ran: some objects needed no render of their own, some did
    assert len(cams) < fast_renders[0] < len(cams) * (1 + len(placements))


def test_a_commit_killed_at_any_rename_is_completed_by_the_next_export(tmp_path, monkeypatch):
    """A kill at each of the commit's renames: before the journal the old export stays whole;
    after it, the loader refuses the half-committed export and completing it makes it all new."""
    import vispose.export.staging as staging
    from vispose.export.coco_read import load_coco

    out, masks, bop = tmp_path / "annotations.json", tmp_path / "masks", tmp_path / "bop"

    def export(tag: str) -> None:
        with staging.Staging(out, {"masks": masks, "bop": bop}) as st:
            (st.path("masks") / "1.png").write_text(f"{tag} mask")
            (st.path("bop") / "scene.json").write_text(f"{tag} bop")
            st.commit({"version": tag})

    def state() -> tuple[str, str, str]:
        return (
            json.loads(out.read_text())["version"],
            (masks / "1.png").read_text().split()[0],
            (bop / "scene.json").read_text().split()[0],
        )

    class Killed(BaseException):
        pass

    real_replace = os.replace
    outcomes = []
    for kill_at in range(8):
        for p in tmp_path.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        export("old")
        calls = [0]

        def dying_replace(src, dst, _kill_at=kill_at, _calls=calls):
            _calls[0] += 1
            if _calls[0] > _kill_at:
                raise Killed
            return real_replace(src, dst)

        monkeypatch.setattr(staging.os, "replace", dying_replace)
        try:
            export("new")
            finished = True
        except Killed:
            finished = False
        monkeypatch.setattr(staging.os, "replace", real_replace)
        journal = staging.journal_path(out)
        if finished:
            assert state() == ("new", "new", "new") and not journal.exists()
            outcomes.append("finished")
            break
        if journal.exists():  # killed mid-commit: refused until completed, then all new
            with pytest.raises(VisposeError, match="interrupted"):
                load_coco(out)
            assert staging.complete_interrupted_commit(out)
            assert state() == ("new", "new", "new"), kill_at
            outcomes.append("completed")
        else:  # killed before the journal: the old export, untouched
            assert state() == ("old", "old", "old"), kill_at
            outcomes.append("old")
        assert not journal.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.endswith(".old")]
    # kills before the journal, at each of its renames (2 folders x 2, the file), then none
    assert outcomes == ["old"] + ["completed"] * 5 + ["finished"], outcomes


def test_the_next_export_sweeps_temporaries_of_dead_processes_only(tmp_path):
    from vispose.export.staging import MARKER, Staging
    from vispose.temp_files import temp_prefix

    out, masks = tmp_path / "annotations.json", tmp_path / "masks"

    def dead(target, suffix):  # this host, a process id that is not running
        prefix = temp_prefix(target)
        return tmp_path / (prefix[: prefix.rstrip(".").rfind(".") + 1] + "999999999.abc" + suffix)

    dead_file, dead_dir, dead_old = dead(out, ".tmp"), dead(masks, ".tmp"), dead(masks, ".old")
    live_file = tmp_path / (temp_prefix(out) + "xyz.tmp")  # this (running) process's
    dead_file.write_text("half")
    live_file.write_text("half")
    for d in (dead_dir, dead_old):
        d.mkdir()
        (d / MARKER).write_text("x")
    (tmp_path / ".masks.someone.else.tmp").mkdir()  # not ours: never touched
    with Staging(out, {"masks": masks}) as st:
        st.commit({"v": 1})
    assert not dead_file.exists() and not dead_dir.exists() and not dead_old.exists()
    assert live_file.exists() and (tmp_path / ".masks.someone.else.tmp").is_dir()
