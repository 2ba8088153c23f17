"""The label uncertainty of an object mounted on a moving body (issue #27 item 3 with #26 §3):
per frame, the body pose's covariance (tag SLAM's ``trajectory_<body>_sigma.csv``) composed with
``body_T_obj``'s fit covariance, to first order (:func:`vispose.project.bodies.on_body`);
the COCO export carries it per annotation, ``null`` and counted where the body's pose has no
covariance, and pycocotools still loads the file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vispose.project.bodies import load_body_poses, mounted_label, on_body
from vispose.project.uncertainty import PoseUncertainty
from vispose.tagslam.tum import load_sigmas, save_sigmas, save_tum
from vispose.transforms import make_T, matrix_to_rotvec, rotvec_to_matrix

BODY_COV = np.diag([4e-4, 1e-4, 2e-4, 9e-6, 4e-6, 1e-6])  # rad^2 then m^2, body frame


def _sample(cov: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.multivariate_normal(np.zeros(6), cov, size=n)


def test_on_body_matches_monte_carlo():
    """Perturb the body (right, body frame) and body_T_obj (about its centre, body frame); the
    world centre's and rotation's spread is what on_body says, to sampling error."""
    rng = np.random.default_rng(3)
    world_T_body = make_T(rotvec_to_matrix([0.4, -0.7, 0.2]), [0.3, -0.1, 1.2])
    R_bo = rotvec_to_matrix([0.1, 0.2, -0.3])
    centre_b = np.array([0.05, -0.2, 0.1])  # far from the body origin: the body's turn moves it
    cov_b = np.diag([1e-4, 3e-4, 2e-4, 1e-6, 4e-6, 2e-6])
    unc = PoseUncertainty(cov_b, centre_b, np.array([0.0, 0.0, 1.0]), "000000.png", 1.0, "clicks", False)
    got = on_body(unc, world_T_body, BODY_COV)
    R, t = world_T_body[:3, :3], world_T_body[:3, 3]
    n = 20000
    xb, xo = _sample(BODY_COV, n, rng), _sample(cov_b, n, rng)
    d = np.zeros((n, 6))
    for k in range(n):
        Rb = R @ rotvec_to_matrix(xb[k, :3])  # world_T_body Exp(xi)
        tb = t + R @ xb[k, 3:]
        R_obj = Rb @ rotvec_to_matrix(xo[k, :3]) @ R_bo  # the object turned about its centre (body frame)
        c = Rb @ (centre_b + xo[k, 3:]) + tb
        d[k, :3] = matrix_to_rotvec(R_obj @ (R @ R_bo).T)
        d[k, 3:] = c - (R @ centre_b + t)
    mc = np.cov(d.T)
    assert np.allclose(got.centre_world, R @ centre_b + t)
    assert np.allclose(np.sqrt(np.diag(got.cov)), np.sqrt(np.diag(mc)), rtol=0.05), (np.diag(got.cov), np.diag(mc))
    # and without the body's covariance only the fit's, turned into the world
    alone = on_body(unc, world_T_body, None)
    assert math.isclose(alone.sigma_t_m, unc.sigma_t_m) and got.sigma_t_m > 2 * alone.sigma_t_m


def test_sigma_file_round_trip_and_frames(tmp_path):
    stamps = {i * 1_000_000_000: BODY_COV * (i + 1) for i in range(4) if i != 1}
    save_tum(tmp_path / "trajectory_arm.tum", {s: np.eye(4) for s in range(0, 4_000_000_000, 1_000_000_000)})
    save_sigmas(tmp_path / "trajectory_arm_sigma.csv", stamps)
    read = load_sigmas(tmp_path / "trajectory_arm_sigma.csv")
    assert math.isclose(read.world[2_000_000_000][0], math.sqrt(3 * 14e-6), rel_tol=1e-5)
    assert read.cam is None  # written without the sigmas seen from the camera: an older file
    poses = load_body_poses(tmp_path, [f"{i:06d}.png" for i in range(4)])
    assert sorted(poses.cov["arm"]) == ["000000.png", "000002.png", "000003.png"]  # no row for frame 1
    assert math.isclose(float(np.trace(poses.cov["arm"]["000003.png"][3:, 3:])), 4 * 14e-6, rel_tol=1e-5)
    (tmp_path / "trajectory_arm_sigma.csv").write_text("stamp,position_sigma_m,rotation_sigma_deg\n1.0,-1,2\n")
    from vispose.errors import VisposeError

    with pytest.raises(VisposeError, match=r"trajectory_arm_sigma.csv:2.*not negative"):
        load_body_poses(tmp_path, ["000000.png"])


def _world_T_body(i: int) -> np.ndarray:
    return make_T(rotvec_to_matrix([0.0, 0.15 * i, 0.05 * i]), [0.03 * i, -0.01 * i, 0.02])


@pytest.mark.gl
@pytest.mark.filterwarnings("ignore::DeprecationWarning:pycocotools")
def test_export_carries_the_per_frame_sigma_of_a_mounted_object(tmp_path, headless_gl, capsys):
    """Clicks solve the mounted object's body_T_obj (its uncertainty kept); the export's
    pose_sigma per frame adds the body's sigma of that frame (larger where the body is looser),
    is null where the sigma file has no row (counted in the summary), and pycocotools loads it."""
    from gui_fixtures import make_sequence
    from pycocotools.coco import COCO

    from vispose.cli import main as vispose_main
    from vispose.project import load_project, new_project, save_project
    from vispose.transforms import invert_T, transform_points

    seq = make_sequence(tmp_path, n_frames=4, size=(320, 256), with_project=False)
    bodies = tmp_path / "slam"
    bodies.mkdir()
    save_tum(bodies / "trajectory_arm.tum", {i * 10**9: _world_T_body(i) for i in range(4)})
    save_sigmas(bodies / "trajectory_arm_sigma.csv", {0: BODY_COV, 2 * 10**9: 16 * BODY_COV, 3 * 10**9: BODY_COV})
    # every pose kept (the 3.7 mm world sigmas are above the default limit; no rule here)
    project = new_project(seq.images, seq.camchain, seq.poses, name="scene", body_poses=bodies, max_body_sigma=None)
    project.add_instance("umichhandle", body="arm", body_T_obj=np.eye(4), name="carried")
    save_project(project, seq.project)
    points = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.03], [0.02, 0.03, -0.02]])
    rows = ["image,u,v,x_obj,y_obj,z_obj"]
    for i in (0, 3):
        uv = seq.camera.project(transform_points(invert_T(seq.world_T_cam[i]) @ _world_T_body(i), points))
        rows += [f"{i:06d}.png,{u:.4f},{v:.4f},{','.join(f'{c:g}' for c in q)}" for (u, v), q in zip(uv, points)]
    (tmp_path / "clicks.csv").write_text("\n".join(rows) + "\n")
    assert (
        vispose_main(["project", "place", str(seq.project), "--object", "1", "--points", str(tmp_path / "clicks.csv")])
        == 0
    )
    unc = load_project(seq.project, verify="skip").instance(1).uncertainty
    assert unc is not None
    out = tmp_path / "labels.json"
    capsys.readouterr()
    assert vispose_main(["export", str(seq.project), "-o", str(out)]) == 0
    said = capsys.readouterr().err
    assert "note: 1 labels of objects on a moving body have no pose_sigma" in said
    # an older sigma file (no sigmas seen from the camera): the world sigma plus the camera's, said so
    assert "note: 3 labels of objects on a moving body have a pose_sigma of their body's world sigma plus" in said
    coco = json.loads(out.read_text())
    names = {im["id"]: im["file_name"] for im in coco["images"]}
    sigma = {names[a["image_id"]]: a["pose_sigma"] for a in coco["annotations"]}
    assert sorted(sigma) == [f"{i:06d}.png" for i in range(4)]
    assert sigma["000001.png"] is None  # the sigma file has no row for frame 1
    t0, t2, t3 = (sigma[f"{i:06d}.png"]["t_mm"] for i in (0, 2, 3))
    assert t2 > 1.4 * t3 and t0 > 0, (t0, t2, t3)  # frame 2's body sigma is 4 times the others'
    fit_only = on_body(unc, _world_T_body(2), None).annotation_fields(invert_T(seq.world_T_cam[2]))["t_mm"]
    assert t2 > fit_only * 1.4, (t2, fit_only)
    # each is the fit's sigma carried through that frame's body pose, plus the body's
    want = on_body(unc, _world_T_body(2), _iso(16 * BODY_COV)).annotation_fields(invert_T(seq.world_T_cam[2]))
    assert math.isclose(t2, want["t_mm"], rel_tol=1e-3), (t2, want)
    COCO(str(out))  # pycocotools still loads it
    # tag SLAM of today: the body's sigma seen from the camera, what the label rests on (the
    # camera's own error cancels): the label's sigma is that composed with the fit's, nothing added
    cam_cov = {0: BODY_COV / 4, 2 * 10**9: BODY_COV, 3 * 10**9: BODY_COV / 4}
    save_sigmas(bodies / "trajectory_arm_sigma.csv", {0: BODY_COV, 2 * 10**9: 16 * BODY_COV}, cam_cov)
    again = new_project(seq.images, seq.camchain, seq.poses, name="scene", body_poses=bodies, max_body_sigma=None)
    body_T_obj = load_project(seq.project, verify="skip").instance(1).pose
    again.add_instance("umichhandle", body="arm", body_T_obj=body_T_obj, uncertainty=unc)
    save_project(again, seq.project)
    capsys.readouterr()
    assert vispose_main(["export", str(seq.project), "-o", str(out)]) == 0
    said = capsys.readouterr().err
    assert "world sigma plus" not in said and "note: 1 labels of objects on a moving body have no pose_sigma" in said
    coco = json.loads(out.read_text())
    sigma = {names[a["image_id"]]: a["pose_sigma"] for a in coco["annotations"]}
    for i in (0, 2, 3):
        world_T_body = _world_T_body(i)
        want, relative = mounted_label(unc, world_T_body, _iso(cam_cov[i * 10**9]), _iso(BODY_COV))
        assert relative and want is not None
        want_fields = want.annotation_fields(invert_T(seq.world_T_cam[i]))
        assert math.isclose(sigma[f"{i:06d}.png"]["t_mm"], want_fields["t_mm"], rel_tol=1e-3), (i, sigma, want_fields)
        assert math.isclose(sigma[f"{i:06d}.png"]["rot_deg"], want_fields["rot_deg"], rel_tol=1e-3)
        assert sigma[f"{i:06d}.png"]["camera_sigmas"] is True
    # frame 2's body sigma seen from the camera is a quarter of its world one (the fit's own remains)
    assert fit_only < sigma["000002.png"]["t_mm"] < t2 / 1.4, (fit_only, sigma["000002.png"], t2)
    assert sigma["000001.png"] is None
    COCO(str(out))


def _iso(cov: np.ndarray) -> np.ndarray:
    """The covariance the sigma file keeps of ``cov``: its two traces spread evenly over the axes."""
    out = np.zeros((6, 6))
    out[:3, :3] = np.eye(3) * np.trace(cov[:3, :3]) / 3
    out[3:, 3:] = np.eye(3) * np.trace(cov[3:, 3:]) / 3
    return out


def test_mounted_label_sigma_is_honest_over_noisy_body_poses_and_clicks():
    """80 trials: tag SLAM's body poses off by their sigma (4 mm, 0.5 deg) in every frame, clicks
    off by 1 px in two frames; body_T_obj solved against the noisy body poses with the clicked
    frames' camera covariances on the body (bodies.cameras_on_body), each frame's label sigma from
    on_body. The true label error lies within 2 sigma along the ray, in 3-D and in rotation in at
    least 90 % of the trials, in a clicked frame and in one that was not clicked."""
    from vispose.camera import KannalaBrandt
    from vispose.project.bodies import cameras_on_body
    from vispose.project.placing import Click, solve_from_clicks
    from vispose.project.uncertainty import camera_covariance, click_uncertainty
    from vispose.transforms import invert_T, rotation_angle, transform_points

    camera = KannalaBrandt.create(640, 512, 200.0, 200.0, 319.5, 255.5, (0.0, 0.0, 0.0, 0.0))
    points = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.08, 0.0], [0.0, 0.0, 0.04], [0.04, 0.06, -0.03]])
    body_T_obj = make_T(rotvec_to_matrix([0.2, -0.3, 0.1]), [0.03, 0.01, -0.02])
    frames = ["a.png", "b.png", "c.png"]  # a and b clicked, c not
    world_T_body = {
        f: make_T(rotvec_to_matrix([0.0, 0.3 * k, 0.1 * k]), [0.05 * k, 0.0, 0.0]) for k, f in enumerate(frames)
    }
    world_T_cam = {}
    for k, f in enumerate(frames):  # each camera 0.6 m from the body, from another side
        a = 0.9 * (k - 1)
        eye = world_T_body[f][:3, 3] + 0.6 * np.array([math.sin(a), -0.3, -math.cos(a)])
        z = (world_T_body[f][:3, 3] - eye) / np.linalg.norm(world_T_body[f][:3, 3] - eye)
        x = np.cross([0.0, -1.0, 0.0], z) * -1.0
        x /= np.linalg.norm(x)
        world_T_cam[f] = make_T(np.stack([x, np.cross(z, x), z], axis=1), eye)
    body_cov = {f: camera_covariance(0.004, 0.5) for f in frames}
    rng = np.random.default_rng(7)
    inside = {f: [] for f in ("a.png", "c.png")}
    for _ in range(80):
        seen_body = {f: T @ make_T(rotvec_to_matrix(x[:3]), x[3:]) for f, T in world_T_body.items()
                     for x in [rng.multivariate_normal(np.zeros(6), body_cov[f])]}  # fmt: skip
        clicks = []
        for f in ("a.png", "b.png"):
            cam_T_obj = invert_T(world_T_cam[f]) @ world_T_body[f] @ body_T_obj  # the truth
            uv = camera.project(transform_points(cam_T_obj, points)) + rng.normal(scale=1.0, size=(len(points), 2))
            clicks += [Click(f, uv[k], points[k]) for k in range(len(points))]
        ref = {f: invert_T(seen_body[f]) @ world_T_cam[f] for f in frames}
        fit = solve_from_clicks(camera, clicks, ref)
        unc = click_uncertainty(camera, fit, ref, camera_cov=cameras_on_body(ref, {}, body_cov), pixel_sigma=1.0)
        for f in inside:
            u = on_body(unc, seen_body[f], body_cov[f])
            est, true = seen_body[f] @ fit.world_T_obj, world_T_body[f] @ body_T_obj
            c = unc.centre_world - fit.world_T_obj[:3, 3]  # the centre's offset, body frame
            err = (est[:3, :3] @ invert_T(fit.world_T_obj)[:3, :3] @ c + est[:3, 3]) - (
                true[:3, :3] @ invert_T(fit.world_T_obj)[:3, :3] @ c + true[:3, 3]
            )
            angle = float(rotation_angle(est[:3, :3], true[:3, :3]))
            inside[f].append(
                (abs(float(err @ u.ray_world)) <= 2 * u.sigma_ray_m, np.linalg.norm(err) <= 2 * u.sigma_t_m,
                 angle <= 2 * u.sigma_rot_rad)
            )  # fmt: skip
    for f, rows in inside.items():
        share = np.mean(np.array(rows), axis=0)
        assert np.all(share >= 0.9), (f, share)


def test_a_new_sigma_file_is_a_changed_input_and_info_says_what_the_sigma_is_of(tmp_path, capsys):
    from gui_fixtures import make_sequence

    from vispose.cli import main as vispose_main
    from vispose.errors import VisposeError
    from vispose.project import load_project, new_project, save_project

    seq = make_sequence(tmp_path, n_frames=3, size=(96, 80), with_project=False)
    bodies = tmp_path / "slam"
    bodies.mkdir()
    save_tum(bodies / "trajectory_arm.tum", {i * 10**9: _world_T_body(i) for i in range(3)})
    project = new_project(seq.images, seq.camchain, seq.poses, name="scene", body_poses=bodies)
    unc = PoseUncertainty(np.eye(6) * 1e-6, np.zeros(3), np.array([0.0, 0.0, 1.0]), "000000.png", 1.0, "clicks", False)
    project.add_instance("umichhandle", body="arm", body_T_obj=np.eye(4), uncertainty=unc)
    save_project(project, seq.project)
    assert load_project(seq.project).instance(1).uncertainty.key() == unc.key()  # kept with a mounted object
    assert vispose_main(["project", "info", str(seq.project), "--no-consistency"]) == 0
    assert "uncertainty (clicks) of body_T_obj (each frame's label adds" in capsys.readouterr().out
    save_sigmas(bodies / "trajectory_arm_sigma.csv", {0: BODY_COV})  # tag SLAM run again, with sigmas
    with pytest.raises(VisposeError, match="body_poses changed"):
        load_project(seq.project)
