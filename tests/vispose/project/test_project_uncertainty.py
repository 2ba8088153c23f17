"""Label uncertainty (vispose.project.uncertainty, #27 item 3): the reported 1-sigma is honest.
Over many noisy click sets (pixel noise of known sigma) solved from perturbed starts, the true
error falls within 2 sigma in at least 90 % of cases, along the viewing ray, in 3-D and in
rotation; one frame's clicks leave the depth weakly held (and say so), a second frame pins it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vispose.camera import KannalaBrandt
from vispose.project.placing import Click, solve_from_clicks
from vispose.project.uncertainty import (
    DEPTH_WARN_M,
    camera_covariance,
    click_uncertainty,
    pinning_frame,
)
from vispose.transforms import invert_T, make_T, matrix_to_rotvec, rotvec_to_matrix, transform_points

CAMERA = KannalaBrandt.create(640, 512, 230.0, 230.0, 319.5, 255.5, (0.0, 0.0, 0.0, 0.0))
#: A handle-sized object: six points within about 8 cm.
POINTS = np.array(
    [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.08, 0.0], [0.0, 0.0, 0.04], [0.04, 0.06, -0.03], [-0.03, 0.02, 0.05]]
)
TRUTH = make_T(rotvec_to_matrix([0.3, -0.5, 0.2]), [0.02, -0.01, 0.0])


def _camera_at(eye: np.ndarray) -> np.ndarray:
    """``world_T_cam`` at ``eye`` looking at the world origin (OpenCV: z forward, y down)."""
    z = -eye / np.linalg.norm(eye)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), eye)


POSES = {
    "a.png": _camera_at(np.array([0.0, -0.6, 0.35])),
    "b.png": _camera_at(np.array([0.55, 0.05, 0.35])),
    "c.png": _camera_at(np.array([-0.45, 0.4, 0.3])),
}


def _clicks(frames: list[str], rng: np.random.Generator, noise_px: float, n: int = 6) -> list[Click]:
    out = []
    for name in frames:
        uv = CAMERA.project(transform_points(invert_T(POSES[name]) @ TRUTH, POINTS[:n]))
        uv = uv + rng.normal(scale=noise_px, size=uv.shape)
        out += [Click(name, uv[k], POINTS[k]) for k in range(n)]
    return out


def _coverage(
    frames: list[str], noise_px: float, trials: int, seed: int, n: int = 6
) -> tuple[float, float, float, list]:
    rng = np.random.default_rng(seed)
    inside = np.zeros((trials, 3), bool)
    sigmas, errors = [], []
    centre_obj = POINTS.mean(axis=0)
    for k in range(trials):
        start = make_T(
            rotvec_to_matrix(rng.normal(scale=0.05, size=3)) @ TRUTH[:3, :3],
            TRUTH[:3, 3] + rng.normal(scale=0.01, size=3),
        )
        fit = solve_from_clicks(CAMERA, _clicks(frames, rng, noise_px, n), POSES, initial_world_T_obj=start)
        u = click_uncertainty(CAMERA, fit, POSES, centre_obj=centre_obj)
        err = transform_points(fit.world_T_obj, centre_obj[None])[0] - transform_points(TRUTH, centre_obj[None])[0]
        angle = float(np.linalg.norm(matrix_to_rotvec(fit.world_T_obj[:3, :3] @ TRUTH[:3, :3].T)))
        errors.append(float(err @ u.ray_world))
        inside[k] = (
            abs(float(err @ u.ray_world)) <= 2 * u.sigma_ray_m,
            float(np.linalg.norm(err)) <= 2 * u.sigma_t_m,
            angle <= 2 * u.sigma_rot_rad,
        )
        sigmas.append(u)
    ray, t, rot = inside.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.square(errors))))
    return float(ray), float(t), float(rot), sigmas, spread


def test_click_sigma_is_honest_in_one_frame_and_in_two():
    for frames, noise in ((["a.png"], 1.0), (["a.png", "b.png"], 1.0), (["a.png"], 2.5)):
        ray, t, rot, sigmas, spread = _coverage(frames, noise, 80, seed=len(frames) + int(noise * 10))
        assert min(ray, t, rot) >= 0.9, (frames, noise, ray, t, rot)
        # and not a uselessly large sigma: within a factor 2 of the errors' actual spread
        median = float(np.median([u.sigma_ray_m for u in sigmas]))
        assert 0.5 * spread <= median <= 2.0 * spread, (frames, noise, median, spread)
    one = _coverage(["a.png"], 1.0, 20, seed=3)[3]
    two = _coverage(["a.png", "b.png"], 1.0, 20, seed=4)[3]
    ray_one = float(np.median([u.sigma_ray_m for u in one]))
    ray_two = float(np.median([u.sigma_ray_m for u in two]))
    assert ray_one > DEPTH_WARN_M and all(u.depth_weak for u in one), ray_one  # one frame: depth is loose
    assert ray_two < ray_one / 3 and not any(u.depth_weak for u in two), (ray_one, ray_two)
    assert "depth weakly held" in one[0].text() and "camera poses taken as exact" in one[0].text()


def test_camera_sigmas_add_to_the_uncertainty_and_a_pinning_frame_is_named():
    rng = np.random.default_rng(11)
    clicks = _clicks(["a.png", "b.png"], rng, 0.5)
    fit = solve_from_clicks(CAMERA, clicks, POSES, initial_world_T_obj=TRUTH)
    exact = click_uncertainty(CAMERA, fit, POSES)
    cov = {n: camera_covariance(0.004, 0.5) for n in POSES}
    loose = click_uncertainty(CAMERA, fit, POSES, camera_cov=cov)
    assert loose.camera_sigmas and not exact.camera_sigmas
    # a 4 mm camera position sigma (3-D) adds about that much to the object's
    assert loose.sigma_t_m > exact.sigma_t_m + 0.001 and loose.sigma_rot_rad > exact.sigma_rot_rad
    assert camera_covariance(math.nan, 0.5) is None
    # one frame's clicks: the pinning frame is the posed one viewing from the most different side
    assert pinning_frame(CAMERA, POSES, TRUTH, POINTS, ["a.png"]) == "c.png"  # c looks from the far side
    assert pinning_frame(CAMERA, POSES, TRUTH, POINTS, ["a.png", "c.png"]) == "b.png"
    assert pinning_frame(CAMERA, POSES, TRUTH, POINTS, list(POSES)) is None


#: The outline fit's coverage sequence (no other test generates it): 12 frames at the refine
#: tests' scale (at scale 0.25 the handles are too small to refine to a few degrees).
EDGE_SEED = 89
EDGE_STARTS = 7  # per object: 21 refines


@pytest.mark.slow
def test_outline_fit_sigma_is_honest_over_perturbed_starts(tmp_path_factory):
    """Refined from 21 starts 2 cm and 5 degrees off (7 per handle), the true error of the
    outline fit's pose lies within 2 sigma (:func:`fitted_uncertainty`, as ``project refine``
    reports it) in at least 90 % of them: the centre in 3-D and along the viewing ray, and the
    rotation (reduced by the model's symmetry)."""
    from refine_fixtures import generate, perturb, pose_error, truth_project

    from vispose.project.refine import ProjectRefiner
    from vispose.project.refine.consistency import fitted_uncertainty

    seq = generate(tmp_path_factory.mktemp("edge_sigma"), EDGE_SEED, frames=12)
    project, inputs, truth = truth_project(seq)
    inside, rows = [], []
    for oid, T_true in truth.items():
        rng = np.random.default_rng(EDGE_SEED + oid)
        model = project.instance(oid).model
        for _ in range(EDGE_STARTS):
            work = project.copy()
            work.set_world_T_obj(oid, perturb(T_true, rng))
            refiner = ProjectRefiner(work, inputs)
            try:
                T = refiner.refine(oid).world_T_obj
                fig, u = fitted_uncertainty(refiner, oid, refiner.options.frames, T)
            finally:
                refiner.close()
            assert u is not None, fig.text()  # a refined handle in place reads good
            c_obj = np.linalg.solve(T[:3, :3], u.centre_world - T[:3, 3])
            err = transform_points(T, c_obj[None])[0] - transform_points(T_true, c_obj[None])[0]
            angle = pose_error(inputs, model, T_true, T)[1]
            ray = abs(float(err @ u.ray_world))
            inside.append(
                (np.linalg.norm(err) <= 2 * u.sigma_t_m, ray <= 2 * u.sigma_ray_m, angle <= 2 * u.sigma_rot_rad)
            )
            rows.append(
                (
                    oid,
                    1000 * np.linalg.norm(err),
                    2000 * u.sigma_t_m,
                    math.degrees(angle),
                    2 * math.degrees(u.sigma_rot_rad),
                )
            )
    t, ray, rot = np.mean(inside, axis=0)
    assert min(t, ray, rot) >= 0.9, (t, ray, rot, [tuple(round(float(v), 2) for v in r) for r in rows])
