"""TagSLAM's minimum_viewing_angle, minimum_tag_area and max_subgraph_error
(vispose/tagslam/frame_filters.py, flip_risk.py, amnesia.solve_tagslam): what is dropped or only
kept from initialisation, that it is counted, and that both front-ends apply the same filters."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import (
    CAMERA,
    CONFIG,
    T0_NS,
    TAGS_TS,
    camera_detections,
    camera_pose_yaml,
    camera_yaml,
    rig_path,
    static_map_body,
    write_bag,
    write_problem,
)

from vispose.tagslam.api import TagSlamOptions, solve_folder
from vispose.tagslam.config import load_tags_config
from vispose.tagslam.flip_risk import init_observations
from vispose.tagslam.frame_filters import (
    SMALL,
    FrameDrops,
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


def test_oblique_observations_offer_no_pose_yet_stay_and_small_ones_are_dropped(tmp_path: Path) -> None:
    """minimum_viewing_angle (TagSLAM's pose_from_4: no valid pose) withholds the observation's
    IPPE poses from initialisation and keeps it for the solve; minimum_tag_area drops it."""
    obs = _tilted([0.0, 70.0, 85.0])
    (tmp_path / "t.yaml").write_text(
        CONFIG.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  ambiguity_angle_threshold: 0\n")
    )
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    (seen,), lines = init_observations([obs], cfg, ["cam0"])
    assert len(seen) == 3 and np.array_equal(seen.corners_uv, obs.corners_uv)  # nothing dropped
    assert np.isinf(seen.ippe_rms[2]).all() and np.array_equal(seen.ippe_rms[:2], obs.ippe_rms[:2])
    assert lines == [
        "observations not used to initialise a pose (seen below minimum_viewing_angle 12 deg, as TagSLAM): 1 (cam0 1);"
        " they join the solve where other observations pose their stamp and tag"
    ]
    off = replace(cfg, minimum_viewing_angle_deg=0.0)
    assert init_observations([obs], off, ["cam0"]) == ([obs], [])  # 0: off
    # area: the head-on 0.2 m tag at 1 m spans 50 x 50 px at f 250
    drops = FrameDrops()
    prob = RigProblem([obs], [CAMERA], {0: np.eye(4)}, {}, {}, {})
    small = drop_small(prob, 2000.0, ["cam0"], drops)
    assert list(small.obs[0].tag) == [0] and drops.by_reason[SMALL]["cam0"] == 2
    assert drops.lines({SMALL: 2000.0}) == ["observations dropped smaller than minimum_tag_area (2000): 2 (cam0 2)"]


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
    # an observation withheld from initialisation is not judged (TagSLAM's subgraph leaves it out)
    assert frames_above(prob, res, 50.0, 1.0, [np.array([True, False, False])])[0] == []
    assert frames_above(prob, res, 50.0, 1.0, [np.array([False, True, True])])[0] == [0]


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
    run = run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions(covariances=False))
    assert 4 not in run.map_T_rig and len(run.map_T_rig) == 7
    line = next(n for n in run.notes if n.startswith("observations dropped in frames above max_subgraph_error (50)"))
    assert line.endswith("; 1 stamps thrown away")
    assert "no tag in any camera" not in run.summary()  # its tags were seen: the drop line says why
    assert "max_subgraph_error" not in " ".join(run.config.ignored)
    (tmp_path / "tagslam.yaml").write_text(config)  # no max_subgraph_error: TagSLAM's default, 50
    default = run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions(covariances=False))
    assert 4 not in default.map_T_rig
    loose = config.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  max_subgraph_error: 1000000000.0\n")
    (tmp_path / "tagslam.yaml").write_text(loose)
    plain = run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions(covariances=False))
    assert 4 in plain.map_T_rig and not any("max_subgraph_error" in n for n in plain.notes)


def test_a_camera_the_filters_leave_without_observations_is_an_error(tmp_path: Path) -> None:
    from vispose.errors import VisposeError
    from vispose.tagslam.frame_filters import prefilter

    (tmp_path / "t.yaml").write_text(
        CONFIG.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  minimum_tag_area: 2000\n")
    )
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    obs = [_tilted([0.0]), _tilted([70.0, 75.0])]  # cam1's tags span less than 2000 px^2
    with pytest.raises(VisposeError, match=r"none of camera cam1's 2 tag observations is used: 2 smaller than"):
        prefilter(obs, cfg, ["cam0", "cam1"], FrameDrops())
    assert [len(o) for o in prefilter([obs[0], obs[0]], cfg, ["cam0", "cam1"], FrameDrops())] == [1, 1]
    # seen obliquely is not a drop: a camera seeing only that way is kept (unused if nothing poses it)
    steep = replace(cfg, minimum_tag_area_px=0.0, minimum_viewing_angle_deg=80.0)
    assert [len(o) for o in prefilter(obs, steep, ["cam0", "cam1"], FrameDrops())] == [1, 2]


def replace_obs(prob: RigProblem, obs: list) -> RigProblem:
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


#: the map body of tests/vispose/tagslam/test_tagslam_one_program.py (tag 0 placed, 1-3 free) and a
#: moving camera that is the rig; ambiguity_angle_threshold off: minimum_viewing_angle alone
ONE_CAMERA = (
    "tagslam_parameters:\n  pixel_noise: 1.0\n  ambiguity_angle_threshold: 0\n  minimum_viewing_angle: ANGLE\n"
    "default_body: map\nbodies:\n"
    + static_map_body("map", "1.0e-6", "1.0e-6")
    + " - rig:\n     is_static: false\n     type: simple\n"
)
ONLY_OBLIQUE = 7  # at this stamp only tag 1 is kept, seen at 43 deg


def _oblique_scene(folder: Path, angle: float) -> list:
    """16 stamps of the one camera over tags 0-3 (0.1 px), stamp 7 seeing tag 1 alone at 43 deg;
    viewing angles 43-80 deg (tags 1 and 2 below 50 at 11 stamps): the bag's files in ``folder``."""
    files = (("tagslam.yaml", ONE_CAMERA.replace("ANGLE", str(angle))), ("cameras.yaml", camera_yaml("cam0")))
    for name, text in files + (("camera_poses.yaml", camera_pose_yaml("cam0", "1.0e7")),):
        (folder / name).write_text(text)
    rng = np.random.default_rng(5)
    per_stamp = [[d for d in camera_detections(T, rng, 0.1) if d[0] in TAGS_TS] for T in rig_path(16)]
    per_stamp[ONLY_OBLIQUE] = [d for d in per_stamp[ONLY_OBLIQUE] if d[0] == 1]
    write_bag(folder / "tag_detections.bag", "ros1", [(T0_NS + i * 100_000_000, 0, d) for i, d in enumerate(per_stamp)])
    return per_stamp


def _both_front_ends(folder: Path, per_stamp: list) -> tuple:
    rows = [(i, t, size, uv) for i, dets in enumerate(per_stamp) for t, uv, _, size in dets]
    obs, _ = make_observations(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.stack([r[3] for r in rows]),
        CAMERA,
    )
    solved = solve_folder(obs, CAMERA, load_tags_config(folder / "tagslam.yaml"), TagSlamOptions())
    files = [folder / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    run = run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions(robust=True, covariances=False))
    return solved, run


@pytest.mark.slow
def test_both_front_ends_keep_oblique_observations_from_initialisation_only(tmp_path: Path) -> None:
    """minimum_viewing_angle 50: the 11 observations below it initialise nothing, yet those at
    stamps other observations pose are used in both front-ends (a drop, as before, leaves them
    out); stamp 7, seen only below it, gets no pose; both give the same poses. At 0 it is posed."""
    per_stamp = _oblique_scene(tmp_path, 50.0)
    solved, run = _both_front_ends(tmp_path, per_stamp)
    bag_T = {s: T @ run.result.state.rig_T_cam[0] for s, T in run.map_T_rig.items()}
    expect = [s for s in range(16) if s != ONLY_OBLIQUE]
    assert sorted(solved.graph.world_T_cam) == sorted(bag_T) == expect
    dpos = max(float(np.linalg.norm(solved.graph.world_T_cam[s][:3, 3] - bag_T[s][:3, 3])) for s in expect)
    assert dpos < 1e-6, dpos
    oblique = viewing_angle_deg(solved.obs) < 50.0
    assert int(oblique.sum()) == 11 and len(solved.obs) == 61  # nothing dropped
    at_posed = oblique & (solved.obs.frame != ONLY_OBLIQUE)
    assert solved.graph.used[at_posed].all() and not solved.graph.used[solved.obs.frame == ONLY_OBLIQUE].any()
    bag_obs, bag_used = run.problem.obs[0], run.result.used[0]
    bag_oblique = viewing_angle_deg(bag_obs) < 50.0
    assert bag_used[bag_oblique & (bag_obs.frame != ONLY_OBLIQUE)].sum() == 10
    assert not bag_used[bag_obs.frame == ONLY_OBLIQUE].any()
    line = (
        "observations not used to initialise a pose (seen below minimum_viewing_angle 50 deg, as TagSLAM): 11 ({});"
        " they join the solve where other observations pose their stamp and tag"
    )
    assert line.format("cam0 11") in run.notes and solved.filter_lines == [line.format("camera 11")]
    assert sum(run.unused[0].values()) == 1  # stamp 7's one observation, on the summary's unused line
    (tmp_path / "tagslam.yaml").write_text(ONE_CAMERA.replace("ANGLE", "0.0"))
    solved0, run0 = _both_front_ends(tmp_path, per_stamp)
    assert ONLY_OBLIQUE in solved0.graph.world_T_cam and ONLY_OBLIQUE in run0.map_T_rig
    assert solved0.filter_lines == [] and not any("initialise" in n for n in run0.notes)


def test_a_moving_body_at_a_thrown_stamp_is_said_so() -> None:
    """A stamp thrown away above max_subgraph_error leaves its observations out of the problem:
    a moving body not posed there is named with that reason, not 'none of its tags seen'."""
    from vispose.tagslam.bodies import DropReport
    from vispose.tagslam.rig_api import BagRunResult

    obs = _tilted([0.0, 0.0])  # frames 0, 1
    obs = type(obs)(obs.frame, np.array([10, 10]), obs.size, obs.corners_uv, obs.ippe, obs.ippe_rms, obs.xy_norm)
    prob = RigProblem([obs], [CAMERA], {0: np.eye(4)}, {}, {}, {}, moving=["wand"], moving_tag={10: (0, None)})
    state = RigState({0: np.eye(4), 1: np.eye(4)}, {}, {}, {0: np.eye(4)}, {}, {(0, 0): np.eye(4), (0, 1): np.eye(4)})
    res = RigResult(state, [np.ones(2, dtype=bool)], [np.zeros((2, 4))])
    run = BagRunResult(None, [], {}, "rig", [], np.arange(3), prob, res, DropReport(), {})  # type: ignore[arg-type]
    assert run.moving_lines() == ["moving body wand: posed at 2 of 3 stamps, 1 not posed: none of its tags seen"]
    run.thrown = [2]
    assert run.moving_lines() == [
        "moving body wand: posed at 2 of 3 stamps, 1 not posed: the stamp thrown away above max_subgraph_error"
    ]


def test_the_image_folder_run_says_what_the_filters_withheld(tmp_path: Path) -> None:
    """run_tagslam with a TagSLAM config's filters (TagConfig.tagslam): two rendered frames of ten
    floor tags, viewing angles 36-76 deg; at minimum_viewing_angle 55 the 7 of frame 0 below it
    are said on the summary and still used (frame 0 posed by its other three)."""
    import tagslam_fixtures as F

    from vispose.tagslam.api import run_tagslam

    cam = F.small_camera(0.3)
    tags = [*F.tag_grid(list(range(1, 10)), 0.12, 0.2, 3, seed=1), F.floor_tag(0, 0.05, 0.33, 0.0, 0.4)]
    at = np.array([0.05, 0.0, 0.0])
    T = [F.look_at(np.array([0.05, -0.45, 0.6]), at), F.look_at(np.array([0.0, -0.1, 0.7]), at)]
    F.write_sequence(tmp_path, cam, T, tags, anchor_id=0, default_size=0.12)
    (tmp_path / "t.yaml").write_text(CONFIG)
    ts = replace(load_tagslam_config(tmp_path / "t.yaml"), minimum_viewing_angle_deg=55.0, ambiguity=(0.0, 0.3))
    cfg = replace(load_tags_config(tmp_path / "tags.yaml"), tagslam=ts)
    res = run_tagslam(tmp_path / "images", cam, cfg, None, TagSlamOptions())
    oblique = viewing_angle_deg(res.observations) < 55.0
    assert int(oblique.sum()) == 7 and set(res.observations.frame[oblique].tolist()) == {0}
    lines = res.summary().splitlines()
    assert (
        "observations not used to initialise a pose (seen below minimum_viewing_angle 55 deg, as TagSLAM): 7"
        " (camera 7); they join the solve where other observations pose their stamp and tag"
    ) in lines
    assert res.graph.used.all() and len(res.world_T_cam) == 2


@pytest.mark.parametrize("amnesia", [False, True])
def test_every_stamp_thrown_away_is_an_error_naming_the_count(tmp_path: Path, amnesia: bool) -> None:
    """A limit no stamp meets (every stamp's subgraph error above it, batch and amnesia): one
    error naming the count and the key, not a crash in the covariances or a 'nan' RMS."""
    from vispose.errors import VisposeError

    config = CONFIG.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  max_subgraph_error: 1.0e-12\n")
    write_problem(tmp_path, n_stamps=4)
    (tmp_path / "tagslam.yaml").write_text(("amnesia: true\n" if amnesia else "") + config)
    files = [tmp_path / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    with pytest.raises(VisposeError, match=r"every stamp with tags \(4\) was thrown away above max_subgraph_error"):
        run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions())


def test_a_camera_the_solve_cannot_fit_is_warned_about(tmp_path: Path) -> None:
    """Both extrinsics fixed, cam1's turned 0.5 rad off the truth and max_subgraph_error lifted:
    the corners cannot be fitted (RMS ~22 px); the summary warns per camera that its poses are
    not to be trusted (the RMS line alone would not say so); a good run has no warning."""
    truth_files = write_problem(tmp_path, n_stamps=6)
    assert truth_files
    files = [tmp_path / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    good = run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions(covariances=False))
    assert "warning: camera" not in good.summary()
    poses = files[2].read_text()
    files[2].write_text(
        poses
        + poses.replace("cam0:", "cam1:").replace("rotation: {x: 0, y: 0, z: 0}", "rotation: {x: 0, y: 0.5, z: 0}")
    )
    files[0].write_text(
        files[0].read_text().replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  max_subgraph_error: 1.0e12\n")
    )
    bad = run_tagslam_bag(files[0], files[1], files[2], files[3], None, BagOptions(covariances=False))
    warned = [ln for ln in bad.summary().splitlines() if ln.startswith("warning: camera")]
    assert any("cam1's corner RMS" in ln and "not to be trusted" in ln for ln in warned), bad.summary()
