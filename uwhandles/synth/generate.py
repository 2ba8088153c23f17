"""``generate()``: one synthetic UWHandles sequence, from settings to files.

Pipeline per frame, on the main thread (the GL context's): one renderer pass (seafloor, plates,
tags, occluders, handles; colour, ids and distance), one id pass with the handles alone (amodal
counts), the visibility rows and the ground-truth visible mask; then, while the GPU renders the next frames, the water model (optionally
after motion blur), noise and PNG writing on the threads of
:class:`uwhandles.synth.finish.Finisher`. Meshes are uploaded once. Random streams are derived
from the seed by purpose (scene, path, frame ``i``) and rows are gathered in frame order, so
equal settings give byte-identical files and the frames do not depend on each other.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from uwhandles.synth import writer
from uwhandles.synth.blur import exposure_poses
from uwhandles.synth.finish import Finisher, FinishSpec
from uwhandles.synth.meshes import occluders_mesh, plates_mesh, tags_mesh, terrain_tiles
from uwhandles.synth.moving import frame_parts, moving_scene, start_moving
from uwhandles.synth.presets import UWHANDLES_CAMERA, SynthSettings, resolve_settings
from uwhandles.synth.scene import HANDLE_MODELS, TAG_BORDER_BITS, TAG_FAMILY, Scene, build_scene
from uwhandles.synth.trajectory import make_trajectory
from uwhandles.synth.visibility import amodal_stats, best_anchor, tag_rows, visibility_rows, visible_stats
from uwhandles.synth.water import WaterParams
from vispose import __version__ as vispose_version
from vispose.camera import EUCM, CameraModel, DoubleSphere, KannalaBrandt, Pinhole
from vispose.errors import VisposeError
from vispose.progress import progress, say
from vispose.transforms import invert_T, transform_points
from vispose.typing import assert_never

#: Render ids of the scenery (handles use their object ids 1, 2, 3).
TERRAIN_ID = 1000
PLATES_ID = 2000
TAGS_ID = 3000
OCCLUDERS_ID = 4000
#: Largest deviation (px) of a rasterized edge from its exact curved image.
RENDER_TOLERANCE_PX = 0.1
#: Anisotropic filtering of the seafloor texture (1: plain trilinear; see docs/synthetic.md).
TERRAIN_ANISOTROPY = 1.0
#: The seafloor is drawn as TERRAIN_TILES^2 tiles, those outside the view culled per frame.
TERRAIN_TILES = 4
#: Random streams by purpose: ``default_rng([seed, stream])``; frame ``i``'s noise uses
#: ``[seed, finish.STREAM_FRAME, i]``.
STREAM_SCENE, STREAM_PATH = 1, 2


@dataclass(frozen=True)
class SynthResult:
    """Where a generated sequence lies, and how it went."""

    out_dir: Path
    settings: SynthSettings
    n_frames: int
    skipped: bool
    seconds: float
    frame_seconds: float

    @property
    def images_dir(self) -> Path:
        return self.out_dir / "images"

    @property
    def camchain(self) -> Path:
        return self.out_dir / "camchain.yaml"

    @property
    def tags(self) -> Path:
        return self.out_dir / "tags.yaml"

    @property
    def models(self) -> Path:
        return self.out_dir / "models.yaml"

    @property
    def timestamps(self) -> Path:
        return self.out_dir / "timestamps.csv"

    @property
    def ground_truth(self) -> Path:
        return self.out_dir / "ground_truth"

    @property
    def camera_poses(self) -> Path:
        return self.ground_truth / "camera_poses.csv"

    @property
    def objects(self) -> Path:
        return self.ground_truth / "objects.yaml"

    @property
    def gt_tags(self) -> Path:
        return self.ground_truth / "tags.yaml"

    @property
    def visibility(self) -> Path:
        return self.ground_truth / "visibility.csv"

    @property
    def masks(self) -> Path:
        """``ground_truth/masks/<image stem>.png``: each handle's visible pixels (its object id)."""
        return self.ground_truth / "masks"

    def export_coco(
        self,
        out_path: str | Path,
        frames: Sequence[int] | None = None,
        *,
        min_visibility: float = 0.1,
        ignored: str = "flag",
        workers: int = 1,
    ) -> Any:
        """Export this sequence's ground truth as COCO (:func:`vispose.export.export_coco` of
        :meth:`ground_truth_project` with these options; no mask files), with each annotation's visible
        mask, box, area and ``visib_fract`` taken from the generator's masks: the export renders
        the handles only, so it cannot see the panels and boulders that hide them
        (:func:`uwhandles.synth.truth.apply_visible_masks`). Returns the export's summary."""
        from uwhandles.synth.truth import apply_visible_masks
        from vispose.export import export_coco

        summary = export_coco(
            self.ground_truth_project(),
            out_path,
            min_visibility=min_visibility,
            workers=workers,
            frames=frames,
            ignored=ignored,
        )
        apply_visible_masks(out_path, self.ground_truth, summary)
        return summary

    def ground_truth_project(self, name: str | None = None) -> Any:
        """An annotation project (``vispose.project.AnnotationProject``) of this sequence with
        its ground truth: the true camera poses and every object at its true pose."""
        from vispose.project import new_project

        return new_project(
            self.images_dir,
            self.camchain,
            self.camera_poses,
            models=self.models,
            objects=self.objects,
            name=name or self.out_dir.name,
            body_poses=self.ground_truth if self.moving_body.is_file() else None,
        )

    @property
    def moving_body(self) -> Path:
        """``ground_truth/moving_body.yaml``: there only for a ``--moving-handle`` sequence."""
        return self.ground_truth / "moving_body.yaml"

    @property
    def frames_per_second(self) -> float:
        """Frames per second of the frame loop (render, water, PNG writing)."""
        return self.n_frames / self.frame_seconds if self.frame_seconds > 0 else float("inf")


