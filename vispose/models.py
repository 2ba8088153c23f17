"""Object models: the registry (``models.yaml`` or the original tool's ``models.txt``) and mesh loading.

``models.yaml`` layout::

    models:
      umichhandle:
        file: umichhandle.ply          # relative to the registry file
        units: m                       # m | cm | mm | a number (metres per file unit)
        diameter: 0.2797               # metres (largest vertex distance); computed when absent
        symmetry:
          discrete:                    # rotations mapping the model onto itself
            - {axis: [0, 1, 0], angle_deg: 180}
          continuous:                  # axes of continuous rotational symmetry (model frame)
            - [0, 1, 0]
        up: [0, 1, 0]                  # optional: the axis that points up when it stands (default +y)
        mount: [0, 0.01, 0, 1, 0, 0, 0]  # optional: tag_T_obj (x, y, z, qw, qx, qy, qz), "place on tag"

``models.txt`` holds ``name path`` lines. Absolute paths from another machine are resolved by
their longest tail that exists below the registry's folder; names matching a shipped model take
its symmetry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vispose.errors import VisposeError
from vispose.io_utils import MESH_SUFFIXES, not_a_file_error, read_text, resolve_inside, save_yaml
from vispose.keyed import Keyed
from vispose.keyed import load_yaml as load_keyed_yaml
from vispose.resources import default_models_registry
from vispose.transforms import rotvec_to_matrix
from vispose.typing import F64

if TYPE_CHECKING:  # imported where meshes are loaded: reading a registry or a symmetry needs no trimesh
    import trimesh

UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
#: Meshes with more faces than this are refused (a hint says how to decimate).
MAX_FACES = 2_000_000


@dataclass(frozen=True)
class Symmetry:
    """Symmetries of a model, in its own frame.

    ``discrete``: rotation matrices ``(3, 3)`` mapping the model onto itself (identity first).
    ``continuous``: unit axes ``(3,)`` about which any rotation maps the model onto itself.
    """

    discrete: tuple[F64, ...] = field(default_factory=lambda: (np.eye(3),))
    continuous: tuple[F64, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The COCO/project form: 9-float row-major rotations and 3-float axes."""
        return {
            "discrete": [np.asarray(R).ravel().tolist() for R in self.discrete],
            "continuous": [np.asarray(a).tolist() for a in self.continuous],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> Symmetry:
        """Inverse of :meth:`to_dict` (also accepts ``{axis, angle_deg}`` entries)."""
        if not data:
            return cls()
        return parse_symmetry(Keyed(data, "<symmetry>", "symmetry"))


@dataclass(frozen=True)
class ModelInfo:
    """One model of the registry. ``units``: metres per file unit; ``diameter`` in metres.

    ``up``: the model axis that points up when the object stands on a surface (placing at a
    pixel stands it on the nearest tag's plane); ``tag_T_obj``: the model's pose (4, 4) in the
    frame of the tag it is mounted on, for "place on tag" (None: no mount offset known).
    """

    name: str
    path: Path
    units: float = 1.0
    symmetry: Symmetry = field(default_factory=Symmetry)
    diameter: float | None = None
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    tag_T_obj: F64 | None = None
    #: the registry was read with ``--allow-outside``: an OBJ's material files and textures
    #: may lie outside its folder too
    allow_outside: bool = field(default=False, compare=False)

    def load_mesh(self) -> trimesh.Trimesh:
        """The mesh in metres (a fresh copy; textures and vertex colours kept)."""
        return load_mesh(self.path, units=self.units, allow_outside=self.allow_outside)

    def model_diameter(self) -> float:
        """``diameter`` from the registry, or computed from the mesh."""
        return self.diameter if self.diameter is not None else mesh_diameter(self.load_mesh())


_MESH_CACHE: dict[tuple[str, float, float], trimesh.Trimesh] = {}


def load_mesh(
    path: str | Path, units: float = 1.0, *, max_faces: int = MAX_FACES, allow_outside: bool = False
) -> trimesh.Trimesh:
    """Load OBJ (with MTL and textures), PLY, STL or GLB as one ``Trimesh`` scaled to metres.

    Several geometries (e.g. OBJ materials) are merged with their textures. A missing file,
    an unreadable one, a mesh without faces, non-finite vertices or more than ``max_faces``
    faces raise :class:`VisposeError`, as do an OBJ's material files and textures outside its
    folder unless ``allow_outside`` (:func:`obj_references`). Returns a copy; loads are cached
    by path and mtime.
    """
    p = Path(path)
    if not p.is_file():
        raise not_a_file_error(p, "model file", "check the path in the models registry")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise VisposeError(
            f"unsupported model format {p.suffix!r}", path=p, hint=f"use one of {', '.join(MESH_SUFFIXES)}"
        )
    import trimesh

    key = (str(p.resolve()), float(units), p.stat().st_mtime)
    cached = _MESH_CACHE.get(key)
    if cached is None:
        if p.suffix.lower() == ".obj":
            _check_obj_textures(p, allow_outside)
        try:
            loaded = trimesh.load(str(p), process=False)
        except Exception as exc:  # trimesh raises many types for corrupt files
            raise VisposeError(f"cannot read model: {type(exc).__name__}: {exc}", path=p) from None
        if isinstance(loaded, trimesh.Scene):
            geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
            if not geoms:
                raise VisposeError("model has no triangle geometry", path=p)
            mesh: trimesh.Trimesh = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)  # type: ignore[assignment]
        elif isinstance(loaded, trimesh.Trimesh):
            mesh = loaded
        else:
            raise VisposeError("model has no triangle geometry (point cloud or empty file)", path=p)
        if len(mesh.faces) == 0:
            raise VisposeError("model has no faces", path=p)
        if len(mesh.faces) > max_faces:  # refused before it is cached
            raise _too_many_faces(p, len(mesh.faces), max_faces)
        if not np.all(np.isfinite(mesh.vertices)):
            raise VisposeError("model has NaN or infinite vertices", path=p)
        _check_faces(p, np.asarray(mesh.faces), len(mesh.vertices))
        _check_texture(p, mesh)
        if units != 1.0:
            mesh.apply_scale(units)
        _MESH_CACHE[key] = mesh
        cached = mesh
    if len(cached.faces) > max_faces:  # a cached mesh meets every caller's budget too
        raise _too_many_faces(p, len(cached.faces), max_faces)
    return cached.copy()  # type: ignore[return-value]


