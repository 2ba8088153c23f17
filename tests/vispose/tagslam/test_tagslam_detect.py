"""Detection: parallel workers, the cache, filters and the fisheye corner refinement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tagslam_fixtures as F

from vispose.tagslam import detect as D
from vispose.tagslam import detector as DT
from vispose.tagslam import filters as FL
from vispose.tagslam.refine import refine_corners
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("detect")
    cam = F.small_camera(0.3)
    tags = [F.floor_tag(1, 0.16, 0.0, 0.0, 0.3), F.floor_tag(2, 0.16, 0.3, 0.05, -1.0)]
    paths = []
    for i, x in enumerate((0.0, 0.1, 0.2)):
        T = F.look_at(np.array([x, -0.35, 0.55]), np.array([0.15, 0.0, 0.0]))
        p = root / f"{i:03d}.png"
        cv2.imwrite(str(p), F.render(cam, T, tags))
        paths.append(p)
    bad = root / "003.png"
    bad.write_bytes(b"not an image")
    paths.append(bad)
    return cam, paths


def test_detect_cache_and_workers(frames, tmp_path, monkeypatch):
    cam, paths = frames
    settings = DT.DetectorSettings(decimate=1.0)
    cache = tmp_path / "detections.json"
    first = D.detect_images(paths, settings, workers=1, cache_path=cache, camera=cam)
    assert [sorted(d.tag_id for d in f.detections) for f in first[:3]] == [[1, 2]] * 3
    assert first[3].error is not None and not first[3].detections  # unreadable: reported, not fatal
    assert first[0].size == (cam.width, cam.height)
    # a second run reads the cache and never detects
    monkeypatch.setattr(D, "_run", lambda *a, **k: (_ for _ in ()).throw(AssertionError("detected again")))
    again = D.detect_images(paths, settings, workers=1, cache_path=cache, camera=cam)
    for a, b in zip(first, again):
        assert [d.tag_id for d in a.detections] == [d.tag_id for d in b.detections]
        for da, db in zip(a.detections, b.detections):
            np.testing.assert_allclose(da.corners_uv, db.corners_uv, atol=1e-4)
    monkeypatch.undo()
    # other detector settings invalidate the cache; two worker processes give the same result
    par = D.detect_images(
        paths, DT.DetectorSettings(decimate=1.0, sharpening=0.3), workers=2, cache_path=cache, camera=cam
    )
    assert [len(f.detections) for f in par] == [len(f.detections) for f in first]


def test_filters():
    cam = F.small_camera(0.3)
    c = np.array([[300.0, 330.0], [340.0, 330.0], [340.0, 290.0], [300.0, 290.0]])
    det = lambda t, corners=c, ham=0: D.RawDetection(t, ham, 50.0, np.asarray(corners, float))  # noqa: E731
    frame = D.FrameDetections(
        "x.png",
        (
            det(1),
            det(2),
            det(2, c + 60),  # duplicate id: both copies go
            det(3, ham=1),  # hamming
            det(4, c * 0.05 + 300),  # tiny
            det(5, c + [420, 0]),  # crosses the right image border
            det(6, c - [290, 0]),  # far off axis (left edge of the fisheye circle)
            det(7),  # rejected by keep_id
        ),
    )
    report = FL.FilterReport()
    settings = FL.FilterSettings(max_hamming=0, max_off_axis_deg=80.0)
    kept = FL.filter_detections(frame, cam, settings, lambda t: t != 7, report)
    assert [d.tag_id for d in kept] == [1]
    assert report.as_dict() == {
        "kept": 1,
        "hamming": 1,
        "area": 1,
        "off_axis": 1,
        "border": 1,
        "margin": 0,
        "duplicate": 2,
        "ignored_id": 1,
        "image_size": 0,
    }


def test_refinement_removes_fisheye_bias():
    """A large tag near the rim: the detector's straight-line corners are biased; refined ones are not."""
    cam = F.small_camera(0.3)
    tag = F.floor_tag(9, 0.16, 0.0, 0.0, 0.5)
    errs_raw, errs_ref = [], []
    det = DT.make_detector("tag36h11", quad_decimate=1.0)
    for eye, target in [((0.0, -0.2, 0.2), (0.0, 0.3, 0.15)), ((0.1, 0.22, 0.2), (0.1, -0.3, 0.12))]:
        T = F.look_at(np.array(eye), np.array(target))
        gray = cv2.cvtColor(F.render(cam, T, [tag]), cv2.COLOR_BGR2GRAY)
        (d,) = det.detect(gray)
        M = invert_T(T) @ tag.world_T_tag
        truth = cam.project(tag_corners_tag(tag.size) @ M[:3, :3].T + M[:3, 3])
        raw = d.corners - DT.PUPIL_PIXEL_OFFSET
        ref, ok = refine_corners(gray, cam, raw)
        assert ok
        errs_raw.append(np.linalg.norm(raw - truth, axis=1))
        errs_ref.append(np.linalg.norm(ref - truth, axis=1))
    raw_e, ref_e = np.concatenate(errs_raw), np.concatenate(errs_ref)
    assert raw_e.max() > 1.0  # the bias this is about
    assert ref_e.max() < 0.3 and ref_e.mean() < 0.2 * raw_e.mean()