def _manifest(settings: SynthSettings, camera: CameraModel, moving_handle: bool = False) -> dict[str, Any]:
    moving = {"moving_handle": True} if moving_handle else {}  # only then: other manifests stay as they were
    return {
        "generator": writer.GENERATOR,
        "vispose_version": vispose_version,
        "settings": {**settings.to_dict(), **moving},
        "camera": camera.to_dict(),
    }


def _camera(camera: CameraModel | None, scale: float) -> CameraModel:
    base = UWHANDLES_CAMERA if camera is None else camera
    match base:  # the models training supports (uwhandles.train.sampling.camera_params)
        case KannalaBrandt() | Pinhole():
            return base if scale == 1.0 else base.scaled(scale)
        case DoubleSphere() | EUCM():
            raise VisposeError(
                f"unsupported camera {type(base).__name__}", hint="give a Kannala-Brandt or pinhole camera"
            )
        case _:
            assert_never(base)


@dataclass(frozen=True, eq=False)
class _Tile:
    obj: Any
    center: NDArray[np.float64]
    radius: float


def _render_objects(
    renderer: Any, scene: Scene, handle_meshes: dict[str, trimesh.Trimesh]
) -> tuple[list[_Tile], list[Any], list[Any]]:
    """Upload every mesh once: seafloor tiles, the other scenery, and the handles."""
    from vispose.render import RenderObject

    tiles = [  # trilinear without anisotropic filtering: on llvmpipe that is a third of the frame
        _Tile(
            RenderObject(renderer.upload(t.mesh, anisotropy=TERRAIN_ANISOTROPY), np.eye(4), TERRAIN_ID),
            t.center,
            t.radius,
        )
        for t in terrain_tiles(scene.terrain, TERRAIN_TILES)
    ]
    plates = plates_mesh([(p.extents, p.color_rgb, p.world_T_plate) for p in scene.plates])
    tags = tags_mesh([(t.tag_id, t.size, t.world_T_tag) for t in scene.tags], TAG_FAMILY, TAG_BORDER_BITS)
    scenery = [
        RenderObject(renderer.upload(plates), np.eye(4), PLATES_ID),
        RenderObject(renderer.upload(tags, texture_filter="nearest"), np.eye(4), TAGS_ID),
    ]
    occluders = occluders_mesh([(o.kind, o.extents, o.color_rgb, o.world_T_occ) for o in scene.occluders])
    if occluders is not None:
        scenery.append(RenderObject(renderer.upload(occluders), np.eye(4), OCCLUDERS_ID))
    uploaded = {name: renderer.upload(mesh) for name, mesh in handle_meshes.items()}
    handles = [RenderObject(uploaded[o.model], o.world_T_obj, o.object_id) for o in scene.objects]
    return tiles, scenery, handles


