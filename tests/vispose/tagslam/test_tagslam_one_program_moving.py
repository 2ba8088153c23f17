"""Tag SLAM is one program (issue #26 §1), with TagSLAM's solve settings: the same observations of
a moving rig over a static map and a moving body (``cube``, hidden at every fifth stamp) through
the image-folder front-end (the config read as the tags file) and the bag front-end give the same
camera and body poses with the cube's fake odometry, with ``amnesia`` and with
``max_subgraph_error`` (one stamp with a tag's corners 2 px off thrown away by both)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import (
    CAMERA,
    T0_NS,
    TAGS_TS,
    camera_pose_yaml,
    camera_yaml,
    pose_yaml,
    rig_path,
    static_map_body,
    write_bag,
)

from vispose.tagslam.api import TagSlamOptions, solve_folder
from vispose.tagslam.config import load_tags_config
from vispose.tagslam.observations import make_observations
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix

N_STAMPS = 15
SHIFTED = 7  # the stamp whose tag 2 is seen 2 px too large
CUBE_T_31 = make_T(rotvec_to_matrix([0.0, 0.3, 0.0]), [0.18, 0.02, -0.03])

CUBE = (
    " - cube:\n     is_static: false\n     type: simple\n"
    "     fake_odom_translation_noise: 0.1\n     fake_odom_rotation_noise: 0.1\n"
    "     tags:\n       - id: 30\n         size: 0.1\n"
    + pose_yaml(9, "1.0e-4", "1.0e-4")
    + "       - id: 31\n         size: 0.1\n"
)


def _config(params: str = "", top: str = "") -> str:
    return (
        "tagslam_parameters:\n  pixel_noise: 1.0\n"
        + params
        + top
        + "default_body: map\nbodies:\n"
        + static_map_body("map", "1.0e-6", "1.0e-6")
        + " - rig:\n     is_static: false\n     type: simple\n"
        + CUBE
    )


VARIANTS = {
    "fake_odometry": _config(),
    "amnesia": _config(top="amnesia: true\n"),
    "max_subgraph_error": _config(params="  max_subgraph_error: 1.0\n"),
    # tag 2 in the map's ignore_tags: left out by both
    "ignore_tags": _config().replace(
        " - map:\n     is_static: true\n", " - map:\n     is_static: true\n     ignore_tags: [2]\n"
    ),
    # tags 1 and 3's first corners said 11 cm farther apart than they are (0.79 m; noise 1 mm): it moves the map
    "measurements": _config(
        top="distance_measurements:\n  - d1: {tag1: 1, tag2: 3, corner1: 0, corner2: 0, distance: 0.90, noise: 0.001}\n"
    ),
}

#: median position error (m) of the camera and the cube against the truth: amnesia forgets the
#: free tags 1-3 at each stamp, so each camera pose rests on tag 0 alone (20 cm at 1.6 m); the
#: measurement variant's distance is wrong on purpose
TOLERANCE = {"amnesia": 0.1, "measurements": 0.06}


def _cube_path(n: int) -> list[np.ndarray]:
    """map_T_cube: between the rig (z ~ 1.6) and the map's tags (z = 0), facing the rig."""
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        pos = [0.05 * np.cos(a), 0.04 * np.sin(a), 0.7 + 0.02 * np.sin(2 * a)]
        out.append(make_T(rotvec_to_matrix([0.1 * np.sin(a), 0.1 * np.cos(a), 0.2 * a]), pos))
    return out


def _detections(rng: np.random.Generator) -> list[list]:
    """Per stamp ``(tag, corners uv, cam_T_tag, size)`` of every tag seen whole (0.1 px noise)."""
    per_stamp = []
    for i, (map_T_cam, cube) in enumerate(zip(rig_path(N_STAMPS), _cube_path(N_STAMPS))):
        tags = dict(TAGS_TS)
        if i % 5 != 4:  # the cube out of sight at every fifth stamp
            tags.update({30: (cube, 0.1), 31: (cube @ CUBE_T_31, 0.1)})
        dets = []
        for t, (map_T_tag, size) in tags.items():
            s = size / 2
            corners = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]])  # TagSLAM's order
            cam_T_tag = invert_T(map_T_cam) @ map_T_tag
            uv, ok = CAMERA.project_valid((cam_T_tag[:3, :3] @ corners.T + cam_T_tag[:3, 3:4]).T)
            if np.all(ok) and np.all(CAMERA.in_image(uv, margin=-5)):
                uv = uv + rng.normal(0, 0.1, uv.shape)
                if (i, t) == (SHIFTED, 2):  # each corner 2 px away from the tag's centre: no pose explains it
                    out = uv - uv.mean(axis=0)
                    uv = uv + 2.0 * out / np.linalg.norm(out, axis=1, keepdims=True)
                dets.append((t, uv, cam_T_tag, size))
        per_stamp.append(dets)
    return per_stamp


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    folder = tmp_path_factory.mktemp("one_program_moving")
    (folder / "cameras.yaml").write_text(camera_yaml("cam0"))
    (folder / "camera_poses.yaml").write_text(camera_pose_yaml("cam0", "1.0e7"))  # the camera is the rig
    per_stamp = _detections(np.random.default_rng(11))
    assert sum(any(d[0] == 30 for d in dets) for dets in per_stamp) == N_STAMPS - N_STAMPS // 5
    write_bag(folder / "tag_detections.bag", "ros1", [(T0_NS + i * 100_000_000, 0, d) for i, d in enumerate(per_stamp)])
    return folder, per_stamp