def _check_faces(path: Path, faces: np.ndarray, n_vertices: int) -> None:
    """Every face index names a vertex (a PLY may hold any integer there)."""
    if faces.size and (int(faces.min()) < 0 or int(faces.max()) >= n_vertices):
        bad = int(faces.min()) if int(faces.min()) < 0 else int(faces.max())
        raise VisposeError(
            f"model has a face naming vertex {bad}, but its vertices are numbered 0 to {n_vertices - 1}",
            path=path,
            hint="the file is damaged: re-export it",
        )


#: Largest texture a model may carry (pixels): 8192 x 8192 is 256 MB as RGBA, 1 GB as float.
MAX_TEXTURE_PIXELS = 8192 * 8192


def _check_texture(path: Path, mesh: trimesh.Trimesh) -> None:
    """A texture already decoded (embedded in a GLB or PLY) within :data:`MAX_TEXTURE_PIXELS`."""
    image = getattr(getattr(mesh.visual, "material", None), "image", None)
    size = getattr(image, "size", None)
    if size is not None:
        _texture_size_ok(path, int(size[0]), int(size[1]))


def _texture_size_ok(path: Path, width: int, height: int) -> None:
    if width * height > MAX_TEXTURE_PIXELS:
        raise VisposeError(
            f"model texture is {width}x{height}, more than {MAX_TEXTURE_PIXELS / 1e6:.0f} megapixels",
            path=path,
            hint="scale the texture down to 8192x8192 or less",
        )


