"""Wide-lens render benchmark: every shared calibration and synthetic lenses up to 180 degrees.

For each camera, a 0.2 m box 1 m ahead (and four more around it) is rendered
(``Renderer.render_ids``, the export's id pass) ``--reps`` times; the median CPU time (this
process, llvmpipe's threads included: the comparable figure on a shared machine), the first
box's pixel count, the camera's max_angle and its tessellation density (``pixels_per_radian``)
are reported. Synthetic lenses: one 640 x 480 equidistant lens (theta_d rising to 180 degrees)
with max_angle 90, 100, 120, 150, 170 and 180 degrees and the automatic one;
``ratio_vs_100deg`` compares each with the 100-degree one measured in the same run (target
<= 1.5). The shared calibrations (``$VISPOSE_REALDATA`` or ``../shared/realdata``) are listed
when present. Prints ONE JSON line.

Run: ``python3 bench/wide_lens_bench.py [--reps 31]``
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from vispose.camera import KannalaBrandt
from vispose.camera.files import load_camera, load_camera_file
from vispose.render import Renderer, RenderObject
from vispose.render.gl_camera import pixels_per_radian

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fixtures"))

from paths import REALDATA  # noqa: E402


def _box_pose() -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, 0.4, 0.1]).as_matrix()
    T[:3, 3] = [0.0, 0.0, 1.0]
    return T


def _time(camera, reps: int) -> tuple[float, int]:
    """Median CPU seconds (this process, llvmpipe's threads included) of one id render of the
    box and four more boxes around it, and the first box's pixel count."""
    r = Renderer(camera)
    try:
        handle = r.upload(trimesh.creation.box((0.2, 0.2, 0.2)).subdivide().subdivide())
        obj = [RenderObject(handle, _box_pose(), 1)]
        for i, (x, y) in enumerate([(-0.5, 0.0), (0.5, 0.0), (0.0, -0.4), (0.0, 0.4)]):
            T = _box_pose()
            T[:3, 3] = [x, y, 1.2]
            obj.append(RenderObject(handle, T, i + 2))
        ids, _ = r.render_ids(np.eye(4), obj)  # warm up (shaders, buffers)
        times = []
        for _ in range(reps):
            t = time.process_time()
            r.render_ids(np.eye(4), obj)
            times.append(time.process_time() - t)
    finally:
        r.release()
    return statistics.median(times), int(np.count_nonzero(ids == 1))


def _row(label: str, camera, reps: int) -> dict[str, object]:
    seconds, px = _time(camera, reps)
    return {
        "camera": label,
        "size": f"{camera.width}x{camera.height}",
        "max_angle_deg": round(math.degrees(camera.max_angle), 1),
        "pixels": px,
        "ms": round(1000 * seconds, 2),
        "pixels_per_radian": round(pixels_per_radian(camera), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=31)
    args = ap.parse_args()
    synthetic = []
    base = {"k": (0.01, -0.002, 0.0, 0.0)}
    for deg in (100, 90, 120, 150, 170, 180, None):
        kw = {} if deg is None else {"max_angle": math.radians(deg)}
        cam = KannalaBrandt.create(640, 480, 170.0, 170.0, 319.5, 239.5, **base, **kw)
        synthetic.append(_row(f"synthetic {'auto' if deg is None else deg}", cam, args.reps))
    ref_ms = float(synthetic[0]["ms"])  # type: ignore[arg-type]
    for row in synthetic:
        row["ratio_vs_100deg"] = round(float(row["ms"]) / ref_ms, 3)  # type: ignore[arg-type]
    real = []
    realdata = REALDATA
    for f in sorted(realdata.glob("**/*.yaml")) if realdata.is_dir() else []:
        try:
            entries = load_camera_file(f).entries
        except Exception:  # not a calibration
            continue
        for e in entries:
            real.append(_row(f"{f.parent.name}/{f.name}:{e}", load_camera(f, e), args.reps))
    worst = max(float(r["ratio_vs_100deg"]) for r in synthetic)  # type: ignore[arg-type]
    out = {
        "bench": "wide_lens",
        "synthetic": synthetic,
        "calibrations": real,
        "worst_ratio_vs_100deg": worst,
        "target_ratio": 1.5,
        "min_pixels": min(int(r["pixels"]) for r in synthetic + real),  # type: ignore[call-overload]
    }
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
