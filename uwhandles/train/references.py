"""Everything the networks need rendered from the object models, through :mod:`vispose.render`, cached on disk.

* reference views: ``V`` grayscale views of each category (cameras at the icosahedron's vertices
  looking at the model's centre), an extra input of the network as in SilhoNet;
* silhouettes in SilhoNet's canonical frame (:func:`canonical_silhouettes`, the one framing
  function): the object at its apparent orientation ``R_p``, its origin on the optical axis of a
  square pinhole camera at a distance set by its size (so ``R_adj = I``), aspect ratio and in-plane
  angle kept, no box stretching. Stage-1 targets are each ROI's object at its annotated ``R_p``
  (:meth:`RenderedData.silhouette_targets`); stage 2 trains on exactly these ground-truth
  silhouettes of the training objects (:meth:`RenderedData.silhouette_bank`), optionally with
  random orientations added (``silhouettes.random``). Perfect rendered silhouettes only (Sec. III-C).

Caches are ``.npz`` files (no pickle) named by a hash of every input that changes their content.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uwhandles.train.config import TrainConfig, view_channels
from uwhandles.train.data import CategoryTable, RoiSet
from vispose.camera import CameraModel, Pinhole
from vispose.errors import VisposeError
from vispose.export.coco_read import load_category_mesh
from vispose.io_utils import save_bytes
from vispose.models import ModelRegistry, default_registry, load_registry, mesh_diameter
from vispose.progress import say
from vispose.transforms import make_T, quat_to_matrix

if TYPE_CHECKING:  # loaded only to render or sample: a cache written beforehand needs neither trimesh nor GL
    import trimesh

CACHE_VERSION = 2


# --- meshes ---------------------------------------------------------------------------------


class MeshSource(NamedTuple):
    """Where a category's mesh comes from: the file, metres per unit (None: scale to ``diameter``)."""

    path: Path
    units: float | None
    diameter: float | None

    def key(self) -> dict[str, Any]:
        """What identifies the mesh it loads, without loading it (the file's content hash)."""
        return {"file": file_key(self.path), "units": self.units, "diameter": self.diameter}

    def load(self) -> trimesh.Trimesh:
        return load_category_mesh(self.path, self.units, self.diameter)


def mesh_sources(
    categories: CategoryTable, models: str | Path | None, annotation_file: Path, *, allow_outside: bool = False
) -> list[MeshSource]:
    """Each category's mesh source: from ``models`` (a models.yaml) when given; else the category's
    ``model_file`` (relative to the annotation file, and below its folder unless ``allow_outside``;
    ``model_units`` metres per unit, else scaled to the category's ``diameter``); else the shipped
    model of that name."""
    registry: ModelRegistry | None = load_registry(models) if models is not None else None
    shipped: ModelRegistry | None
    try:
        shipped = default_registry()
    except VisposeError:
        shipped = None
    out = []
    for k, (name, model_file, diameter) in enumerate(
        zip(categories.names, categories.model_files, categories.diameters)
    ):
        if registry is not None:
            if name not in registry:
                raise VisposeError(
                    f"category {name!r} is not in the models registry",
                    path=models,
                    hint=f"it has {', '.join(registry.names())}",
                )
            out.append(MeshSource(registry.get(name).path, registry.get(name).units, None))
            continue
        p = _model_file(annotation_file, name, model_file, allow_outside) if model_file else None
        if p is not None and p.is_file():
            units = categories.model_units[k]
            out.append(MeshSource(p, float(units) if units else None, float(diameter) if diameter else None))
            continue
        if shipped is not None and name in shipped:
            out.append(MeshSource(shipped.get(name).path, shipped.get(name).units, None))
            continue
        raise VisposeError(
            f"no mesh for category {name!r}",
            path=models if models is not None else annotation_file,
            hint="give the models.yaml that defines it (config key 'models')",
        )
    return out


def _model_file(annotation_file: Path, name: str, model_file: str, allow_outside: bool) -> Path:
    """A category's ``model_file``, held to the root rule (:func:`vispose.io_utils.resolve_inside`)."""
    from vispose.io_utils import resolve_inside

    try:
        return resolve_inside(
            annotation_file.absolute().parent,
            model_file,
            allow_outside=allow_outside,
            what=f"category {name!r}'s model_file",
        )
    except VisposeError as exc:
        raise VisposeError(exc.message, path=annotation_file, key="categories", hint=exc.hint) from None


