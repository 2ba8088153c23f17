"""Build the shipped UWHandles handle models from trimesh primitives (run: python build_models.py).

Writes ``umichhandle.ply``, ``soihandle.ply``, ``whoihandle.ply`` (metres, vertex colours) and
``models.yaml`` (units, symmetries, diameters) beside this script. Deterministic.

Facts taken from the real models: ``umichhandle`` is a flat T (crossbar 0.18 m along x, stem
0.205 m along -y, 0.01 m thick, origin at the crossbar end, symmetric under 180 deg about y);
``soihandle`` is a 2-inch knob on a stem, 0.125 m along y, continuously symmetric about y;
``whoihandle`` is a T-handle of round bar (a plausible one), symmetric under 180 deg about y.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml

HERE = Path(__file__).resolve().parent


def _colored(mesh: trimesh.Trimesh, rgb: tuple[int, int, int]) -> trimesh.Trimesh:
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([*rgb, 255], (len(mesh.vertices), 1)))
    return mesh


def _box(extents, center, rgb) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return _colored(m, rgb)


def _cyl_y(radius, y0, y1, rgb, sections=48) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=abs(y1 - y0), sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z -> y
    m.apply_translation([0, (y0 + y1) / 2, 0])
    return _colored(m, rgb)


def _cyl_x(radius, length, rgb, sections=48) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))  # z -> x
    return _colored(m, rgb)


def umichhandle() -> trimesh.Trimesh:
    yellow = (230, 190, 40)
    crossbar = _box([0.18, 0.01, 0.01], [0, 0, 0], yellow)
    stem = _box([0.022, 0.195, 0.01], [0, -0.005 - 0.195 / 2, 0], yellow)
    return trimesh.util.concatenate([crossbar, stem])


def soihandle() -> trimesh.Trimesh:
    knob = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    knob.apply_scale([0.0254, 0.0184, 0.0254])
    knob.apply_translation([0, 0.025, 0])
    knob = _colored(knob, (235, 110, 30))
    stem = _cyl_y(0.009, -0.0815, 0.012, (150, 150, 155))
    flange = _cyl_y(0.02, -0.0815, -0.0755, (120, 120, 125))
    return trimesh.util.concatenate([knob, stem, flange])


def whoihandle() -> trimesh.Trimesh:
    red = (200, 50, 45)
    crossbar = _cyl_x(0.0095, 0.16, red)
    stem = _cyl_y(0.0095, -0.19, 0.0, red)
    flange = _cyl_y(0.022, -0.196, -0.19, (110, 110, 115))
    return trimesh.util.concatenate([crossbar, stem, flange])


SYMMETRY = {
    "umichhandle": {"discrete": [{"axis": [0, 1, 0], "angle_deg": 180}], "continuous": []},
    "soihandle": {"discrete": [], "continuous": [[0, 1, 0]]},
    "whoihandle": {"discrete": [{"axis": [0, 1, 0], "angle_deg": 180}], "continuous": []},
}


def main() -> None:
    import sys

    sys.path.insert(0, str(HERE.parent.parent))
    from vispose.models import mesh_diameter

    registry = {}
    for name, build in (("umichhandle", umichhandle), ("soihandle", soihandle), ("whoihandle", whoihandle)):
        mesh = build()
        out = HERE / f"{name}.ply"
        out.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
        registry[name] = {
            "file": out.name,
            "units": "m",
            "diameter": round(mesh_diameter(mesh), 6),
            "symmetry": SYMMETRY[name],
        }
    header = "# The shipped handle models (built by build_models.py; metres, model origin at the grip end).\n"
    (HERE / "models.yaml").write_text(
        header + yaml.safe_dump({"models": registry}, sort_keys=False, default_flow_style=None)
    )


if __name__ == "__main__":
    main()
