"""Every format we read, with its realistic malformed variants (part 2: tags, project, COCO,
predictions, training configs, checkpoints, object maps, tag-SLAM quality, ground-truth
visibility); see tests/test_hardening_formats.py for the table's layout.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from fuzz_loaders import LOADERS
from hardening_fixtures import (
    DELETE,
    GARBAGE,
    Case,
    case_params,
    check_malformed,
    dup,
    half_of,
    json_edit,
    loader_of,
    seed_of,
    set_key,
)
from test_hardening_formats import CASES as GEOMETRY_CASES

# ---------------------------------------------------------------------------------------------
# checkpoints: binary
# ---------------------------------------------------------------------------------------------


def _load_checkpoint(p: Path) -> Any:
    from uwhandles.train.checkpoint import load_checkpoint

    return load_checkpoint(p)


def _pickle_exploit(folder: Path) -> Path:
    """A torch file whose pickle would run os.system on an unsafe load (it must be refused)."""
    import os

    import torch

    class Exploit:
        def __reduce__(self) -> tuple[Any, ...]:
            return (os.system, ("touch " + str(folder / "PWNED"),))

    p = folder / "evil.pt"
    torch.save({"format": "x", "payload": Exploit()}, p)
    return p


def _foreign_checkpoint(folder: Path) -> Path:
    import torch

    p = folder / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, p)
    return p


def _truncated_checkpoint(folder: Path) -> Path:
    import torch

    from uwhandles.train.checkpoint import save_checkpoint

    p = folder / "last.pt"
    save_checkpoint(p, {"config": {}, "categories": [], "model": {"w": torch.zeros(100)}, "step": 1})
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return p


CASES: list[Case] = [
    # -- Kalibr aprilgrid targets (--aprilgrid); tests/vispose/tagslam/test_aprilgrid.py has more
    ("kalibr_aprilgrid_yaml", "empty", "aprilgrid.yaml", b"", loader_of("kalibr_aprilgrid_yaml"), r"mapping"),
    (
        "kalibr_aprilgrid_yaml",
        "missing key",
        "aprilgrid.yaml",
        seed_of("kalibr_aprilgrid_yaml").replace("tagSize: 0.088\n", "").encode(),
        loader_of("kalibr_aprilgrid_yaml"),
        r"tagSize",
    ),
    (
        "kalibr_aprilgrid_yaml",
        "NaN size",
        "aprilgrid.yaml",
        seed_of("kalibr_aprilgrid_yaml").replace("0.088", ".nan").encode(),
        loader_of("kalibr_aprilgrid_yaml"),
        r"tagSize",
    ),
    (
        "kalibr_aprilgrid_yaml",
        "wrong type",
        "aprilgrid.yaml",
        seed_of("kalibr_aprilgrid_yaml").replace("tagCols: 6", "tagCols: six").encode(),
        loader_of("kalibr_aprilgrid_yaml"),
        r"tagCols",
    ),
    # -- tags
    ("tags_yaml", "empty", "tags.yaml", b"", loader_of("tags_yaml"), r"must be a mapping"),
    (
        "tags_yaml",
        "truncated",
        "tags.yaml",
        half_of("tags_yaml"),
        loader_of("tags_yaml"),
        r"malformed|missing|world frame|expected",
    ),
    (
        "tags_yaml",
        "wrong type",
        "tags.yaml",
        seed_of("tags_yaml").replace("0.1016", "big").encode(),
        loader_of("tags_yaml"),
        r"default_tag_size: expected a number, got .big.",
    ),
    (
        "tags_yaml",
        "negative size",
        "tags.yaml",
        seed_of("tags_yaml").replace("10: 0.0508", "10: -0.05").encode(),
        loader_of("tags_yaml"),
        r"tag_sizes\.10: expected a positive",
    ),
    (
        "tags_yaml",
        "NaN pose",
        "tags.yaml",
        seed_of("tags_yaml").replace("pose: [0.5, 0,", "pose: [.nan, 0,").encode(),
        loader_of("tags_yaml"),
        r"known_tags\.3\.pose.*finite",
    ),
    (
        "tags_yaml",
        "zero quaternion",
        "tags.yaml",
        seed_of("tags_yaml").replace("[0, 0, 0, 1, 0, 0, 0]", "[0, 0, 0, 0, 0, 0, 0]").encode(),
        loader_of("tags_yaml"),
        r"anchor\.pose.*(zero|norm|quaternion)",
    ),
    (
        "tags_yaml",
        "non-unit quaternion",
        "tags.yaml",
        seed_of("tags_yaml").replace("[0, 0, 0, 1, 0, 0, 0]", "[0, 0, 0, 2, 0, 0, 0]").encode(),
        loader_of("tags_yaml"),
        r"anchor\.pose.*not of unit length \(norm 2\)",
    ),
    (
        "tags_yaml",
        "missing anchor id",
        "tags.yaml",
        seed_of("tags_yaml").replace("{id: 0, ", "{").encode(),
        loader_of("tags_yaml"),
        r"anchor\.id.*needs an id",
    ),
    (
        "tags_yaml",
        "anchor also a known tag",
        "tags.yaml",
        seed_of("tags_yaml").replace("{id: 0,", "{id: 3,").encode(),
        loader_of("tags_yaml"),
        r"both the anchor and a known tag",
    ),
    (
        "tags_yaml",
        "unknown key",
        "tags.yaml",
        seed_of("tags_yaml").encode() + b"tag_size: 0.1\n",
        loader_of("tags_yaml"),
        r"unknown key 'tag_size'",
    ),
    (
        "tagslam_bodies_yaml",
        "board body without its board",  # boards are read (TagSLAM's one reader); this one lacks board:
        "tagslam.yaml",
        seed_of("tagslam_bodies_yaml").replace("type: simple", "type: board", 1).encode(),
        loader_of("tagslam_bodies_yaml"),
        r"bodies\[0\]\.lab\.board: missing key",
    ),
    # -- project file
    ("project", "empty", "scene.vispose.json", b"", loader_of("project"), r"malformed JSON"),
    ("project", "truncated", "scene.vispose.json", half_of("project"), loader_of("project"), r"malformed JSON"),
    ("project", "binary garbage", "scene.vispose.json", GARBAGE, loader_of("project"), r"not UTF-8"),
    (
        "project",
        "not a project",
        "scene.vispose.json",
        b'{"images": []}',
        loader_of("project"),
        r"not a VisPose project",
    ),
    (
        "project",
        "newer schema",
        "scene.vispose.json",
        json_edit("project", set_key("schema_version", 99)),
        loader_of("project"),
        r"schema 99, newer than",
    ),
    (
        "project",
        "missing key",
        "scene.vispose.json",
        json_edit("project", set_key("inputs.camera", DELETE)),
        loader_of("project"),
        r"inputs\.camera: missing key",
    ),
    (
        "project",
        "wrong type",
        "scene.vispose.json",
        json_edit("project", set_key("objects", {"id": 1})),
        loader_of("project"),
        r"objects: expected list",
    ),
    (
        "project",
        "duplicated object ids",
        "scene.vispose.json",
        json_edit("project", dup("objects")),
        loader_of("project"),
        r"objects\[2\]\.id: object id 1 is not positive or not unique",
    ),
    (
        "project",
        "duplicated category ids",
        "scene.vispose.json",
        json_edit("project", set_key("categories[1].id", 1)),
        loader_of("project"),
        r"categories\[1\]\.id.*not unique",
    ),
    (
        "project",
        "non-rigid pose",
        "scene.vispose.json",
        json_edit(
            "project", set_key("objects[0].world_T_obj", [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        ),
        loader_of("project"),
        r"objects\[0\]\.world_T_obj: bad pose",
    ),
    (
        "project",
        "zero quaternion",
        "scene.vispose.json",
        json_edit("project", set_key("objects[1].world_T_obj", [0, 0, 0, 0, 0, 0, 0])),
        loader_of("project"),
        r"objects\[1\]\.world_T_obj: bad pose",
    ),
    (
        "project",
        "non-unit quaternion",
        "scene.vispose.json",
        json_edit("project", set_key("objects[1].world_T_obj", [0, 0, 0, 1, 1, 0, 0])),
        loader_of("project"),
        r"objects\[1\]\.world_T_obj: bad pose.*unit length",
    ),
    (
        "project",
        "NaN pose",
        "scene.vispose.json",
        json_edit("project", set_key("objects[1].world_T_obj", [float("nan")] * 7)),
        loader_of("project"),
        r"objects\[1\]\.world_T_obj: bad pose",
    ),
    (
        "project",
        "unknown object in a flag",
        "scene.vispose.json",
        json_edit("project", set_key("excluded_objects[0].object_id", 7)),
        loader_of("project"),
        r"no object with id 7",
    ),
    # -- COCO annotations
    ("coco", "empty", "annotations.json", b"", loader_of("coco"), r"malformed JSON"),
    ("coco", "truncated", "annotations.json", half_of("coco"), loader_of("coco"), r"malformed JSON"),
    (
        "coco",
        "a predictions list",
        "annotations.json",
        seed_of("predictions").encode(),
        loader_of("coco"),
        r"must be a JSON object",
    ),
    (
        "coco",
        "missing images",
        "annotations.json",
        json_edit("coco", set_key("images", DELETE)),
        loader_of("coco"),
        r"images",
    ),
    (
        "coco",
        "duplicated image ids",
        "annotations.json",
        json_edit("coco", set_key("images[1].id", 1)),
        loader_of("coco"),
        r"duplicate image id 1",
    ),
    (
        "coco",
        "duplicated annotation ids",
        "annotations.json",
        json_edit("coco", set_key("annotations[1].id", 1)),
        loader_of("coco"),
        r"duplicate annotation id 1",
    ),
    (
        "coco",
        "unknown category",
        "annotations.json",
        json_edit("coco", set_key("annotations[0].category_id", 9)),
        loader_of("coco"),
        r"unknown category_id 9",
    ),
    (
        "coco",
        "NaN pose",
        "annotations.json",
        json_edit("coco", set_key("annotations[1].pose", [0, 0, float("nan"), 1, 0, 0, 0])),
        loader_of("coco"),
        r"annotations\[1\].*(NaN|finite)",
    ),
    (
        "coco",
        "zero quaternion",
        "annotations.json",
        json_edit("coco", set_key("annotations[1].pose", [0, 0, 1, 0, 0, 0, 0])),
        loader_of("coco"),
        r"annotations\[1\].*(zero|norm|quaternion)",
    ),
    (
        "coco",
        "non-unit quaternion",
        "annotations.json",
        json_edit("coco", set_key("annotations[1].pose", [0, 0, 1, 0.5, 0, 0, 0])),
        loader_of("coco"),
        r"annotations\[1\]\.pose.*not of unit length",
    ),
    (
        "coco",
        "wrong type",
        "annotations.json",
        json_edit("coco", set_key("images[0].width", "64")),
        loader_of("coco"),
        r"images\[0\]\.width.*positive integer",
    ),
    (
        "coco",
        "bad camera",
        "annotations.json",
        json_edit("coco", set_key("cameras[0].fx", -1)),
        loader_of("coco"),
        r"cameras\[0\].*focal lengths must be positive",
    ),
    # -- predictions
    (
        "predictions",
        "not a list",
        "predictions.json",
        b'{"image_id": 1}',
        loader_of("predictions"),
        r"must be a JSON list",
    ),
    (
        "predictions",
        "truncated",
        "predictions.json",
        half_of("predictions"),
        loader_of("predictions"),
        r"malformed JSON",
    ),
    (
        "predictions",
        "unknown image",
        "predictions.json",
        json_edit("predictions", set_key("[1].image_id", 77)),
        loader_of("predictions"),
        r"\[1\]\.image_id: unknown image_id 77",
    ),
    (
        "predictions",
        "NaN pose",
        "predictions.json",
        json_edit("predictions", set_key("[0].pose", [float("nan")] * 7)),
        loader_of("predictions"),
        r"NaN or infinite",
    ),
    (
        "predictions",
        "zero quaternion",
        "predictions.json",
        json_edit("predictions", set_key("[0].pose", [0, 0, 1, 0, 0, 0, 0])),
        loader_of("predictions"),
        r"zero norm",
    ),
    (
        "predictions",
        "non-unit quaternion",
        "predictions.json",
        json_edit("predictions", set_key("[0].pose", [0, 0, 1, 3, 0, 0, 0])),
        loader_of("predictions"),
        r"\[0\]\.pose.*not of unit length",
    ),
    (
        "predictions",
        "missing pose",
        "predictions.json",
        json_edit("predictions", set_key("[0].pose", DELETE)),
        loader_of("predictions"),
        r"no 'pose'",
    ),
    (
        "predictions",
        "wrong annotation",
        "predictions.json",
        json_edit("predictions", set_key("[0].annotation_id", 2)),
        loader_of("predictions"),
        r"annotation 2 is image 2",
    ),
    # -- training configs and checkpoints
    ("train_config", "binary garbage", "train.yaml", GARBAGE, loader_of("train_config"), r"not UTF-8"),
    (
        "train_config",
        "not a mapping",
        "train.yaml",
        b"- variant\n",
        loader_of("train_config"),
        r"must be a YAML mapping",
    ),
    ("train_config", "unknown key", "train.yaml", b"learning_rate: 0.1\n", loader_of("train_config"), r"learning_rate"),
    ("train_config", "wrong type", "train.yaml", b"iterations: many\n", loader_of("train_config"), r"iterations"),
    ("train_config", "NaN", "train.yaml", b"lr: .nan\n", loader_of("train_config"), r"\blr\b"),
    (
        "train_config",
        "unknown variant",
        "train.yaml",
        b"variant: magic\n",
        loader_of("train_config"),
        r"variant: expected one of baseline, .*, got 'magic'",
    ),
    ("checkpoint", "empty", "best.pt", b"", _load_checkpoint, r"corrupt or not a torch file"),
    ("checkpoint", "binary garbage", "best.pt", GARBAGE, _load_checkpoint, r"corrupt or not a torch file"),
    ("checkpoint", "truncated", "last.pt", _truncated_checkpoint, _load_checkpoint, r"corrupt or not a torch file"),
    (
        "checkpoint",
        "foreign torch file",
        "foreign.pt",
        _foreign_checkpoint,
        _load_checkpoint,
        r"not a uwhandles training checkpoint",
    ),
    (
        "checkpoint",
        "pickle that runs code",
        "evil.pt",
        _pickle_exploit,
        _load_checkpoint,
        r"corrupt or not a torch file",
    ),
    # -- object maps and tag-SLAM quality
    (
        "objects_yaml",
        "duplicated ids",
        "objects.yaml",
        seed_of("objects_yaml").replace("id: 2", "id: 1").encode(),
        loader_of("objects_yaml"),
        r"objects\[1\]\.id: object id 1 is not positive or not unique",
    ),
    (
        "objects_yaml",
        "zero quaternion",
        "objects.yaml",
        seed_of("objects_yaml").replace("0.0, 1, 0, 0, 0]", "0.0, 0, 0, 0, 0]").encode(),
        loader_of("objects_yaml"),
        r"objects\[0\]\.world_T_obj: bad pose",
    ),
    (
        "objects_yaml",
        "non-unit quaternion",
        "objects.yaml",
        seed_of("objects_yaml").replace("0.0, 1, 0, 0, 0]", "0.0, 1e308, 0, 0, 0]").encode(),
        loader_of("objects_yaml"),
        r"objects\[0\]\.world_T_obj.*unit length",
    ),
    (
        "objects_yaml",
        "missing key",
        "objects.yaml",
        b"objects:\n  - {id: 1, model: m}\n",
        loader_of("objects_yaml"),
        r"missing key",
    ),
    (
        "quality_csv",
        "no header",
        "quality.csv",
        b"000000.png,3,0.4\n",
        loader_of("quality_csv"),
        r":1: quality file lacks the column\(s\) image",
    ),
    (
        "quality_csv",
        "wrong type",
        "quality.csv",
        seed_of("quality_csv").replace("0.41", "low").encode(),
        loader_of("quality_csv"),
        r":2: rms_px must be a number",
    ),
    (
        "visibility_csv",
        "no box columns",
        "visibility.csv",
        b"image,object_id,visib_fract\n000000.png,1,0.5\n",
        loader_of("visibility_csv"),
        r":1: visibility file lacks the column\(s\) bbox_amodal_x, bbox_amodal_y, bbox_amodal_w, bbox_amodal_h",
    ),
    (
        "visibility_csv",
        "wrong type",
        "visibility.csv",
        seed_of("visibility_csv").replace(",10,12,8,9", ",ten,12,8,9").encode(),
        loader_of("visibility_csv"),
        r":2: box values must be numbers",
    ),
    (
        "coco_cull",
        "not a vispose export",
        "annotations.json",
        b'{"images": [], "annotations": {}}',
        loader_of("coco_cull"),
        r"annotations: COCO file has no 'annotations' list",
    ),
    (
        "coco_cull",
        "image without file_name",
        "annotations.json",
        json_edit("coco", set_key("images[1].file_name", DELETE)),
        loader_of("coco_cull"),
        r"images\[1\]: image entry lacks id or file_name",
    ),
    (
        "tags_yaml",
        "duplicated tag id",
        "tags.yaml",
        seed_of("tags_yaml").replace("11: 0.0508", "10: 0.06").encode(),
        loader_of("tags_yaml"),
        r"tags\.yaml:3: malformed YAML: duplicate key 10 \(first given on line 3\)",
    ),
    (
        "tags_yaml",
        "duplicated known tag",
        "tags.yaml",
        (seed_of("tags_yaml") + "known_tags: {4: {pose: [0, 0, 0, 1, 0, 0, 0]}}\n").encode(),
        loader_of("tags_yaml"),
        r":7: malformed YAML: duplicate key 'known_tags' \(first given on line 5\)",
    ),
]

# Limits (these were accepted until the fuzzing round; see docs/reliability.md).
LIMIT_CASES: list[Case] = [
    (
        "tags_yaml",
        "absurd tag size",
        "tags.yaml",
        seed_of("tags_yaml").replace("0.1016", "1000").encode(),
        loader_of("tags_yaml"),
        r"default_tag_size: tag size 1000\.0 m is outside",
    ),
    (
        "tags_yaml",
        "unknown tag id (not in the family)",
        "tags.yaml",
        seed_of("tags_yaml").replace("{id: 0,", "{id: 100000,").encode(),
        loader_of("tags_yaml"),
        r"anchor\.id: tag id 100000 does not exist in tag36h11",
    ),
    (
        "tags_yaml",
        "tag map names itself",
        "tags.yaml",
        seed_of("tags_yaml").encode() + b"tag_map: tags.yaml\n",
        loader_of("tags_yaml"),
        r"tag_map: tag_map refers back to a file already being read",
    ),
]

# Checks a module still being written does not make yet: (format, variant) -> reason (strict xfail).
XFAIL: dict[tuple[str, str], str] = {}


@pytest.mark.parametrize(
    ("fmt", "variant", "filename", "content", "loader", "pattern"), case_params(CASES + LIMIT_CASES, XFAIL)
)
def test_malformed_variant_is_a_clear_error(tmp_path, fmt, variant, filename, content, loader, pattern):
    check_malformed(tmp_path, filename, content, loader, pattern)


def count() -> tuple[int, int]:
    """(formats, variants) of both tables."""
    rows = GEOMETRY_CASES + CASES + LIMIT_CASES
    return len({c[0] for c in rows}), len(rows)


def test_table_covers_every_format_the_issue_names():
    fmts = {c[0] for c in GEOMETRY_CASES + CASES}
    assert len({f for f in fmts if f.startswith("camera_")}) >= 5
    for need in ("pose_csv", "tags_yaml", "models_yaml", "models_txt", "mesh", "image", "project", "coco"):
        assert need in fmts, need
    for need in ("predictions", "train_config", "checkpoint"):
        assert need in fmts, need
    # each text format of the fuzz table has malformed variants here too
    from fuzz_commands import FORMAT_OF

    assert {FORMAT_OF.get(n, n) for n in LOADERS} - {"detection_cache"} <= fmts


def test_damaged_detection_cache_is_only_a_cache(tmp_path):
    """The one tolerant reader: a damaged tag-detection cache is ignored and rebuilt, not fatal."""
    filename, seed, loader = LOADERS["detection_cache"]
    p = tmp_path / filename
    for bad in (b"", GARBAGE, seed.encode()[:40], seed.replace('"tags": [[3', '"tags": [["x"').encode()):
        p.write_bytes(bad)
        frames = loader(p)
        assert [d.tag_id for d in frames[0].detections] == [3]
        assert json.loads(p.read_text())["images"]  # rebuilt