class MeshArrays(NamedTuple):
    """A mesh's vertices ``(V, 3)`` and faces ``(F, 3)`` as cached (what :func:`mesh_key` reads)."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]


def mesh_key(mesh: trimesh.Trimesh | MeshArrays) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def file_key(path: Path) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


# --- cache ----------------------------------------------------------------------------------


def cached_arrays(
    cache_dir: Path | None, name: str, key: dict[str, Any], compute: Callable[[], dict[str, NDArray[Any]]]
) -> dict[str, NDArray[Any]]:
    """``compute()`` once per ``key``: stored as ``cache_dir/name-<hash>.npz`` (atomic write)."""
    if cache_dir is None:
        return compute()
    digest = hashlib.sha1(json.dumps({"v": CACHE_VERSION, **key}, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"{name}-{digest}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error):  # damaged: a cache only
            say(f"cache file {path} is unreadable; rebuilding it")
    arrays = compute()
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    save_bytes(path, buf.getvalue())
    return arrays


# --- rendering ------------------------------------------------------------------------------


def make_renderer(camera: CameraModel) -> Any:
    """A :class:`vispose.render.Renderer` on its own headless EGL context (imported here: only
    rendering needs GL). Free both with :func:`release_renderer`."""
    from vispose.render import Renderer, create_headless_context

    return Renderer(camera, ctx=create_headless_context())


def release_renderer(renderer: Any) -> None:
    """Release a renderer of :func:`make_renderer` and its GL context."""
    ctx = renderer.ctx
    renderer.release()
    ctx.release()


def look_at(position: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """``world_T_cam`` of an OpenCV camera at ``position`` whose optical axis (z) points at ``target``."""
    z = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    z /= np.linalg.norm(z)
    a = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), position)


def icosahedron_vertices() -> NDArray[np.float64]:
    """The 12 unit vertices of an icosahedron (reference-view directions)."""
    g = (1.0 + math.sqrt(5.0)) / 2.0
    v = []
    for a in (-1.0, 1.0):
        for b in (-g, g):
            v += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    arr = np.array(v)
    return arr / np.linalg.norm(arr, axis=1, keepdims=True)


def view_directions(n: int) -> NDArray[np.float64]:
    """``n`` directions: the icosahedron's for ``n <= 12``, a Fibonacci sphere otherwise."""
    if n <= 12:
        return icosahedron_vertices()[:n]
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    a = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)


def render_reference_views(
    renderer: Any, mesh: trimesh.Trimesh, views: int, size: int, color: bool = False
) -> NDArray[np.uint8]:
    """``(views, size, size)`` grayscale renders of ``mesh`` around its bounding-box centre, or with
    ``color`` (SilhoNet's reference images) ``(3 views, size, size)``: each view's B, G, R planes."""
    from vispose.render import RenderObject

    diameter = max(mesh_diameter(mesh), 1e-6)
    centre = np.asarray(mesh.bounds, dtype=np.float64).mean(axis=0)
    dist = 2.0 * diameter
    f = size * dist / (1.15 * diameter)
    renderer.set_camera(Pinhole.create(size, size, f, f, (size - 1) / 2.0, (size - 1) / 2.0))
    handle = renderer.upload(mesh)
    obj = RenderObject(handle, make_T(np.eye(3), -centre), object_id=1)
    c = view_channels(color)
    out = np.zeros((views * c, size, size), dtype=np.uint8)
    for k, d in enumerate(view_directions(views)):
        res = renderer.render(look_at(d * dist, np.zeros(3)), [obj], lighting=True)
        pixels = res.color.astype(np.float32) if color else res.color.astype(np.float32).mean(axis=2, keepdims=True)
        shown = np.where((res.ids > 0)[..., None], np.clip(pixels, 1, 255), 0).astype(np.uint8)
        out[k * c : (k + 1) * c] = shown.transpose(2, 0, 1)
    handle.release()
    return out


