"""Benchmark of the annotator's render loop (prints one JSON line).

A real annotator window (Xvfb when no DISPLAY is set) of 1280x1071 over a synthetic sequence of
2448x2048 JPEG frames with three models, measuring on this machine (Mesa llvmpipe):

* ``idle_fps``: frames/s of the render loop while nothing changes (the viewport's composite
  is cached; imgui redraws everything);
* ``edit_fps``: frames/s while the selected object moves every frame (only it is re-rendered
  over the cached frame and other models); ``edit_vs_idle`` = edit_fps / idle_fps, the same-run
  ratio that load on the machine does not move (1 = editing costs nothing over idle);
* ``switch_ms`` / ``switch_cold_ms``: time from stepping to the next frame until it is on screen
  at full resolution with the models, when the frame was prefetched / not yet decoded (the
  interactive loop's own passes: idle, it sleeps until input or the decoded frame wakes it);
* ``scrub_step_p95_ms`` (and ``_median_ms``, ``_max_ms``): the timeline dragged back and forth
  across the whole sequence twice, one frame per step as the slider reports it, each step taken
  as soon as the last frame is on screen (a drag as fast as the viewer follows): time from the
  slider's change (``goto`` through the app's call, as the slider does) until that frame is on
  screen with its models (at the resolution the viewport shows first); the 95th percentile
  over all steps;
* ``play_fps`` and ``play_interval_p95_ms``: frames shown per second while playing at 10 fps
  (from the intervals between shown frames: counting frames in a fixed window would lose up
  to one at its ends) and the 95th percentile of those intervals; ``play_skipped``: frames the
  playhead jumped over (none when every due frame was shown);
* ``remeasure_ms`` (and ``_max_ms``): time from moving the selected object (one coarse nudge)
  until its consistency figure, stale from that moment, is measured again in the background and
  shown (the interactive loop's own passes; median over ``--moves`` moves, after a first
  measure that starts the worker's renderer), and ``remeasure_cpu_ms``: the CPU time of the
  measuring thread per measure (what load on the machine does not stretch; OpenCV's and the
  renderer's own worker threads are not counted);
* ``baseline_fps``: the naive loop (upload the full frame and render the models at full
  resolution every frame), measured in the same run; ``idle_speedup`` = idle_fps / baseline_fps.

Targets (issue 19): dragging >= 30 fps, a warm frame step <= 50 ms and a cold one <= 150 ms,
p95 frame step while scrubbing <= 100 ms, playback at 10 fps with no skipped frame; issue 27:
the consistency figure measured again within about a second of a move (``remeasure_ms`` <= 1000).

Usage: ``python3 bench/gui_bench.py [--frames 12] [--play-seconds 3]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

WINDOW = (1280, 1071)
FRAME = (2448, 2048)


@contextlib.contextmanager
def display():
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    exe = shutil.which("Xvfb")
    if exe is None:
        raise SystemExit("gui_bench: no DISPLAY and no Xvfb")
    n = next(i for i in range(120, 200) if not Path(f"/tmp/.X11-unix/X{i}").exists())
    proc = subprocess.Popen(
        [exe, f":{n}", "-screen", "0", "1600x1200x24", "-nolisten", "tcp"], stderr=subprocess.DEVNULL
    )
    for _ in range(100):
        if Path(f"/tmp/.X11-unix/X{n}").exists():
            break
        time.sleep(0.05)
    os.environ["DISPLAY"] = f":{n}"
    try:
        yield f":{n}"
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def make_data(root: Path, n_frames: int) -> Path:
    """A 2448x2048 sequence, its camera and poses, and a project with three models."""
    from vispose.camera import KannalaBrandt
    from vispose.camera.files import save_camera_kalibr
    from vispose.poses import save_pose_csv
    from vispose.project import new_project, save_project
    from vispose.transforms import make_T, rotvec_to_matrix

    W, H = FRAME
    cam = KannalaBrandt.create(W, H, 700.0, 700.0, (W - 1) / 2, (H - 1) / 2, (0.01, -0.005, 0.0, 0.0), np.radians(95))
    images = root / "images"
    images.mkdir(parents=True)
    rng = np.random.default_rng(0)
    base = cv2.resize((rng.random((H // 8, W // 8, 3)) * 255).astype(np.uint8), (W, H), interpolation=cv2.INTER_CUBIC)
    poses = {}
    for i in range(n_frames):
        img = np.roll(base, 16 * i, axis=1)
        cv2.imwrite(str(images / f"{i:06d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        poses[f"{i:06d}.jpg"] = make_T(rotvec_to_matrix([0.0, 0.01 * i, 0.0]), [0.005 * i, 0.0, 0.0])
    save_camera_kalibr(root / "camchain.yaml", cam)
    save_pose_csv(root / "poses.csv", poses)
    project = new_project(images, root / "camchain.yaml", root / "poses.csv", name="bench")
    for k, model in enumerate(("umichhandle", "soihandle", "whoihandle")):
        project.add_instance(model, make_T(rotvec_to_matrix([0.3 * k, 0.5, 0.0]), [-0.25 + 0.25 * k, 0.05, 0.7]))
    path = root / "bench.vispose.json"
    save_project(project, path)
    return path


def _fps(times: list[float]) -> float:
    return 1.0 / float(np.median(times)) if times else 0.0


def remeasure_times(app, moves: int) -> list[float]:
    """Seconds from each coarse nudge of the selection until its fresh consistency figure is
    taken, in the interactive loop (after a first measure, not counted)."""
    sel = app.state.selected

    def fresh() -> bool:
        m = app.measured(sel)
        return (
            m is not None and not m.stale(app.project.instance(sel).world_T_obj) and m.frames == app.state.depth_frames
        )

    t0 = time.perf_counter()
    while not fresh() and time.perf_counter() - t0 < 30.0:
        app.loop_iteration()
    out = []
    for k in range(moves):
        app.nudge_translate(0, 1 if k % 2 else -1)
        assert not fresh()  # stale the moment it moved
        t0 = time.perf_counter()
        while not fresh() and time.perf_counter() - t0 < 10.0:
            app.loop_iteration()
        out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--play-seconds", type=float, default=3.0)
    ap.add_argument("--idle-frames", type=int, default=40)
    ap.add_argument("--moves", type=int, default=5, help="moves of the consistency re-measure")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from vispose.gui.app import AnnotatorApp
    from vispose.gui.panels.viewport_panel import frame_scale
    from vispose.gui.session import open_session
    from vispose.render import RenderObject

    tmp = Path(tempfile.mkdtemp(prefix="gui_bench_"))
    try:
        path = make_data(tmp, args.frames)
        with display():
            session = open_session(path, autosave_delay=600.0)
            app = AnnotatorApp(session, size=WINDOW)
            app.open()
            try:
                session.prefetcher.wait_for(0)
                for _ in range(6):
                    app.render_frame()
                # idle
                idle = []
                for _ in range(args.idle_frames):
                    t0 = time.perf_counter()
                    app.render_frame()
                    idle.append(time.perf_counter() - t0)
                # editing: the selection moves every frame
                edit = []
                for k in range(15):
                    t0 = time.perf_counter()
                    app.nudge_translate(0, 1 if k % 2 else -1, fine=True)
                    app.render_frame()
                    edit.append(time.perf_counter() - t0)
                # frame switch, paused: prefetched (warm) and not yet decoded (cold)
                warm, cold = [], []
                scale = frame_scale(app)

                def shown(i: int) -> bool:
                    """Frame i on screen with its models, from the full-resolution decode."""
                    key = app.scene.composite.key
                    full = session.prefetcher.get(i, 1.0)
                    return key is not None and key[1][0] == i and full is not None and full.shape[1] == FRAME[0]

                for i in range(1, min(args.frames, 7)):
                    session.prefetcher.wait_for(i)  # what the paused viewport prefetches:
                    session.prefetcher.wait_for(i, scale, exact=True)  # the frame and its display copy
                    t0 = time.perf_counter()
                    app.goto(i)
                    app.render_frame()
                    assert shown(i)
                    warm.append(time.perf_counter() - t0)
                    for _ in range(2):
                        app.render_frame()
                far = [i for i in range(args.frames - 1, 6, -2)][:3]
                for i in far:
                    t0 = time.perf_counter()
                    app.goto(i)
                    while not shown(i) and time.perf_counter() - t0 < 10.0:
                        app.loop_iteration()  # the interactive loop: idle, it waits for the decode
                    cold.append(time.perf_counter() - t0)
                # scrubbing: the timeline dragged back and forth, one frame per step
                app.goto(0)
                session.prefetcher.wait_for(0)
                for _ in range(3):
                    app.render_frame()

                def on_screen(i: int) -> bool:
                    key = app.scene.composite.key
                    return key is not None and key[1][0] == i

                n = args.frames
                sweep = list(range(1, n)) + list(range(n - 2, -1, -1))
                scrub = []
                for i in sweep * 2:
                    t0 = time.perf_counter()
                    app.call("goto", i)
                    app.render_frame()
                    while not on_screen(i) and time.perf_counter() - t0 < 10.0:
                        app.render_frame()
                    scrub.append(time.perf_counter() - t0)
                # playback at 10 fps
                app.goto(0)
                app.state.playback.fps = 10.0
                app.play(session.clock())
                shown: list[float] = []
                shown_frames: list[int] = []
                last = app.state.frame
                t_end = time.perf_counter() + args.play_seconds
                while time.perf_counter() < t_end:
                    app.loop_iteration()  # the interactive loop's own pass (with its pacing)
                    key = app.scene.composite.key
                    if key is not None and key[1][0] == app.state.frame and app.state.frame != last:
                        shown.append(time.perf_counter())
                        shown_frames.append(app.state.frame)
                        last = app.state.frame
                app.pause()
                intervals = np.diff(shown) if len(shown) > 1 else np.array([np.inf])
                play_fps = 1.0 / float(np.mean(intervals))
                skipped = int(np.sum(np.maximum(np.diff(shown_frames) - 1, 0))) if len(shown_frames) > 1 else 0
                # the consistency figure: stale the moment the selection moves, measured again
                # in the background once it stays put, then shown
                remeasure = remeasure_times(app, args.moves)
                timings = list(app.consistency_worker().timings)[-args.moves :]
                remeasure_cpu_ms = round(1000 * float(np.median([cpu for _, cpu in timings])), 1)
                # baseline: upload the full frame and render the models at full resolution every frame
                scene = app.scene
                cam = session.camera
                image = session.prefetcher.wait_for(0)
                objs = [
                    RenderObject(scene.handle(i.model), i.world_T_obj, i.id, (0.2, 0.9, 0.2), 0.8, "outline")
                    for i in session.project.sorted_instances()
                ]
                full_tex = scene.ctx.texture(FRAME, 3, alignment=1)
                out_tex = scene.ctx.texture(FRAME, 4)
                fbo = scene.ctx.framebuffer([out_tex])
                base = []
                for _ in range(5):
                    t0 = time.perf_counter()
                    full_tex.write(image.tobytes(), alignment=1)
                    scene.renderer.set_camera(cam)
                    scene.renderer.draw_to_framebuffer(fbo, session.world_T_cam(0), objs, full_tex, (0, 0, *FRAME))
                    scene.composite.key = None  # the loop's own composite is redone too
                    app.render_frame()
                    base.append(time.perf_counter() - t0)
                fbo.release()
                out_tex.release()
                full_tex.release()
                result = {
                    "bench": "gui",
                    "window": f"{WINDOW[0]}x{WINDOW[1]}",
                    "frame": f"{FRAME[0]}x{FRAME[1]}",
                    "models": 3,
                    "renderer": scene.ctx.info.get("GL_RENDERER", ""),
                    "idle_fps": round(_fps(idle), 1),
                    "idle_frame_ms": round(1000 * float(np.median(idle)), 1),
                    "edit_fps": round(_fps(edit), 1),
                    "edit_vs_idle": round(_fps(edit) / max(_fps(idle), 1e-9), 2),
                    "switch_ms": round(1000 * float(np.median(warm)), 1),
                    "switch_max_ms": round(1000 * float(np.max(warm)), 1),
                    "switch_cold_ms": round(1000 * float(np.median(cold)), 1) if cold else None,
                    "scrub_steps": len(scrub),
                    "scrub_step_median_ms": round(1000 * float(np.median(scrub)), 1),
                    "scrub_step_p95_ms": round(1000 * float(np.percentile(scrub, 95)), 1),
                    "scrub_step_max_ms": round(1000 * float(np.max(scrub)), 1),
                    "play_fps": round(play_fps, 2),
                    "play_frames_shown": len(shown),
                    "play_skipped": skipped,
                    "play_interval_p95_ms": round(1000 * float(np.percentile(intervals, 95)), 1),
                    "remeasure_ms": round(1000 * float(np.median(remeasure)), 1),
                    "remeasure_max_ms": round(1000 * float(np.max(remeasure)), 1),
                    "remeasure_cpu_ms": remeasure_cpu_ms,
                    "baseline_fps": round(_fps(base), 2),
                    "idle_speedup": round(_fps(idle) / max(_fps(base), 1e-9), 1),
                    "targets_met": bool(
                        _fps(edit) >= 30
                        and np.median(warm) <= 0.050
                        and (np.median(cold) <= 0.150 if cold else True)
                        and np.percentile(scrub, 95) <= 0.100
                        and play_fps >= 9.5
                        and skipped == 0
                        and np.median(remeasure) <= 1.0
                    ),
                    "cpus": os.cpu_count(),
                    "load_avg_1m": round(os.getloadavg()[0], 2),  # other work sharing the CPUs
                }
            finally:
                app.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
