"""TagSLAM's output files as TagSLAM writes them (issue #26 §1/§2; TagSLAM's ``writePoses``,
``writeFullCalibration``, ``writeTagDiagnostics``), for every body kind: a moving rig carrying tags,
moving bodies with tags (a board and a simple body), static cameras' body. ``poses.yaml`` lists every
body of the config in its order; loaded back as the bodies of a TagSLAM config it reproduces the
same solve. Synthetic bags in TagSLAM's layout (tests/fixtures/tagslam_bag_fixtures)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import test_rig_chain_mount as mount
import test_static_cameras as static
import test_tagslam_moving_bodies as movers
import yaml
from tagslam_bag_fixtures import RIG_T_CAM1, write_problem

from vispose.camera.files import load_camera_file
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix


def _scene(kind: str, folder: Path) -> None:
    if kind == "fixture":  # moving rig, static room and board
        write_problem(folder, n_stamps=6)
    elif kind == "rig_tags":  # tags 40 (given) and 41 (estimated) on the moving rig
        mount._write(folder, 8, static=False, rig_prior=False)
    elif kind == "movers":  # a moving board (wand) and a moving simple body (cube) beside the rig
        movers._write(folder, 8)
    else:  # static cameras watching the wand and the cube
        static._write(folder, 8, rig_prior=False)


def _run(folder: Path, config: Path, out: Path) -> Any:
    args = (config, folder / "cameras.yaml", folder / "camera_poses.yaml")
    return run_tagslam_bag(*args, folder / "tag_detections.bag", out, BagOptions())


def _bodies(out: Path) -> dict[str, dict[str, Any]]:
    doc = yaml.safe_load((out / "poses.yaml").read_text())
    return {name: body for entry in doc["bodies"] for name, body in entry.items()}


def _T(pose: dict[str, Any]) -> np.ndarray:
    xyz = [[pose[k][a] for a in "xyz"] for k in ("position", "rotation")]
    return make_T(rotvec_to_matrix(xyz[1]), xyz[0])


def _reloaded(folder: Path, out: Path) -> Path:
    """The run's tagslam.yaml with its bodies replaced by the written poses.yaml's (how a TagSLAM
    user feeds a map back)."""
    doc = yaml.safe_load((folder / "tagslam.yaml").read_text())
    doc["bodies"] = yaml.safe_load((out / "poses.yaml").read_text())["bodies"]
    path = folder / "tagslam_reloaded.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["fixture", "rig_tags", "movers", "static"])
def test_poses_yaml_lists_every_body_and_reloads_to_the_same_solve(tmp_path: Path, kind: str) -> None:
    folder = tmp_path / "p"
    _scene(kind, folder)
    run = _run(folder, folder / "tagslam.yaml", tmp_path / "out")
    cfg = run.config
    bodies = _bodies(tmp_path / "out")
    # every body of the config, in its order, with TagSLAM's keys in TagSLAM's order
    assert list(bodies) == [b.name for b in cfg.bodies]
    for spec in cfg.bodies:
        body = bodies[spec.name]
        assert list(body)[:3] == ["type", "is_static", "default_tag_size"] and body["is_static"] == spec.is_static
        assert ("pose" in body) == spec.is_static, spec.name  # a moving body has no pose (TagSLAM)
        for tag in body["tags"]:
            assert list(tag) == ["id", "size", "pose"]
            assert list(tag["pose"]) == ["position", "rotation", "position_noise", "rotation_noise"]
    st = run.result.state
    posed_static = {*st.map_T_tag}
    posed_moving = {*st.body_T_tag}
    written = {int(t["id"]) for body in bodies.values() for t in body["tags"]}
    assert written == posed_static | posed_moving  # every posed tag once, no other
    # loaded back as a TagSLAM config (our reader) and solved again: the same poses
    again = _run(folder, _reloaded(folder, tmp_path / "out"), tmp_path / "out2")
    assert [b.name for b in load_tagslam_config(_reloaded(folder, tmp_path / "out")).bodies] == list(bodies)
    for path in sorted((tmp_path / "out").glob("trajectory_*.tum")):
        first, second = load_tum(path), load_tum(tmp_path / "out2" / path.name)
        assert sorted(first) == sorted(second), path.name
        pos = max(float(np.linalg.norm(first[s][:3, 3] - second[s][:3, 3])) for s in first)
        ang = max(float(np.degrees(rotation_angle(first[s][:3, :3], second[s][:3, :3]))) for s in first)
        # not to the digit: the reloaded priors (the marginals) replace the config's own (a board's
        # layout), so the fixture's rig moves 0.6 mm / 0.02 deg, the others <= 0.06 mm / 0.011 deg
        assert pos < 1e-3 and ang < 0.05, (path.name, pos, ang)
    st2 = again.result.state
    tag_moves = [float(np.linalg.norm(st.map_T_tag[t][:3, 3] - st2.map_T_tag[t][:3, 3])) for t in posed_static]
    tag_moves += [float(np.linalg.norm(st.body_T_tag[t][:3, 3] - st2.body_T_tag[t][:3, 3])) for t in posed_moving]
    assert max(tag_moves) < 1e-3  # measured: 0.3 mm (fixture), <= 0.016 mm (the others)


@pytest.mark.slow
def test_tags_on_the_moving_rig_and_on_moving_bodies_are_written_in_their_body_frame(tmp_path: Path) -> None:
    mount._write(tmp_path / "r", 8, static=False, rig_prior=False)
    _run(tmp_path / "r", tmp_path / "r" / "tagslam.yaml", tmp_path / "out_r")
    rig = _bodies(tmp_path / "out_r")["rig"]
    tags = {int(t["id"]): t for t in rig["tags"]}
    assert sorted(tags) == [40, 41]  # the moving rig and the tags it carries (TagSLAM tag frame)
    T41 = _T(tags[41]["pose"])
    assert np.linalg.norm(T41[:3, 3] - mount._RIG_T_41[:3, 3]) < 1e-3
    assert np.degrees(rotation_angle(T41[:3, :3], mount._RIG_T_41[:3, :3])) < 0.3
    assert np.linalg.norm(_T(tags[40]["pose"])[:3, 3] - mount._RIG_T_40[:3, 3]) < 1e-4
    noise = [tags[41]["pose"]["position_noise"][a] for a in "xyz"]
    assert all(0 < n < 0.05 for n in noise)  # its marginal, not the 1 cm stand-in
    movers._write(tmp_path / "m", 8)
    _run(tmp_path / "m", tmp_path / "m" / "tagslam.yaml", tmp_path / "out_m")
    cube = {int(t["id"]): t for t in _bodies(tmp_path / "out_m")["cube"]["tags"]}
    assert np.linalg.norm(_T(cube[31]["pose"])[:3, 3] - movers.CUBE_T_31[:3, 3]) < 2e-3


@pytest.mark.slow
def test_static_cameras_body_and_calibration_and_tag_diagnostics(tmp_path: Path) -> None:
    static._write(tmp_path / "p", 8, rig_prior=False)
    run = _run(tmp_path / "p", tmp_path / "p" / "tagslam.yaml", tmp_path / "out")
    st = run.result.state
    rig = _bodies(tmp_path / "out")["rig"]
    map_T_rig = st.map_T_rig[min(st.map_T_rig)]
    assert rig["is_static"] and np.allclose(_T(rig["pose"]), map_T_rig, atol=1e-6)
    # calibration.yaml: T_cam_body = cam_T_rig per camera, then Kalibr's intrinsics (loadable as such)
    calib = yaml.safe_load((tmp_path / "out" / "calibration.yaml").read_text())
    assert list(calib) == ["cam0", "cam1"]
    cam1_T_rig = np.array(calib["cam1"]["T_cam_body"])
    assert np.allclose(cam1_T_rig, invert_T(st.rig_T_cam[1]), atol=1e-8)
    assert np.linalg.norm(invert_T(cam1_T_rig)[:3, 3] - RIG_T_CAM1[:3, 3]) < 2e-3
    cam = load_camera_file(tmp_path / "out" / "calibration.yaml", "cam1").camera
    assert np.allclose(cam.K, run.cameras[1].camera.K)
    # tag_diagnostics.txt: one line per posed tag with a pose prior (room's 0, the wand's 20-23, the cube's 30)
    lines = (tmp_path / "out" / "tag_diagnostics.txt").read_text().splitlines()
    assert [int(line.split()[0]) for line in lines] == [0, 20, 21, 22, 23, 30]
    for line in lines:
        f = line.split()
        assert abs(float(f[1]) - np.linalg.norm([float(v) for v in f[2:5]])) < 2e-3 and f[5] == "ang:"


#: a poses.yaml as TagSLAM's writePoses writes it (its layout and number format, verbatim)
_TAGSLAM_WRITTEN = """bodies:
 - rig:
     type: simple
     is_static: false
     default_tag_size: 0
     tags:
 - room:
     type: simple
     is_static: true
     default_tag_size: 0.2
     pose:
       position:
         x: 0.10000000
         y: 0.00000000
         z: 0.00000000
       rotation:
         x: 0.00000000
         y: 0.00000000
         z: 0.30000000
       position_noise:
         x: 0.00010000
         y: 0.00010000
         z: 0.00010000
       rotation_noise:
         x: 0.00001000
         y: 0.00001000
         z: 0.00001000
     tags:
       - id: 7
         size: 0.2
         pose:
           position:
             x: 0.50000000
             y: 0.00000000
             z: 0.00000000
           rotation:
             x: 0.00000000
             y: 0.00000000
             z: 0.00000000
           position_noise:
             x: 0.00200000
             y: 0.00200000
             z: 0.00200000
           rotation_noise:
             x: 0.00300000
             y: 0.00300000
             z: 0.00300000
