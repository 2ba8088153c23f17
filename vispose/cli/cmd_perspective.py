"""``vispose perspective``: the virtual perspective view of a fisheye image (the paper's "perspective" input)."""

from __future__ import annotations

import argparse

from vispose.cli.framework import add_camera, add_output, image_size, number, parse_floats
from vispose.cli.paths import IMAGE, add_input

NAME = "perspective"
HELP = "render the virtual perspective (gnomonic) view of a fisheye image, centred on a pixel or a 3D direction"
EXAMPLE = (
    "vispose perspective 000123.png --camera fisheye_calib.yaml --camera-name fisheye --pixel 1800,900 -o view.png"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["image"], metavar="IMAGE", help="fisheye image (png, jpg, ...)")
    add_camera(parser, help="calibration file of the image (any supported format)", legacy_name=["--name"])
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--pixel", metavar="U,V", type=lambda t: parse_floats(t, 2, "--pixel"), help="centre on this fisheye pixel"
    )
    where.add_argument(
        "--direction",
        metavar="X,Y,Z",
        type=lambda t: parse_floats(t, 3, "--direction"),
        help="centre on this ray (camera frame)",
    )
    parser.add_argument(
        "--size",
        type=image_size("--size", square=True, image_limit=True),
        default=(400, 400),
        metavar="N|WxH",
        help="virtual image size (default 400)",
    )
    parser.add_argument(
        "--focal",
        type=number("--focal", positive=True, max=1e6),
        default=350.0,
        metavar="PX",
        help="virtual focal length in pixels (default 350)",
    )
    parser.add_argument(
        "--scale-camera", action="store_true", help="accept an image that is a uniform resize of the calibrated size"
    )
    add_output(parser, metavar="OUT.png", help="image to write", kind=IMAGE)


def run(args: argparse.Namespace) -> int:
    import math

    import numpy as np

    from vispose.camera.files import fit_camera_to_image, load_camera_file
    from vispose.errors import VisposeError
    from vispose.io_utils import save_bytes
    from vispose.progress import say
    from vispose.sequence import check_image_output, encode_image, load_image
    from vispose.spherical import perspective_view, viewpoint

    check_image_output(args.output)
    cf = load_camera_file(args.camera, args.camera_name)
    cam = cf.camera
    img = load_image(args.image)
    h, w = img.shape[:2]
    cam = fit_camera_to_image(
        cam, w, h, scale_camera=args.scale_camera, image=args.image, label=f"camera {cf.name} of {args.camera}"
    )
    if not (math.isfinite(args.focal) and args.focal > 0):
        raise VisposeError(f"--focal must be positive, got {args.focal}", key="--focal")
    if args.pixel is not None:
        if not cam.in_image([args.pixel])[0]:
            raise VisposeError(f"pixel {args.pixel} lies outside the {w}x{h} image", key="--pixel")
        ray, ok = cam.unproject_valid([args.pixel])
        if not ok[0]:
            raise VisposeError(f"pixel {args.pixel} is outside the lens's field of view", key="--pixel")
        direction = ray[0]
    else:
        direction = np.asarray(args.direction, dtype=np.float64)
        if not np.all(np.isfinite(direction)) or np.linalg.norm(direction) == 0:
            raise VisposeError("--direction must be a nonzero finite vector", key="--direction")
    theta0, phi0 = viewpoint(direction)
    view = perspective_view(img, cam, theta0, phi0, size=args.size, focal=args.focal, cache=False)
    save_bytes(args.output, encode_image(args.output, view))
    say(
        f"wrote {args.output} ({args.size[0]}x{args.size[1]}, focal {args.focal:g} px) looking at "
        f"theta0={math.degrees(theta0):.2f} deg, phi0={math.degrees(phi0):.2f} deg"
    )
    return 0
