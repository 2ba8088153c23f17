"""Occluders (issue 28 §3): mount panels, bars and boulders hide parts of the handles, so the
tiny preset's visible fractions span 0.1-1, with ground-truth visible masks, and the COCO export
of a sequence's ground truth carries them (visible boxes, areas, ``visib_fract``, ignore flags)."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from synth_fixtures import BASE_Y, small_scene

from uwhandles.synth.scene import OCCLUDERS_PER_HANDLE, build_scene

FRAMES = 20
SEED = 11


def test_occluders_beside_each_handle_drawn_last():
    scene = small_scene(3)
    assert len(scene.occluders) == OCCLUDERS_PER_HANDLE * len(scene.objects)
    for obj in scene.objects:
        kinds = [o.kind for o in scene.occluders if o.object_id == obj.object_id]
        assert kinds == ["panel", "boulder", "bar", "panel"][:OCCLUDERS_PER_HANDLE]
        for o in scene.occluders:
            if o.object_id == obj.object_id:  # beside this handle (bars stand on its plate)
                assert np.linalg.norm(o.world_T_occ[:2, 3] - obj.world_T_obj[:2, 3]) < 0.26
    tag_plates = [p.world_T_top()[:2, 3] for p in scene.plates if p.kind == "tag"]
    for o in scene.occluders:  # nothing stands on a 4-inch tag plate
        reach = o.extents[0] if o.kind == "boulder" else o.extents[0] / 2
        assert min(np.linalg.norm(o.world_T_occ[:2, 3] - c) for c in tag_plates) > 0.085 * 1.41 + reach
    # drawn after everything else: the rest of the scene is the same without them
    bare = build_scene(
        np.random.default_rng([3, 1]), BASE_Y, texture_size=256, terrain_cells=80, n_rocks=20, occluders_per_handle=0
    )
    assert bare.occluders == ()
    assert [t.tag_id for t in bare.tags] == [t.tag_id for t in scene.tags]
    for a, b in zip(bare.objects, scene.objects):
        np.testing.assert_array_equal(a.world_T_obj, b.world_T_obj)
    for p, q in zip(bare.plates, scene.plates):
        np.testing.assert_array_equal(p.world_T_plate, q.world_T_plate)


@pytest.fixture(scope="module")
def seq(headless_gl, tmp_path_factory):
    from uwhandles.synth import generate

    return generate(tmp_path_factory.mktemp("occ") / "tiny", preset="tiny", frames=FRAMES, seed=SEED, quiet=True)


def _rows(seq) -> list[dict[str, str]]:
    with seq.visibility.open() as f:
        return [r for r in csv.DictReader(f) if int(r["px_count_all"]) > 0]


@pytest.mark.gl
def test_visible_fractions_span_the_range_with_masks(seq):
    rows = _rows(seq)
    fract = np.array([float(r["visib_fract"]) for r in rows])
    assert fract.min() < 0.3 and fract.max() == 1.0  # today's generator without occluders: all 1.0 but overlaps
    assert np.mean(fract < 0.9) >= 0.25 and np.mean(fract >= 0.999) >= 0.15, np.histogram(fract, bins=10)[0]
    for r in rows:  # the masks hold exactly the visible pixels the table counts, inside the visible box
        mask = cv2.imread(str(seq.masks / r["image"]), cv2.IMREAD_UNCHANGED)
        assert mask.shape == (512, 612) and mask.dtype == np.uint8
        own = mask == int(r["object_id"])
        assert int(own.sum()) == int(r["px_count_visib"])
        if own.any():
            ys, xs = np.nonzero(own)
            assert (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) == tuple(
                int(r[k]) for k in ("bbox_x", "bbox_y", "bbox_w", "bbox_h")
            )


@pytest.mark.gl
def test_ground_truth_export_carries_the_occlusion(seq, tmp_path):
    from pycocotools import mask as mask_util

    out = tmp_path / "gt.json"
    summary = seq.export_coco(out, min_visibility=0.2)
    coco = json.loads(out.read_text())
    by_key = {(r["image"].rsplit(".", 1)[0], int(r["object_id"])): r for r in _rows(seq)}
    images = {im["id"]: im["file_name"].rsplit(".", 1)[0] for im in coco["images"]}
    anns = coco["annotations"]
    assert summary.annotations == len(anns) == sum(1 for r in by_key.values() if int(r["px_count_visib"]) > 0)
    lowered = 0
    for a in anns:
        r = by_key[(images[a["image_id"]], a["instance_id"])]
        assert a["visib_fract"] == pytest.approx(float(r["visib_fract"]), abs=1e-6)
        assert a["area"] == int(r["px_count_visib"]) == int(mask_util.area(a["segmentation"]))
        assert a["bbox"] == [int(r[k]) for k in ("bbox_x", "bbox_y", "bbox_w", "bbox_h")]
        assert a["ignore"] == (a["visib_fract"] < 0.2)
        lowered += a["visib_fract"] < 0.9
    assert lowered >= 0.25 * len(anns)
    assert summary.ignored == sum(a["ignore"] for a in anns) > 0
    assert [a["id"] for a in anns] == list(range(1, len(anns) + 1))


@pytest.mark.gl
def test_cli_occluders_0_leaves_every_handle_in_view_unhidden(seq, tmp_path):
    """``uwhandles synth --occluders 0``: the same scene and path without panels, boulders and bars,
    so every annotation of seed 11 (its handles never hide each other) has ``visib_fract`` 1,
    where the default (the ``seq`` fixture, same seed and frames) hides some; the CLI's default is
    :data:`OCCLUDERS_PER_HANDLE`."""
    from uwhandles.cli import main
    from uwhandles.synth.generate import SynthResult

    bare_dir = tmp_path / "bare"
    args = ["synth", str(bare_dir), "--preset", "tiny", "--frames", str(FRAMES), "--seed", str(SEED), "-q"]
    assert main([*args, "--occluders", "0"]) == 0
    manifest = json.loads((bare_dir / "synth.json").read_text())
    assert manifest["settings"]["occluders_per_handle"] == 0
    assert (bare_dir / "ground_truth" / "camera_poses.csv").read_bytes() == seq.camera_poses.read_bytes()
    bare = SynthResult(bare_dir, replace(seq.settings, occluders_per_handle=0), FRAMES, False, 0.0, 0.0)
    bare.export_coco(tmp_path / "bare.json")
    anns = json.loads((tmp_path / "bare.json").read_text())["annotations"]
    assert len(anns) >= 40 and all(a["visib_fract"] == 1.0 for a in anns), sorted(a["visib_fract"] for a in anns)[:5]
    seq.export_coco(tmp_path / "default.json")
    occluded = json.loads((tmp_path / "default.json").read_text())["annotations"]
    assert sum(a["visib_fract"] < 1.0 for a in occluded) >= 0.25 * len(occluded)

    default_dir = tmp_path / "default"
    assert main(["synth", str(default_dir), "--frames", "1", "-q"]) == 0
    settings = json.loads((default_dir / "synth.json").read_text())["settings"]
    assert settings["occluders_per_handle"] == OCCLUDERS_PER_HANDLE > 0
