"""``vispose project place --model NAME``: add a new object headless (``cmd_project`` calls these).

``--click IMAGE,U,V`` is the annotator's Add at click (standing on the nearest mapped tag's
plane, then the coarse orientation search), ``--on-tag N`` Place on tag (the mount offset, then
the search about the tag's normal), ``--points clicks.csv`` the click solve. Every automatic
result goes through :mod:`vispose.project.refine.accept`: the line printed says whether the
search's pose was kept or reverted, and why.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from vispose.errors import VisposeError


def add_arguments(place: argparse.ArgumentParser, how: Any) -> None:
    """The flags of adding (``--model``, ``--name``, ``--click``, ``--no-search``) beside ``--object``."""
    place.add_argument("--model", metavar="NAME", help="add a new instance of this model (instead of --object)")
    place.add_argument("--name", metavar="NAME", help="the new instance's name (with --model; default <model>_<id>)")
    place.add_argument(
        "--body",
        metavar="NAME",
        help="with --model: mount the new instance on this moving body (its pose is then body_T_obj)",
    )
    how.add_argument(
        "--click",
        metavar="IMAGE,U,V",
        help="Add at click: the pixel U,V of image IMAGE (file name) on the object's footprint",
    )
    place.add_argument(
        "--no-search",
        action="store_true",
        help="skip the orientation search after --click / --on-tag (keep the upright / mount pose)",
    )


def parse_click(text: str, frames: list[str]) -> tuple[int, np.ndarray]:
    """``(frame index, pixel)`` of ``IMAGE,U,V``."""
    parts = str(text).rsplit(",", 2)
    try:
        uv = np.array([float(parts[1]), float(parts[2])]) if len(parts) == 3 else None
    except ValueError:
        uv = None
    if uv is None or not np.all(np.isfinite(uv)):
        raise VisposeError(f"--click must be IMAGE,U,V (a file name and a pixel), got {text!r}", key="--click")
    if parts[0] not in frames:
        raise VisposeError(
            f"--click: image {parts[0]!r} is not a frame of the project", key="--click", hint="give its file name"
        )
    return frames.index(parts[0]), uv


def check_object_or_model(args: argparse.Namespace, project: Any, inputs: Any) -> None:
    """Exactly one of ``--object`` / ``--model``; ``--click`` only with ``--model``; a known model."""
    if (args.object is None) == (args.model is None):
        raise VisposeError("give one of --object ID (move it) or --model NAME (add one)", key="--object")
    if args.click and args.model is None:
        raise VisposeError("it adds a new object: give --model NAME, not --object", key="--click")
    if args.name is not None and args.model is None:
        raise VisposeError("--name names a new object: give it with --model", key="--name")
    if args.body is not None:
        if args.model is None:
            raise VisposeError("--body mounts a new object: give it with --model", key="--body")
        if args.body not in project.body_poses:
            known = ", ".join(sorted(project.body_poses)) or "none (the project was made without --body-poses)"
            raise VisposeError(
                f"--body: no moving body {args.body!r} in the project", key="--body", hint=f"bodies: {known}"
            )
    if args.model is not None:
        inputs.model_info(args.model)  # an unknown model is one line naming the registry


def add(args: argparse.Namespace, project: Any, inputs: Any) -> tuple[int, np.ndarray, str]:
    """Add ``--model`` by ``--click``, ``--on-tag`` or ``--points`` (on ``--body``: its
    ``body_T_obj``); ``(id, pose, line)``."""
    from vispose.cli.project_sigma import click_sigma
    from vispose.project.bodies import click_poses
    from vispose.project.placing import load_tag_map
    from vispose.project.refine.placement import add_at_click

    uncertainty, body = None, args.body
    if args.click:
        frame, uv = parse_click(args.click, list(inputs.sequence.frames))
        tags = load_tag_map(project.inputs.poses.path)
        if body is not None:
            T, line = click_on_body(project, inputs, args.model, frame, uv, tags, body)
        else:
            pl = add_at_click(project, inputs, args.model, frame, uv, tags, search=not args.no_search)
            T, line = pl.world_T_obj, pl.message
    elif args.on_tag is not None:
        T, line = on_tag(args, project, inputs, args.model, body=body)
    else:
        poses, cov = click_poses(project, inputs, body)
        fit = from_points(args, inputs, poses=poses, body=body)
        uncertainty = click_sigma(inputs, args.model, fit, poses, cov)  # and the depth warning
        T, line = fit.world_T_obj, f"click residual RMS {fit.rms_px:.2f} px over {len(fit.clicks)} clicks"
    if body is None:
        inst = project.add_instance(args.model, T, name=args.name, uncertainty=uncertainty)
    else:
        inst = project.add_instance(args.model, name=args.name, uncertainty=uncertainty, body=body, body_T_obj=T)
    return inst.id, np.asarray(T, dtype=np.float64), line


def from_points(
    args: argparse.Namespace,
    inputs: Any,
    start: np.ndarray | None = None,
    *,
    poses: dict[str, np.ndarray] | None = None,
    body: str | None = None,
) -> Any:
    """``--points``: the click solve (a :class:`~vispose.project.placing.ClickFit`; from
    ``start``, the object's pose, when it moves one) against ``poses`` (default the camera
    poses; :func:`vispose.project.bodies.click_poses`); errors about the clicks name their file."""
    from vispose.project.placing import load_clicks_csv, solve_from_clicks

    try:
        clicks = load_clicks_csv(args.points)
        if poses is None:
            poses = inputs.poses_by_name()
        if body is not None:
            world = inputs.poses_by_name()
            bodyless = sorted({c.image for c in clicks if c.image in world and c.image not in poses})
            if bodyless:
                raise VisposeError(
                    f"body {body!r} has no pose in the clicked image(s) {', '.join(bodyless[:3])}",
                    hint="click in frames where tag SLAM posed the body (its trajectory_<body>.tum has their stamps)",
                )
        return solve_from_clicks(inputs.camera, clicks, poses, initial_world_T_obj=start)
    except VisposeError as e:
        raise VisposeError(e.message, path=e.path or args.points, key=e.key, hint=e.hint) from None


def click_on_body(
    project: Any, inputs: Any, model: str, frame: int, pixel_uv: np.ndarray, tags: Any, body: str
) -> tuple[np.ndarray, str]:
    """Add at click for an object on moving body ``body``: standing on the nearest tag's plane
    in the clicked frame (the map's, and its body's tags posed there), as that frame's
    ``body_T_obj = world_T_body(frame)^-1 world_T_obj``; ``(body_T_obj, line)``. The orientation
    search is not run: it scores one world pose over several frames."""
    from vispose.project.refine.placement import add_at_click
    from vispose.transforms import invert_T

    name = inputs.sequence.frames[frame]
    world_T_body = project.world_T_body(body, name)
    if world_T_body is None:
        raise VisposeError(
            f"--click: body {body!r} has no pose in {name}", key="--click", hint="click in a frame where it is posed"
        )
    seen = None if tags is None else tags.on_body(body, world_T_body)
    pl = add_at_click(project, inputs, model, frame, pixel_uv, seen, search=False)
    return invert_T(
        world_T_body
    ) @ pl.world_T_obj, f"{pl.message} in {name} (orientation not searched: on a moving body)"


def on_tag(
    args: argparse.Namespace,
    project: Any,
    inputs: Any,
    model: str,
    object_id: int | None = None,
    *,
    body: str | None = None,
) -> tuple[np.ndarray, str]:
    """``--on-tag N``: the mount pose on tag N (``--offset`` or the model's mount), then the
    orientation search about the tag's normal unless ``--no-search``, for a new ``model``
    instance (``object_id`` None) or the object ``object_id``; ``(world_T_obj, line)``. On
    moving body ``body`` the tag must be one of the body's: ``(body_T_tag @ offset, line)``."""
    from vispose.project.placing import load_tag_map, parse_offset, place_on_tags
    from vispose.project.refine.placement import search_on_tag

    tags = load_tag_map(project.inputs.poses.path)
    if tags is None:
        raise VisposeError(
            "no tag map (poses.yaml) beside the camera poses",
            path=project.inputs.poses.path,
            hint="run vispose tagslam, whose output folder holds poses.yaml",
        )
    offset = parse_offset(args.offset) if args.offset else inputs.model_info(model).tag_T_obj
    if body is not None:
        return _on_body_tag(args.on_tag, tags, body, offset, model)
    if args.on_tag not in tags.world_T_tag:
        raise VisposeError(f"tag {args.on_tag} is not in the tag map", hint=f"mapped tags: {sorted(tags.world_T_tag)}")
    if offset is None:
        raise VisposeError(f"model {model!r} has no mount offset", hint=_MOUNT_HINT)
    T, _ = place_on_tags({args.on_tag: offset}, tags.world_T_tag, tags.sizes)
    if args.no_search:
        return T, f"on tag {args.on_tag} (orientation not searched)"
    work = project.copy()
    if object_id is None:
        object_id = work.add_instance(model, T).id
    pl = search_on_tag(work, inputs, object_id, T, args.on_tag, tags)
    return pl.world_T_obj, pl.message


_MOUNT_HINT = "give --offset x,y,z,qw,qx,qy,qz or add 'mount:' to its models.yaml entry"


def _on_body_tag(tag: int, tags: Any, body: str, offset: np.ndarray | None, model: str) -> tuple[np.ndarray, str]:
    """``body_T_obj`` of an object mounted at ``offset`` from tag ``tag`` of moving body ``body``."""
    mine = sorted(t for t, (b, _) in tags.body_tags.items() if b == body)
    if tag not in mine:
        where = "on the static map" if tag in tags.world_T_tag else "not in the tag map"
        raise VisposeError(
            f"tag {tag} is {where}, not a tag of the moving body {body!r} the object moves with",
            hint=f"tags of {body!r} in poses.yaml: {mine or 'none'}; or place it from clicks (--points) or --click",
        )
    if offset is None:
        raise VisposeError(f"model {model!r} has no mount offset", hint=_MOUNT_HINT)
    return tags.body_tags[tag][1] @ offset, f"on tag {tag} of body {body} (orientation not searched: on a moving body)"


def report(inst: Any, pose: np.ndarray, line: str) -> None:
    """What ``place --model`` prints: the new id first (``added #ID NAME``), where (its
    ``world_T_obj``, or on a moving body its ``body_T_obj``), and how."""
    x, y, z = pose[:3, 3]
    where = "" if inst.body is None else f" on body {inst.body} (body_T_obj, in the body's frame)"
    print(f"added #{inst.id} {inst.name}: model {inst.model} at ({x:.4f}, {y:.4f}, {z:.4f}) m{where}")
    print(f"  {line}")


def run_add(args: argparse.Namespace, project: Any, inputs: Any, out: Any) -> int:
    """``place --model``: add, save to ``out``, print the new id."""
    from vispose.progress import say
    from vispose.project import save_project

    check_object_or_model(args, project, inputs)
    oid, T, line = add(args, project, inputs)
    save_project(project, out)
    report(project.instance(oid), T, line)
    say(f"wrote {out}")
    return 0


__all__ = [
    "add",
    "add_arguments",
    "check_object_or_model",
    "click_on_body",
    "from_points",
    "on_tag",
    "parse_click",
    "report",
    "run_add",
]
