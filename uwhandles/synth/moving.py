"""A moving handle: ``uwhandles synth --moving-handle``.

Handle 1 and its mount plate, with the plate's 2-inch tag stickers (the handle's own tag
board, rigidly attached), move as one body, ``handle``, as if carried by an arm: lifted off the
seafloor up to :data:`LIFT_M`, swaying, yawing and tilting, smoothly over the sequence (at rest
in frame 0). The body frame is the mount plate's frame in frame 0; ``body_T_obj`` and each
sticker's ``body_T_tag`` are fixed, ``world_T_body`` changes per frame.

Ground truth, beside the other files (:mod:`uwhandles.synth.writer`)::

    OUT/ground_truth/trajectory_handle.tum   world_T_body per frame (TUM: stamp x y z qx qy qz qw;
                                             a frame's stamp is its index in seconds, the stamp
                                             vispose.project.bodies gives 000012.png)
    OUT/ground_truth/moving_body.yaml        body, plate, body_T_obj per object, tags {id: size, body_T_tag}
    OUT/ground_truth/objects.yaml            the moving handle as {id, model, body, body_T_obj}

and the tag SLAM input with the board on its body (TagSLAM's bodies layout: the static tags on
the static body ``map``, the anchor's pose a tight prior; the stickers on the moving body, their
``body_T_tag`` known by design, a board's layout)::

    OUT/tags_moving.yaml                     vispose tagslam --images OUT/images --tags OUT/tags_moving.yaml
                                             writes trajectory_handle.tum from the solve

The handle's occluders (:mod:`uwhandles.synth.scene`) are left out. The board's stickers are left out of ``OUT/tags.yaml`` and ``ground_truth/tags.yaml`` (the
static tag map): a static tag-SLAM solve ignores them (``unknown_tags: ignore``) and its camera
poses are not pulled by a moving board.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from uwhandles.synth.scene import TAG_BORDER_BITS, TAG_FAMILY, ObjectSpec, PlateSpec, Scene, TagSpec
from uwhandles.synth.writer import pose7_row
from vispose.io_utils import save_yaml
from vispose.keyed import load_yaml
from vispose.transforms import invert_T, make_T, rotvec_to_matrix
from vispose.typing import F64

BODY = "handle"
MOVING_OBJECT_ID = 1
#: Highest lift of the plate off the bed (m), and the sway, yaw and tilt amplitudes.
LIFT_M = 0.15
SWAY_M = 0.06
YAW_RAD = 0.5
TILT_RAD = 0.25


def plate_T_moved(s: float) -> F64:
    """The motion at phase ``s`` in [0, 1] (0: at rest), in the plate frame (``z`` the bed
    normal): lifted, swayed along ``x``, yawed about ``z``, tilted about ``x`` by the lift's share
    (the tilted plate's edge stays above the bed)."""
    up = 0.5 * (1.0 - math.cos(2.0 * math.pi * s))  # 0 -> 1 -> 0
    wave = math.sin(2.0 * math.pi * s)
    R = rotvec_to_matrix([0.0, 0.0, YAW_RAD * wave]) @ rotvec_to_matrix([TILT_RAD * up, 0.0, 0.0])
    return make_T(R, [SWAY_M * wave, 0.0, LIFT_M * up])


@dataclass(frozen=True)
class MovingHandle:
    """The moving body of a scene: its plate, stickers and handle, and ``world_T_body`` per frame."""

    plate: PlateSpec
    tags: tuple[TagSpec, ...]  # world_T_tag as in frame 0
    obj: ObjectSpec
    world_T_body: F64  # (N, 4, 4)

    @classmethod
    def of(cls, scene: Scene, n_frames: int) -> MovingHandle:
        """The moving handle of ``scene`` (object :data:`MOVING_OBJECT_ID`) over ``n_frames``."""
        obj = next(o for o in scene.objects if o.object_id == MOVING_OBJECT_ID)
        plate = next(p for p in scene.plates if p.name == obj.plate)
        tags = tuple(t for t in scene.tags if t.plate == plate.name)
        phases = np.arange(n_frames) / max(n_frames - 1, 1)
        world_T_body = np.array([plate.world_T_plate @ plate_T_moved(float(s)) for s in phases])
        return cls(plate, tags, obj, world_T_body)

    @property
    def body_T_obj(self) -> F64:
        return invert_T(self.plate.world_T_plate) @ self.obj.world_T_obj

    def body_T_tag(self, tag: TagSpec) -> F64:
        return invert_T(self.plate.world_T_plate) @ tag.world_T_tag

    def static_scene(self, scene: Scene) -> Scene:
        """``scene`` without the moving plate, its stickers and the occluders set beside its handle
        (a bar across the plate would stay behind as the handle is lifted through it); the handle
        stays in ``objects``, posed per frame by :meth:`handles_at`."""
        return replace(
            scene,
            plates=tuple(p for p in scene.plates if p.name != self.plate.name),
            tags=tuple(t for t in scene.tags if t.plate != self.plate.name),
            occluders=tuple(o for o in scene.occluders if o.object_id != self.obj.object_id),
        )

    def render_objects(self, renderer: Any, plates_id: int, tags_id: int) -> list[Any]:
        """The plate and its stickers uploaded once, in the body frame (pose: :meth:`body_at`)."""
        from uwhandles.synth.meshes import plates_mesh, tags_mesh
        from vispose.render import RenderObject

        eye = np.eye(4)
        plate = plates_mesh([(self.plate.extents, self.plate.color_rgb, eye)])
        tags = tags_mesh([(t.tag_id, t.size, self.body_T_tag(t)) for t in self.tags], TAG_FAMILY, TAG_BORDER_BITS)
        return [
            RenderObject(renderer.upload(plate), eye, plates_id),
            RenderObject(renderer.upload(tags, texture_filter="nearest"), eye, tags_id),
        ]

    def body_at(self, i: int, body_objects: list[Any]) -> list[Any]:
        """The body's render objects at frame ``i``."""
        return [replace(ro, world_T_obj=self.world_T_body[i]) for ro in body_objects]

    def handles_at(self, i: int, handles: list[Any]) -> list[Any]:
        """The handles' render objects at frame ``i`` (the moving one carried by the body)."""
        world_T_obj = self.world_T_body[i] @ self.body_T_obj
        return [replace(h, world_T_obj=world_T_obj) if h.object_id == self.obj.object_id else h for h in handles]

    def tags_at(self, i: int) -> tuple[TagSpec, ...]:
        """The board's stickers at frame ``i``."""
        return tuple(replace(t, world_T_tag=self.world_T_body[i] @ self.body_T_tag(t)) for t in self.tags)

    def write(self, out: Path) -> None:
        """The ground truth of the moving body, and the moving handle's entry of ``objects.yaml`` in
        its body form (called after :func:`uwhandles.synth.writer.write_static` wrote the files of
        :meth:`static_scene`)."""
        from vispose.tagslam.tum import save_tum

        gt = out / "ground_truth"
        save_tum(gt / f"trajectory_{BODY}.tum", {i * 1_000_000_000: T for i, T in enumerate(self.world_T_body)})
        save_yaml(
            gt / "moving_body.yaml",
            {
                "body": BODY,
                "plate": self.plate.name,
                "objects": {self.obj.object_id: {"body_T_obj": pose7_row(self.body_T_obj)}},
                "tags": {
                    int(t.tag_id): {"size": float(t.size), "body_T_tag": pose7_row(self.body_T_tag(t))}
                    for t in self.tags
                },
            },
            header=f"# The moving body {BODY!r}: body frame = the plate's frame in frame 0 (poses x, y, z, qw, qx, qy, qz).\n",
            flow=None,
        )
        self.write_tagslam_tags(out)
        objects = load_yaml(gt / "objects.yaml").value
        for o in objects["objects"]:
            if o["id"] == self.obj.object_id:
                del o["world_T_obj"]
                o.update({"body": BODY, "body_T_obj": pose7_row(self.body_T_obj)})
        save_yaml(
            gt / "objects.yaml",
            objects,
            header="# Ground-truth object poses (world_T_obj, or body and body_T_obj: x, y, z, qw, qx, qy, qz; metres).\n",
            flow=None,
        )

    def write_tagslam_tags(self, out: Path) -> None:
        """``OUT/tags_moving.yaml`` (see the module docstring) from ``OUT/tags.yaml``'s static map."""
        from vispose.tagslam.outputs import pose_block
        from vispose.tagslam.tag_model import TAGSLAM_T_APRILTAG
        from vispose.transforms import pose7_to_T

        ours = load_yaml(out / "tags.yaml").value
        anchor = ours["anchor"]
        static = []
        for t, size in sorted(ours["tag_sizes"].items()):
            entry: dict[str, Any] = {"id": int(t), "size": float(size)}
            if int(t) == int(anchor["id"]):
                entry["pose"] = pose_block(pose7_to_T(anchor["pose"]) @ TAGSLAM_T_APRILTAG, None, 1e-6)
            static.append(entry)
        board = [
            {
                "id": int(t.tag_id),
                "size": float(t.size),
                "pose": pose_block(self.body_T_tag(t) @ TAGSLAM_T_APRILTAG, None, 1e-4),
            }
            for t in self.tags
        ]
        at_origin = {**pose_block(np.eye(4), None, 1e-6)}
        doc = {
            "bodies": [
                {"map": {"is_static": True, "type": "simple", "pose": at_origin, "tags": static}},
                {BODY: {"is_static": False, "type": "simple", "tags": board}},
            ]
        }
        save_yaml(
            out / "tags_moving.yaml",
            doc,
            header=f"# Tag SLAM input with the moving body {BODY!r} (TagSLAM's bodies layout; metres, radians).\n",
            flow=None,
        )


def moving_scene(scene: Scene, n_frames: int, moving: bool) -> tuple[Scene, MovingHandle | None]:
    """``(scene, None)``, or with ``moving`` the static rest of the scene and its moving handle."""
    if not moving:
        return scene, None
    mover = MovingHandle.of(scene, n_frames)
    return mover.static_scene(scene), mover


def start_moving(mover: MovingHandle | None, renderer: Any, out: Path, plates_id: int, tags_id: int) -> list[Any]:
    """The moving body's render objects (none without one), its ground truth written."""
    if mover is None:
        return []
    mover.write(out)
    return mover.render_objects(renderer, plates_id, tags_id)


def frame_parts(
    mover: MovingHandle | None, i: int, handles: list[Any], body: list[Any], tags: tuple[TagSpec, ...]
) -> tuple[list[Any], list[Any], tuple[TagSpec, ...]]:
    """Frame ``i``'s handles, moving-body objects and tags (as given when nothing moves)."""
    if mover is None:
        return handles, [], tags
    return mover.handles_at(i, handles), mover.body_at(i, body), tags + mover.tags_at(i)


__all__ = ["BODY", "MovingHandle", "frame_parts", "moving_scene", "plate_T_moved", "start_moving"]
