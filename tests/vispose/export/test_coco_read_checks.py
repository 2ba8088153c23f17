"""The COCO reader checks an image's size against its camera and an annotation's instance id
once, at the boundary, so the commands that consume the file need no checks of their own."""

from __future__ import annotations

import json

import pytest
from fuzz_loaders import COCO_SEED

from vispose.errors import VisposeError
from vispose.export.coco_read import dataset_from_dict


def _seed() -> dict:
    return json.loads(COCO_SEED)


def test_seed_loads() -> None:
    ds = dataset_from_dict(_seed(), "a.json", require_poses=False)
    assert len(ds.images) == 2


def test_image_larger_than_its_camera_is_refused_before_its_masks() -> None:
    data = _seed()
    w, h = data["cameras"][0]["width"], data["cameras"][0]["height"]
    data["images"][0]["width"] = 2 * w
    with pytest.raises(VisposeError, match=f"image 1 is {2 * w}x{h} but its camera is {w}x{h}") as err:
        dataset_from_dict(data, "a.json", require_poses=False)
    assert "a.json" in str(err.value) and "\n" not in str(err.value)


def test_image_without_camera_id_is_checked_against_the_only_camera() -> None:
    """An image without ``camera_id`` in a one-camera file is that camera's (as the trainer and
    every other consumer read it), so its size is checked against it too."""
    data = _seed()
    assert len(data["cameras"]) == 1
    w, h = data["cameras"][0]["width"], data["cameras"][0]["height"]
    del data["images"][1]["camera_id"]
    dataset_from_dict(data, "a.json", require_poses=False)  # the right size: fine
    data["images"][1]["height"] = h + 1
    with pytest.raises(VisposeError, match=f"image 2 is {w}x{h + 1} but its camera is {w}x{h}"):
        dataset_from_dict(data, "a.json", require_poses=False)


@pytest.mark.parametrize("bad", [1e308, 10**30, "7", True, 1.5])
def test_instance_id_must_be_a_bounded_integer(bad: object) -> None:
    data = _seed()
    data["annotations"][0]["instance_id"] = bad
    with pytest.raises(VisposeError, match="instance_id"):
        dataset_from_dict(data, "a.json", require_poses=False)