"""


def test_a_poses_yaml_written_by_tagslam_loads_as_a_config(tmp_path: Path) -> None:
    """TagSLAM writes ``default_tag_size: 0`` for a body without one and an empty ``tags:``."""
    path = tmp_path / "poses.yaml"
    path.write_text(_TAGSLAM_WRITTEN)
    cfg = load_tagslam_config(path)
    rig, room = cfg.bodies
    assert (rig.name, rig.is_static, rig.default_tag_size, rig.tags) == ("rig", False, None, {})
    assert room.default_tag_size == 0.2 and room.pose is not None
    assert np.allclose(room.pose.T[:3, 3], [0.1, 0, 0]) and np.allclose(room.pose.position_noise, 1e-4)
    prior = room.tags[7].body_T_tag
    assert prior is not None and np.allclose(prior.T[:3, 3], [0.5, 0, 0]) and np.allclose(prior.rotation_noise, 3e-3)


@pytest.mark.slow
def test_time_diagnostics_sums_each_stamps_factors_of_the_error_map(tmp_path: Path) -> None:
    write_problem(tmp_path / "p", n_stamps=4)
    run = _run(tmp_path / "p", tmp_path / "p" / "tagslam.yaml", tmp_path / "out")
    errors: dict[str, list[tuple[str, float]]] = {}
    for line in (tmp_path / "out" / "error_map.txt").read_text().splitlines():
        err, stamp, name = line.split()
        errors.setdefault(stamp, []).append((name, float(err)))
    lines = (tmp_path / "out" / "time_diagnostics.txt").read_text().splitlines()
    assert [line.split()[0] for line in lines] == sorted(errors)  # one line per stamp, in time order
    assert len(errors) == len(run.stamps_ns)  # every stamp (no extrinsic prior here: cam0 fixed, cam1 free)
    for line in lines:
        stamp, total, *each = line.split()
        names = [e.rsplit(":err=", 1) for e in each]
        assert [n for n, _ in names] == [n for n, _ in errors[stamp]]
        assert abs(float(total) - sum(e for _, e in errors[stamp])) < 1e-3 * len(each) + 1e-6
        assert np.allclose([float(e) for _, e in names], [e for _, e in errors[stamp]], atol=6e-4)
