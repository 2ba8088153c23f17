"""The detector's defaults: AprilTag's own photos, small tags at full resolution, false decodes,
image-scaled filters, the "no usable detection" error and ``vispose detect``."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest
import tagslam_fixtures as F
from paths import REALDATA

from vispose.camera.files.kalibr import save_camera_kalibr
from vispose.errors import VisposeError
from vispose.tagslam.api import TagSlamOptions, run_tagslam
from vispose.tagslam.detect import FrameDetections, RawDetection
from vispose.tagslam.detector import DetectorSettings, TagDetector
from vispose.tagslam.filters import FilterSettings, drop_reasons
from vispose.tagslam.tag_model import tag_image

PHOTOS = REALDATA / "apriltag_test"


def _reference(txt):
    """The AprilTag C library's corners (decimate 1, no edge refinement) in OpenCV pixels."""
    out = []
    for line in txt.read_text().splitlines():
        nums = [float(v) for v in re.findall(r"-?\d+\.?\d*", line)]
        out.append((int(nums[0]), np.array(nums[1:9]).reshape(4, 2) - 0.5))
    return out


def _match(settings):
    """(found, total, extra decodes, corner errors of the found ones) over the photos."""
    det = TagDetector(settings)
    found = total = extra = 0
    errors = []
    for jpg in sorted(PHOTOS.glob("*.jpg")):
        dets = det.detect(cv2.imread(str(jpg), cv2.IMREAD_GRAYSCALE))
        dets = [d for d in dets if d.hamming <= FilterSettings().max_hamming]
        used = set()
        for tag_id, corners in _reference(jpg.with_suffix(".txt")):
            total += 1
            err = [np.abs(d.corners_uv - corners).max() if d.tag_id == tag_id else np.inf for d in dets]
            if err and min(err) < 3.0:
                found += 1
                used.add(int(np.argmin(err)))
                errors.append(min(err))
        extra += len(dets) - len(used)
    return found, total, extra, np.array(errors)


@pytest.mark.skipif(not PHOTOS.is_dir(), reason="shared real data absent")
def test_apriltag_photos_defaults_and_reference_corners():
    found, total, extra, _ = _match(DetectorSettings())
    assert total == 47 and found >= 45 and extra == 0
    old_found, *_ = _match(DetectorSettings(small_tags=False, refine_edges=True))
    assert old_found < 35  # what the previous defaults found (27 at max_hamming 0, 29 at 2)
    # the reference settings reproduce the reference corners; the few that differ by up to
    # 0.14 px come from another JPEG decoder (the reference reads the files with its own)
    found, _, _, err = _match(DetectorSettings(decimate=1.0, refine_edges=False, small_tags=False))
    assert found >= 45
    assert np.median(err) < 0.01 and np.mean(err < 0.01) >= 0.85 and err.max() < 0.2


def _small_tag_frame(rng, n_small=8):
    """A 1600x1200 grey frame with 4 large tags and ``n_small`` small ones (16-20 px edge)."""
    w, h = 1600, 1200
    img = np.clip(128 + rng.normal(0, 3, (h, w)), 0, 255).astype(np.uint8)
    truth = {}

    def paste(tag_id, cx, cy, half):
        tag = tag_image(tag_id, pixels_per_bit=20)
        s = tag.shape[0]
        src = np.float32([[0, 0], [s, 0], [s, s], [0, s]])
        dst = np.float32(
            [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]]
        )
        H = cv2.getPerspectiveTransform(src, dst + rng.uniform(-0.15, 0.15, (4, 2)).astype(np.float32) * half)
        warped = cv2.warpPerspective(tag, H, (w, h), flags=cv2.INTER_AREA)
        mask = cv2.warpPerspective(np.full_like(tag, 255), H, (w, h), flags=cv2.INTER_NEAREST)
        img[mask > 0] = warped[mask > 0]
        truth[tag_id] = (np.array([cx, cy]), half)

    for k in range(4):
        paste(k, 250 + k * 370, 300, 120)
    for k in range(n_small):
        edge = rng.uniform(16, 20)  # black-border edge; the pasted image is 10/8 of it
        paste(100 + k, 120 + k * 170, 800 + rng.uniform(-40, 40), 0.625 * edge)
    return img, truth


def _near(d, centre, half):
    return np.linalg.norm(d.corners_uv.mean(0) - centre) < 0.2 * half + 2


def test_second_pass_finds_small_tags_within_budget():
    rng = np.random.default_rng(3)
    hits_old = hits_new = 0
    for _ in range(2):
        img, truth = _small_tag_frame(rng)
        old = TagDetector(DetectorSettings(small_tags=False, refine_edges=True)).detect(img)
        det = TagDetector(DetectorSettings())
        new = det.detect(img)
        for found, name in ((old, "old"), (new, "new")):
            ok = [d for d in found if d.tag_id in truth and _near(d, *truth[d.tag_id])]
            assert len(ok) == len(found)  # nothing decoded where there is no tag
            if name == "old":
                hits_old += len(ok)
            else:
                hits_new += len(ok)
        assert {d.tag_id for d in old} <= {d.tag_id for d in new}
        regions = det.last_regions
        assert regions is not None and not regions.full_frame
        area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in regions.boxes)
        assert area <= DetectorSettings().small_tag_budget * img.size + 1
        assert sum(d.full_resolution for d in new) >= 1
    assert hits_new >= 22 and hits_new > hits_old  # of 24; the decimated pass alone misses several


