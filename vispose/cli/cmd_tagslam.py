"""``vispose tagslam``: camera poses from the AprilTags in a raw fisheye sequence (GTSAM)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from vispose.cli.framework import (
    add_camera,
    add_output,
    add_tag_detection,
    add_workers,
    number,
    positive_float,
    tag_detection,
    workers,
)
from vispose.cli.paths import FOLDER, add_input, folder_kind
from vispose.tagslam.bag_open import DEFAULT_MAX_BYTES

if TYPE_CHECKING:
    from vispose.tagslam.config import TagConfig

#: a tag SLAM output folder: what an earlier run wrote into it
RUN_FOLDER = folder_kind(
    "tag SLAM output folder",
    ("detections.json", "camera_poses.csv", "poses.yaml", "quality.csv", "camera_poses.yaml", "error_map.txt"),
)


def _claim(output: str) -> None:
    """Create the output folder with its marker before the run writes anything, so that a run
    killed on its first go (the detection cache half written, say) leaves a folder the next run
    takes as its own."""
    from pathlib import Path

    from vispose.output_marker import mark_output

    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    mark_output(out, RUN_FOLDER.name)


NAME = "tagslam"
HELP = (
    "camera poses from AprilTags (tag SLAM, GTSAM): raw fisheye images, or TagSLAM's own inputs "
    "(tagslam.yaml, cameras.yaml, camera_poses.yaml, a bag of detections)"
)
EXAMPLE = (
    "vispose tagslam --images seq/images --camera seq/camchain.yaml --tags seq/tags.yaml -o seq/tagslam --workers 2\n"
    "  vispose tagslam --images seq/images --camera seq/camchain.yaml --aprilgrid aprilgrid.yaml -o seq/tagslam\n"
    "  vispose tagslam --tagslam-config tagslam.yaml --cameras cameras.yaml --camera-poses camera_poses.yaml "
    "--bag tag_detections.bag -o out"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    add_input(src, ["--images"], kind=FOLDER, metavar="DIR", help="folder of the raw (distorted) frames (one camera)")
    add_input(
        src,
        ["--bag"],
        metavar="BAG",
        help="ROS1 bag (.bag or .bag.bz2) or ROS2 bag folder of AprilTag detections (apriltag_msgs, apriltag_ros)",
    )
    add_camera(parser, required=False, help="camera calibration (Kalibr, TagSLAM, ROS, OpenCV ...) for --images")
    add_input(
        parser, ["--cameras"], metavar="FILE", help="TagSLAM cameras.yaml (rig_body, tagtopic per camera); with --bag"
    )
    add_input(
        parser,
        ["--tags", "--tagslam-config"],
        dest="tags",
        metavar="FILE",
        help="tags.yaml, a TagSLAM tagslam.yaml (bodies:) or a saved poses.yaml",
    )
    add_input(
        parser,
        ["--aprilgrid"],
        metavar="FILE",
        help="Kalibr's aprilgrid.yaml, in place of --tags: the board is the tag map, read by the aprilgrid detector",
    )
    add_input(
        parser,
        ["--camera-poses"],
        metavar="FILE",
        help="TagSLAM camera_poses.yaml: extrinsic priors (missing: estimated)",
    )
    parser.add_argument(
        "--robust",
        action="store_true",
        help="with --bag: Huber loss and rejection above --drop-rms (default: plain least squares, as TagSLAM)",
    )
    parser.add_argument("--no-covariances", action="store_true", help="with --bag: skip the marginal covariances")
    parser.add_argument(
        "--max-bag-mb",
        type=number("--max-bag-mb", positive=True, max=1e7),
        default=DEFAULT_MAX_BYTES / (1 << 20),
        metavar="MB",
        help="with a .bag.bz2: refuse one that decompresses to more (default %(default).0f MB)",
    )
    add_output(parser, metavar="OUTDIR", help="folder for the results and the cache", kind=RUN_FOLDER)
    add_input(parser, ["--tag-map"], metavar="FILE", help="a poses.yaml from an earlier run: its tags become known")
    add_workers(parser, "tag detection processes")
    add_tag_detection(parser)
    parser.add_argument(
        "--pixel-noise", type=positive_float, default=1.0, metavar="PX", help="corner noise (default 1 px)"
    )
    parser.add_argument(
        "--drop-rms", type=positive_float, default=3.0, metavar="PX", help="reject observations above (3 px)"
    )
    parser.add_argument(
        "--motion-prior",
        nargs=2,
        type=positive_float,
        metavar=("POS_M", "ROT_DEG"),
        help="smooth-motion prior: sigmas of the pose change per frame (off by default)",
    )
    parser.add_argument("--interpolate", action="store_true", help="fill pose-less frames by slerp (marked)")
    parser.add_argument("--no-cache", action="store_true", help="detect again even if OUTDIR has a detection cache")


def _run_bag(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vispose.errors import VisposeError
    from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag

    options = BagOptions(
        robust=args.robust,
        drop_rms_px=args.drop_rms,
        covariances=not args.no_covariances,
        cameras=(args.camera_name,) if args.camera_name else (),
        max_bag_bytes=int(args.max_bag_mb * (1 << 20)),
    )
    cameras = args.cameras or args.camera
    if cameras is None:
        raise VisposeError("--cameras cameras.yaml is required with --bag")
    _claim(args.output)
    run = run_tagslam_bag(args.tags, cameras, args.camera_poses, args.bag, args.output, options)
    print(run.summary())
    out = Path(args.output)
    written = ", ".join(  # what write_bag_outputs wrote: each trajectory, a sigma file per moving body besides the rig
        [f"trajectory_{body}.tum" for body in run.trajectories()]
        + [f"trajectory_{body}_sigma.csv" for body in run.problem.moving]
    )
    files = "poses.yaml, camera_poses.yaml, calibration.yaml, tag_corners.txt, error_map.txt, "
    print(f"wrote {out}/: {written}, {files}tag_diagnostics.txt, time_diagnostics.txt")
    return 0


def _tags(args: argparse.Namespace) -> TagConfig | str:
    """The tag map: ``--tags`` (a path, read by run_tagslam) or the ``--aprilgrid`` board."""
    from vispose.errors import VisposeError

    if args.aprilgrid is None:
        if args.tags is None:
            raise VisposeError("--tags/--tagslam-config is required", hint="or --aprilgrid aprilgrid.yaml")
        return args.tags
    for flag, given in (("--tags", args.tags), ("--bag", args.bag), ("--tag-map", args.tag_map)):
        if given is not None:
            raise VisposeError(
                f"--aprilgrid and {flag} exclude each other", hint="the board's tags all have known poses"
            )
    from vispose.tagslam.aprilgrid import load_aprilgrid

    return load_aprilgrid(args.aprilgrid).tag_config()


def run(args: argparse.Namespace) -> int:
    import math
    from pathlib import Path

    from vispose.camera.files import load_camera
    from vispose.errors import VisposeError
    from vispose.tagslam.api import TagSlamOptions, run_tagslam

    tags = _tags(args)
    if args.bag is not None:
        return _run_bag(args)
    calib = args.camera or args.cameras
    if calib is None:
        raise VisposeError("--camera is required with --images", hint="or --cameras cameras.yaml --camera-name cam0")
    camera = load_camera(calib, args.camera_name)
    motion = None
    if args.motion_prior:
        motion = (float(args.motion_prior[0]), math.radians(float(args.motion_prior[1])))
    detector, filters = tag_detection(args)
    options = TagSlamOptions(
        workers=workers(args),
        detector=detector,
        **filters,
        pixel_noise=args.pixel_noise,
        drop_rms_px=args.drop_rms,
        motion_sigmas=motion,
        interpolate=args.interpolate,
        tag_map=Path(args.tag_map) if args.tag_map else None,
        use_cache=not args.no_cache,
    )
    _claim(args.output)
    result = run_tagslam(args.images, camera, tags, args.output, options)
    print(result.summary())
    moving = "".join(  # as write_outputs writes them
        f", trajectory_{body}.tum, trajectory_{body}_sigma.csv" for body in result.graph.world_T_body
    )
    print(
        f"wrote {Path(args.output) / 'camera_poses.csv'} and quality.csv, poses.yaml, tag_corners.txt, error_map.txt{moving}"
    )
    return 0
