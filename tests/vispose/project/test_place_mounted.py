"""``vispose project place`` for objects mounted on moving bodies (issue #26 §3): clicks in several
frames solve ``body_T_obj``, each frame's clicks through that frame's body pose; ``--on-tag`` a
tag of the body gives ``body_T_tag @ offset``; ``--model NAME --body NAME`` adds a mounted
instance; locks are honoured; bad input is one line naming the problem."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from gui_fixtures import make_sequence

from vispose.cli import main as vispose_main
from vispose.project import load_project, new_project, open_inputs, save_project
from vispose.tagslam.outputs import pose_block, tag_map_document
from vispose.tagslam.tag_model import TAGSLAM_T_APRILTAG
from vispose.tagslam.tum import save_tum
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix, transform_points

POINTS = np.array(
    [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.08, 0.0], [0.0, 0.0, 0.04], [0.04, 0.06, -0.03], [-0.03, 0.02, 0.05]]
)
BODY_T_OBJ = make_T(rotvec_to_matrix([0.2, -0.3, 0.1]), [0.01, -0.02, 0.015])
BODY_T_TAG = make_T(rotvec_to_matrix([math.pi, 0.0, 0.0]), [0.0, 0.03, 0.0])


def _world_T_body(i: int) -> np.ndarray:
    """The body turns and slides between frames (centimetres, tenths of a radian)."""
    return make_T(rotvec_to_matrix([0.0, 0.15 * i, 0.05 * i]), [0.03 * i, -0.01 * i, 0.02])


@pytest.fixture
def seq(tmp_path):
    """Five frames; the body ``arm`` is posed in all but frame 2; object 1 is mounted on it at
    the identity, object 2 static; ``poses.yaml`` maps static tag 5 and tag 7 on ``arm``."""
    s = make_sequence(tmp_path, n_frames=5, size=(320, 256), with_project=False)
    bodies = tmp_path / "slam"
    bodies.mkdir()
    save_tum(bodies / "trajectory_arm.tum", {i * 1_000_000_000: _world_T_body(i) for i in range(5) if i != 2})
    doc = tag_map_document({5: make_T(np.diag([1.0, -1.0, -1.0]), [0.08, 0.06, 0.05])}, {5: 0.06}, {})
    tag7 = {"id": 7, "size": 0.04, "pose": pose_block(BODY_T_TAG @ TAGSLAM_T_APRILTAG, None, 1e-3)}
    doc["bodies"].append({"arm": {"is_static": False, "type": "simple", "tags": [tag7]}})
    (tmp_path / "poses.yaml").write_text(yaml.safe_dump(doc))  # beside camera_poses.csv
    project = new_project(s.images, s.camchain, s.poses, name="scene", body_poses=bodies)
    project.add_instance("umichhandle", body="arm", body_T_obj=np.eye(4), name="carried")
    project.add_instance("umichhandle", np.eye(4), name="static")
    save_project(project, s.project)
    return s


def _clicks(seq, tmp_path, frames, body_T_obj=BODY_T_OBJ, noise=0.0) -> str:
    rng = np.random.default_rng(4)
    rows = ["image,u,v,x_obj,y_obj,z_obj"]
    for i in frames:
        cam_T_obj = invert_T(seq.world_T_cam[i]) @ _world_T_body(i) @ body_T_obj
        uv = seq.camera.project(transform_points(cam_T_obj, POINTS)) + rng.normal(scale=noise, size=(len(POINTS), 2))
        rows += [f"{i:06d}.png,{u:.4f},{v:.4f},{','.join(f'{c:g}' for c in p)}" for (u, v), p in zip(uv, POINTS)]
    path = tmp_path / "clicks.csv"
    path.write_text("\n".join(rows) + "\n")
    return str(path)


def _err(T: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(T[:3, 3] - truth[:3, 3])), float(rotation_angle(T[:3, :3], truth[:3, :3]))


def test_clicks_in_frames_of_a_moving_body_solve_body_T_obj(seq, tmp_path, capsys):
    clicks = _clicks(seq, tmp_path, [0, 3, 4], noise=0.3)
    assert vispose_main(["project", "place", str(seq.project), "--object", "1", "--points", clicks]) == 0
    out = capsys.readouterr().out
    assert "on body arm (body_T_obj" in out and "label uncertainty: 1-sigma" in out, out
    inst = load_project(seq.project, verify="skip").instance(1)
    unc = inst.uncertainty  # kept, of body_T_obj in the body frame
    assert unc is not None and unc.source == "clicks"
    t_err, r_err = _err(inst.body_T_obj, BODY_T_OBJ)  # 0.3 px of click noise in a 320 px image
    assert t_err < min(3 * unc.sigma_t_m, 5e-3) and r_err < min(3 * unc.sigma_rot_rad, math.radians(3)), (
        t_err,
        r_err,
        unc,
    )
    # the per-frame rule then puts it where every frame's clicks saw it
    project = load_project(seq.project, verify="skip")
    for i in (0, 3, 4):
        t_err, _ = _err(project.world_T_obj(1, f"{i:06d}.png"), _world_T_body(i) @ BODY_T_OBJ)
        assert t_err < 5e-3


def test_clicks_read_as_world_poses_would_be_wrong(seq, tmp_path):
    """The body really moves: the same clicks solved against world camera poses (a static
    object) fit badly, so the body-frame solve is what makes them agree."""
    from vispose.project.placing import load_clicks_csv, solve_from_clicks

    fit = solve_from_clicks(seq.camera, load_clicks_csv(_clicks(seq, tmp_path, [0, 3, 4])), {
        f"{i:06d}.png": T for i, T in enumerate(seq.world_T_cam)
    })  # fmt: skip
    assert fit.rms_px > 5.0


def test_on_tag_of_its_body_and_adding_a_mounted_instance(seq, tmp_path, capsys):
    offset = "0,0,0.01,1,0,0,0"
    assert (
        vispose_main(["project", "place", str(seq.project), "--object", "1", "--on-tag", "7", "--offset", offset]) == 0
    )
    inst = load_project(seq.project, verify="skip").instance(1)
    assert np.allclose(inst.body_T_obj, BODY_T_TAG @ make_T(np.eye(3), [0, 0, 0.01]), atol=1e-6)
    capsys.readouterr()
    clicks = _clicks(seq, tmp_path, [1, 4])
    args = ["project", "place", str(seq.project), "--model", "umichhandle", "--body", "arm", "--points", clicks]
    assert vispose_main([*args, "--name", "second"]) == 0
    out = capsys.readouterr().out
    assert "added #3 second" in out and "on body arm" in out, out
    added = load_project(seq.project, verify="skip").instance(3)
    assert added.body == "arm" and _err(added.body_T_obj, BODY_T_OBJ)[0] < 1e-4
    # a click on the body's board: stands on tag 7's plane in that frame, saved as body_T_obj
    uv = seq.camera.project(transform_points(invert_T(seq.world_T_cam[3]) @ _world_T_body(3) @ BODY_T_TAG, [[0, 0, 0]]))
    click = f"000003.png,{uv[0, 0]:.2f},{uv[0, 1]:.2f}"
    assert (
        vispose_main(
            ["project", "place", str(seq.project), "--model", "umichhandle", "--body", "arm", "--click", click]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "plane of tag 7" in out and "orientation not searched" in out, out
    project = load_project(seq.project, verify="skip")
    mesh = open_inputs(project, verify=False).model_info("umichhandle").load_mesh()
    z_tag = transform_points(invert_T(BODY_T_TAG) @ project.instance(4).body_T_obj, mesh.vertices)[:, 2]
    assert min(abs(z_tag.min()), abs(z_tag.max())) < 1e-6  # its base on the tag's plane, on the body


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--object", "1", "--on-tag", "5", "--offset", "0,0,0,1,0,0,0"], "tag 5 is on the static map, not a tag of"),
        (["--model", "umichhandle", "--body", "crane", "--on-tag", "7"], "no moving body 'crane'"),
        (["--object", "2", "--body", "arm", "--on-tag", "7"], "--body mounts a new object"),
        (["--object", "1", "--points", "CLICKS2"], "body 'arm' has no pose in the clicked image(s) 000002.png"),
        (["--object", "1", "--points", "CLICKS", "--offset", "0,0,0,1,0,0,0"], "--offset goes with --on-tag"),
        (["--model", "umichhandle", "--body", "arm", "--click", "000002.png,100,100"], "no pose in 000002.png"),
    ],
)
def test_bad_input_is_one_line(seq, tmp_path, capsys, extra, message):
    extra = [
        _clicks(seq, tmp_path, [0, 2]) if e == "CLICKS2" else _clicks(seq, tmp_path, [0]) if e == "CLICKS" else e
        for e in extra
    ]
    before = seq.project.read_bytes()
    assert vispose_main(["project", "place", str(seq.project), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert seq.project.read_bytes() == before


def test_a_locked_mounted_object_is_placed_only_with_force(seq, tmp_path, capsys):
    assert vispose_main(["project", "lock", str(seq.project), "--object", "1"]) == 0
    clicks = _clicks(seq, tmp_path, [0, 4])
    assert vispose_main(["project", "place", str(seq.project), "--object", "1", "--points", clicks]) == 2
    assert "is locked" in capsys.readouterr().err
    assert np.array_equal(load_project(seq.project, verify="skip").instance(1).body_T_obj, np.eye(4))
    assert vispose_main(["project", "place", str(seq.project), "--object", "1", "--points", clicks, "--force"]) == 0
    assert _err(load_project(seq.project, verify="skip").instance(1).body_T_obj, BODY_T_OBJ)[0] < 1e-4
