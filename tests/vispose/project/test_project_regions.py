"""Colour-contour matching of the refinement (vispose/project/regions.py; issue 19, item 3).

A disc drawn anti-aliased (4x supersampled) over a background of another hue has a true contour
of known radius; outlines are predicted on circles off it by known amounts. A flat disc's
contour is found without bias near the prediction and at least half way from further off; a lit
disc darkening to its limb pulls the nearest gradient peak inward, the colour contour much less;
an object the colour of its background decides no line."""

from __future__ import annotations

import numpy as np
import pytest

from vispose.project.outline import edge_maps, match_edges
from vispose.project.regions import colour_posterior, mask_runs, match_regions

SIZE = 128
CENTRE = np.array([63.3, 62.6])
RADIUS = 30.0


def _disc_image(inside_bgr, outside_bgr, limb: float) -> np.ndarray:
    k = 4
    ys, xs = np.mgrid[0 : SIZE * k, 0 : SIZE * k]
    u = (xs + 0.5) / k - 0.5  # pixel centres at integers
    v = (ys + 0.5) / k - 0.5
    r = np.hypot(u - CENTRE[0], v - CENTRE[1]) / RADIUS
    shade = np.sqrt(np.clip(1.0 - r**2, 0.0, 1.0)) ** limb  # Lambertian-like falloff to the limb
    inside = (r < 1.0)[..., None]
    big = np.where(inside, np.asarray(inside_bgr, float) * (0.25 + 0.75 * shade[..., None]), outside_bgr)
    return big.reshape(SIZE, k, SIZE, k, 3).mean(axis=(1, 3)).clip(0, 255).astype(np.uint8)


def _predicted_outline(radius: float, n: int = 720, seed: int = 0):
    """Outline points on a circle of ``radius`` about the disc's centre, each moved along its
    normal by a random phase in [-1/2, 1/2) px as the boundary pixels of a real outline are
    (so that the samples along the lines do not all fall at one phase of the pixel grid);
    their normals, the runs in a mask of that circle, and the true offset of each line."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    normals = np.stack([np.cos(a), np.sin(a)], axis=1)
    phase = np.random.default_rng(seed).uniform(-0.5, 0.5, n)
    uv = CENTRE + (radius + phase)[:, None] * normals
    ys, xs = np.mgrid[0:SIZE, 0:SIZE]
    mask = np.hypot(xs - CENTRE[0], ys - CENTRE[1]) < radius
    inner = CENTRE + (radius - 0.5) * normals  # the boundary pixels the runs start from
    return uv, normals, mask_runs(mask, inner, normals), RADIUS - (radius + phase)


def _regions(img, uv, normals, runs, radius=3.0):
    image = img.astype(np.float32)
    posterior = colour_posterior(image, (0.0, 0.0), uv, normals, runs)
    return match_regions(image, (0.0, 0.0), uv, normals, runs, radius, posterior)


@pytest.mark.parametrize("background", [(95, 85, 45), (30, 60, 55)])
def test_the_colour_contour_of_a_flat_object(background):
    """Predicted within 0.7 px: found without bias; 1.5 px off either way: at least half way."""
    img = _disc_image((40, 160, 170), background, limb=0.0)
    for off in (0.0, 0.7, -0.7, 1.5, -1.5):
        uv, normals, runs, truth = _predicted_outline(RADIUS + off)
        offset, ok = _regions(img, uv, normals, runs)
        assert ok.mean() > 0.9, off
        bias = float(np.mean(offset[ok] - truth[ok]))
        if abs(off) < 1.0:
            assert abs(bias) < 0.2, (off, bias)
        else:
            assert abs(bias) < 0.5 * abs(off) and np.sign(np.mean(offset[ok])) == -np.sign(off), (off, bias)


def test_a_dark_limb_pulls_the_colour_contour_inward_less_than_the_edge():
    """A lit disc darkening to its limb over a background of another hue and similar
    brightness: the strongest gradient lies inside the silhouette; the colours place it better."""
    img = _disc_image((40, 160, 170), (30, 60, 55), limb=1.0)
    uv, normals, runs, truth = _predicted_outline(RADIUS)
    offset, ok = _regions(img, uv, normals, runs)
    edge, ok_e = match_edges(edge_maps(img), uv, normals, 3.0)
    assert ok.mean() > 0.9 and ok_e.mean() > 0.9
    bias_regions = float(np.mean(offset[ok] - truth[ok]))
    bias_edges = float(np.mean(edge[ok_e] - truth[ok_e]))
    assert bias_edges < -1.0  # the edge is pulled more than a pixel inward
    assert abs(bias_regions) < 0.5 * abs(bias_edges), (bias_regions, bias_edges)


def test_an_object_the_colour_of_its_background_decides_no_line():
    img = _disc_image((80, 80, 80), (80, 80, 80), limb=0.0)
    rng = np.random.default_rng(0)
    img = np.clip(img.astype(float) + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    uv, normals, runs, _ = _predicted_outline(RADIUS)
    _, ok = _regions(img, uv, normals, runs)
    assert ok.mean() < 0.1


def test_runs_stop_at_the_far_side_of_a_thin_part():
    mask = np.zeros((40, 40), bool)
    mask[:, 18:23] = True  # a bar 5 px wide
    uv = np.array([[18.0, 20.0]])  # its left boundary pixel, normal pointing left (outward)
    runs = mask_runs(mask, uv, np.array([[-1.0, 0.0]]))
    assert runs.tolist() == [[4.0, 8.0]]  # 4 more pixels inside, the full 8 outside
