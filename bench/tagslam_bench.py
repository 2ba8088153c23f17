"""Tag SLAM benchmark: detection throughput and solve time. Prints ONE JSON line.

* detection: full-size (2448x2048) frames with tags, our ``detect_images`` at the default
  settings with 2 worker processes (decode + both detection passes + corner input) against
  pupil-apriltags alone (one decimated pass, ``nthreads=2``, decoding the same files) in the
  same run: ``detect_ratio`` = alone / ours (throughput);
* detector defaults: the same kind of frames, once with 8 large tags and once with 8 small ones
  (16-22 px edge) besides, detected with the default settings and with the previous defaults
  (one decimated pass) in one process, CPU time: ``defaults_*_ratio_new_old`` and the tags
  found by each (``defaults_*_found_*`` of ``defaults_*_present``);
* solve: 700 frames x 8 tags (~5,500 tag observations, corners projected through the UWHandles
  fisheye with 0.3 px noise): IPPE + initialisation + GTSAM solve (with the outlier pass) +
  marginals, wall and CPU seconds (the CPU figure is the one to compare on a shared machine;
  the load average is printed too), with the pose errors.

* ``--bag tag_detections.bag[.bz2]`` (with TagSLAM's ``tagslam.yaml``, ``cameras.yaml`` and
  ``camera_poses.yaml`` beside it): the bag solve of ``--camera`` (default cam0) through
  ``run_tagslam_bag`` (read, init, solve, marginals), and ``--rig`` all cameras as one rig; then
  today's solver (``init.initialize`` + ``graph.solve_graph`` with Levenberg-Marquardt only, as
  before the Gauss-Newton change) on the same observations in the same run (``ratio_cpu`` =
  ours / today's), and the largest position difference between the two graphs, both run to
  convergence (``max_diff_mm``) and with today's LM stopped at its 100-iteration cap.

Run: ``python3 bench/tagslam_bench.py [--frames 24] [--solve-frames 700]``, or
``python3 bench/tagslam_bench.py --bag DIR/tag_detections.bag.bz2 [--camera cam0] [--rig] [--no-baseline]``
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from uwhandles.synth.presets import UWHANDLES_CAMERA
from vispose.tagslam.detect import RawDetection, detect_images
from vispose.tagslam.detector import DetectorSettings, TagDetector, make_detector
from vispose.tagslam.graph import GraphOptions, solve_graph
from vispose.tagslam.init import initialize
from vispose.tagslam.observations import build_observations
from vispose.tagslam.tag_model import tag_corners_tag, tag_image
from vispose.transforms import invert_T, make_T, rotation_angle


def _paste(img: np.ndarray, tag_id: int, centre: tuple[float, float], side: float, rng: np.random.Generator) -> None:
    """Paste tag ``tag_id`` (with its white border) under a random homography, ``side`` px half-width."""
    tag = tag_image(tag_id, pixels_per_bit=20)
    s = tag.shape[0]
    cx, cy = centre
    src = np.array([[0, 0], [s, 0], [s, s], [0, s]], dtype=np.float32)
    jitter = rng.uniform(-0.2, 0.2, (4, 2)) * side
    dst = np.array(
        [[cx - side, cy - side], [cx + side, cy - side], [cx + side, cy + side], [cx - side, cy + side]],
        dtype=np.float32,
    )
    H = cv2.getPerspectiveTransform(src, (dst + jitter).astype(np.float32))
    h, w = img.shape
    warped = cv2.warpPerspective(tag, H, (w, h), flags=cv2.INTER_AREA, borderValue=0)
    mask = cv2.warpPerspective(np.full_like(tag, 255), H, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    img[mask > 0] = warped[mask > 0]


def _frames(folder: Path, n: int, rng: np.random.Generator, n_small: int = 0) -> list[Path]:
    """Grey 2448x2048 frames, each with 8 tags (120-300 px half-width) pasted under random
    homographies, and ``n_small`` small ones (black-border edge 16-22 px) between them."""
    w, h = UWHANDLES_CAMERA.width, UWHANDLES_CAMERA.height
    paths = []
    for i in range(n):
        img = np.full((h, w), 128, np.uint8)
        noise = rng.normal(0, 3, (h // 4, w // 4)).astype(np.float32)
        img = np.clip(img + cv2.resize(noise, (w, h)), 0, 255).astype(np.uint8)
        for k in range(8):
            cx, cy = (k % 4) * 560 + 380 + rng.uniform(-60, 60), (k // 4) * 900 + 500 + rng.uniform(-60, 60)
            _paste(img, k, (cx, cy), rng.uniform(120, 300), rng)
        for k in range(n_small):  # a row between the two rows of large tags
            edge = rng.uniform(16, 22)  # black border; the pasted image is 10/8 of it
            _paste(
                img, 100 + k, (150 + k * (w - 300) / max(1, n_small - 1), 950 + rng.uniform(-30, 30)), edge * 0.625, rng
            )
        p = folder / f"{i:06d}.png"
        cv2.imwrite(str(p), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        paths.append(p)
    return paths


def _timed_detect(paths: list[Path], settings: DetectorSettings) -> tuple[float, int]:
    """CPU seconds (this process, one detector thread) and tags found on ``paths``."""
    det = TagDetector(settings)
    images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]
    det.detect(images[0])  # warm up
    c = time.process_time()
    found = sum(len([d for d in det.detect(g) if d.hamming == 0]) for g in images)
    return time.process_time() - c, found


def bench_defaults(n: int, n_small: int, rng: np.random.Generator) -> dict[str, float]:
    """The detector's defaults against the previous ones (one decimated pass, edge refinement
    on, no small-tag search) on the same frames, one process, CPU time."""
    old = DetectorSettings(small_tags=False, refine_edges=True)
    new = DetectorSettings()
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, k in (("large", 0), ("small", n_small)):
            paths = _frames(Path(tmp), n, rng, k)
            t_old, f_old = _timed_detect(paths, old)
            t_new, f_new = _timed_detect(paths, new)
            out[f"defaults_{label}_tags_ms_old"] = round(1000 * t_old / n, 1)
            out[f"defaults_{label}_tags_ms_new"] = round(1000 * t_new / n, 1)
            out[f"defaults_{label}_tags_ratio_new_old"] = round(t_new / t_old, 3)
            out[f"defaults_{label}_tags_found_old"] = f_old
            out[f"defaults_{label}_tags_found_new"] = f_new
            out[f"defaults_{label}_tags_present"] = n * (8 + k)
    return out


def bench_detect(n: int, workers: int, rng: np.random.Generator) -> dict[str, float]:
    settings = DetectorSettings()
    with tempfile.TemporaryDirectory() as tmp:
        paths = _frames(Path(tmp), n, rng)
        det = make_detector(settings.family, nthreads=workers, quad_decimate=settings.decimate)
        t = time.perf_counter()
        n_alone = 0
        for p in paths:
            n_alone += len(det.detect(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)))
        alone = time.perf_counter() - t
        del det
        t = time.perf_counter()
        frames = detect_images(paths, settings, workers=workers, cache_path=None)
        ours = time.perf_counter() - t
    n_ours = sum(len(f.detections) for f in frames)
    return {
        "detect_frames": n,
        "detect_workers": workers,
        "detect_fps_ours": round(n / ours, 2),
        "detect_fps_alone": round(n / alone, 2),
        "detect_ratio": round(alone / ours, 3),
        "detections_ours": n_ours,
        "detections_alone": n_alone,
    }


def _solve_scene(n_frames: int, rng: np.random.Generator):
    cam = UWHANDLES_CAMERA
    size = 0.1016
    face_up = np.diag([1.0, -1.0, -1.0])
    tags = {}
    for k in range(8):
        tx, ty = (k % 4 - 1.5) * 0.3, (k // 4 - 0.5) * 0.3
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        tags[k] = make_T(Rz @ face_up, [tx, ty, 0.0])
    cams, per_frame = [], []
    for i in range(n_frames):
        a = 2 * np.pi * i / n_frames
        eye = np.array([0.5 * np.cos(a), 0.35 * np.sin(a), 0.7 + 0.1 * np.sin(5 * a)])
        target = np.array([0.1 * np.cos(3 * a), 0.1 * np.sin(2 * a), 0.0])
        z = (target - eye) / np.linalg.norm(target - eye)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        T = make_T(np.stack([x, np.cross(z, x), z], axis=1), eye)
        cams.append(T)
        dets = []
        for k, W in tags.items():
            M = invert_T(T) @ W
            pts = tag_corners_tag(size) @ M[:3, :3].T + M[:3, 3]
            uv, ok = cam.project_valid(pts)
            if (
                np.all(ok)
                and np.all(cam.in_image(uv))
                and np.degrees(np.arccos(pts[:, 2] / np.linalg.norm(pts, axis=1))).max() < 85
            ):
                dets.append(RawDetection(k, 0, 50.0, uv + rng.normal(0, 0.3, uv.shape)))
        per_frame.append(dets)
    return cam, size, tags, cams, per_frame


def bench_solve(n_frames: int, rng: np.random.Generator) -> dict[str, float]:
    cam, size, tags, cams, per_frame = _solve_scene(n_frames, rng)
    import gtsam  # noqa: F401  (imported once, outside the timing)

    c0 = time.process_time()
    t0 = time.perf_counter()
    obs, _ = build_observations(per_frame, {k: size for k in tags}, cam)
    t1 = time.perf_counter()
    init = initialize(obs, {0: tags[0]}, cam)
    t2 = time.perf_counter()
    c2 = time.process_time()
    known = {0: (tags[0], np.full(3, 1e-6), np.full(3, 1e-6))}
    res_cov = solve_graph(obs, cam, init.world_T_cam, init.world_T_tag, known, GraphOptions())
    t3 = time.perf_counter()
    c3 = time.process_time()
    res = res_cov
    pos = [np.linalg.norm(T[:3, 3] - cams[f][:3, 3]) for f, T in res.world_T_cam.items()]
    rot = [np.degrees(rotation_angle(T[:3, :3], cams[f][:3, :3])) for f, T in res.world_T_cam.items()]
    return {
        "solve_frames": n_frames,
        "solve_observations": len(obs),
        "solve_s_ippe": round(t1 - t0, 3),
        "solve_s_init": round(t2 - t1, 3),
        "solve_s_graph_and_marginals": round(t3 - t2, 3),
        "solve_s_total": round(t3 - t0, 3),
        "solve_cpu_s_total": round(c3 - c0, 3),
        "solve_cpu_s_init": round(c2 - c0, 3),
        "solve_target_s": 2.0,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "pos_err_median_mm": round(float(np.median(pos)) * 1000, 3),
        "rot_err_median_deg": round(float(np.median(rot)), 4),
        "unposed": n_frames - len(res_cov.world_T_cam),
    }


def _timed(fn, *args, **kwargs):
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn(*args, **kwargs)
    return out, round(time.perf_counter() - t0, 2), round(time.process_time() - c0, 2)


def _bag_files(bag: Path) -> tuple[Path, Path, Path | None]:
    folder = bag.parent
    poses = folder / "camera_poses.yaml"
    return folder / "tagslam.yaml", folder / "cameras.yaml", poses if poses.is_file() else None


def _baseline_problem(bag: Path, camera: str):
    """The one-camera problem both solvers get: the bag's observations, no surveyed measurements
    (today's graph has none), the map anchored as ``run_tagslam_bag`` anchors it."""
    import dataclasses

    from vispose.tagslam.bag import load_bag_detections
    from vispose.tagslam.bodies import build_rig_problem, known_world_tags
    from vispose.tagslam.rig_api import _free_world_anchor
    from vispose.tagslam.rig_files import load_camera_poses, load_rig_cameras
    from vispose.tagslam.tagslam_config import load_tagslam_config

    config, cameras, poses = _bag_files(bag)
    cams = [c for c in load_rig_cameras(cameras) if c.name == camera]
    det = load_bag_detections(bag, [c.tagtopic for c in cams], [c.name for c in cams])
    cfg = load_tagslam_config(config)
    prob, _, _, _ = build_rig_problem(det, cfg, cams, load_camera_poses(poses) if poses else {})
    prob = dataclasses.replace(prob, measurements=[])
    known = known_world_tags(prob)
    anchor = _free_world_anchor(prob, known)
    if anchor is not None:
        known = {anchor: prob.tag_prior[anchor].T}
    priors = {t: (T, np.full(3, 1e-6), np.full(3, 1e-6)) for t, T in known.items()}
    if anchor is None:
        priors = {
            t: (T, prob.tag_body[t][1].position_noise, prob.tag_body[t][1].rotation_noise) for t, T in known.items()
        }
    return prob, known, priors


def bench_bag(bag: Path, camera: str, rig: bool, baseline: bool) -> dict[str, object]:
    import gtsam  # noqa: F401  (imported once, outside the timing)

    from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
    from vispose.tagslam.rig_graph import RigOptions, solve_rig
    from vispose.tagslam.rig_init import initial_state

    config, cameras, poses = _bag_files(bag)
    out: dict[str, object] = {"bag": str(bag), "camera": camera, "load_average_1min": round(os.getloadavg()[0], 2)}
    run, wall, cpu = _timed(run_tagslam_bag, config, cameras, poses, bag, None, BagOptions(cameras=(camera,)))
    out.update(
        frames_posed=len(run.map_T_rig),
        observations=sum(len(o) for o in run.problem.obs),
        tags=len(run.result.state.map_T_tag),
        one_camera_s=wall,
        one_camera_cpu_s=cpu,
        one_camera_target_s=30.0,
        stages_s={k: round(v, 2) for k, v in run.timings.items()},
    )
    if rig:
        run4, wall4, cpu4 = _timed(run_tagslam_bag, config, cameras, poses, bag, None, BagOptions())
        out.update(rig_cameras=len(run4.cameras), rig_frames_posed=len(run4.map_T_rig), rig_s=wall4, rig_cpu_s=cpu4)
        out.update(
            rig_target_s=90.0,
            rig_tags=len(run4.result.state.map_T_tag),
            rig_stages_s={k: round(v, 2) for k, v in run4.timings.items()},
            rig_camera_rms_px={k: round(v, 3) for k, v in run4.camera_rms().items()},
            rig_damped=run4.result.damped,
            rig_over_one_camera_cpu=round(cpu4 / cpu, 2) if cpu > 0 else None,
            load_average_1min_after=round(os.getloadavg()[0], 2),
        )
    if not baseline:
        return out
    prob, known, priors = _baseline_problem(bag, camera)
    cam = prob.cameras[0]
    st = initial_state(prob, known)
    new, new_wall, new_cpu = _timed(solve_rig, prob, st, RigOptions(huber_k=1.5, drop_rms_px=3.0))
    c0, t0 = time.process_time(), time.perf_counter()
    init = initialize(prob.obs[0], known, cam)
    old = solve_graph(
        prob.obs[0],
        cam,
        init.world_T_cam,
        init.world_T_tag,
        priors,
        GraphOptions(drop_single_corners=False, gn_iterations=0),
    )
    old_wall, old_cpu = round(time.perf_counter() - t0, 2), round(time.process_time() - c0, 2)
    conv = solve_graph(
        prob.obs[0],
        cam,
        init.world_T_cam,
        init.world_T_tag,
        priors,
        GraphOptions(drop_single_corners=False, covariances=False),
    )

    def diff_mm(a: dict, b: dict) -> float:
        common = [f for f in a if f in b]
        return round(1e3 * max(float(np.linalg.norm(a[f][:3, 3] - b[f][:3, 3])) for f in common), 4)

    out.update(
        new_solver_s=new_wall,
        new_solver_cpu_s=new_cpu,
        todays_solver_s=old_wall,
        todays_solver_cpu_s=old_cpu,
        todays_iterations=old.iterations,
        ratio_cpu=round(new_cpu / old_cpu, 3),
        ratio_wall=round(new_wall / old_wall, 3),
        new_final_error=round(new.final_error, 3),
        todays_final_error=round(old.final_error, 3),
        max_diff_mm=diff_mm(new.state.map_T_rig, conv.world_T_cam),
        max_diff_mm_vs_todays_capped_lm=diff_mm(new.state.map_T_rig, old.world_T_cam),
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24, help="frames for the detection benchmark")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--solve-frames", type=int, default=700)
    ap.add_argument("--default-frames", type=int, default=6, help="frames for the defaults comparison")
    ap.add_argument("--bag", type=Path, help="TagSLAM detections bag (tagslam.yaml, cameras.yaml beside it)")
    ap.add_argument("--camera", default="cam0", help="with --bag: the camera of the one-camera solve")
    ap.add_argument("--rig", action="store_true", help="with --bag: also every camera as one rig")
    ap.add_argument("--no-baseline", action="store_true", help="with --bag: skip today's solver")
    args = ap.parse_args()
    if args.bag is not None:
        print(json.dumps({"bench": "tagslam_bag", **bench_bag(args.bag, args.camera, args.rig, not args.no_baseline)}))
        return
    rng = np.random.default_rng(0)
    out: dict[str, object] = {"bench": "tagslam"}
    out.update(bench_solve(args.solve_frames, rng))
    out.update(bench_detect(args.frames, args.workers, rng))
    out.update(bench_defaults(args.default_frames, 8, rng))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
