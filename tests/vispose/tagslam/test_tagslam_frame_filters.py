"""TagSLAM's minimum_viewing_angle, minimum_tag_area and max_subgraph_error
(vispose/tagslam/frame_filters.py, amnesia.solve_tagslam): what is dropped, and that it is counted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CAMERA, CONFIG, write_bag, write_problem

from vispose.tagslam.frame_filters import (
    OBLIQUE,
    SMALL,
    FrameDrops,
    drop_oblique,
    drop_small,
    frames_above,
    viewing_angle_deg,
)
from vispose.tagslam.observations import make_observations
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.rig_graph import RigProblem, RigResult, RigState
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.transforms import make_T, rotvec_to_matrix


def _tilted(angles_deg: list[float], size: float = 0.2, z: float = 1.0):
    """One observation per tilt: a tag 1 m ahead, turned about its x axis by each angle."""
    uv = []
    for a in angles_deg:
        cam_T_tag = make_T(rotvec_to_matrix([np.radians(a), 0.0, 0.0]), [0.0, 0.0, z])
        pts = tag_corners_tag(size) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
        uv.append(CAMERA.project(pts))
    n = len(angles_deg)
    obs, bad = make_observations(np.arange(n), np.arange(n), np.full(n, size), np.array(uv), CAMERA)
    assert bad == 0
    return obs


def test_viewing_angle_is_the_angle_between_the_line_of_sight_and_the_tag_plane() -> None:
    obs = _tilted([0.0, 30.0, 60.0, 80.0])
    assert np.allclose(viewing_angle_deg(obs), [90.0, 60.0, 30.0, 10.0], atol=0.5)


def test_oblique_and_small_observations_are_dropped_and_counted() -> None:
    obs = _tilted([0.0, 70.0, 85.0])
    prob = RigProblem([obs], [CAMERA], {0: np.eye(4)}, {}, {}, {})
    drops = FrameDrops()
    kept = drop_oblique(prob, 12.0, ["cam0"], drops)
    assert len(kept.obs[0]) == 2 and list(kept.obs[0].tag) == [0, 1]
    assert drops.by_reason[OBLIQUE]["cam0"] == 1
    assert drop_oblique(prob, 0.0, ["cam0"], FrameDrops()) is prob  # 0: off
    # area: the head-on 0.2 m tag at 1 m spans 50 x 50 px at f 250
    small = drop_small(prob, 2000.0, ["cam0"], drops)
    assert list(small.obs[0].tag) == [0] and drops.by_reason[SMALL]["cam0"] == 2
    lines = drops.lines({OBLIQUE: 12.0, SMALL: 2000.0})
    assert lines == [
        "observations dropped seen below minimum_viewing_angle (12): 1 (cam0 1)",
        "observations dropped smaller than minimum_tag_area (2000): 2 (cam0 2)",
    ]


def test_frames_above_the_limit_use_gtsams_error_of_one_tag() -> None:
    """0.5 * sum of the 4 corners' squared pixel errors / pixel_noise^2: 5 px each is 50."""
    obs = _tilted([0.0, 0.0, 0.0])
    obs = type(obs)(np.array([0, 1, 2]), obs.tag, obs.size, obs.corners_uv, obs.ippe, obs.ippe_rms, obs.xy_norm)
    prob = RigProblem([obs], [CAMERA], {0: np.eye(4)}, {}, {}, {})
    res = RigResult(
        RigState({}, {}, {}, {}), [np.array([True, True, False])], [np.array([[5.0] * 4, [4.99] * 4, [9.0] * 4])]
    )
    stamps, keep = frames_above(prob, res, 50.0, 1.0)
    assert stamps == [0] and keep[0].tolist() == [False, True, True]  # stamp 2's observation is not used
    assert frames_above(prob, res, 50.0, 2.0)[0] == []
    assert frames_above(prob, res, float("inf"), 1.0)[0] == []


def test_config_reads_the_limits(tmp_path: Path) -> None:
    text = CONFIG.replace(
        "  pixel_noise: 1.0\n",
        "  pixel_noise: 1.0\n  max_subgraph_error: 50.0\n  minimum_tag_area: 100\n"
        "  subgraph_abs_prior_position_noise: 0.1\n  subgraph_abs_prior_rotation_noise: 0.2\n",
    )
    (tmp_path / "t.yaml").write_text(text + "max_hamming_distance: 1\n")
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    assert (cfg.max_subgraph_error, cfg.minimum_tag_area_px, cfg.subgraph_prior) == (50.0, 100.0, (0.1, 0.2))
    assert cfg.minimum_viewing_angle_deg == 12.0 and cfg.max_hamming_global == 1
    assert not any(k.startswith("tagslam_parameters.m") or "subgraph" in k for k in cfg.ignored)
    (tmp_path / "d.yaml").write_text(CONFIG)
    d = load_tagslam_config(tmp_path / "d.yaml")
    assert d.max_subgraph_error == 50.0 and d.max_hamming_global == 100  # TagSLAM's defaults
    assert d.minimum_viewing_angle_deg == 12.0  # CONFIG gives it; absent: 20


