"""One good frame maps every tag it sees (a small anchor and a rigid map of nine, or TagSLAM's own
five-tag line), and what is not placed, or an anchor that is never seen, is said clearly."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import tagslam_fixtures as F
from paths import REALDATA

from vispose.errors import VisposeError
from vispose.tagslam.api import TagSlamOptions, _never_placed, run_tagslam

TEST_16 = REALDATA / "tagslam_test" / "test_16"


@pytest.fixture(scope="module")
def nine(tmp_path_factory):
    """One frame: nine 12 cm tags of a grid and a 5 cm anchor beside them (its pose alone is
    ambiguous: a single small tag)."""
    root = tmp_path_factory.mktemp("nine")
    cam = F.small_camera(0.3)
    grid = F.tag_grid(list(range(1, 10)), 0.12, 0.2, 3, seed=1)
    anchor = F.floor_tag(0, 0.05, 0.33, 0.0, 0.4)
    T = [F.look_at(np.array([0.05, -0.45, 0.6]), np.array([0.05, 0.0, 0.0]))]
    gt = F.write_sequence(root, cam, T, [*grid, anchor], anchor_id=0, default_size=0.12)
    return root, cam, gt


def test_one_frame_maps_all_ten_tags(nine):
    root, cam, gt = nine
    res = run_tagslam(root / "images", cam, root / "tags.yaml", None, TagSlamOptions())
    assert sorted(res.world_T_tag) == list(range(10))
    for t, T in res.world_T_tag.items():
        assert np.linalg.norm(T[:3, 3] - gt["tags"][t].world_T_tag[:3, 3]) < 0.01
    assert not res.quality[0].flag and not res.quality[0].ambiguous
    assert "unconstrained" not in res.summary() and "never placed" not in res.summary()


def test_anchor_dropped_by_a_filter_is_named(nine):
    root, cam, _ = nine
    # the 5 cm anchor is ~ 20 x 20 px, the grid's tags ~ 45 x 45 px
    with pytest.raises(VisposeError, match="the anchor tag 0 is never seen") as exc:
        run_tagslam(root / "images", cam, root / "tags.yaml", None, TagSlamOptions(min_tag_area_px=900.0))
    msg = str(exc.value)
    assert "its detections were dropped: 1 smaller than --min-tag-area (--min-tag-area)" in msg
    assert "tags seen: 1, 2, 3" in msg


def test_never_placed_is_told_apart():
    obs = SimpleNamespace(frame=np.array([0, 0, 1, 2]), tag=np.array([5, 6, 6, 7]))
    init = SimpleNamespace(frames={0: SimpleNamespace(ambiguous=True), 1: SimpleNamespace(ambiguous=False)})
    graph = SimpleNamespace(world_T_tag={}, body_T_tag={})
    # 5: only in ambiguous frame 0; 6: also in the good frame 1; 7: only in frame 2, never posed
    assert _never_placed(obs, init, graph) == [5, 7]


@pytest.mark.skipif(not TEST_16.is_dir(), reason="shared real data absent")
def test_single_real_frames_map_every_tag(tmp_path):
    """TagSLAM's test_16 (real MIT-detector corners, radtan camera, five tags in a line, tag 2
    known): each single frame seeing all five maps all five, within 1 cm of TagSLAM's estimate
    from all 297 frames (before the softer-ties retry: the anchor only, four "unconstrained")."""
    from vispose.camera.files import load_camera
    from vispose.tagslam.bag import load_bag_detections, load_bag_tf
    from vispose.tagslam.config import load_tags_config
    from vispose.tagslam.detect import RawDetection
    from vispose.tagslam.graph import solve_graph
    from vispose.tagslam.init import initialize
    from vispose.tagslam.observations import build_observations

    cam = load_camera(TEST_16 / "cameras.yaml")
    cfg = load_tags_config(TEST_16 / "tagslam.yaml")
    bag = load_bag_detections(TEST_16 / "tag_detections.bag.bz2", ["/detector/tags"], ["cam0"])
    tf = load_bag_tf(TEST_16 / "reference.bag.bz2")
    stamps, counts = np.unique(bag.stamp_ns, return_counts=True)
    full = stamps[counts == 5]
    known = {t: k.world_T_tag for t, k in cfg.known.items()}
    noise = {t: (k.world_T_tag, k.position_noise, k.rotation_noise) for t, k in cfg.known.items()}
    for stamp in full[:: max(1, len(full) // 4)][:4]:
        m = bag.stamp_ns == stamp
        dets = [
            RawDetection(int(t), int(h), 50.0, c - 0.5)
            for t, h, c in zip(bag.tag[m], bag.hamming[m], bag.corners_uv[m])
        ]
        obs, _ = build_observations([dets], {int(t): float(cfg.size_of(int(t))) for t in bag.tag[m]}, cam)
        init = initialize(obs, known, cam)
        graph = solve_graph(obs, cam, init.world_T_cam, init.world_T_tag, noise)
        assert sorted(graph.world_T_tag) == [0, 1, 2, 3, 4] and not graph.unconstrained
        for t, T in graph.world_T_tag.items():
            ref = tf[("map", "lab")] @ tf[("lab", f"tag_{t}")]
            assert np.linalg.norm(T[:3, 3] - ref[:3, 3]) < 0.01


def test_tags_file_settings_not_used_are_said(nine):
    """A TagSLAM tags file's settings the image-folder front-end does not apply (TagConfig.not_used,
    from vispose.tagslam.config) are listed on its summary, not dropped in silence."""
    from dataclasses import replace

    from vispose.tagslam.config import load_tags_config

    root, cam, _ = nine
    cfg = replace(load_tags_config(root / "tags.yaml"), not_used=("amnesia", "bodies.rig.odom_topic"))
    summary = run_tagslam(root / "images", cam, cfg, None, TagSlamOptions()).summary()
    want = "tags file settings not used by the image-folder front-end (the bag front-end's): amnesia, bodies.rig.odom_topic"
    assert want in summary.splitlines()
    plain = run_tagslam(root / "images", cam, root / "tags.yaml", None, TagSlamOptions()).summary()
    assert "not used by the image-folder" not in plain
