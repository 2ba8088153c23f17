"""Regenerate the screenshots of docs/annotating.md from the real annotator under Xvfb.

    python3 docs/images/make_annotate_screenshots.py DATA [-o docs/images]

``DATA`` is a synthetic sequence (``uwhandles synth DATA --preset demo``); when
``DATA/tagslam/camera_poses.csv`` exists (``vispose tagslam ... -o DATA/tagslam``) its poses,
quality and tag corners are used, else the ground-truth camera poses. The objects start at their
ground-truth poses, one of them moved off so the alignment step has something to show; the
first is locked, and its consistency figure (with what counts as good) and label uncertainty
are measured in the background before the overview is taken. Images are written as palette
PNGs below 300 KB.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "fixtures"))


def save(img: np.ndarray, path: Path, limit: int = 300_000) -> None:
    pil = Image.fromarray(img)
    for colors in (256, 128, 64):
        q = pil.quantize(colors=colors, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
        q.save(path, optimize=True)
        if path.stat().st_size < limit:
            break
    print(f"{path.name}: {img.shape[1]}x{img.shape[0]}, {path.stat().st_size // 1024} KB")


def crop(img: np.ndarray, rect: tuple[float, float, float, float] | None) -> np.ndarray:
    if rect is None:
        return img
    x0, y0, x1, y1 = (int(round(v)) for v in rect)
    return img[max(0, y0) : y1, max(0, x0) : x1]


def main() -> int:
    from vispose.cli.framework import add_output

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    add_output(
        ap,
        required=False,
        default=ROOT / "docs" / "images",
        type=Path,
        metavar="DIR",
        help="folder for the PNGs (default docs/images)",
        legacy=["--out"],
    )
    ap.add_argument(
        "--shots",
        default="overview,focus,zoom,contact_sheet,review,depth",
        help="which screenshots to write (comma-separated; default all)",
    )
    args = ap.parse_args()
    shots = set(args.shots.split(","))

    def shot(name: str, img: np.ndarray) -> None:
        if name in shots:
            save(img, args.output / f"annotate_{name}.png")

    from gui_fixtures import xvfb_display

    from vispose.gui.app import AnnotatorApp
    from vispose.gui.session import start_session
    from vispose.transforms import make_T, rotvec_to_matrix

    data: Path = args.data
    tagslam = data / "tagslam"
    poses = (
        tagslam / "camera_poses.csv"
        if (tagslam / "camera_poses.csv").is_file()
        else data / "ground_truth" / "camera_poses.csv"
    )
    quality = tagslam / "quality.csv" if (tagslam / "quality.csv").is_file() else None
    tmp = Path(tempfile.mkdtemp(prefix="annotate_shots_"))
    try:
        with xvfb_display(1600, 1200):
            session = start_session(
                data / "images",
                data / "camchain.yaml",
                poses,
                models=data / "models.yaml" if (data / "models.yaml").is_file() else None,
                quality=quality,
                objects=data / "ground_truth" / "objects.yaml",
                project_path=tmp / "demo.vispose.json",
            )
            app = AnnotatorApp(session, size=(1440, 900))
            app.open()

            def pump(n: int = 4, settle: float = 0.0) -> None:
                end = time.monotonic() + settle
                for _ in range(n):
                    app.render_frame()
                while time.monotonic() < end:
                    app.render_frame()

            def measured(oid: int, timeout: float = 60.0) -> str:
                """Draw until the object's consistency figure is measured (in the background) at
                its pose; its line and the label uncertainty's."""
                end = time.monotonic() + timeout
                while time.monotonic() < end:
                    m = app.measured(oid)
                    if m is not None and not m.stale(session.project.instance(oid).world_T_obj):
                        break
                    app.loop_iteration()
                fig, unc, stale = app.consistency_lines(oid)
                if stale:
                    raise SystemExit(
                        f"make_annotate_screenshots: the figure of #{oid} was not measured in {timeout:g} s"
                    )
                pump(2)
                return f"{fig}; {unc}"

            posed = session.posed_frames()
            # a frame where most objects are in view
            app.goto(posed[len(posed) // 3])
            ids = sorted(session.project.instances)
            off = ids[1] if len(ids) > 1 else ids[0]
            T = np.array(session.project.instance(off).world_T_obj)
            T_off = make_T(rotvec_to_matrix([0.0, 0.0, math.radians(12)]) @ T[:3, :3], T[:3, 3] + [0.03, -0.02, 0.0])
            app.select(ids[0])  # the first object aligned and locked (before the move: undo takes the move back)
            app.toggle_lock()
            app.set_pose(off, T_off)
            session.prefetcher.wait_for(app.state.frame)
            app.state.view.show_boxes = True
            app.state.view.show_tags = False
            # the overview: the locked object's figure and sigma measured
            pump(8, settle=1.5)
            print(f"overview, #{ids[0]} (locked): {measured(ids[0])}")
            shot("overview", app.screenshot())
            app.select(off)
            # the Depth check of the misaligned object, then the same after Refine (R)
            if "depth" in shots:
                app.show_panel("depth")
                pump(10, settle=3.0)
                print(f"depth check, misaligned: {measured(off)}")
                rect = app.window_rect("Depth check")
                shot("depth", crop(app.screenshot(), rect))
                app.refine_selected()
                print(f"refine: {app.state.status}")
                pump(10, settle=3.0)
                print(f"depth check, refined: {measured(off)} (the captions)")
                save(crop(app.screenshot(), app.window_rect("Depth check")), args.output / "annotate_depth_refined.png")
                app.undo()
                app.show_panel("contact")
                pump(4)
            # the focus view of the misaligned object, gizmo in rotate mode
            app.gizmo_op = "rotate"
            pump(4, settle=0.5)
            shot("focus", crop(app.screenshot(), app.window_rect("Focus view")))
            # aligned again (undo), zoomed to the pixel at the object, solid + wireframe
            app.undo()
            app.state.view.show_boxes = False
            app.set_render_mode(ids[0], "solid")
            app.set_alpha(ids[0], 0.45)
            if len(ids) > 2:
                app.set_render_mode(ids[2], "wireframe")
            pump(3)
            from vispose.gui.viewport import zoom_about
            from vispose.transforms import invert_T

            c = (invert_T(app.world_T_cam()) @ session.project.instance(off).world_T_obj)[:3, 3]
            uv = session.camera.project(c[None])[0]
            xy = tuple(app.view.image_to_screen([uv])[0])
            app.state.view.zoom, app.state.view.center_uv = zoom_about(app.view, xy, 2.5 / app.view.zoom)
            app.state.view.center_uv = (float(uv[0]), float(uv[1]))
            app.state.view.fit = False
            app.state.view.enhancement.mode = "clahe"
            pump(6, settle=1.0)
            shot("zoom", crop(app.screenshot(), app.window_rect("Viewport")))
            # contact sheet across the sequence and the review panel with the tag-SLAM quality
            app.state.view.enhancement.mode = "none"
            app.fit_view()
            app.show_panel("contact")
            for i in posed[:: max(1, len(posed) // 6)]:
                session.prefetcher.request(i, 0.25)
            pump(10, settle=4.0)
            shot("contact_sheet", app.screenshot())
            # review: tag corners and their reprojection, two frames excluded, the quality strip
            app.state.view.show_tags = True
            for i in (posed[len(posed) // 2], posed[-3]):
                app.goto(i)
                app.toggle_frame_excluded()
            app.goto(posed[len(posed) // 3])
            app.show_panel("timeline")
            pump(4)
            app.show_panel("help")
            pump(8, settle=1.5)
            shot("review", app.screenshot())
            session.autosaver.saved()
            app.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