def _visible_tiles(tiles: list[_Tile], world_T_cam: NDArray[np.float64], max_angle: float) -> list[Any]:
    """Tiles whose bounding sphere reaches into the camera's field-of-view cone."""
    centers = transform_points(invert_T(world_T_cam), np.array([t.center for t in tiles]))
    radii = np.array([t.radius for t in tiles])
    dist = np.linalg.norm(centers, axis=1)
    angle = np.arctan2(np.hypot(centers[:, 0], centers[:, 1]), centers[:, 2])
    spread = np.arcsin(np.clip(radii / np.maximum(dist, 1e-9), 0.0, 1.0))
    keep = (dist <= radii) | (angle - spread <= max_angle + 1e-3)
    return [t.obj for t, k in zip(tiles, keep) if k]


def scene_and_path(
    settings: SynthSettings, camera: CameraModel
) -> tuple[list[Any], dict[str, trimesh.Trimesh], Scene, Any]:
    """What a sequence shows, from its settings: the handle models (registry entries and
    meshes), the scene with its anchor tag chosen for ``camera`` along the path, and the
    camera path (:class:`uwhandles.synth.trajectory.Trajectory`)."""
    from vispose.models import default_registry

    registry = default_registry()
    infos = [registry.get(name) for name in HANDLE_MODELS]
    handle_meshes = {info.name: info.load_mesh() for info in infos}
    base_y = {name: float(mesh.bounds[0, 1]) for name, mesh in handle_meshes.items()}
    scene = build_scene(
        np.random.default_rng([settings.seed, STREAM_SCENE]),
        base_y,
        texture_size=settings.texture_size,
        terrain_cells=settings.terrain_cells,
        n_rocks=settings.n_rocks,
        occluders_per_handle=settings.occluders_per_handle,
    )
    path = make_trajectory(
        np.random.default_rng([settings.seed, STREAM_PATH]), scene, settings.frames, settings.frame_rate_hz
    )
    plate_tags = [t for t in scene.tags if t.plate.startswith("tag_plate")]
    scene = replace(scene, anchor_tag=best_anchor(camera, plate_tags, path.world_T_cam))
    return infos, handle_meshes, scene, path


class _FrameLoop:
    """One frame after another: render, hand the image to the finisher, write the visible mask
    and gather the visibility and tag rows (in frame order)."""

    def __init__(
        self,
        renderer: Any,
        finisher: Finisher,
        cam: CameraModel,
        out: Path,
        settings: SynthSettings,
        path: Any,
        mover: Any,
        body: Any,
        tags: tuple[Any, ...],
    ) -> None:
        self.renderer, self.finisher, self.cam, self.out = renderer, finisher, cam, out
        self.settings, self.path, self.mover, self.body, self.tags = settings, path, mover, body, tags
        self.rows: list[tuple[object, ...]] = []
        self.tag_table: list[tuple[object, ...]] = []

    def frame(self, i: int, name: str, tiles: list[_Tile], scenery: list[Any], all_handles: list[Any]) -> None:
        """Frame ``i`` (image ``name``): its render, finishing, mask and rows."""
        world_T_cam = self.path.world_T_cam[i]
        handles, moved, frame_tags = frame_parts(self.mover, i, all_handles, self.body, self.tags)
        objects = _visible_tiles(tiles, world_T_cam, self.cam.max_angle) + scenery + moved + handles
        result = self.renderer.render(world_T_cam, objects)
        amodal = amodal_stats(self.renderer, world_T_cam, handles)
        exposure_s = self.settings.exposure_s
        blur = exposure_poses(self.path, float(self.path.times[i]), exposure_s) if exposure_s else None
        self.finisher.submit(i, result.color, result.distance, blur)  # water, noise, PNG: beside the GPU
        visible = visible_stats(result.ids, amodal)
        writer.write_visible_mask(self.out, name, result.ids, [h.object_id for h in handles])
        self.rows.extend(visibility_rows(name, world_T_cam, handles, visible, amodal))
        self.tag_table.extend(tag_rows(name, self.cam, world_T_cam, frame_tags, result.ids, TAGS_ID))