def test_no_false_decodes_on_tag_free_images():
    """The evidence for max_hamming 2: random textures, blurred noise and binary grids (the most
    code-like pattern there is) decode to nothing even with 2 bits corrected."""
    rng = np.random.default_rng(0)
    det = TagDetector(DetectorSettings())
    n = 0
    for k in range(6):
        noise = cv2.GaussianBlur(rng.normal(128, 60, (512, 640)), (0, 0), 0.5 + 0.5 * k)
        grid = (rng.random((48, 60)) > 0.5).astype(np.uint8) * 255
        for img in (
            np.clip(noise, 0, 255).astype(np.uint8),
            cv2.resize(grid, (960, 768), interpolation=cv2.INTER_NEAREST),
        ):
            n += len(det.detect(img))
    assert n == 0


def test_pixel_thresholds_scale_with_the_image():
    s = FilterSettings()
    assert s.area_for(2448, 2048) == pytest.approx(300.0)
    assert s.area_for(612, 512) == pytest.approx(300.0 / 16)
    assert s.border_for(2448, 2048) == pytest.approx(2.0) and s.border_for(612, 512) == pytest.approx(1.0)
    assert FilterSettings(min_tag_area_px=40.0).area_for(612, 512) == 40.0
    c = np.array([[100.0, 100.0], [105.0, 100.0], [105.0, 105.0], [100.0, 105.0]])  # 25 px²
    dets = [RawDetection(1, 0, 50.0, c), RawDetection(2, 1, 50.0, c + 50), RawDetection(3, 0, 50.0, c - 99.8)]
    assert drop_reasons(dets, s, lambda t: True, size=(612, 512)) == [None, None, "border"]
    assert drop_reasons(dets, s, lambda t: True, size=(2448, 2048)) == ["area", "area", "area"]
    assert drop_reasons(dets, FilterSettings(max_hamming=0), lambda t: True, size=(612, 512))[1] == "hamming"


@pytest.fixture(scope="module")
def two_tag_seq(tmp_path_factory):
    root = tmp_path_factory.mktemp("dropped")
    cam = F.small_camera(0.3)
    tags = [F.floor_tag(0, 0.16, 0.0, 0.0, 0.3), F.floor_tag(1, 0.16, 0.3, 0.05, -1.0)]
    T = [F.look_at(np.array([x, -0.35, 0.55]), np.array([0.15, 0.0, 0.0])) for x in (0.0, 0.1)]
    F.write_sequence(root, cam, T, tags, anchor_id=0, default_size=0.16)
    save_camera_kalibr(root / "camchain.yaml", cam)
    return root, cam


def test_no_usable_detection_names_each_filter_and_its_flag(two_tag_seq):
    root, cam = two_tag_seq
    opts = TagSlamOptions(min_tag_area_px=1e6)
    with pytest.raises(VisposeError, match=r"all 4 detections were dropped: 4 smaller than --min-tag-area") as exc:
        run_tagslam(root / "images", cam, root / "tags.yaml", None, opts)
    assert "(--min-tag-area)" in str(exc.value)


def test_vispose_detect_json_and_overlay(two_tag_seq, tmp_path, capsys):
    from vispose.cli import main

    root, _ = two_tag_seq
    out, overlay = tmp_path / "det.json", tmp_path / "overlay"
    args = ["detect", str(root / "images"), "--camera", str(root / "camchain.yaml"), "-o", str(out)]
    assert main([*args, "--overlay", str(overlay), "--min-tag-area", "1e5"]) == 0
    data = json.loads(out.read_text())
    recs = data["detections"]
    assert len(recs) == 4 and {r["tag_id"] for r in recs} == {0, 1}
    assert all(r["dropped_by"] == "area" and "--min-tag-area" in r["why"] and not r["used"] for r in recs)
    assert np.asarray(recs[0]["corners_uv"]).shape == (4, 2)
    from vispose.output_marker import OUTPUT_MARKER

    assert sorted(p.name for p in overlay.iterdir()) == sorted([OUTPUT_MARKER, "000000.png", "000001.png"])
    assert "4 smaller than --min-tag-area" in capsys.readouterr().out
    assert main(args) == 0
    assert all(r["used"] for r in json.loads(out.read_text())["detections"])


def test_frame_detections_cache_keeps_unsearched(tmp_path):
    from vispose.tagslam.detect import _decode, _encode

    fd = FrameDetections("a.png", (RawDetection(1, 0, 9.0, np.zeros((4, 2))),), None, (10, 10), 3)
    assert _decode("a.png", _encode(fd, [1, 2])).unsearched == 3
