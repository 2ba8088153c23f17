"""``vispose project new|info|rehash|place|refine|lock|unlock``: create, inspect and edit annotation projects."""

from __future__ import annotations

import argparse
from typing import Any

from vispose.cli import project_add
from vispose.cli.framework import add_allow_outside, add_camera, add_models, add_output
from vispose.cli.paths import FOLDER, PROJECT, Input, add_flag, add_input, declare, project_inputs

NAME = "project"
HELP = (
    "create (new), inspect (info), accept changed inputs (rehash), place (place), refine (refine) "
    "or lock/unlock (lock, unlock) objects of an annotation project"
)
EXAMPLE = (
    "vispose project new --images seq/images --camera seq/camchain.yaml --poses slam/camera_poses.csv "
    "--quality slam/quality.csv --models seq/models.yaml --objects seq/ground_truth/objects.yaml -o seq.vispose.json"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    new = _add_new(sub)
    info = sub.add_parser(
        "info",
        help="print a project's inputs, objects and flags",
        epilog="example:\n  vispose project info seq.vispose.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    info.add_argument("project", metavar="P.vispose.json")
    info.add_argument(
        "--no-consistency", action="store_true", help="skip the per-object outline-to-edge figure (needs OpenGL)"
    )
    add_allow_outside(info)
    rehash = sub.add_parser(
        "rehash",
        help="accept the project's inputs as they are now (record new sha256s)",
        epilog="example:\n  vispose project rehash seq.vispose.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rehash.add_argument("project", metavar="P.vispose.json")
    add_allow_outside(rehash)
    place, refine = _add_place(sub), _add_refine(sub)
    lock, unlock = _add_lock(sub, "lock"), _add_lock(sub, "unlock")
    for p in (new, info, rehash, place, refine, lock, unlock):  # also accept --quiet after the action
        p.add_argument(
            "--quiet", "-q", action="store_true", default=argparse.SUPPRESS, help="no progress or status lines"
        )


def _add_new(sub: Any) -> argparse.ArgumentParser:
    """``project new``: its inputs, flags and output."""
    new = sub.add_parser(
        "new",
        help="create a project from an image folder, a camera and camera poses",
        epilog=f"example:\n  {EXAMPLE}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_input(new, ["--images"], kind=FOLDER, required=True, metavar="DIR", help="folder of the frames")
    add_camera(new)
    add_input(
        new, ["--poses"], required=True, metavar="FILE", help="camera poses CSV image,x,y,z,qw,qx,qy,qz (world_T_cam)"
    )
    add_input(new, ["--quality"], metavar="FILE", help="tag-SLAM quality.csv: flagged frames are excluded")
    new.add_argument("--max-rms", type=float, metavar="PX", help="also exclude frames whose tag RMS error exceeds PX")
    new.add_argument(
        "--keep-flagged",
        action="store_true",
        help="do not exclude the frames quality.csv flags (--max-rms still applies)",
    )
    new.add_argument(
        "--blur-threshold", type=float, metavar="VAR", help="exclude frames whose Laplacian variance is below VAR"
    )
    add_models(new)
    add_input(
        new,
        ["--objects"],
        metavar="FILE",
        help="object map YAML (objects: [{id, model, world_T_obj}]) to place objects; "
        "an object mounted on a moving body gives body and body_T_obj instead",
    )
    add_input(
        new,
        ["--body-poses"],
        kind=FOLDER,
        metavar="DIR",
        help="tag SLAM output with trajectory_<body>.tum per moving body: the per-frame pose of objects mounted on it",
    )
    new.add_argument(
        "--max-body-sigma",
        nargs=2,
        type=float,
        default=(1.0, 0.25),
        metavar=("MM", "DEG"),
        help="with --body-poses: a body pose held worse than this (1 sigma seen from the camera, tag SLAM's sigma"
        " file) leaves its frame without a pose, named (default 1 mm 0.25 deg: half of 2 mm / 0.5 deg; 0 0 keeps all)",
    )
    new.add_argument("--annotator", metavar="NAME", help="annotator name for the provenance")
    add_flag(
        new,
        ["--project-name"],
        ["--name"],
        default="",
        metavar="NAME",
        help="project / sequence name (default: from the output file)",
    )
    add_output(new, metavar="P.vispose.json", help="project file to write", kind=PROJECT)
    new.add_argument("--force", action="store_true", help="overwrite an existing project file (a .bak is kept)")
    add_allow_outside(new, "inputs outside the project file's folder (then info, export and annotate need it too)")
    return new


def _add_place(sub: Any) -> argparse.ArgumentParser:
    """``project place``: clicked correspondences or a mount tag."""
    place = sub.add_parser(
        "place",
        help="add (--model) or move (--object) an object: at a click, on a tag or from clicked correspondences",
        epilog=(
            "examples:\n  vispose project place seq.vispose.json --model umichhandle --click 000012.png,812,604\n"
            "  vispose project place seq.vispose.json --object 2 --points clicks.csv\n"
            "  vispose project place seq.vispose.json --object 2 --on-tag 12 --offset 0,0.01,0,1,0,0,0\n"
            "  vispose project place seq.vispose.json --model umichhandle --body handle --points clicks.csv\n"
            "clicks.csv rows: image,u,v,x_obj,y_obj,z_obj (image file name, pixel, model point in metres); "
            "an object on a moving body is placed by its body_T_obj, each clicked frame through its body pose"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    place.add_argument("project", metavar="P.vispose.json")
    place.add_argument("--object", type=int, metavar="ID", help="instance id to move (or --model to add one)")
    how = place.add_mutually_exclusive_group(required=True)
    project_add.add_arguments(place, how)
    add_input(how, ["--points"], metavar="CSV", help="clicked correspondences: image,u,v,x_obj,y_obj,z_obj")
    how.add_argument("--on-tag", type=int, metavar="N", help="place at the mount offset from tag N of the tag map")
    _add_force_locked(place)
    place.add_argument(
        "--offset",
        metavar="x,y,z,qw,qx,qy,qz",
        help="the object's pose in the tag's frame (default: the model's 'mount' in models.yaml)",
    )
    declare(
        place,
        place.add_argument("-o", "--output", metavar="P.vispose.json", help="write here instead of over the project"),
        output=PROJECT,
    )
    add_allow_outside(place)
    return place


def _add_refine(sub: Any) -> argparse.ArgumentParser:
    """``project refine``: outlines against image edges."""
    refine = sub.add_parser(
        "refine",
        help="align objects' outlines with the image edges over several frames (camera poses fixed)",
        epilog="example:\n  vispose project refine seq.vispose.json --object 2 --n-frames 8",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    refine.add_argument("project", metavar="P.vispose.json")
    refine.add_argument("--object", type=int, metavar="ID", help="instance id to refine (default: every object)")
    add_flag(  # a count: --frames is a list of indices in cull; the old spelling still parses
        refine,
        ["--n-frames"],
        ["--frames"],
        dest="frames",
        type=int,
        default=8,
        metavar="K",
        help="how many frames each object is fitted over (default 8)",
    )
    _add_force_locked(refine)
    declare(
        refine,
        refine.add_argument("-o", "--output", metavar="P.vispose.json", help="write here instead of over the project"),
        output=PROJECT,
    )
    add_allow_outside(refine)
    return refine


def _add_force_locked(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--force",
        action="store_true",
        help="also change a locked object named with --object (locked objects are otherwise left as they are)",
    )


def _add_lock(sub: Any, action: str) -> argparse.ArgumentParser:
    """``project lock`` / ``unlock``: mark objects' poses final (or not), as the annotator's lock."""
    what = "final: the annotator refuses to move them, place and refine skip them" if action == "lock" else "editable"
    p = sub.add_parser(
        action,
        help=f"mark objects {'locked' if action == 'lock' else 'unlocked'} ({what})",
        epilog=f"example:\n  vispose project {action} seq.vispose.json --object 2 --object 3",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("project", metavar="P.vispose.json")
    p.add_argument("--object", type=int, action="append", required=True, metavar="ID", help="instance id (repeatable)")
    return p


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """``place``/``refine`` read what the project names (they write the project itself, or -o)."""
    return project_inputs(args.project) if args.action in ("place", "refine") else []


def run(args: argparse.Namespace) -> int:
    from vispose.project import load_project, rehash_inputs, save_project
    from vispose.project.lock import project_lock

    if args.action == "new":
        return _new(args)
    if args.action in ("place", "refine"):  # read, change, write: under the lock from the start
        with project_lock(args.project):
            return _place(args) if args.action == "place" else _refine(args)
    if args.action in ("lock", "unlock"):
        return _lock(args)
    if args.action == "rehash":
        with project_lock(args.project):  # never under a running annotator (it would save over this)
            project = load_project(args.project, verify="skip", allow_outside=args.allow_outside)
            changed = rehash_inputs(project)
            if changed:
                save_project(project, args.project)
        print(f"accepted changed inputs: {', '.join(changed)}" if changed else "all inputs unchanged")
        return 0
    _info(load_project(args.project, verify="skip", allow_outside=args.allow_outside), args)
    return 0


def _new(args: argparse.Namespace) -> int:
    """``project new``: build, check as export would, write (under the new file's lock)."""
    import contextlib
    from pathlib import Path

    from vispose.errors import VisposeError
    from vispose.progress import say
    from vispose.project import new_project, save_project
    from vispose.project.bodies import body_sigma_limits
    from vispose.project.lock import project_lock
    from vispose.project.store import check_inputs_inside, project_stem

    out = Path(args.output)
    if out.exists() and not args.force:
        raise VisposeError("project file exists", path=out, hint="use --force to overwrite it (a .bak is kept)")
    # the project's lock for the whole build: no annotator opens it meanwhile, none has it open
    with project_lock(out) if out.parent.is_dir() else contextlib.nullcontext(out):
        project = new_project(
            args.images,
            args.camera,
            args.poses,
            camera_name=args.camera_name,
            quality=args.quality,
            models=args.models,
            objects=args.objects,
            name=args.project_name or project_stem(out),
            annotator=args.annotator,
            exclude_bad_quality=not args.keep_flagged,
            max_rms=args.max_rms,
            blur_threshold=args.blur_threshold,
            body_poses=args.body_poses,
            max_body_sigma=body_sigma_limits(*args.max_body_sigma),
            report=say,
        )
        # refuse now what project info / export / annotate would refuse later
        check_inputs_inside(project, out, allow_outside=args.allow_outside)
        from vispose.export.coco import check_exportable
        from vispose.project.inputs import open_inputs

        check_exportable(open_inputs(project, verify=False))
        save_project(project, out)
        say(f"wrote {out}: {len(project.instances)} objects, {len(project.excluded_frames)} frames excluded")
        if args.allow_outside:
            say("note: inputs lie outside the project's folder; pass --allow-outside to info, export and annotate too")
        return 0


def _info(project: Any, args: argparse.Namespace) -> None:
    """``project info``: inputs and their state, objects (with their consistency), exclusions."""
    from vispose.project import check_inputs
    from vispose.project.bodies import limit_text

    print(f"project: {project.name}  (schema written by vispose {project.provenance.tool_version})")
    prov = project.provenance
    print(f"created {prov.created}, modified {prov.modified}, annotator {prov.annotator or '-'}")
    problems = {p.key: p.kind for p in check_inputs(project)}
    for key, ref in project.inputs.named():
        state = problems.get(key, "ok")
        extra = f" [{project.inputs.camera_name}]" if key == "camera" and project.inputs.camera_name else ""
        if key == "body_poses":
            limits = project.inputs.max_body_sigma
            extra = " [every pose kept]" if limits is None else f" [poses held worse than {limit_text(limits)} dropped]"
        print(f"  {key:8s} {ref.path}{extra}  ({state})")
    print(f"objects: {len(project.instances)}")
    consistency = _consistency(project, problems) if project.instances and not args.no_consistency else {}
    for inst in project.sorted_instances():
        cat = project.category_ids[inst.model]
        x, y, z = inst.pose[:3, 3]
        fig = consistency.get(inst.id)
        text = "" if fig is None else f"; consistency {fig.text()}"
        where = "" if inst.body is None else f" on body {inst.body}"
        print(
            f"  #{inst.id} {inst.name}: model {inst.model} (category {cat}) at ({x:.3f}, {y:.3f}, {z:.3f}) m{where}{text}"
        )
        if inst.uncertainty is not None:
            of = "" if inst.body is None else " of body_T_obj (each frame's label adds its body pose's sigma)"
            print(f"    uncertainty ({inst.uncertainty.source}){of}: {inst.uncertainty.text()}")
    if consistency:
        print(
            "  (consistency: offset = the image shift (px) that best lays the outline on the image's edges, "
            "mean over 6 frames spread over the sequence; it keeps growing with the error)"
        )
    reasons: dict[str, int] = {}
    for r in project.excluded_frames.values():
        reasons[r] = reasons.get(r, 0) + 1
    text = ", ".join(f"{n} {r}" for r, n in sorted(reasons.items())) or "none"
    print(
        f"excluded frames: {len(project.excluded_frames)} ({text}); excluded object-in-frame pairs: {len(project.excluded_objects)}"
    )


def _consistency(project, problems: dict[str, str]) -> dict[int, Any]:  # type: ignore[no-untyped-def]
    """Each object's consistency figure, or nothing when the inputs or OpenGL are unavailable."""
    from vispose.errors import VisposeError
    from vispose.progress import say
    from vispose.project import open_inputs
    from vispose.project.refine.consistency import consistency_figures

    if any(k in problems for k in ("images", "camera", "poses")):
        return {}
    try:
        inputs = open_inputs(project, verify=False)
        return consistency_figures(project, inputs, sorted(project.instances), frames=6)
    except (VisposeError, RuntimeError, ImportError) as exc:
        say(f"consistency figures not computed: {exc}")
        return {}


def _lock(args: argparse.Namespace) -> int:
    from vispose.project import load_project, save_project
    from vispose.project.lock import project_lock

    locked = args.action == "lock"
    with project_lock(args.project):
        project = load_project(args.project, verify="skip", allow_outside=True)  # inputs are not read
        insts = [project.instance(i) for i in dict.fromkeys(args.object)]
        changed = [inst for inst in insts if inst.locked != locked]
        for inst in changed:
            project.set_locked(inst.id, locked)
        if changed:
            save_project(project, args.project)
    state = "locked" if locked else "unlocked"
    for inst in insts:
        print(f"#{inst.id} {inst.name}: {state}" + ("" if inst in changed else " (already)"))
    return 0


def _check_output_root(args: argparse.Namespace, project: Any) -> None:
    """``place``/``refine -o`` into another folder: the project written there keeps its inputs
    only if they lie below that folder (every later open holds them to it), so it is refused
    before any work, or with ``--allow-outside`` written and said."""
    from vispose.errors import VisposeError
    from vispose.progress import say
    from vispose.project.store import check_inputs_inside

    if not args.output:
        return
    try:
        check_inputs_inside(project, args.output)
    except VisposeError as exc:
        if not args.allow_outside:
            raise VisposeError(
                f"{exc.message} of the project to write there: every later open would need --allow-outside",
                path=args.output,
                hint="write it in a folder holding its inputs, or pass --allow-outside",
            ) from None
        say(f"note: {args.output}: {exc.message}; opening it needs --allow-outside")


def _refuse_locked(project: Any, instance_id: int, force: bool, action: str) -> None:
    """A locked object named on the command line is changed only with ``--force``."""
    from vispose.errors import VisposeError

    inst = project.instance(instance_id)
    if inst.locked and not force:
        raise VisposeError(
            f"object #{inst.id} {inst.name} is locked",
            hint=f"pass --force to {action} it anyway, or 'vispose project unlock' it first",
        )


def _open(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from vispose.project import load_project, open_inputs

    project = load_project(args.project, verify="skip", allow_outside=args.allow_outside)
    _check_output_root(args, project)  # before the inputs are opened or any work is done
    return project, open_inputs(project, verify=False)


def _place(args: argparse.Namespace) -> int:
    import math

    from vispose.cli.project_sigma import click_sigma
    from vispose.errors import VisposeError
    from vispose.progress import say
    from vispose.project import save_project
    from vispose.project.bodies import click_poses
    from vispose.project.placing import pose_change

    if args.offset and args.on_tag is None:
        raise VisposeError("--offset goes with --on-tag", key="--offset")
    project, inputs = _open(args)
    if args.model is not None or args.object is None or args.click or args.body is not None:  # add a new object
        return project_add.run_add(args, project, inputs, args.output or args.project)
    _refuse_locked(project, args.object, args.force, "place")
    inst = project.instance(args.object)
    if args.points:  # a mounted object's clicks solve its body_T_obj, each frame through its body pose
        poses, cov = click_poses(project, inputs, inst.body)
        fit = project_add.from_points(args, inputs, inst.pose, poses=poses, body=inst.body)
        for c, r in zip(fit.clicks, fit.residuals_px, strict=True):
            u, v = c.pixel_uv
            print(f"  {c.image} ({u:.1f}, {v:.1f}): residual {'outside the view' if math.isnan(r) else f'{r:.2f} px'}")
        print(f"click residual RMS {fit.rms_px:.2f} px over {len(fit.clicks)} clicks")
        pose, uncertainty = fit.world_T_obj, click_sigma(inputs, inst.model, fit, poses, cov)
    else:  # the same mount pose and orientation search as a new instance gets
        pose, line = project_add.on_tag(args, project, inputs, inst.model, inst.id, body=inst.body)
        print(f"  {line}")
        uncertainty = None
    moved_m, turned = pose_change(inst.pose, pose)
    project.set_pose(inst.id, pose, uncertainty)  # world_T_obj, or a mounted object's body_T_obj
    out = args.output or args.project
    save_project(project, out)
    x, y, z = pose[:3, 3]
    where = "" if inst.body is None else f" on body {inst.body} (body_T_obj, in the body's frame)"
    print(
        f"#{inst.id} {inst.name}: at ({x:.4f}, {y:.4f}, {z:.4f}) m{where}, moved {1000 * moved_m:.1f} mm, "
        f"turned {math.degrees(turned):.2f} deg"
    )
    say(f"wrote {out}")
    return 0


def _refine(args: argparse.Namespace) -> int:
    import math

    from vispose.cli.project_sigma import refined_sigmas
    from vispose.progress import progress, say
    from vispose.project import save_project
    from vispose.project.refine import RefineOptions, refine_objects

    project, inputs = _open(args)
    if args.object is not None:
        _refuse_locked(project, args.object, args.force, "refine")
        ids = [args.object]
    else:  # every object but the locked ones and those on a moving body (refine fits one static pose)
        ids = [i for i in sorted(project.instances) if not project.instance(i).locked and not project.is_mounted(i)]
        skipped = [project.instance(i) for i in sorted(project.instances) if project.instance(i).locked]
        if skipped:
            print(f"skipped {len(skipped)} locked: " + ", ".join(f"#{i.id} {i.name}" for i in skipped))
        mounted = [i for i in project.sorted_instances() if i.body is not None and not i.locked]
        if mounted:
            print(
                f"skipped {len(mounted)} on a moving body (refine each with --object ID, which fits its body_T_obj): "
                + ", ".join(f"#{i.id} {i.name}" for i in mounted)
            )
    sigmas: dict[int, Any] = {}
    results = refine_objects(
        project,
        inputs,
        progress(ids, desc="refine", unit="object"),
        RefineOptions(frames=args.frames),
        then=lambda refiner, done: sigmas.update(refined_sigmas(refiner, done, args.frames)),
    )
    for res in results:
        inst = project.instance(res.object_id)
        sigma = sigmas.get(res.object_id)
        # a mounted object's result is its body_T_obj, its uncertainty in the body's frame (set as they are)
        project.set_pose(res.object_id, res.world_T_obj, None if isinstance(sigma, str) else sigma)
        scores = ", ".join(f"{name} {s:.2f}" for name, s in zip(res.frames, res.frame_scores_px, strict=True))
        print(
            f"#{inst.id} {inst.name}: moved {1000 * res.moved_m:.1f} mm, turned {math.degrees(res.turned_rad):.2f} deg; "
            f"outline-to-edge {res.score_before_px:.2f} -> {res.score_px:.2f} px"
        )
        print(f"  {res.check}")  # kept (the held-out scores) or reverted: why; try what
        print(f"  per frame (px): {scores}")
        if sigma is not None:
            print(f"  label uncertainty (edges): {sigma if isinstance(sigma, str) else sigma.text()}")
    out = args.output or args.project
    save_project(project, out)
    say(f"wrote {out}")
    return 0
