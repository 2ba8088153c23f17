"""``vispose camera-info``: what a calibration file holds, and the field of view it gives."""

from __future__ import annotations

import argparse
import math

from vispose.cli.framework import add_camera

NAME = "camera-info"
HELP = "print a calibration file's camera: model, intrinsics, distortion, resolution, field of view (degrees)"
EXAMPLE = "vispose camera-info fisheye_calib.yaml --camera-name fisheye --json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_camera(
        parser,
        positional=True,
        help="Kalibr/TagSLAM/VisPose YAML, OpenCV %%YAML:1.0, or Basalt JSON",
        legacy_name=["--name"],
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def describe(cf: object) -> dict[str, object]:
    """The JSON-able summary printed by ``--json`` (``cf``: a :class:`vispose.camera.files.CameraFile`)."""
    from vispose.camera.files import CameraFile
    from vispose.camera.fov import field_of_view

    assert isinstance(cf, CameraFile)
    cam = cf.camera
    names = cam.distortion_names
    fov = field_of_view(cam)
    return {
        "file": str(cf.path),
        "format": cf.format,
        "name": cf.name,
        "entries": list(cf.entries),
        "model": cam.model,
        "resolution": [cam.width, cam.height],
        "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "distortion": dict(zip(names, cam.distortion)),
        "max_angle_deg": math.degrees(cam.max_angle),
        "max_angle_source": "automatic" if cam.max_angle == cam.with_default_max_angle().max_angle else "file",
        "max_angle_rule": cam.max_angle_rule,
        "fov_deg": fov.fov_deg(cam),
        "image_off_axis_deg": fov.off_axis,
        "field_of_view": fov.as_dict(),
        "camera": cam.to_dict(),
    }


def run(args: argparse.Namespace) -> int:
    import json

    from vispose.camera.files import load_camera_file

    cf = load_camera_file(args.camera, args.camera_name)
    info = describe(cf)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    fov, off, full = info["fov_deg"], info["image_off_axis_deg"], info["field_of_view"]
    assert isinstance(fov, dict) and isinstance(off, dict) and isinstance(full, dict)
    others = [e for e in cf.entries if e != cf.name]
    lines = [
        f"file:         {cf.path}",
        f"format:       {cf.format}",
        f"entry:        {cf.name}"
        + (f"   (also in this file: {', '.join(others)}; choose with --camera-name)" if others else ""),
        f"model:        {cf.camera.model}",
        f"resolution:   {cf.camera.width} x {cf.camera.height}",
        "intrinsics:   " + "  ".join(f"{k}={v:.6g}" for k, v in info["intrinsics"].items()),  # type: ignore[attr-defined]
        "distortion:   " + ("  ".join(f"{k}={v:.6g}" for k, v in info["distortion"].items()) or "none"),  # type: ignore[attr-defined]
        f"field of view: horizontal {fov['horizontal']:.1f} deg, vertical {fov['vertical']:.1f} deg, "
        f"diagonal {fov['diagonal']:.1f} deg",
        "image shows:  up to "
        + ", ".join(f"{k} {v:.1f}" for k, v in off.items() if k != "corners")
        + f" deg off axis at its edges, {off['corners']:.1f} deg at its farthest corner",
        *(f"note:         {n}" for n in full["notes"]),
        *(f"warning:      {w}" for w in full["warnings"]),
        f"max angle:    {info['max_angle_deg']:.2f} deg off the optical axis (rays beyond it are invalid; "
        + (f"automatic: {cf.camera.max_angle_rule})" if info["max_angle_source"] == "automatic" else "from the file)"),
    ]
    print("\n".join(lines))
    return 0