@pytest.mark.slow
def test_a_broken_frame_is_thrown_away_and_counted(tmp_path: Path) -> None:
    """One corner of every tag at stamp 4 moved 25 px (a frame no rigid tag fits): with
    max_subgraph_error 50 (also TagSLAM's default) it is thrown away, counted in the summary, the
    other stamps posed; with a limit of 1e9 it is posed. (ambiguity_angle_threshold off: its broken
    tags are also at risk of flipping, vispose/tagslam/flip_risk.py, and would pose nothing.)"""
    config = CONFIG.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  ambiguity_angle_threshold: 0\n")
    truth = write_problem(tmp_path, n_stamps=8)
    bad_ns = truth["stamps"][4]
    messages = []
    for ns, c, dets in truth["messages"]:
        if ns == bad_ns:
            dets = [(t, uv + np.array([[25.0, 0.0], [0, 0], [0, 0], [0, 0]]), T_, s) for t, uv, T_, s in dets]
        messages.append((ns, c, dets))
    (tmp_path / "tag_detections.bag").unlink()
    write_bag(tmp_path / "tag_detections.bag", "ros1", messages)
    files = [tmp_path / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    (tmp_path / "tagslam.yaml").write_text(
        config.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  max_subgraph_error: 50.0\n")
    )
    run = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert 4 not in run.map_T_rig and len(run.map_T_rig) == 7
    line = next(n for n in run.notes if n.startswith("observations dropped in frames above max_subgraph_error (50)"))
    assert line.endswith("; 1 stamps thrown away")
    assert "max_subgraph_error" not in " ".join(run.config.ignored)
    (tmp_path / "tagslam.yaml").write_text(config)  # no max_subgraph_error: TagSLAM's default, 50
    default = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert 4 not in default.map_T_rig
    loose = config.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  max_subgraph_error: 1000000000.0\n")
    (tmp_path / "tagslam.yaml").write_text(loose)
    plain = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert 4 in plain.map_T_rig and not any("max_subgraph_error" in n for n in plain.notes)


def test_a_camera_the_filters_leave_without_observations_is_an_error(tmp_path: Path) -> None:
    from vispose.errors import VisposeError
    from vispose.tagslam.frame_filters import prefilter

    (tmp_path / "t.yaml").write_text(
        CONFIG.replace("  minimum_viewing_angle: 12.0\n", "  minimum_viewing_angle: 80.0\n")
    )
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    prob = RigProblem([_tilted([0.0]), _tilted([30.0, 45.0])], [CAMERA, CAMERA], {0: np.eye(4)}, {1: None}, {}, {})
    with pytest.raises(VisposeError, match=r"none of camera cam1's 2 tag observations is used: 2 seen below"):
        prefilter(prob, cfg, ["cam0", "cam1"], FrameDrops())
    kept = prefilter(replace_obs(prob, [prob.obs[0], prob.obs[0]]), cfg, ["cam0", "cam1"], FrameDrops())
    assert [len(o) for o in kept.obs] == [1, 1]


def replace_obs(prob: RigProblem, obs: list) -> RigProblem:
    from dataclasses import replace

    return replace(prob, obs=obs)


def test_bodies_with_no_tag_observed_are_named(tmp_path: Path) -> None:
    from vispose.tagslam.frame_filters import unseen_bodies

    (tmp_path / "t.yaml").write_text(CONFIG)
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    obs = _tilted([0.0, 10.0])  # ids 0 (room's) and 1 (no body lists it: the default body, room)
    prob = RigProblem([obs], [CAMERA], {0: np.eye(4)}, {}, {}, {})
    assert unseen_bodies(cfg, prob) == ["board"]
    board = type(obs)(obs.frame, np.array([10, 11]), obs.size, obs.corners_uv, obs.ippe, obs.ippe_rms, obs.xy_norm)
    assert unseen_bodies(cfg, replace_obs(prob, [board])) == ["room"]
