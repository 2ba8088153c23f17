"""``uwhandles synth``: generate a synthetic UWHandles sequence with exact ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_camera, add_output
from vispose.cli.paths import folder_kind, json_key

NAME = "synth"
HELP = "generate a synthetic underwater fisheye sequence (handles, tags, seafloor) with exact ground truth"
EXAMPLE = (
    "uwhandles synth out/tiny --preset tiny --seed 3   |   uwhandles synth out/full --preset uwhandles --frames 200"
    "   |   uwhandles synth out/clear --occluders 0"
)


def holds_synthetic_sequence(folder: Path) -> bool:
    """A synthetic sequence: its manifest (``uwhandles.synth.writer.MANIFEST``) names the
    generator (the writer then checks it is this very sequence)."""
    generator = json_key(folder / "synth.json", "generator")
    return isinstance(generator, str) and generator.startswith("uwhandles")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from uwhandles.synth.presets import PRESETS
    from uwhandles.synth.scene import MAX_OCCLUDERS_PER_HANDLE, OCCLUDERS_PER_HANDLE

    add_output(
        parser,
        positional=True,
        help="output folder (new or empty, or holding this very sequence)",
        kind=folder_kind("synthetic sequence", (), holds_synthetic_sequence, marked=False),
    )
    parser.add_argument(
        "--preset",
        default="tiny",
        metavar="NAME",
        help="; ".join(f"{p.name}: {p.description}" for p in PRESETS.values()) + " (default tiny)",
    )
    parser.add_argument("--frames", type=int, metavar="N", help="number of frames (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed of scene and path (default 0)")
    parser.add_argument(
        "--scale", type=float, metavar="s", help="image scale of the 2448 x 2048 camera (default: the preset's)"
    )
    parser.add_argument(
        "--turbidity",
        type=float,
        default=1.0,
        metavar="t",
        help="water turbidity: 0 clear, 1 typical (default), 3 murky",
    )
    parser.add_argument(
        "--motion-blur",
        type=float,
        metavar="SEC",
        help="exposure time for motion blur in seconds, 0 = none (default: the preset's)",
    )
    parser.add_argument(
        "--occluders",
        type=int,
        default=OCCLUDERS_PER_HANDLE,
        metavar="N",
        help=f"mount panels, boulders and bars beside each handle, 0..{MAX_OCCLUDERS_PER_HANDLE} (default {OCCLUDERS_PER_HANDLE}); "
        "0 switches them off, e.g. --occluders 0 for unoccluded handles",
    )
    parser.add_argument(
        "--moving-handle",
        action="store_true",
        help="handle 1 and its tag board move as one body 'handle' (ground truth: "
        "ground_truth/trajectory_handle.tum, moving_body.yaml; objects.yaml gives its body_T_obj)",
    )
    add_camera(
        parser, required=False, help="another calibration (Kalibr, ROS, OpenCV ...); default: the real UWHandles lens"
    )


def run(args: argparse.Namespace) -> int:
    from uwhandles.synth import generate
    from vispose.progress import say

    camera = None
    if args.camera:
        from vispose.camera.files import load_camera

        camera = load_camera(args.camera, args.camera_name)
    result = generate(
        args.output,
        preset=args.preset,
        frames=args.frames,
        seed=args.seed,
        scale=args.scale,
        turbidity=args.turbidity,
        quiet=args.quiet,
        motion_blur_s=args.motion_blur,
        camera=camera,
        occluders=args.occluders,
        moving_handle=args.moving_handle,
    )
    if not result.skipped:
        say(f"images: {result.images_dir}  ground truth: {result.ground_truth}  tag SLAM input: {result.tags}")
        if (result.out_dir / "tags_moving.yaml").is_file():
            say(f"with the moving handle's tag board on its body: {result.out_dir / 'tags_moving.yaml'}")
    return 0