def generate(
    out_dir: str | Path,
    preset: str = "tiny",
    frames: int | None = None,
    seed: int = 0,
    scale: float | None = None,
    turbidity: float = 1.0,
    quiet: bool = False,
    *,
    motion_blur_s: float | None = None,
    camera: CameraModel | None = None,
    finish_workers: int | None = None,
    occluders: int | None = None,
    moving_handle: bool = False,
) -> SynthResult:
    """Generate a synthetic UWHandles sequence into ``out_dir`` (layout: :mod:`uwhandles.synth.writer`).

    ``preset``: ``tiny`` | ``demo`` | ``uwhandles`` (:data:`uwhandles.synth.presets.PRESETS`);
    ``frames``, ``scale``, ``motion_blur_s`` (exposure, s) override the preset; ``turbidity``
    scales the water's particles (0 = clear water, 1 = typical); ``camera``: another lens
    (default: the real UWHandles calibration), shrunk by ``scale``. A folder already holding
    this very sequence is left as it is (``skipped``); one holding anything else is refused.
    ``finish_workers``: threads for the water model and PNG writing (default: the cores, at
    most 4; the files are the same for any number). ``occluders``: panels and boulders beside
    each handle (default :data:`uwhandles.synth.scene.OCCLUDERS_PER_HANDLE`; 0 = none).
    ``moving_handle``: handle 1 and its tag board move (:mod:`uwhandles.synth.moving`).
    """
    from vispose.render import Renderer

    start = time.perf_counter()
    settings = resolve_settings(
        preset, frames, seed, scale, turbidity, motion_blur_s, **({} if occluders is None else {"occluders": occluders})
    )
    cam = _camera(camera, settings.scale)
    out = Path(out_dir)
    manifest = _manifest(settings, cam, moving_handle)
    if writer.check_output_dir(out, manifest):
        if not quiet:
            say(f"{out}: already holds this sequence ({settings.frames} frames), nothing to do")
        return SynthResult(out, settings, settings.frames, True, time.perf_counter() - start, 0.0)
    writer.free_space_ok(out, int(settings.frames * cam.width * cam.height * 3 * 0.7) + 50_000_000)

    spec = FinishSpec(cam, WaterParams(turbidity=settings.turbidity), settings.seed, out / "images")
    with Finisher(spec, finish_workers) as finisher:
        infos, handle_meshes, scene, path = scene_and_path(settings, cam)
        names = [writer.image_name(i) for i in range(settings.frames)]
        scene, mover = moving_scene(scene, settings.frames, moving_handle)

        renderer = Renderer(cam, tolerance_px=RENDER_TOLERANCE_PX)  # before any file: no GL, no folder
        try:
            out.mkdir(parents=True, exist_ok=True)
            writer.write_manifest(out, manifest, complete=False)
            writer.write_static(out, scene, cam, infos, names, path.times, path.world_T_cam)
            tiles, scenery, all_handles = _render_objects(renderer, scene, handle_meshes)
            body = start_moving(mover, renderer, out, PLATES_ID, TAGS_ID)
            loop = _FrameLoop(renderer, finisher, cam, out, settings, path, mover, body, scene.tags)
            loop_start = time.perf_counter()
            frames_iter = range(settings.frames)
            for i in frames_iter if quiet else progress(frames_iter, desc="synth", total=settings.frames, unit="frame"):
                loop.frame(i, names[i], tiles, scenery, all_handles)
        finally:
            renderer.release()
    loop_seconds = time.perf_counter() - loop_start  # every image written
    rows, tag_table = loop.rows, loop.tag_table
    writer.write_visibility(out, rows, tag_table)
    writer.write_manifest(out, manifest, complete=True)
    total = time.perf_counter() - start
    if not quiet:
        n = settings.frames  # the rate is over the frame loop (render and write), stated beside it
        say(
            f"{out}: {n} frames in {total:.1f} s; {n} frames rendered and written in {loop_seconds:.2f} s, {n / loop_seconds:.1f} frames/s"
        )
    return SynthResult(out, settings, settings.frames, False, total, loop_seconds)


__all__ = ["SynthResult", "generate", "scene_and_path"]
