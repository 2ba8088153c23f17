"""Benchmark of the synthetic-sequence generator: frames per second, image writing included.

Runs ``uwhandles.synth.generate`` for the ``tiny`` preset and at full resolution (the
``uwhandles`` preset's settings, a few frames), into temporary folders. The baseline, measured in
the same run on the same frames, is the renderer alone (one colour pass per frame, no water
model, no visibility pass, no PNG): ``ratio`` = generator fps / render-only fps says what the
rest of the pipeline costs. Each generator run is repeated (``--repeats``) and the median
reported with every run's figure, since the shared machine's load makes single runs of a few
seconds vary by +-20 %. Prints one JSON line. Targets on the 2-core CI machine: >= 10 fps for
tiny, >= 2 fps at full resolution.

    python3 bench/synth_bench.py [--tiny-frames 30] [--full-frames 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from uwhandles.synth import generate
from uwhandles.synth.generate import RENDER_TOLERANCE_PX, _camera, _render_objects, _visible_tiles, scene_and_path
from uwhandles.synth.presets import resolve_settings
from vispose.render import Renderer


def render_only_fps(preset: str, frames: int, seed: int) -> float:
    """Frames per second of the bare colour pass over the same scene and path."""
    s = resolve_settings(preset, frames, seed)
    cam = _camera(None, s.scale)
    _, meshes, scene, path = scene_and_path(s, cam)  # the generator's own scene and path
    renderer = Renderer(cam, tolerance_px=RENDER_TOLERANCE_PX)
    try:
        tiles, scenery, handles = _render_objects(renderer, scene, meshes)
        t0 = time.perf_counter()
        for i in range(frames):
            renderer.render(
                path.world_T_cam[i], _visible_tiles(tiles, path.world_T_cam[i], cam.max_angle) + scenery + handles
            )
        return frames / (time.perf_counter() - t0)
    finally:
        renderer.release()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiny-frames", type=int, default=30)
    ap.add_argument("--full-frames", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out: dict[str, object] = {"bench": "synth"}
    with tempfile.TemporaryDirectory() as tmp:
        for key, preset, n in (("tiny", "tiny", args.tiny_frames), ("full", "uwhandles", args.full_frames)):
            if n <= 0:
                continue
            runs = [
                generate(Path(tmp) / f"{key}{r}", preset=preset, frames=n, seed=args.seed, quiet=True)
                for r in range(max(1, args.repeats))
            ]
            fps = [r.frames_per_second for r in runs]
            res = runs[0]
            base = render_only_fps(preset, n, args.seed)
            out[f"{key}_frames"] = n
            out[f"{key}_fps"] = round(statistics.median(fps), 3)
            out[f"{key}_fps_runs"] = [round(f, 3) for f in fps]
            out[f"{key}_setup_s"] = round(statistics.median([r.seconds - r.frame_seconds for r in runs]), 3)
            out[f"{key}_render_only_fps"] = round(base, 3)
            out[f"{key}_ratio"] = round(statistics.median(fps) / base, 3)
            out[f"{key}_mb_per_frame"] = round(sum(p.stat().st_size for p in res.images_dir.iterdir()) / n / 1e6, 3)
    out["targets"] = {"tiny_fps": 10.0, "full_fps": 2.0}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
