"""Tiny projects for the hardening tests and bench/export_soak.py, and the fork server the
SIGKILL tests kill export processes from.

``write_tiny_scene`` writes a project over a small fisheye camera, ``frames`` copies of one blank
frame, camera poses that drift slowly, and ``objects`` boxes in front of the camera.
"""

from __future__ import annotations

import math
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh
import yaml

from vispose.calib import save_camera_kalibr
from vispose.camera import KannalaBrandt
from vispose.poses import save_pose_csv
from vispose.transforms import make_T

CAMERA = KannalaBrandt.create(64, 48, 20.0, 20.0, 31.5, 23.5, k=(0.0, 0.0, 0.0, 0.0), max_angle=math.radians(90.0))


@dataclass(frozen=True)
class TinyScene:
    root: Path
    project_path: Path
    frames: int


def write_tiny_scene(root: Path, *, frames: int = 4, objects: int = 2, camera: KannalaBrandt = CAMERA) -> TinyScene:
    """Write ``root/{images/, camchain.yaml, camera_poses.csv, models.yaml, box.ply}`` and the
    project ``root/scene.vispose.json`` (objects are boxes 5 cm wide, 1 m in front of the camera)."""
    from vispose.project import new_project, save_project

    root.mkdir(parents=True, exist_ok=True)
    images = root / "images"
    images.mkdir(exist_ok=True)
    ok, png = cv2.imencode(".png", np.full((camera.height, camera.width, 3), 40, np.uint8))
    assert ok
    data = png.tobytes()
    names = [f"{i:06d}.png" for i in range(frames)]
    for n in names:
        (images / n).write_bytes(data)
    save_camera_kalibr(root / "camchain.yaml", camera)
    world_T_cam = {n: make_T(np.eye(3), [0.02 * math.sin(i * 0.1), 0.0, -1.0]) for i, n in enumerate(names)}
    save_pose_csv(root / "camera_poses.csv", world_T_cam)
    trimesh.creation.box(extents=(0.05, 0.05, 0.05)).export(root / "box.ply")
    (root / "models.yaml").write_text(yaml.safe_dump({"models": {"box": {"file": "box.ply", "units": 1.0}}}))
    placed = [
        {"id": k + 1, "model": "box", "world_T_obj": make_T(np.eye(3), [0.12 * (k - (objects - 1) / 2), 0.0, 0.0])}
        for k in range(objects)
    ]
    project = new_project(
        images, root / "camchain.yaml", root / "camera_poses.csv", models=root / "models.yaml", objects=placed
    )
    project.name = "tiny"
    path = root / "scene.vispose.json"
    save_project(project, path)
    return TinyScene(root, path, frames)


# ---------------------------------------------------------------------------------------------
# fork server: one process imports everything once; each try forks a child that exports in a
# loop until it is killed (a fresh child per kill costs a fork, not an interpreter start)
# ---------------------------------------------------------------------------------------------


def _export_loop(project_path: str, out: str, masks: str) -> None:
    from vispose.export import export_coco
    from vispose.progress import set_quiet
    from vispose.project import load_project

    set_quiet(True)
    project = load_project(project_path)
    k = 0
    while True:
        export_coco(project, out, masks_dir=masks, min_visibility=(0.1, 0.2)[k % 2])
        k += 1


def export_fork_server() -> None:
    """Protocol on stdin/stdout, one line each: ``go PROJECT OUT MASKS`` -> the child's pid;
    ``reap PID`` -> ``reaped SIGNAL``; ``once PROJECT OUT MASKS MINVIS`` -> ``done SECONDS``
    (one export in a child, to make the reference files and time an export); ``quit``."""
    import vispose.export
    import vispose.project  # noqa: F401

    print("ready", flush=True)
    for line in sys.stdin:
        cmd, *args = line.split()
        if cmd == "quit":
            break
        if cmd == "go":
            pid = os.fork()
            if pid == 0:
                code = 0
                try:
                    _export_loop(*args)
                except BaseException:
                    code = 3
                os._exit(code)
            print(pid, flush=True)
        elif cmd == "reap":
            _, status = os.waitpid(int(args[0]), 0)
            print(f"reaped {os.WTERMSIG(status) if os.WIFSIGNALED(status) else -os.WEXITSTATUS(status)}", flush=True)
        elif cmd == "once":
            t0 = time.perf_counter()
            pid = os.fork()
            if pid == 0:
                code = 0
                try:
                    from vispose.export import export_coco
                    from vispose.progress import set_quiet
                    from vispose.project import load_project

                    set_quiet(True)
                    export_coco(load_project(args[0]), args[1], masks_dir=args[2], min_visibility=float(args[3]))
                except BaseException:
                    code = 3
                os._exit(code)
            _, status = os.waitpid(pid, 0)
            print(f"done {time.perf_counter() - t0:.4f} {os.WEXITSTATUS(status)}", flush=True)


