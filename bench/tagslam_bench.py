"""Tag SLAM benchmark: the solve of TagSLAM bags, this tree against a baseline commit in the same run. Prints ONE JSON line.

Cases, each ``python3 -m vispose tagslam --tagslam-config tagslam.yaml --cameras cameras.yaml
[--camera-poses camera_poses.yaml] --bag tag_detections.bag.bz2 -o OUT`` in a fresh output folder:

* ``one_camera``: TagSLAM's test_1 (one fisheye camera, 269 frames);
* ``rig``: test_20 (four fisheye cameras as one rig, 3001 frames);

from the shared real data (``tests/fixtures/paths.py``: ``$VISPOSE_REALDATA`` or
``shared/realdata`` above the checkout); a case whose data is absent is skipped with a note.
``--quick``: instead, the synthetic TagSLAM problem of ``tests/fixtures/tagslam_bag_fixtures.py``
(two fisheye cameras, a board, ``--quick-stamps`` stamps): cam0 alone (``--camera-name cam0``) and
both as the rig; seconds, for the smoke test.

Each case runs with the current tree and with the baseline (default ``4ccfa20``, ``--baseline
REV``: ``git archive REV`` unpacked into a temporary folder; ``--current REV`` likewise measures a
commit instead of the working tree, which on a shared checkout holds others' unfinished edits),
each its own interpreter with ``PYTHONPATH`` at that tree (checked: ``vispose`` must import from
it) and a neutral working folder, alternating which goes first per repeat (``--repeats``, medians reported). Per tree:
the command's wall and CPU seconds (its process tree's), the stages of its summary's ``time:``
line (read, init, solve: the solve proper, without Python's start and the files written) and
their sum ``solve_s``; per case the ratios current / baseline of ``solve_s`` and of the CPU
seconds (target: <= 1, no slower; on a shared machine the CPU ratio is the steadier one). A run
that fails gives its last stderr line and no ratio; a baseline that cannot be exported is noted,
the current tree still measured.

``--detect``: the detection benchmark instead (full-size 2448x2048 frames: our ``detect_images``
with 2 workers against pupil-apriltags alone, ``detect_ratio`` = alone / ours; the detector's
defaults against the previous ones on frames with 8 large and 8 small tags, CPU time).

Run: ``python3 bench/tagslam_bench.py [--baseline 4ccfa20] [--repeats 1] [--quick]``, or
``python3 bench/tagslam_bench.py --detect [--frames 24]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "fixtures"))

from paths import REALDATA  # noqa: E402

from uwhandles.synth.presets import UWHANDLES_CAMERA  # noqa: E402
from vispose.tagslam.detect import detect_images  # noqa: E402
from vispose.tagslam.detector import DetectorSettings, TagDetector, make_detector  # noqa: E402
from vispose.tagslam.tag_model import tag_image  # noqa: E402

DEFAULT_BASELINE = "4ccfa20"
#: the real-data cases: (name, TagSLAM test folder, camera picked or None for all)
CASES = (("one_camera", "test_1", None), ("rig", "test_20", None))
_TIME_LINE = re.compile(r"^time: (.*)$", re.MULTILINE)
_STAGE = re.compile(r"(\w+) ([0-9.]+) s")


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
    images = [_gray(p) for p in paths]
    det.detect(images[0])  # warm up
    c = time.process_time()
    found = 0
    for g in images:
        found += sum(1 for d in det.detect(g) if d.hamming == 0)
    return time.process_time() - c, found


def _gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise SystemExit(f"{path}: cannot be read back")
    return np.asarray(img, dtype=np.uint8)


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
            n_alone += len(det.detect(_gray(p)))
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


def export_tree(rev: str, dest: Path) -> tuple[str, str | None]:
    """Unpack commit ``rev`` of this repository into ``dest`` (``git archive``, read-only for the
    repository); returns its full id and None, or ``(rev, why)`` when it cannot."""
    got = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"], capture_output=True, text=True
    )
    if got.returncode != 0:
        return (
            rev,
            f"no commit {rev} in {ROOT} ({got.stderr.strip().splitlines()[-1] if got.stderr.strip() else 'git failed'})",
        )
    sha = got.stdout.strip()
    with subprocess.Popen(["git", "-C", str(ROOT), "archive", "--format=tar", sha], stdout=subprocess.PIPE) as proc:
        assert proc.stdout is not None
        with tarfile.open(fileobj=proc.stdout, mode="r|") as tar:
            tar.extractall(dest, filter="data")
    if proc.returncode != 0:
        return sha, f"git archive {sha} failed (exit {proc.returncode})"
    return sha, None


def _env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree)}


def check_tree(tree: Path, cwd: Path) -> str | None:
    """None when ``vispose`` imports from ``tree`` under its PYTHONPATH, else why not."""
    code = "import vispose, sys; sys.stdout.write(vispose.__file__)"
    got = subprocess.run([sys.executable, "-c", code], env=_env(tree), cwd=cwd, capture_output=True, text=True)
    where = Path(got.stdout.strip()).resolve() if got.returncode == 0 else None
    if where is None or tree.resolve() not in where.parents:
        return f"vispose imports from {where or got.stderr.strip()[-200:]}, not from {tree}"
    return None


def _command(folder: Path, bag: Path, out: Path, camera: str | None) -> list[str]:
    cmd = [sys.executable, "-m", "vispose", "tagslam", "--tagslam-config", str(folder / "tagslam.yaml")]
    cmd += ["--cameras", str(folder / "cameras.yaml"), "--bag", str(bag), "-o", str(out), "--quiet"]
    if (folder / "camera_poses.yaml").is_file():
        cmd += ["--camera-poses", str(folder / "camera_poses.yaml")]
    return cmd + (["--camera-name", camera] if camera else [])


def run_once(tree: Path, folder: Path, bag: Path, camera: str | None, work: Path, timeout: float) -> dict[str, object]:
    """One timed run of the command with ``tree``'s vispose: wall, CPU, stages, or the error."""
    out = Path(tempfile.mkdtemp(dir=work)) / "out"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        got = subprocess.run(
            _command(folder, bag, out, camera),
            env=_env(tree),
            cwd=work,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return {"error": f"over --timeout {timeout:g} s"}
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if got.returncode != 0:
        lines = (got.stderr or got.stdout).strip().splitlines()
        return {"error": f"exit {got.returncode}: {lines[-1] if lines else ''}"[:300]}
    m = _TIME_LINE.search(got.stdout)
    stages = {k: float(v) for k, v in _STAGE.findall(m.group(1))} if m else {}
    if not stages:
        return {"error": "no 'time:' line in the summary"}
    return {
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "stages_s": stages,
        "solve_s": round(sum(stages.values()), 2),
    }


def _median(runs: list[dict[str, object]]) -> dict[str, object]:
    bad = [r["error"] for r in runs if "error" in r]
    if bad:
        return {"error": bad[0], "runs": len(runs)}
    med = {k: round(statistics.median(float(r[k]) for r in runs), 2) for k in ("wall_s", "cpu_s", "solve_s")}  # type: ignore[arg-type]
    every = {f"{k}_runs": [r[k] for r in runs] for k in ("cpu_s", "solve_s")} if len(runs) > 1 else {}
    return {**med, "stages_s": runs[len(runs) // 2]["stages_s"], "runs": len(runs), **every}


def bench_case(
    trees: dict[str, Path], folder: Path, bag: Path, camera: str | None, work: Path, args: argparse.Namespace
) -> dict[str, object]:
    """Both trees on one case, alternating which goes first; medians and ratios."""
    runs: dict[str, list[dict[str, object]]] = {k: [] for k in trees}
    for r in range(args.repeats):
        for name in list(trees)[:: 1 if r % 2 == 0 else -1]:
            runs[name].append(run_once(trees[name], folder, bag, camera, work, args.timeout))
    out: dict[str, object] = {name: _median(rs) for name, rs in runs.items()}
    cur, base = out.get("current"), out.get("baseline")
    if isinstance(cur, dict) and isinstance(base, dict) and "error" not in cur and "error" not in base:
        for key, ratio in (("solve_s", "ratio_solve"), ("cpu_s", "ratio_cpu"), ("wall_s", "ratio_wall")):
            out[ratio] = round(float(cur[key]) / max(float(base[key]), 1e-9), 3)  # type: ignore[arg-type]
    return out


def _quick_problem(work: Path, stamps: int) -> Path:
    from tagslam_bag_fixtures import write_problem

    folder = work / "quick"
    write_problem(folder, n_stamps=stamps)
    return folder


def bench_solves(args: argparse.Namespace) -> dict[str, object]:
    out: dict[str, object] = {"bench": "tagslam_solve", "quick": args.quick, "target": "ratios <= 1 (no slower)"}
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    with tempfile.TemporaryDirectory(prefix="tagslam_bench_") as tmp:
        work = Path(tmp)
        trees: dict[str, Path] = {}
        if args.current is None:  # the working tree as it is (others' uncommitted edits included)
            head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
            dirty = subprocess.run(
                ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
            ).stdout.strip()
            out["current"] = {
                "tree": str(ROOT),
                "head": head.stdout.strip() or None,
                "uncommitted_changes": bool(dirty),
            }
            trees["current"] = ROOT
        else:
            (work / "current").mkdir()
            sha, why = export_tree(args.current, work / "current")
            out["current"] = {"rev": args.current, "commit": sha, **({"error": why} if why else {})}
            if why is not None:
                return out
            trees["current"] = work / "current"
        (work / "baseline").mkdir()
        sha, why = export_tree(args.baseline, work / "baseline")
        why = why or check_tree(work / "baseline", work)
        out["baseline"] = {"rev": args.baseline, "commit": sha, **({"error": why} if why else {})}
        if why is None:
            trees["baseline"] = work / "baseline"
        bad = check_tree(trees["current"], work)
        if bad:
            out["error"] = bad
            return out
        if args.quick:
            folder = _quick_problem(work, args.quick_stamps)
            cases = [("one_camera", folder, "cam0"), ("rig", folder, None)]
            label = f"synthetic: tests/fixtures/tagslam_bag_fixtures.py, {args.quick_stamps} stamps"
            bag_of = lambda f: f / "tag_detections.bag"  # noqa: E731
        else:
            cases = [(name, REALDATA / "tagslam_test" / test, cam) for name, test, cam in CASES]
            label = ""
            bag_of = lambda f: f / "tag_detections.bag.bz2"  # noqa: E731
        for name, folder, cam in [c for c in cases if c[0] in args.cases]:
            if not bag_of(folder).is_file():
                out[name] = {"skipped": f"no {bag_of(folder)} (the shared real data is absent)"}
                continue
            out[name] = {"data": label or str(folder), **bench_case(trees, folder, bag_of(folder), cam, work, args)}
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=DEFAULT_BASELINE, help=f"commit to compare with (default {DEFAULT_BASELINE})")
    ap.add_argument("--current", help="a commit to measure as the current tree (default: the working tree as it is)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each tree per case (medians)")
    ap.add_argument("--quick", action="store_true", help="a small synthetic problem instead of test_1 / test_20")
    ap.add_argument("--quick-stamps", type=int, default=12, help="with --quick: stamps of the synthetic problem")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per run")
    ap.add_argument("--cases", default="one_camera,rig", help="which cases (default both: one_camera,rig)")
    ap.add_argument("--detect", action="store_true", help="the detection benchmark instead")
    ap.add_argument("--frames", type=int, default=24, help="with --detect: frames of the detection benchmark")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--default-frames", type=int, default=6, help="with --detect: frames for the defaults comparison")
    args = ap.parse_args()
    if args.repeats < 1 or args.quick_stamps < 4:
        ap.error("--repeats must be >= 1 and --quick-stamps >= 4")
    args.cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    if not args.cases or set(args.cases) - {name for name, _, _ in CASES}:
        ap.error(f"--cases takes one_camera and/or rig, not {','.join(args.cases)!r}")
    if args.detect:
        rng = np.random.default_rng(0)
        out: dict[str, object] = {"bench": "tagslam_detect"}
        out.update(bench_detect(args.frames, args.workers, rng))
        out.update(bench_defaults(args.default_frames, 8, rng))
        print(json.dumps(out))
        return
    print(json.dumps(bench_solves(args)))


if __name__ == "__main__":
    main()