def _folder(config: Path, per_stamp: list):
    """The folder front-end after detection: the ids its tags file sizes (``TagConfig.size_of``, the
    filter of ``api._observations``), then :func:`solve_folder`."""
    cfg = load_tags_config(config)
    rows = [(i, t, cfg.size_of(t), uv) for i, dets in enumerate(per_stamp) for t, uv, _, _ in dets]
    rows = [r for r in rows if r[2] is not None]
    obs, bad = make_observations(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.stack([r[3] for r in rows]),
        CAMERA,
    )
    assert bad == 0
    return solve_folder(obs, CAMERA, cfg, TagSlamOptions(), N_STAMPS).graph


def _max_diff(a: dict[int, np.ndarray], b: dict[int, np.ndarray]) -> tuple[float, float]:
    assert sorted(a) == sorted(b)
    dpos = max(float(np.linalg.norm(a[s][:3, 3] - b[s][:3, 3])) for s in a)
    dang = max(float(rotation_angle(a[s][:3, :3], b[s][:3, :3])) for s in a)
    return dpos, dang


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_both_front_ends_apply_the_same_solve_settings(scene, variant: str) -> None:
    folder, per_stamp = scene
    config = folder / f"{variant}.yaml"
    config.write_text(VARIANTS[variant])
    graph = _folder(config, per_stamp)
    run = run_tagslam_bag(
        config,
        folder / "cameras.yaml",
        folder / "camera_poses.yaml",
        folder / "tag_detections.bag",
        None,
        BagOptions(robust=True),  # the folder's loop: Huber, observations above 3 px rejected
    )
    bag_cam = {s: T @ run.result.state.rig_T_cam[0] for s, T in run.map_T_rig.items()}
    bag_cube = run.result.state.moving_poses(run.problem.moving.index("cube"))
    expect_thrown = [SHIFTED] if variant == "max_subgraph_error" else []
    assert graph.thrown == run.thrown == expect_thrown
    # the fake odometry poses the cube at the stamps it is hidden at (or thrown away) too, on both paths
    assert sorted(graph.world_T_body["cube"]) == list(range(N_STAMPS))
    # a real solve, not two copies of the same wrong answer: the camera and the cube where it is seen
    cam_truth, cube_truth = rig_path(N_STAMPS), _cube_path(N_STAMPS)
    kept = [s for s in range(N_STAMPS) if s not in expect_thrown]
    err = np.median([np.linalg.norm(graph.world_T_cam[s][:3, 3] - cam_truth[s][:3, 3]) for s in kept])
    seen = [s for s in kept if s % 5 != 4]
    cube_err = np.median([np.linalg.norm(graph.world_T_body["cube"][s][:3, 3] - cube_truth[s][:3, 3]) for s in seen])
    tolerance = TOLERANCE.get(variant, 0.03)
    assert err < tolerance and cube_err < tolerance, (err, cube_err)
    if variant == "ignore_tags":
        assert 2 not in graph.world_T_tag and 2 not in run.result.state.map_T_tag
    if variant == "measurements":  # the measurement is applied: the map moves
        plain = folder / "plain.yaml"
        plain.write_text(VARIANTS["fake_odometry"])
        assert _max_diff(_folder(plain, per_stamp).world_T_tag, graph.world_T_tag)[0] > 0.005
    for ours, theirs in ((graph.world_T_cam, bag_cam), (graph.world_T_body["cube"], bag_cube)):
        dpos, dang = _max_diff(ours, theirs)
        assert dpos < 1e-6 and dang < 1e-6, (variant, dpos, dang)


def test_the_folder_no_longer_lists_the_solve_settings_as_not_used(tmp_path: Path) -> None:
    path = tmp_path / "tags.yaml"
    text = _config(params="  max_subgraph_error: 1.0\n", top="amnesia: true\n")
    path.write_text(text.replace("     is_static: true\n", "     is_static: true\n     ignore_tags: [2]\n", 1))
    not_used = load_tags_config(path).not_used
    for key in (
        "amnesia",
        "tagslam_parameters.max_subgraph_error",
        "bodies.cube.fake_odom_translation_noise",
        "bodies.map.ignore_tags",
    ):
        assert key not in not_used, not_used
    assert "tagslam_parameters.pixel_noise" in not_used  # the folder's --pixel-noise: still said


def test_the_folder_drops_detections_above_the_bodies_max_hamming_distance(tmp_path: Path) -> None:
    """A body's max_hamming_distance (0 on the map) and the top-level one (1) as the bag front-end
    applies them (bodies.hamming_limit): the smaller of the two, counted as bit-error drops."""
    from vispose.tagslam.api import tagslam_hamming
    from vispose.tagslam.detect import RawDetection
    from vispose.tagslam.filters import FilterReport

    text = "max_hamming_distance: 1\n" + _config().replace(
        " - map:\n     is_static: true\n", " - map:\n     is_static: true\n     max_hamming_distance: 0\n"
    )
    path = tmp_path / "tags.yaml"
    path.write_text(text)
    cfg = load_tags_config(path)
    uv = np.zeros((4, 2))
    dets = [RawDetection(t, h, 50.0, uv) for t, h in ((0, 0), (0, 1), (30, 1), (30, 2))]
    report = FilterReport(kept=4)
    kept = tagslam_hamming(dets, cfg, report)
    assert [(d.tag_id, d.hamming) for d in kept] == [(0, 0), (30, 1)]
    assert report.hamming == 2 and report.kept == 2
    assert "bodies.map.max_hamming_distance" not in cfg.not_used and "max_hamming_distance" not in cfg.not_used