# ---------------------------------------------------------------------------------------------
# the malformed-variant tables (tests/test_hardening_formats*.py): helpers and the one check
# ---------------------------------------------------------------------------------------------

Content = bytes | Callable[[Path], Path]
Case = tuple[str, str, str, Content, Callable[[Path], Any], str]


def loader_of(fmt: str) -> Callable[[Path], Any]:
    """The fuzz table's loader for ``fmt`` (one code path for both tests)."""
    from fuzz_loaders import LOADERS

    return LOADERS[fmt][2]


def seed_of(fmt: str) -> str:
    """The valid seed file of ``fmt``."""
    from fuzz_loaders import LOADERS

    return LOADERS[fmt][1]


def half_of(fmt: str) -> bytes:
    """The seed of ``fmt`` cut in the middle (a truncated file)."""
    text = seed_of(fmt).encode()
    return text[: len(text) // 2]


GARBAGE = bytes(range(256)) * 3 + b"\x89PNG\r\n\x1a\n\x00\x00"


def json_edit(fmt: str, edit: Callable[[Any], None]) -> bytes:
    """The JSON seed of ``fmt`` after ``edit``."""
    from fuzz_loaders import edited_json

    return edited_json(seed_of(fmt), edit).encode()


def set_key(path: str, value: Any) -> Callable[[Any], None]:
    """An edit that sets ``a.b[0].c`` (dotted, with list indices) to ``value``."""
    parts = [int(p) if p.isdigit() else p for p in re.split(r"\.|\[|\]\.?", path) if p != ""]

    def edit(data: Any) -> None:
        node = data
        for p in parts[:-1]:
            node = node[p]
        if value is DELETE:
            del node[parts[-1]]
        else:
            node[parts[-1]] = value

    return edit


DELETE = object()


def dup(list_key: str, index: int = 0) -> Callable[[Any], None]:
    """An edit appending a copy of ``data[list_key][index]`` (a duplicated id)."""

    def edit(data: Any) -> None:
        data[list_key].append(dict(data[list_key][index]))

    return edit


def case_params(cases: list[Case], xfail: dict[tuple[str, str], str]) -> list[Any]:
    """pytest params ``fmt-variant``; entries of ``xfail`` become strict xfails with the reason."""
    import pytest

    out = []
    for case in cases:
        fmt, variant = case[0], case[1]
        marks = [pytest.mark.xfail(reason=xfail[(fmt, variant)], strict=True)] if (fmt, variant) in xfail else []
        out.append(pytest.param(*case, id=f"{fmt}-{variant}", marks=marks))
    return out


def check_malformed(
    tmp_path: Path, filename: str, content: Content, loader: Callable[[Path], Any], pattern: str
) -> None:
    """Load the malformed file: a one-line VisposeError naming the file and matching ``pattern``."""
    import re

    import pytest

    from vispose.errors import VisposeError

    if isinstance(content, bytes):
        path = tmp_path / filename
        path.write_bytes(content)
    else:
        path = content(tmp_path)
    with pytest.raises(VisposeError) as info:
        loader(path)
    text = str(info.value)
    assert "\n" not in text
    assert path.name in text, f"the message does not name the file: {text}"
    assert re.search(pattern, text), f"the message does not name the problem ({pattern!r}): {text}"
    assert not (tmp_path / "PWNED").exists(), "an unsafe load ran code from the file"


__all__ = [
    "CAMERA",
    "DELETE",
    "GARBAGE",
    "Case",
    "Content",
    "TinyScene",
    "case_params",
    "check_malformed",
    "dup",
    "export_fork_server",
    "half_of",
    "json_edit",
    "loader_of",
    "seed_of",
    "set_key",
    "write_tiny_scene",
]