def obj_references(obj: Path, *, allow_outside: bool = False) -> list[tuple[str, Path]]:
    """The files an OBJ names: its ``mtllib`` material files and the textures (``map_*``)
    they name, as ``(what, path)``. Each must lie below the OBJ's folder (the root rule of
    :func:`vispose.io_utils.resolve_inside`: no ``..``, absolute path or symlink out of it)
    unless ``allow_outside``; a material file that is not there names nothing."""
    root = obj.parent
    found: list[tuple[str, Path]] = []

    def inside(raw: str, base: Path, what: str) -> Path:
        try:  # base / raw is raw itself when raw is absolute
            return resolve_inside(root, str(base / raw), allow_outside=allow_outside, what=what)
        except VisposeError as exc:
            raise VisposeError(exc.message, path=obj, hint=exc.hint) from None

    for line in obj.read_text(encoding="utf-8", errors="replace").splitlines():
        if not line.startswith("mtllib "):
            continue
        mtl = inside(line[7:].strip(), root, "its mtllib")
        found.append(("material file", mtl))
        if not mtl.is_file():
            continue
        for entry in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
            parts = entry.split()
            if len(parts) >= 2 and parts[0].startswith("map_"):
                found.append(("texture", inside(parts[-1], mtl.parent, f"the texture of {mtl.name}")))
    return found


def _check_obj_textures(obj: Path, allow_outside: bool = False) -> None:
    """The files every OBJ's material names stay in its folder (:func:`obj_references`), and
    the size of every texture, read from the image header before trimesh decodes it (trimesh
    drops a texture it cannot decode without a word)."""
    from PIL import Image

    for what, texture in obj_references(obj, allow_outside=allow_outside):
        if what != "texture":
            continue
        try:
            with Image.open(texture) as im:  # the header only
                width, height = im.size
        except (OSError, Image.DecompressionBombError, ValueError):
            continue  # unreadable: trimesh loads the mesh without it, as before
        _texture_size_ok(texture, width, height)


def _too_many_faces(path: Path, faces: int, max_faces: int) -> VisposeError:
    return VisposeError(
        f"model has {faces} faces, more than the limit of {max_faces}",
        path=path,
        hint="decimate it (e.g. in Blender or MeshLab) first",
    )


