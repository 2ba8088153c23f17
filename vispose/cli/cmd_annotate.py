"""``vispose annotate``: the desktop annotator (glfw window, imgui panels)."""

from __future__ import annotations

import argparse
import contextlib
import os
from pathlib import Path

from vispose.cli.framework import add_allow_outside, add_camera, add_models, add_output, image_size
from vispose.cli.paths import FOLDER, PROJECT, add_input

NAME = "annotate"
HELP = "align object models over a fisheye sequence in the desktop annotator (opens a window)"
EXAMPLE = (
    "vispose annotate seq.vispose.json   |   vispose annotate --images seq/images --camera camchain.yaml "
    "--poses tagslam/camera_poses.csv --quality tagslam/quality.csv -o seq.vispose.json"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("project", nargs="?", metavar="P.vispose.json", help="annotation project to open")
    new = parser.add_argument_group("start a new project (instead of opening one)")
    add_input(new, ["--images"], kind=FOLDER, metavar="DIR", help="folder of the frames")
    add_camera(new, required=False)
    add_input(new, ["--poses"], metavar="FILE", help="camera poses CSV image,x,y,z,qw,qx,qy,qz (world_T_cam)")
    add_models(new)
    add_input(new, ["--quality"], metavar="FILE", help="tag-SLAM quality.csv (flagged frames start excluded)")
    add_input(new, ["--objects"], metavar="FILE", help="object map YAML placing the objects")
    add_output(
        new,
        required=False,
        metavar="P.vispose.json",
        help="where to save the new project (default: next to DIR)",
        kind=PROJECT,
    )
    parser.add_argument(
        "--size",
        type=image_size("window size", min_size=(320, 240)),
        default=(1600, 1000),
        metavar="WxH",
        help="window size (default 1600x1000)",
    )
    parser.add_argument("--frame", type=int, metavar="N", help="start on frame N (0-based)")
    parser.add_argument(
        "--autosave-delay",
        type=float,
        default=2.0,
        metavar="S",
        help="autosave within S seconds of an edit (default 2)",
    )
    parser.add_argument("--reset-layout", action="store_true", help="start from the default panel layout")
    add_allow_outside(parser)


def _layout_file() -> Path:
    """Where the panel layout is kept between sessions (imgui's ini file)."""
    base = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config") / "vispose"
    return base / "annotator.ini"


def run(args: argparse.Namespace) -> int:
    from vispose.errors import VisposeError
    from vispose.gui.app import AnnotatorApp
    from vispose.gui.session import open_session, start_session
    from vispose.progress import say
    from vispose.project.lock import project_lock

    starting = any(getattr(args, k) for k in ("images", "camera", "poses"))
    if args.project and starting:
        raise VisposeError("give either a project or --images/--camera/--poses, not both", hint=EXAMPLE)
    if not (0.05 <= args.autosave_delay <= 600):
        raise VisposeError(
            f"--autosave-delay must be within 0.05..600 s, got {args.autosave_delay}", key="--autosave-delay"
        )
    with contextlib.ExitStack() as held:
        if args.project:
            if Path(args.project).is_file():  # (a missing one gets open_session's message)
                held.enter_context(project_lock(args.project))  # one annotator per project
            session = open_session(args.project, autosave_delay=args.autosave_delay, allow_outside=args.allow_outside)
        elif starting:
            missing = [f"--{k}" for k in ("images", "camera", "poses") if not getattr(args, k)]
            if missing:
                raise VisposeError(f"a new project needs {', '.join(missing)}", hint=EXAMPLE)
            session = start_session(
                args.images,
                args.camera,
                args.poses,
                camera_name=args.camera_name,
                models=args.models,
                quality=args.quality,
                objects=args.objects,
                project_path=args.output,
                autosave_delay=args.autosave_delay,
            )
            held.enter_context(project_lock(session.path))
            say(f"started {session.path}")
        else:
            raise VisposeError("nothing to open", hint=EXAMPLE)
        held.callback(session.close)
        ini = _layout_file()
        ini_path: Path | None = ini
        try:
            ini.parent.mkdir(parents=True, exist_ok=True)
            if args.reset_layout:
                ini.unlink(missing_ok=True)
        except OSError:  # a read-only home: the default layout, nothing remembered
            ini_path = None
        app = AnnotatorApp(session, size=args.size, ini_path=ini_path)
        if args.frame is not None:
            if not 0 <= args.frame < session.n_frames:
                raise VisposeError(f"--frame {args.frame} is outside 0..{session.n_frames - 1}", key="--frame")
            app.goto(args.frame)
        try:
            app.open()
            return app.run()
        finally:
            app.close()
