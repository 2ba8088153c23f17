"""tags.yaml, TagSLAM bodies and saved tag maps."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from vispose.errors import VisposeError
from vispose.tagslam.config import load_tags_config
from vispose.tagslam.outputs import tag_map_document
from vispose.tagslam.tag_model import TAGSLAM_R_APRILTAG
from vispose.transforms import T_to_pose7, make_T, rotation_angle, rotvec_to_matrix


def _write(tmp_path, data, name="tags.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def test_our_format(tmp_path):
    pose = [0.1, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0]
    p = _write(
        tmp_path,
        {
            "default_tag_size": 0.1016,
            "tag_family": "tag36h11",
            "tag_sizes": {10: 0.0508},
            "anchor": {"id": 0, "pose": [0, 0, 0, 1, 0, 0, 0]},
            "known_tags": {3: {"pose": pose, "position_noise": 0.002, "rotation_noise": [0.01, 0.02, 0.03]}},
            "unknown_tags": "ignore",
        },
    )
    cfg = load_tags_config(p)
    assert cfg.anchor_id == 0 and set(cfg.known) == {0, 3}
    assert cfg.size_of(10) == 0.0508 and cfg.size_of(3) == 0.1016 and cfg.size_of(0) == 0.1016
    assert cfg.size_of(77) is None  # ignored
    np.testing.assert_allclose(cfg.known[3].world_T_tag[:3, 3], [0.1, 0.2, 0.0])
    np.testing.assert_allclose(cfg.known[3].rotation_noise, [0.01, 0.02, 0.03])
    assert cfg.known[0].position_noise.max() < 1e-5


def test_unknown_default_size(tmp_path):
    cfg = load_tags_config(_write(tmp_path, {"default_tag_size": 0.2, "anchor": {"id": 5}}))
    assert cfg.size_of(123) == 0.2
    np.testing.assert_allclose(cfg.known[5].world_T_tag, np.eye(4))


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"default_tag_size": 0.1}, "anchor"),
        ({"default_tag_size": -0.1, "anchor": {"id": 0}}, "default_tag_size"),
        ({"default_tag_size": 0.1, "anchor": {"id": 0}, "colour": 1}, "colour"),
        ({"default_tag_size": 0.1, "anchor": {"pose": [0] * 7}}, "anchor.id"),
        ({"default_tag_size": 0.1, "anchor": {"id": 0, "pose": [0, 0, 0, 0, 0, 0, 0]}}, "anchor.pose"),
        ({"default_tag_size": 0.1, "anchor": {"id": 0}, "tag_family": "tag99h1"}, "tag_family"),
        ({"default_tag_size": 0.1, "anchor": {"id": 0}, "unknown_tags": "guess"}, "unknown_tags"),
        ({"anchor": {"id": 0}}, "default_tag_size"),
        ({"default_tag_size": 0.1, "anchor": {"id": "x"}}, "anchor.id"),
    ],
)
def test_bad_tags_files(tmp_path, data, key):
    p = _write(tmp_path, data)
    with pytest.raises(VisposeError) as exc:
        load_tags_config(p)
    assert exc.value.key == key and exc.value.path == str(p)


def test_malformed_yaml_names_line(tmp_path):
    p = _write(tmp_path, "default_tag_size: 0.1\nanchor: {id: 0\n")
    with pytest.raises(VisposeError) as exc:
        load_tags_config(p)
    assert exc.value.line is not None


def _tagslam_pose(T):
    from vispose.transforms import matrix_to_rotvec

    xyz = lambda v: {a: float(x) for a, x in zip("xyz", v)}  # noqa: E731
    return {
        "position": xyz(T[:3, 3]),
        "rotation": xyz(matrix_to_rotvec(T[:3, :3])),
        "position_noise": xyz([1e-4] * 3),
        "rotation_noise": xyz([1e-4] * 3),
    }


def test_tagslam_bodies_layout(tmp_path):
    world_T_body = make_T(rotvec_to_matrix([0, 0, 0.5]), [1.0, 0.0, 0.0])
    body_T_tag = make_T(rotvec_to_matrix([0.1, 0.0, 0.0]), [0.2, 0.1, 0.0])  # TagSLAM tag frame
    doc = {
        "tagslam_parameters": {"pixel_noise": 1.0},
        "bodies": [
            {
                "lab": {
                    "is_static": True,
                    "type": "simple",
                    "default_tag_size": 0.16,
                    "pose": _tagslam_pose(world_T_body),
                    "tags": [{"id": 4, "size": 0.12, "pose": _tagslam_pose(body_T_tag)}, {"id": 5}],
                }
            },
            {"rig": {"is_static": False, "type": "simple"}},
        ],
    }
    cfg = load_tags_config(_write(tmp_path, doc, "tagslam.yaml"))
    assert set(cfg.known) == {4} and cfg.size_of(4) == 0.12 and cfg.size_of(5) == 0.16 and cfg.size_of(9) == 0.16
    flip = make_T(TAGSLAM_R_APRILTAG, np.zeros(3))
    np.testing.assert_allclose(cfg.known[4].world_T_tag, world_T_body @ body_T_tag @ flip, atol=1e-12)


def test_tagslam_settings_the_folder_does_not_apply_are_listed(tmp_path):
    """The bag's odometry and the like of a TagSLAM tags file are
    the bag front-end's: listed in ``not_used`` (said on the folder summary); the bodies and tags,
    amnesia, fake odometry (the bag path's solve, vispose.tagslam.graph.FolderConfig),
    ignore_tags (TagConfig.size_of) and max_hamming_distance (api.tagslam_hamming) are not."""
    lab = {
        "is_static": True,
        "type": "simple",
        "default_tag_size": 0.16,
        "max_hamming_distance": 1,
        "pose": _tagslam_pose(np.eye(4)),
        "tags": [{"id": 5, "pose": _tagslam_pose(np.eye(4))}],
    }
    rig = {"is_static": False, "type": "simple", "odom_topic": "/odom", "fake_odom_rotation_noise": 0.1}
    doc = {"tagslam_parameters": {"pixel_noise": 1.0}, "amnesia": True, "bodies": [{"lab": lab}, {"rig": rig}]}
    cfg = load_tags_config(_write(tmp_path, doc, "tagslam.yaml"))
    assert sorted(cfg.not_used) == [
        "bodies.rig.odom_topic",
        "tagslam_parameters.pixel_noise",
    ]
    plain = {"default_tag_size": 0.1, "tag_family": "tag36h11", "anchor": {"id": 0}}
    ours = load_tags_config(_write(tmp_path, plain, "tags.yaml"))
    assert ours.not_used == ()


def test_tagslam_board_body_is_read_as_the_bag_path_reads_it(tmp_path):
    """A board (TagSLAM's one reader, as for a bag): its tags are sized and, the board having a
    pose, known where the board's layout puts them; a board body without a board is refused."""
    world_T_body = make_T(rotvec_to_matrix([0.0, 0.0, 0.4]), [0.5, -0.2, 0.0])
    board = {"tag_start_id": 10, "tag_size": 0.1, "tag_spacing": 0.5, "tag_rows": 1, "tag_columns": 2}
    board |= {"tag_position_noise": 0.001, "tag_rotation_noise": 0.002}
    body = {"is_static": True, "type": "board", "pose": _tagslam_pose(world_T_body), "board": board}
    cfg = load_tags_config(_write(tmp_path, {"bodies": [{"board": body}]}, "tagslam.yaml"))
    assert set(cfg.known) == {10, 11} and cfg.size_of(11) == 0.1 and cfg.size_of(12) is None
    flip = make_T(TAGSLAM_R_APRILTAG, np.zeros(3))
    centre = make_T(np.eye(3), [0.15, 0.0, 0.0])  # one tag size and a half apart, TagSLAM's tag frame
    np.testing.assert_allclose(cfg.known[11].world_T_tag, world_T_body @ centre @ flip, atol=1e-12)
    assert cfg.known[11].position_noise[0] > 0.001  # the board's and the body's sigmas combined
    del body["board"]
    with pytest.raises(VisposeError) as exc:
        load_tags_config(_write(tmp_path, {"bodies": [{"board": body}]}, "tagslam.yaml"))
    assert "board" in str(exc.value)


def test_saved_tag_map_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    tags = {t: make_T(rotvec_to_matrix(rng.normal(0, 1, 3)), rng.normal(0, 1, 3)) for t in (0, 7, 12)}
    cov = {t: np.diag([1e-4, 2e-4, 3e-4, 1e-6, 4e-6, 9e-6]) for t in tags}
    doc = tag_map_document(tags, {0: 0.1, 7: 0.05, 12: 0.1}, cov)
    saved = tmp_path / "poses.yaml"
    saved.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_tags_config(saved)
    assert set(cfg.known) == {0, 7, 12} and cfg.size_of(7) == 0.05
    for t, T in tags.items():
        np.testing.assert_allclose(cfg.known[t].world_T_tag[:3, 3], T[:3, 3], atol=1e-8)
        assert rotation_angle(cfg.known[t].world_T_tag[:3, :3], T[:3, :3]) < 1e-7
    np.testing.assert_allclose(cfg.known[7].position_noise, [1e-3, 2e-3, 3e-3], rtol=1e-6)
    # used as tag_map by a tags.yaml: the anchor stays, the map's tags become known
    ours = _write(
        tmp_path,
        {
            "default_tag_size": 0.1,
            "anchor": {"id": 0, "pose": [float(v) for v in T_to_pose7(tags[0])]},
            "tag_map": "poses.yaml",
        },
    )
    merged = load_tags_config(ours)
    assert set(merged.known) == {0, 7, 12} and merged.known[0].position_noise.max() < 1e-5