def mesh_diameter(mesh: trimesh.Trimesh) -> float:
    """Largest distance between two vertices (metres), over the convex hull's vertices."""
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    try:
        hull = mesh.convex_hull.vertices
    except Exception:  # degenerate (flat) meshes: fall back to all vertices
        hull = verts
    hull = np.asarray(hull, dtype=np.float64)
    if len(hull) > 4000:
        hull = hull[:: max(1, len(hull) // 4000)]
    d = np.linalg.norm(hull[:, None, :] - hull[None, :, :], axis=-1)
    return float(d.max())


def _parse_units(node: Keyed) -> float:
    """Metres per file unit: ``m``/``cm``/``mm``/``in`` or a positive number (absent: 1)."""
    if isinstance(node.value, str):
        if node.value in UNIT_SCALES:
            return UNIT_SCALES[node.value]
        raise node.fail(f"unknown units {node.value!r}", hint="use m, cm, mm, in or a number")
    return node.float(1.0, positive=True, what="a positive number or m/cm/mm/in")


def _parse_axis(node: Keyed) -> F64:
    axis = node.floats(3, what="an axis of 3 numbers")
    big = float(np.max(np.abs(axis)))
    if big < 1e-9:
        raise node.fail("axis must be a finite non-zero vector")
    axis = axis / big  # (scaled first: the norm of huge components would overflow)
    unit: F64 = axis / float(np.linalg.norm(axis))
    return unit


def parse_symmetry(node: Keyed) -> Symmetry:
    """A ``symmetry: {discrete: [...], continuous: [...]}`` block (absent or null: none)."""
    if node.optional() is None:
        return Symmetry()
    node.expect_map(what="a symmetry mapping with discrete/continuous lists")
    discrete: list[F64] = [np.eye(3)]
    for entry in node["discrete"]:
        if entry.is_map:
            axis = _parse_axis(entry["axis"])
            R = rotvec_to_matrix(axis * math.radians(entry["angle_deg"].float()))
        else:
            R = entry.floats(9, flatten=True, what="{axis, angle_deg} or a rotation of 9 numbers").reshape(3, 3)
            bounded = bool(np.max(np.abs(R)) <= 1.0 + 1e-6)  # rotation entries
            if not bounded or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                raise entry.fail("a discrete symmetry must be a rotation matrix")
        if not any(np.allclose(R, D, atol=1e-9) for D in discrete):
            discrete.append(R)
    continuous = tuple(_parse_axis(a) for a in node["continuous"])
    return Symmetry(tuple(discrete), continuous)


@dataclass(frozen=True)
class ModelRegistry:
    """Named models; ``source`` is the registry file they came from."""

    models: dict[str, ModelInfo]
    source: Path | None = None

    def names(self) -> list[str]:
        return list(self.models)

    def get(self, name: str) -> ModelInfo:
        if name not in self.models:
            where = f" in {self.source}" if self.source else ""
            raise VisposeError(
                f"unknown model {name!r}{where}", hint=f"known models: {', '.join(self.models) or 'none'}"
            )
        return self.models[name]

    def __contains__(self, name: object) -> bool:
        return name in self.models

    def __len__(self) -> int:
        return len(self.models)


#: the hint of a model file outside its registry's folder
_OUTSIDE_HINT = "keep model files below the registry's folder, or pass --allow-outside if you trust this file"


def _resolve_model_path(raw: str, base: Path, allow_outside: bool = False) -> tuple[Path, str | None]:
    """The file a registry entry names, relative to the registry's folder ``base``, and what
    is wrong with it (``None``: nothing). The root rule: no ``..``, absolute path, ``~`` or
    symlink out of ``base`` unless ``allow_outside``; an absolute path from another machine
    (the original tool's ``models.txt``) is found by its longest tail below ``base``."""
    p = Path(raw)
    if raw.startswith("~"):
        if not allow_outside:
            return p, f"{raw!r} starts with ~ (a home folder, outside the registry's folder {base})"
        p = p.expanduser()
    if p.is_absolute():
        if allow_outside and p.exists():
            return p, None
        parts = p.parts[1:]
        tails = (base.joinpath(*parts[i:]) for i in range(len(parts)))
        found = next((c for c in tails if c.exists()), None)  # longest tail of a foreign path here
        if found is None:
            return p, None if not p.exists() else f"{raw!r} is an absolute path outside the registry's folder {base}"
        p = found
    try:
        return resolve_inside(base, str(p), allow_outside=allow_outside, what="model file"), None
    except VisposeError as exc:
        return p, exc.message


def _load_models_txt(path: Path, allow_outside: bool = False) -> ModelRegistry:
    text = read_text(path, "models file")
    shipped = _shipped_registry_or_none()
    models: dict[str, ModelInfo] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(maxsplit=1)
        if len(parts) != 2:
            raise VisposeError("expected 'name path' on each line", path=path, line=lineno)
        name, raw = parts
        if name in models:
            raise VisposeError(f"model {name!r} listed twice", path=path, line=lineno)
        file, problem = _resolve_model_path(raw, path.parent, allow_outside)
        if problem is not None:
            raise VisposeError(f"model {name!r}: {problem}", path=path, line=lineno, hint=_OUTSIDE_HINT)
        sym = shipped.models[name].symmetry if shipped and name in shipped.models else Symmetry()
        models[name] = ModelInfo(name, file, 1.0, sym, None, allow_outside=allow_outside)
    if not models:
        raise VisposeError("models file lists no models", path=path, hint="write 'name path' lines")
    return ModelRegistry(models, path)


def _parse_up(node: Keyed) -> tuple[float, float, float]:
    """``up: [x, y, z]``: the model axis that points up when it stands (absent: +y)."""
    if node.optional() is None:
        return (0.0, 1.0, 0.0)
    a = _parse_axis(node)
    return (float(a[0]), float(a[1]), float(a[2]))


def _parse_mount(node: Keyed) -> F64 | None:
    """``mount: [x, y, z, qw, qx, qy, qz]``: the model's pose in the frame of its mount tag."""
    if node.optional() is None:
        return None
    return node.pose7(hint="write the model's pose in its tag's frame: [x, y, z, qw, qx, qy, qz]")


def _load_models_yaml(path: Path, allow_outside: bool = False) -> ModelRegistry:
    doc = load_keyed_yaml(path, "models registry")
    entries = doc["models"] if doc.is_map else doc
    if not entries.is_map or not entries.value:
        raise entries.fail("expected a 'models:' mapping of name -> {file, units, symmetry}")
    models: dict[str, ModelInfo] = {}
    for name, entry in entries.items():
        if not entry.is_map or not isinstance(entry.value.get("file"), str):
            raise entry.fail("each model needs a 'file' string")
        diameter = entry["diameter"].float(None, positive=True, max=1e3, what="a positive number of metres")
        file, problem = _resolve_model_path(entry["file"].str(), path.parent, allow_outside)
        if problem is not None:
            raise entry["file"].fail(problem, _OUTSIDE_HINT)
        models[str(name)] = ModelInfo(
            str(name),
            file,
            _parse_units(entry["units"]),
            parse_symmetry(entry["symmetry"]),
            diameter,
            up=_parse_up(entry["up"]),
            tag_T_obj=_parse_mount(entry["mount"]),
            allow_outside=allow_outside,
        )
    return ModelRegistry(models, path)


def load_registry(path: str | Path, *, allow_outside: bool = False) -> ModelRegistry:
    """Read ``models.yaml`` (or ``.yml``) or the original tool's ``models.txt``. Every model
    file (and an OBJ's materials and textures, when loaded) must lie below the registry's
    folder unless ``allow_outside`` (the CLIs' ``--allow-outside``)."""
    p = Path(path)
    if not p.is_file():
        raise not_a_file_error(p, "models registry", "give a models.yaml or models.txt")
    if p.suffix.lower() in (".yaml", ".yml"):
        return _load_models_yaml(p, allow_outside)
    return _load_models_txt(p, allow_outside)


def save_registry(path: str | Path, registry: ModelRegistry) -> None:
    """Write a ``models.yaml`` with file paths relative to its folder where possible."""
    import os

    out = Path(path)
    models: dict[str, Any] = {}
    for name, info in registry.models.items():
        try:
            rel = os.path.relpath(info.path, out.parent.resolve())
        except ValueError:
            rel = str(info.path)
        entry: dict[str, Any] = {"file": rel, "units": info.units}
        if info.diameter is not None:
            entry["diameter"] = info.diameter
        if tuple(info.up) != (0.0, 1.0, 0.0):
            entry["up"] = [float(v) for v in info.up]
        if info.tag_T_obj is not None:
            from vispose.transforms import T_to_pose7

            entry["mount"] = [float(v) for v in T_to_pose7(info.tag_T_obj)]
        entry["symmetry"] = {
            "discrete": [np.round(np.asarray(R), 12).ravel().tolist() for R in info.symmetry.discrete[1:]],
            "continuous": [np.asarray(a).tolist() for a in info.symmetry.continuous],
        }
        models[name] = entry
    save_yaml(out, {"models": models})


def _shipped_registry_or_none() -> ModelRegistry | None:
    try:
        return _load_models_yaml(default_models_registry())
    except VisposeError:
        return None


def default_registry() -> ModelRegistry:
    """The shipped handle models (``assets/models/models.yaml``)."""
    return load_registry(default_models_registry())


def resolve_model(name_or_file: str, registry: ModelRegistry | None = None) -> ModelInfo:
    """A registry name (default: the shipped models) or a mesh file path (metres, no symmetry)."""
    reg = registry if registry is not None else default_registry()
    if name_or_file in reg:
        return reg.get(name_or_file)
    p = Path(name_or_file)
    if p.suffix.lower() in MESH_SUFFIXES:
        if not p.is_file():
            raise not_a_file_error(p, "model file")
        return ModelInfo(p.stem, p.resolve())
    raise VisposeError(
        f"{name_or_file!r} is neither a known model nor a mesh file", hint=f"known models: {', '.join(reg.names())}"
    )


__all__ = [
    "MAX_FACES",
    "ModelInfo",
    "ModelRegistry",
    "Symmetry",
    "default_registry",
    "load_mesh",
    "load_registry",
    "mesh_diameter",
    "parse_symmetry",
    "resolve_model",
    "save_registry",
]