def random_quaternions(n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` rotations uniform on SO(3) as ``(w, x, y, z)``, ``w >= 0``."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


#: Supersampling of the canonical silhouettes (rendered at this many times the size, area-averaged).
SUPERSAMPLE = 2
#: Margin of the canonical frame around the object's bounding sphere.
FRAME_MARGIN = 1.05


def mesh_radius(mesh: trimesh.Trimesh) -> float:
    """Radius of the sphere about the model origin holding every vertex (metres)."""
    return max(float(np.linalg.norm(np.asarray(mesh.vertices, dtype=np.float64), axis=1).max()), 1e-6)


def canonical_camera(radius: float, size: int, distance: float) -> tuple[Pinhole, float]:
    """SilhoNet's silhouette frame for an object of bounding ``radius`` (metres).

    The object's origin sits on the optical axis of a square pinhole camera at ``distance``
    bounding radii (so ``R_adj = I`` and the rendered view is the apparent orientation ``R_p``);
    the focal length makes the bounding sphere (plus :data:`FRAME_MARGIN`) fill the frame: a
    silhouette's size depends on the object alone, its aspect ratio and in-plane angle are kept.
    Returns the camera and the object distance (metres).
    """
    d = float(distance) * radius
    half_tan = FRAME_MARGIN * radius / math.sqrt(max(d * d - radius * radius, 1e-12))
    f = size / (2.0 * half_tan)
    c = (size - 1) / 2.0
    return Pinhole.create(size, size, f, f, c, c), d


def canonical_silhouettes(
    renderer: Any, mesh: trimesh.Trimesh, quats: NDArray[np.float64], size: int, distance: float
) -> NDArray[np.uint8]:
    """Silhouettes ``(n, size, size)`` uint8 (0..255, anti-aliased) of ``mesh`` at apparent orientations
    ``quats (n, 4)`` in the canonical frame of :func:`canonical_camera`.

    The one framing function of the silhouette variants: stage-1 targets and stage-2 training
    inputs are both made here (:meth:`RenderedData.silhouette_targets`, :meth:`RenderedData.silhouette_bank`).
    """
    from vispose.render import RenderObject

    quats = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    big = SUPERSAMPLE * size
    cam, d = canonical_camera(mesh_radius(mesh), big, distance)
    renderer.set_camera(cam)
    handle = renderer.upload(mesh)
    out = np.zeros((len(quats), size, size), dtype=np.uint8)
    for i, q in enumerate(quats):
        if not np.all(np.isfinite(q)):
            continue  # no pose: an empty silhouette (never trained on)
        obj = RenderObject(handle, make_T(quat_to_matrix(q), [0.0, 0.0, d]), object_id=1)
        ids, _ = renderer.render_ids(np.eye(4), [obj])
        fg = (ids > 0).astype(np.float32).reshape(size, SUPERSAMPLE, size, SUPERSAMPLE).mean(axis=(1, 3))
        out[i] = np.clip(fg * 255.0 + 0.5, 0, 255).astype(np.uint8)
    handle.release()
    return out


def _quats_key(quats: NDArray[np.float64]) -> str:
    return hashlib.sha1(np.ascontiguousarray(np.round(quats, 9), dtype=np.float64).tobytes()).hexdigest()[:16]


class RenderedData:
    """Reference views, silhouette bank and silhouette targets for one training run (lazily rendered, cached)."""

    def __init__(
        self,
        cfg: TrainConfig,
        categories: CategoryTable,
        annotation_file: Path,
        cache_dir: Path | None,
        *,
        allow_outside: bool = False,
    ) -> None:
        self.cfg = cfg
        self.allow_outside = allow_outside
        self.categories = categories
        self.annotation_file = annotation_file
        self.cache_dir = cache_dir
        self._sources: list[MeshSource] | None = None
        self._loaded: dict[int, trimesh.Trimesh] = {}
        self._meshes: list[MeshArrays] | None = None
        self._renderer: Any = None

    @property
    def sources(self) -> list[MeshSource]:
        """Each category's mesh source (:func:`mesh_sources`), resolved once."""
        if self._sources is None:
            self._sources = mesh_sources(
                self.categories, self.cfg.models, self.annotation_file, allow_outside=self.allow_outside
            )
        return self._sources

    def mesh(self, k: int) -> trimesh.Trimesh:
        """Category ``k``'s mesh, loaded (needs trimesh: only to render or sample what is not cached)."""
        if k not in self._loaded:
            self._loaded[k] = self.sources[k].load()
        return self._loaded[k]

    @property
    def meshes(self) -> list[MeshArrays]:
        """Each category's vertices and faces, cached by the mesh file's content: a cache prepared
        beforehand (``bench/pilot_prepare.py``) serves a machine without trimesh."""
        if self._meshes is None:
            self._meshes = []
            for k, (name, src) in enumerate(zip(self.categories.names, self.sources)):

                def compute(k: int = k) -> dict[str, NDArray[Any]]:
                    m = self.mesh(k)
                    return {"vertices": np.asarray(m.vertices, np.float64), "faces": np.asarray(m.faces, np.int64)}

                arr = cached_arrays(self.cache_dir, f"mesh-{name}", {"kind": "mesh", **src.key()}, compute)
                self._meshes.append(MeshArrays(arr["vertices"], arr["faces"]))
        return self._meshes

    def surface_points(self, n: int) -> list[NDArray[np.float64]]:
        """``n`` surface points per category (:func:`uwhandles.metrics.sample_model_points`), cached."""
        from uwhandles.metrics.pose_errors import sample_model_points

        out = []
        for k, (name, mesh) in enumerate(zip(self.categories.names, self.meshes)):

            def compute(k: int = k) -> dict[str, NDArray[Any]]:
                return {"points": sample_model_points(self.mesh(k), n)}

            key = {"kind": "points", "mesh": mesh_key(mesh), "n": n}
            out.append(cached_arrays(self.cache_dir, f"points-{name}", key, compute)["points"])
        return out

    def renderer(self) -> Any:
        if self._renderer is None:
            self._renderer = make_renderer(Pinhole.create(64, 64, 50.0, 50.0, 31.5, 31.5))
        return self._renderer

    def references(self) -> NDArray[np.uint8]:
        """``(K, V, s, s)`` uint8 reference views (``references.color``: ``(K, 3 V, s, s)``, BGR per view)."""
        rc = self.cfg.references
        views = []
        for k, (name, mesh) in enumerate(zip(self.categories.names, self.meshes)):
            key = {"kind": "references", "mesh": mesh_key(mesh), "views": rc.views, "size": rc.size}
            if rc.color:  # (grey keys unchanged: their caches stay valid)
                key["color"] = True

            def compute_views(k: int = k) -> dict[str, NDArray[Any]]:
                return {"views": render_reference_views(self.renderer(), self.mesh(k), rc.views, rc.size, rc.color)}

            arr = cached_arrays(self.cache_dir, f"references-{name}", key, compute_views)
            views.append(arr["views"])
        return np.stack(views)

    def _canonical(self, k: int, quats: NDArray[np.float64], label: str, what: str) -> NDArray[np.uint8]:
        """Canonical silhouettes of category ``k`` at ``quats``, cached by their content."""
        sc = self.cfg.silhouettes
        size = self.cfg.model.silhouette_size
        mesh = self.meshes[k]
        key = {
            "kind": "canonical",
            "mesh": mesh_key(mesh),
            "quats": _quats_key(quats),
            "n": len(quats),
            "size": size,
            "distance": sc.distance,
            "supersample": SUPERSAMPLE,
        }

        def compute() -> dict[str, NDArray[Any]]:
            if len(quats) > 200:
                say(f"rendering {len(quats)} {'random ' if what == 'random' else ''}silhouettes of {label}")
            return {"masks": canonical_silhouettes(self.renderer(), self.mesh(k), quats, size, sc.distance)}

        return cached_arrays(self.cache_dir, f"{what}-{label}", key, compute)["masks"]

    def silhouette_targets(self, roiset: RoiSet) -> NDArray[np.uint8]:
        """Stage-1 targets ``(N, s, s)`` uint8: each ROI's object at its annotated apparent orientation
        ``R_p`` in the canonical frame (the same for every variant: it depends on ``R_p`` and the mesh)."""
        size = self.cfg.model.silhouette_size
        out = np.zeros((len(roiset), size, size), dtype=np.uint8)
        for k, name in enumerate(self.categories.names):
            sel = np.nonzero(roiset.class_index == k)[0]
            if sel.size:
                out[sel] = self._canonical(k, roiset.q_apparent[sel], name, "silhouettes")
        return out

    def silhouette_bank(self, train_set: RoiSet) -> tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.int64]]:
        """Stage-2 training data: silhouettes ``(B, s, s)``, quaternions ``(B, 4)``, class indices ``(B,)``.

        The ground-truth silhouettes of ``train_set`` (exactly :meth:`silhouette_targets`: one
        framing function) and, with ``silhouettes.random > 0``, that many per category at
        orientations uniform on SO(3).
        """
        posed = np.all(np.isfinite(train_set.q_apparent), axis=1)
        masks = [self.silhouette_targets(train_set)[posed]]
        quats = [train_set.q_apparent[posed]]
        cls = [train_set.class_index[posed]]
        n_random = self.cfg.silhouettes.random
        if n_random > 0:
            for k, name in enumerate(self.categories.names):
                q = random_quaternions(n_random, np.random.default_rng(self.cfg.seed + k))
                masks.append(self._canonical(k, q, name, "random"))
                quats.append(q)
                cls.append(np.full(n_random, k, dtype=np.int64))
        return np.concatenate(masks), np.concatenate(quats), np.concatenate(cls)

    def release(self) -> None:
        if self._renderer is not None:
            release_renderer(self._renderer)
            self._renderer = None


__all__ = [
    "FRAME_MARGIN",
    "MeshArrays",
    "MeshSource",
    "RenderedData",
    "cached_arrays",
    "canonical_camera",
    "canonical_silhouettes",
    "icosahedron_vertices",
    "look_at",
    "mesh_sources",
    "mesh_radius",
    "random_quaternions",
    "render_reference_views",
]
