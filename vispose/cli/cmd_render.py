"""``vispose render``: draw models through the calibrated camera over an image (alignment check)."""

from __future__ import annotations

import argparse

from vispose.cli.framework import add_allow_outside, add_camera, add_models, add_output, parse_floats
from vispose.cli.paths import IMAGE, Input, add_input, registry_meshes

NAME = "render"
HELP = "draw models at given camera-frame poses over an image, through the real (fisheye) camera model"
EXAMPLE = (
    "vispose render --camera camchain.yaml --image 000123.png --model umichhandle "
    "--T-cam-obj 0.1,0.05,0.6,1,0,0,0 -o overlay.png --mode outline"
)


def _pose7(text: str) -> list[float]:
    return parse_floats(text, 7, "--T-cam-obj")


def _bgr(text: str) -> list[float]:
    vals = parse_floats(text, 3, "--color")
    if not all(0.0 <= v <= 255.0 for v in vals):
        raise argparse.ArgumentTypeError(f"--color needs three values b,g,r in 0..255, got {text!r}")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_camera(parser, help="calibration file (any supported format)")
    add_input(parser, ["--image"], metavar="IMG", help="image to draw over (default: black at the camera size)")
    parser.add_argument(
        "--model",
        action="append",
        required=True,
        metavar="NAME_OR_FILE",
        help="model name in the registry or a mesh file (OBJ, PLY, STL, GLB); repeat for several objects",
    )
    parser.add_argument(
        "--T-cam-obj",
        dest="poses",
        action="append",
        required=True,
        type=_pose7,
        metavar="x,y,z,qw,qx,qy,qz",
        help="object pose in the camera frame (metres, quaternion w first); one per --model",
    )
    add_models(
        parser, help="models registry to find --model names in (default: the shipped one)", legacy=["--registry"]
    )
    add_allow_outside(
        parser, "model files outside the --models registry's folder (and OBJ textures outside the OBJ's)", "registries"
    )
    parser.add_argument(
        "--mode",
        choices=("solid", "textured", "wireframe", "outline"),
        default="textured",
        help="draw mode (default textured: the mesh's own colours)",
    )
    parser.add_argument("--color", type=_bgr, metavar="B,G,R", help="flat colour 0..255 (default: per object)")
    parser.add_argument("--alpha", type=float, default=0.6, help="opacity over the image, 0..1 (default 0.6)")
    parser.add_argument("--outline-px", type=int, choices=(1, 2), default=2, help="outline width (default 2)")
    parser.add_argument("--no-lighting", action="store_true", help="flat colours without shading")
    parser.add_argument(
        "--scale-camera", action="store_true", help="accept an image that is a resize of the calibrated size"
    )
    add_output(parser, metavar="OUT.png", help="image to write", kind=IMAGE)


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """The mesh files ``--model`` names: files given directly, and registry entries."""
    from pathlib import Path

    files = [Input("--model", Path(m)) for m in args.model if Path(m).is_file()]
    return files + registry_meshes(args.models, used=args.model) if args.models else files


def run(args: argparse.Namespace) -> int:

    import numpy as np

    from vispose.camera.files import fit_camera_to_image, load_camera
    from vispose.errors import VisposeError
    from vispose.io_utils import save_bytes
    from vispose.models import load_registry, resolve_model
    from vispose.progress import say
    from vispose.render import Renderer, RenderObject, object_colour
    from vispose.render.visibility import cull_reason
    from vispose.sequence import check_image_output, encode_image, load_image
    from vispose.transforms import pose7_to_T

    if len(args.model) != len(args.poses):
        raise VisposeError(
            f"got {len(args.model)} --model but {len(args.poses)} --T-cam-obj",
            hint="give one --T-cam-obj per --model, in the same order",
        )
    if not 0.0 <= args.alpha <= 1.0:
        raise VisposeError(f"--alpha must be within 0..1, got {args.alpha}")
    check_image_output(args.output)
    cam = load_camera(args.camera, args.camera_name)
    background = None
    if args.image:
        background = load_image(args.image)
        h, w = background.shape[:2]
        cam = fit_camera_to_image(cam, w, h, scale_camera=args.scale_camera, image=args.image)
    registry = load_registry(args.models, allow_outside=args.allow_outside) if args.models else None
    renderer = Renderer(cam, outline_px=args.outline_px)
    objects = []
    vertices = []
    for i, (name, pose) in enumerate(zip(args.model, args.poses)):
        info = resolve_model(name, registry)
        mesh = info.load_mesh()
        vertices.append(np.asarray(mesh.vertices, dtype=np.float64))
        handle = renderer.upload(mesh)
        color = tuple(v / 255.0 for v in args.color) if args.color else None
        if color is None and args.mode != "textured":
            color = object_colour(i + 1)
        objects.append(RenderObject(handle, pose7_to_T(pose), i + 1, color=color, alpha=args.alpha, mode=args.mode))
    result = renderer.render(np.eye(4), objects, background, lighting=not args.no_lighting)
    save_bytes(args.output, encode_image(args.output, result.color))
    for st in result.stats().values():
        say(f"object {st.object_id} ({args.model[st.object_id - 1]}): {st.pixel_count} visible px, box {st.bbox_xywh}")
    missing = {o.object_id for o in objects} - set(result.stats())
    for oid in sorted(missing):
        T = objects[oid - 1].world_T_obj
        why = cull_reason(cam, vertices[oid - 1] @ T[:3, :3].T + T[:3, 3])
        say(f"object {oid} ({args.model[oid - 1]}): nothing rendered: {why}")
    say(f"wrote {args.output}")
    return 0
