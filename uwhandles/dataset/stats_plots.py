"""PNG plots of the dataset statistics (matplotlib, Agg backend; written atomically)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from uwhandles.dataset.stats import AnnotationTable
from vispose.io_utils import save_bytes


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    _pyplot().close(fig)
    save_bytes(path, buf.getvalue())


def write_plots(tab: AnnotationTable, out_dir: str | Path, max_angle_deg: float | None = None) -> list[Path]:
    """Write ``histograms.png`` (distance, off-axis angle, visible fraction, box size per
    category), ``fov_polar.png`` (object centres over the fisheye field of view: azimuth about
    the optical axis, radius = off-axis angle, the camera's limit as a circle) and
    ``viewpoints.png`` (object-frame viewing directions). Returns the paths."""
    plt = _pyplot()
    out = Path(out_dir)
    use = ~tab.ignore
    cats = list(dict.fromkeys(tab.category.tolist()))
    paths = []

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    panels = [
        (tab.distance, "distance to camera (m)"),
        (np.degrees(tab.off_axis), "off-axis angle θ (°)"),
        (tab.visib_fract, "visible fraction"),
        (tab.box_size, "box size √(w·h) (px)"),
    ]
    for ax, (values, label) in zip(axes.ravel(), panels):
        finite = values[use & np.isfinite(values)]
        bins = np.histogram_bin_edges(finite, bins=20) if finite.size else 10
        per_cat = [values[use & (tab.category == c) & np.isfinite(values)] for c in cats]
        if cats:
            ax.hist(per_cat, bins=bins, stacked=True, color=[f"C{k % 10}" for k in range(len(cats))], label=cats)
        ax.set_xlabel(label)
        ax.set_ylabel("annotations")
    if cats:
        axes[0][0].legend(fontsize="small")
    fig.tight_layout()
    paths.append(out / "histograms.png")
    _save(fig, paths[-1])

    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="polar")
    for k, c in enumerate(cats):
        sel = use & (tab.category == c)
        ax.scatter(tab.azimuth[sel], np.degrees(tab.off_axis[sel]), s=6, alpha=0.6, color=f"C{k % 10}", label=c)
    limit = max_angle_deg if max_angle_deg else float(np.degrees(tab.off_axis.max(initial=np.pi / 2)))
    circle = np.linspace(0, 2 * np.pi, 361)
    ax.plot(circle, np.full_like(circle, limit), "k--", linewidth=1, label=f"field of view ({limit:.1f}°)")
    ax.set_ylim(0, limit * 1.05)
    ax.set_theta_zero_location("E")
    ax.set_theta_direction(-1)  # image v axis points down: azimuth grows clockwise on screen
    ax.set_title("object centres over the fisheye field of view (radius: θ in °)")
    ax.legend(fontsize="small", loc="lower left", bbox_to_anchor=(-0.1, -0.12))
    paths.append(out / "fov_polar.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, c in enumerate(cats):
        sel = use & (tab.category == c)
        v = tab.view_obj[sel]
        ax.scatter(
            np.degrees(np.arctan2(v[:, 0], v[:, 2])),
            np.degrees(np.arcsin(np.clip(v[:, 1], -1, 1))),
            s=5,
            alpha=0.6,
            color=f"C{k % 10}",
            label=c,
        )
    ax.set_xlim(-180, 180)
    ax.set_ylim(-90, 90)
    ax.set_xlabel("azimuth about the object's y axis (°)")
    ax.set_ylabel("elevation toward +y (°)")
    ax.set_title("apparent viewpoints (camera direction in the object frame)")
    if cats:
        ax.legend(fontsize="small")
    fig.tight_layout()
    paths.append(out / "viewpoints.png")
    _save(fig, paths[-1])
    return paths


__all__ = ["write_plots"]
